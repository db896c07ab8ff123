"""benchmarks/failure_episode.py: the episode drawn, its spans, and a tiny run end to end (slow; needs Meta-World)."""

import json

import numpy as np
import pytest

from benchmarks import failure_episode


def episode(success: bool, asked: bool, lapsed: bool) -> dict:
    flags = np.zeros(10, dtype=bool)
    return {
        "success": success,
        "help_requested": flags | asked,
        "lapse": flags | lapsed,
        "intervention": flags,
    }


@pytest.mark.parametrize(
    "episodes, expected",
    [
        ([episode(True, True, True), episode(False, False, False), episode(False, True, False)], (2, "failed, asked")),
        ([episode(False, True, False), episode(False, True, True)], (1, "failed, asked, lapsed")),
        ([episode(True, True, True), episode(False, False, True)], (1, "failed")),
    ],
)
def test_the_drawn_episode_is_the_first_failed_one_with_the_most_of_what_the_plot_shows(episodes, expected):
    assert failure_episode.pick(episodes) == expected


def test_with_no_failed_episode_it_says_to_collect_more():
    with pytest.raises(SystemExit, match="none of the 2 episodes failed"):
        failure_episode.pick([episode(True, False, False)] * 2)


@pytest.mark.parametrize(
    "steps, expected", [([], []), ([3], [(3, 4)]), ([1, 2, 3, 7, 8], [(1, 4), (7, 9)]), ([0, 2], [(0, 1), (2, 3)])]
)
def test_spans_are_the_runs_of_consecutive_steps(steps, expected):
    assert failure_episode.spans(steps) == expected


@pytest.mark.parametrize("argv", [["--episodes", "0"], ["--rollouts", "0"], ["--every", "-1"], ["--env", "RecapReach-v0"]])
def test_a_bad_option_is_refused(argv):
    with pytest.raises(SystemExit):
        failure_episode.main(["RUN", *argv])


@pytest.mark.slow
def test_a_saved_requests_run_gives_one_failed_episode_on_one_axis(tmp_path):
    pytest.importorskip("metaworld")
    from benchmarks import metaworld_probe
    from tests.test_metaworld_probe import TINY

    run, image, record = tmp_path / "run", tmp_path / "episode.png", tmp_path / "episode.json"
    arguments = ["pick-place-v3", "--seed", "3", "--steps", "450", "--eval-episodes", "1", "--intervention", "requests"]
    metaworld_probe.main([*arguments, "--save", str(run), "-p", *TINY, "target_request_rate=0.2", "max_human_steps=150"])
    failure_episode.main(
        [str(run), "--episodes", "3", "--rollouts", "2", "--every", "25", "--output", str(image)]
        + ["--output-json", str(record)]
    )
    figures = json.loads(record.read_text())
    length = figures["length"]
    assert image.stat().st_size > 0 and figures["episodes"] == 3 and figures["failed_episodes"] >= 1
    assert figures["episodes_with_a_request"] > 0  # the saved run's human budget is spent: lifted, it is asked again
    assert len(figures["steps_to_success"]) == len(figures["risk"]) == len(figures["disagreement"]) == length
    assert figures["ceiling_steps"] == list(range(0, length, 25)) and all(0 <= p <= 1 for p in figures["ceiling"])
    assert 0 <= figures["failure_point"] < length
    assert all(0 <= step < length for key in ("human_steps", "lapse_steps", "request_steps") for step in figures[key])
    assert set(figures["lapse_steps"]) <= set(figures["human_steps"])  # only the human lapses
    plain = tmp_path / "none"
    metaworld_probe.main(
        ["pick-place-v3", "--seed", "3", "--steps", "300", "--eval-episodes", "1", "--save", str(plain)] + ["-p", *TINY]
    )
    with pytest.raises(ValueError, match="needs a requests run"):
        failure_episode.main([str(plain), "--episodes", "1", "--output", str(image)])
