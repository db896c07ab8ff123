"""Run plots (sb3_recap/plots.py): failure points (and the command line on a saved model), one episode's request signals."""

import numpy as np
import pytest

from sb3_recap import RECAP
from sb3_recap.common.buffers import Episode, EpisodeBuffer
from sb3_recap.envs import ReachExpert
from sb3_recap.plots import first_crossing, main, pick_failed_episodes, plot_failure_points, plot_request_timeline


def failed_episode(distances_after, initial=1.0):
    length = len(distances_after)
    return Episode(
        observations=np.zeros((length, 2), dtype=np.float32),
        actions=np.zeros((length, 1), dtype=np.float32),
        rewards=-np.ones(length),
        interventions=np.zeros(length, dtype=bool),
        attention=np.ones(length, dtype=bool),
        help_requested=np.zeros(length, dtype=bool),
        distances=np.asarray(distances_after, dtype=float),
        success=False,
        truncated=True,
        initial_distance=initial,
    )


def test_pick_failed_episodes_prefers_those_that_turn_bad():
    buffer = EpisodeBuffer(2, 1)
    buffer.add(failed_episode([0.99, 0.98, 0.97, 0.96]))  # only slowly approaching
    buffer.add(failed_episode([0.8, 0.5, 0.7, 0.9]))  # falls then rises
    assert list(pick_failed_episodes(buffer, 2)) == [1, 0]


def test_plot_writes_png(tmp_path):
    buffer = EpisodeBuffer(2, 1)
    buffer.add(failed_episode([0.8, 0.5, 0.7, 0.9]))
    values = np.array([[-0.9, -0.5, -0.7, -0.95], [-0.8, -0.6, -0.7, -0.9]])
    output = plot_failure_points(buffer, values, tmp_path / "fp.png")
    assert output.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_without_failures_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="no failed episode"):
        plot_failure_points(EpisodeBuffer(2, 1), np.zeros((2, 0)), tmp_path / "fp.png")


def test_command_line_on_model_and_buffer(tmp_path, capsys):
    model = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(noise=3.0, seed=0),
        n_steps=300,
        n_demo_episodes=1,
        batch_size=32,
        policy_epochs=None,
        pretrain_gradient_steps=5,
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
        fit_kwargs=dict(policy_gradient_steps=5),
        critic_kwargs=dict(critic_gradient_steps=5, n_critics=2, critic_net_arch=[16]),
    )
    model.learn(600)
    model.save(tmp_path / "run")
    model.save_episode_buffer(tmp_path / "run_episodes")
    assert not model.episode_buffer.successes.all()  # a barely trained policy fails some episodes
    main(["failure-points", str(tmp_path / "run.zip"), "-o", str(tmp_path / "a.png")])
    main(["failure-points", str(tmp_path / "run_episodes.npz"), "-o", str(tmp_path / "b.png")])
    assert (tmp_path / "a.png").exists() and (tmp_path / "b.png").exists()
    assert "wrote" in capsys.readouterr().out
    with pytest.raises(ValueError, match="neither"):
        main(["failure-points", str(tmp_path / "run.txt")])


@pytest.mark.parametrize(
    "scores, threshold, expected",
    [([0.1, 0.5, 0.9], 0.4, 1), ([0.1, 0.4, 0.2], 0.4, -1), ([0.9, 0.1, 0.9], 0.4, 0), ([], 0.4, -1)],
)
def test_first_crossing_is_the_first_step_strictly_above(scores, threshold, expected):
    assert first_crossing(np.array(scores), threshold) == expected


def test_request_timeline_writes_png(tmp_path):
    distances = np.linspace(0.5, 0.1, 20)
    signals = {"novelty": (np.linspace(0, 1, 20), 0.5), "risk": (np.zeros(20), 0.5)}
    output = plot_request_timeline(distances, signals, tmp_path / "timeline.png", passive_step=7, success_distance=0.08)
    assert output.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_request_timeline_needs_one_score_a_step(tmp_path):
    with pytest.raises(ValueError, match="one score a step"):
        plot_request_timeline(np.zeros(5), {"risk": (np.zeros(4), 0.5)}, tmp_path / "timeline.png")
