"""study/diagnoses/clock_critic.py: a value fitted with the remaining time beside the observation, against one without."""

import json

import numpy as np
import pytest
from helpers import robot_episode

from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from study.diagnoses.clock_critic import EVENTS, fitted_scores, main, time_feature


def episode(length, success):
    return robot_episode(np.zeros((length, 24)), success)  # every state looks the same: only the clock tells them apart


def short_successes_and_time_outs(n_repeats: int) -> EpisodeBuffer:
    """Successes in 10 steps and time-outs at the 100-step limit, laid out so that both halves of the split get both."""
    buffer = EpisodeBuffer(observation_dim=24, action_dim=7)
    for _ in range(n_repeats):
        for length, success in ((10, True), (10, True), (100, False), (100, False)):
            buffer.add(episode(length, success))
    return buffer


@pytest.fixture(scope="module")
def model():
    # a learning rate 10x the default: the small fits below converge in a second
    return RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        batch_size=64,
        seed=0,
        critic_kwargs=dict(n_critics=2, critic_net_arch=[16], critic_learning_rate=3e-3),
    )


def test_time_feature_is_the_remaining_share_of_the_limit():
    buffer = EpisodeBuffer(observation_dim=24, action_dim=7)
    buffer.add(episode(3, True))
    buffer.add(episode(2, False))
    np.testing.assert_allclose(time_feature(buffer, 100), [1.0, 0.99, 0.98, 1.0, 0.99])


def test_only_the_value_with_the_clock_tells_late_steps_of_time_outs_from_successes(model):
    buffer = short_successes_and_time_outs(4)
    episodes = np.arange(buffer.n_episodes)
    train, held_out = buffer.subset(episodes[episodes % 2 == 0]), buffer.subset(episodes[episodes % 2 == 1])
    fails = ~held_out.successes[held_out.episode_index()]
    without = fitted_scores(model, train, [held_out], with_clock=False, gradient_steps=1000, seed=0)[0]["risk"]
    with_clock = fitted_scores(model, train, [held_out], with_clock=True, gradient_steps=1000, seed=0)[0]["risk"]
    assert np.ptp(without) == 0.0  # one input for every step: one score, no ranking
    # only a time-out gets this far into an episode (a success ends by step 10): the clock says it will fail
    late = fails & (time_feature(held_out, 100) < 0.85)
    assert with_clock[late].min() > with_clock[~fails].max()


def test_main_writes_a_row_per_run_and_the_paired_summary(model, tmp_path, capsys):
    runs = []
    for index in range(2):
        run = tmp_path / f"seed_{index}"
        run.mkdir()
        model.save(run / "model.zip")
        short_successes_and_time_outs(2).save(run / "episodes.npz")
        runs.append(run)
    main([*map(str, runs), "--gradient-steps", "50", "--output-json", str(tmp_path / "rows.jsonl")])
    rows = [json.loads(line) for line in (tmp_path / "rows.jsonl").read_text().splitlines()]
    assert [row["run"] for row in rows] == [str(run) for run in runs]
    assert all(row["held_out_episodes"] == 4 and row["held_out_failing_episodes"] == 2 for row in rows)
    output = capsys.readouterr().out
    prefixes = ["run's critic, held-out half (seen in its training)"]
    prefixes += [f"{clock}, {half} half" for clock in ("clock", "no clock") for half in ("fitted-on", "held-out")]
    for score in ("risk", "novelty"):
        summary = output.split(f"AUROC of the {score}, mean over 2 runs; paired differences [95% CI]:")[1]
        for event in EVENTS:
            assert all(0.0 <= row[f"{score}: {prefix} | {event}"] <= 1.0 for row in rows for prefix in prefixes)
            assert f"  {event}:\n    {score}: clock, held-out half " in summary


@pytest.mark.parametrize("argv, message", [(["--gradient-steps", "0"], "--gradient-steps must be >= 1")])
def test_bad_arguments_are_refused(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit):
        main([str(tmp_path), *argv])
    assert message in capsys.readouterr().err
