"""study/diagnoses/dry_run_timing.py: the dry-run requests' timing against the watching human, per run and per group."""

import json

import numpy as np
import pytest

from study.diagnoses.dry_run_timing import main, run_figures

# (length, first note, first step the human acts, success)
TIMING = [
    (50, 10, 20, True),  # noted 10 steps before the human: first, lead +10
    (100, 30, 25, False),  # noted after the human: lead -5; failed 70 steps after the note
    (40, 5, -1, True),  # a false alarm: no human
    (100, -1, 60, False),  # the human only
    (30, -1, -1, True),  # neither
    (100, 90, -1, False),  # noted, no human, failed 10 steps later
]


def test_run_figures_count_every_episode():
    figures = run_figures(np.array(TIMING))
    assert figures["noted"] == pytest.approx(4 / 6)
    assert figures["human"] == pytest.approx(3 / 6) and figures["both"] == pytest.approx(2 / 6)
    assert figures["first (of both)"] == 0.5 and figures["median lead"] == pytest.approx(2.5)  # median of +10, -5
    assert figures["human's episodes noted first"] == pytest.approx(1 / 3)
    assert figures["noted without human"] == pytest.approx(2 / 3)
    assert figures["lead over failure"] == pytest.approx(40.0)  # median of 70 and 10


def write_run(folder, seed, **timings):
    path = folder / f"seed_{seed}" / "record.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"seed": seed, **{key: [list(row) for row in rows] for key, rows in timings.items()}}))


def test_main_prints_each_group_and_its_online_twin(tmp_path, capsys):
    for seed in (0, 1):
        write_run(tmp_path / "dry", seed, dry_run_timing=TIMING, takeover_timing=TIMING)
        write_run(tmp_path / "online", seed, takeover_timing=[(50, 30, 20, True)])
    main([str(tmp_path / "dry"), "--online", str(tmp_path / "online")])
    lines = capsys.readouterr().out.splitlines()
    assert lines[2].startswith("| dry | 2 (seeds 0, 1) | 0.67 [0.67, 0.67] |")
    assert lines[3].startswith("| online: online | 2 | 1.00 [1.00, 1.00] | 1.00 [1.00, 1.00] | 1.00 [1.00, 1.00] | 0.00")
    assert lines[4].startswith("| dry run − online, paired by seed | 2 | -0.33 [-0.33, -0.33] | -0.50 [-0.50, -0.50] |")
    assert "| +0.50 [+0.50, +0.50] | +12.5 [+12.5, +12.5] |" in lines[4]  # first: 0.5 - 0; lead: 2.5 - (-10)


def test_main_takes_only_the_seeds_asked_for(tmp_path, capsys):
    write_run(tmp_path / "dry", 0, dry_run_timing=TIMING)
    write_run(tmp_path / "dry", 1, dry_run_timing=[(50, 10, -1, True)])
    main([str(tmp_path / "dry"), "--seeds", "1"])
    assert capsys.readouterr().out.splitlines()[2].startswith("| dry | 1 (seeds 1) | 1.00 [1.00, 1.00] | 0.00 [0.00, 0.00] |")
    with pytest.raises(SystemExit, match=r"lacks seeds \[2\]"):
        main([str(tmp_path / "dry"), "--seeds", "1", "2"])


@pytest.mark.parametrize("layout", ["no dry run", "no episode", "empty", "online lacks a seed"])
def test_main_refuses_what_it_cannot_judge(tmp_path, layout):
    (tmp_path / "dry").mkdir()
    timings = {"no dry run": {"takeover_timing": TIMING}, "no episode": {"dry_run_timing": []}}
    if layout != "empty":
        write_run(tmp_path / "dry", 3, **timings.get(layout, {"dry_run_timing": TIMING}))
    write_run(tmp_path / "online", 0, takeover_timing=TIMING)
    message = {
        "no dry run": "dry_run_requests=True",
        "no episode": "no robot episode in 'dry_run_timing'",
        "empty": "no seed_",
        "online lacks a seed": r"lacks seeds \[3\]",
    }[layout]
    with pytest.raises(SystemExit, match=message):
        main([str(tmp_path / "dry"), "--online", str(tmp_path / "online")])
