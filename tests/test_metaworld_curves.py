"""benchmarks/metaworld_curves.py: success against env steps and human steps from metaworld_probe.py's rows."""

import json

import numpy as np
import pytest

from benchmarks import metaworld_curves


def row(seed, success, task="push-v3", mode="none", steps=600, human_steps=100, curve=None, **params):
    figures = dict(seed=seed, success=success, task=task, mode=mode, algo="recap", params=params, steps=steps)
    figures["human_steps"] = human_steps
    return figures | ({"curve": curve} if curve is not None else {})


def test_the_mean_curve_is_over_the_runs_at_each_step():
    runs = [row(0, 0.5, curve=[dict(steps=300, success=0.2), dict(steps=600, success=0.4)])]
    runs.append(row(1, 0.7, curve=[dict(steps=300, success=0.4), dict(steps=600, success=0.8)]))
    steps, mean, interval = metaworld_curves.mean_curve(runs)
    assert steps.tolist() == [300, 600]
    np.testing.assert_allclose(mean, [0.3, 0.6])
    assert interval.shape == (2, 2) and np.all(interval >= 0)


def test_groups_keep_one_task_and_the_named_groups_only():
    rows = [row(0, 0.5), row(0, 0.6, task="pick-place-v3"), row(0, 0.7, mode="bc", n_iterations=0)]
    assert sorted(metaworld_curves.grouped(rows, "push-v3", None)) == ["recap bc", "recap none steps=600"]
    assert list(metaworld_curves.grouped(rows, "push-v3", {"recap bc": "BC"})) == ["BC"]


def test_the_figure_is_written(tmp_path):
    rows = tmp_path / "rows.jsonl"
    lines = [row(seed, 0.5 + 0.1 * seed, curve=[dict(steps=300, success=0.1 * seed)]) for seed in range(3)]
    lines += [row(seed, 0.6, mode="bc", steps=100) for seed in range(2)] + [row(0, 0.9, task="pick-place-v3")]
    rows.write_text("\n".join(json.dumps(line) for line in lines))
    output = tmp_path / "curves.png"
    metaworld_curves.main(
        [str(rows), "--task", "push-v3", "--name", "recap none steps=600=RECAP", "--name", "recap bc=BC", "-o", str(output)]
    )
    assert output.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--task", "reach-v3"], "no rows of task"),
        (["--task", "push-v3", "--name", "BC"], "LABEL=NAME"),
        (["--task", "push-v3", "--name", "recap hg=HG"], "no rows of task"),
    ],
)
def test_bad_arguments_say_what_is_wrong(tmp_path, capsys, argv, message):
    rows = tmp_path / "rows.jsonl"
    rows.write_text(json.dumps(row(0, 0.5)))
    with pytest.raises(SystemExit):
        metaworld_curves.main([str(rows), *argv, "-o", str(tmp_path / "out.png")])
    assert message in capsys.readouterr().err
