"""benchmarks/offline_refit.py's out-of-fold values: no step is valued by a critic that was fitted on its episode."""

import json

import numpy as np
import pytest
from helpers import robot_episode

from benchmarks.offline_refit import cross_fitted_values, labellings, loss_weightings, main, unlikely_human_steps
from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.recap.labeling import DISCARDED, NEGATIVE, POSITIVE


def unrelated_outcomes(n_episodes: int, length: int = 20) -> EpisodeBuffer:
    """Each episode's own random states and a coin-flip outcome: a critic can recall an outcome, never foresee it."""
    generator = np.random.default_rng(0)
    buffer = EpisodeBuffer(observation_dim=24, action_dim=7)
    for success in generator.random(n_episodes) < 0.5:
        buffer.add(robot_episode(np.repeat(generator.normal(size=(1, 24)), length, axis=0), bool(success)))
    return buffer


@pytest.mark.slow
def test_out_of_fold_values_cannot_recall_the_outcome_that_in_sample_values_do():
    model = RECAP(
        "MlpPolicy", "RecapReach-v0", seed=0, critic_kwargs=dict(n_critics=2, critic_net_arch=[32], critic_learning_rate=3e-3)
    )
    buffer = unrelated_outcomes(40)
    model.episode_buffer = buffer
    targets = model.value_targets(buffer)
    model._fit_critics(1500)  # in-sample: fitted on every episode it values
    in_sample = model.values(buffer.observations)[0]
    out_of_fold = cross_fitted_values(model, buffer, folds=2, gradient_steps=1500, seed=0)
    assert np.corrcoef(in_sample, targets)[0, 1] > 0.9  # it recalls each episode's coin flip
    assert abs(np.corrcoef(out_of_fold, targets)[0, 1]) < 0.5  # the other fold's coin flips say nothing about these


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--cross-fit", "1"], "--cross-fit needs K >= 2 folds"),
        (["--cross-fit", "2", "--fresh-critics"], "--cross-fit needs K >= 2 folds"),
        (["--human-weight", "4", "0"], "--human-weight needs weights > 0"),
    ],
)
def test_bad_arguments_are_refused_by_name(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit):
        main([str(tmp_path), *argv])
    assert message in capsys.readouterr().err


def save_small_run(folder) -> None:
    """A saved run as offline_refit.py reads it: a small untrained model and six episodes."""
    model = RECAP(
        "MlpPolicy", "RecapReach-v0", n_demo_episodes=0, seed=0, critic_kwargs=dict(n_critics=2, critic_net_arch=[16])
    )
    model.save(folder / "model.zip")
    unrelated_outcomes(6).save(folder / "episodes.npz")


def test_fresh_critics_refit_on_the_saved_episodes_with_another_failure_cost(tmp_path):
    save_small_run(tmp_path)
    argv = [str(tmp_path), "--fresh-critics", "--critic-steps", "20", "--failure-cost", "300", "--only", "bc"]
    main([*argv, "--gradient-steps", "5", "--eval-episodes", "2", "--output", str(tmp_path / "rows.jsonl")])
    row = (tmp_path / "rows.jsonl").read_text()
    assert '"failure_cost": 300.0' in row and '"fresh_critics": true' in row
    assert '"gradient_steps": 5' in row and '"seed": 0' in row


def test_a_failure_cost_without_refitted_values_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--failure-cost", "300"])
    assert "--failure-cost changes the value targets" in capsys.readouterr().err


def test_the_lapse_oracles_drop_or_negate_exactly_the_lapse_steps_and_bc_on_successes_the_failed_demonstrations():
    model = RECAP(
        "MlpPolicy", "RecapReach-v0", n_demo_episodes=0, seed=0, critic_kwargs=dict(n_critics=2, critic_net_arch=[16])
    )
    buffer = EpisodeBuffer(observation_dim=24, action_dim=7)
    generator = np.random.default_rng(1)
    lapses = np.zeros(10, dtype=bool)
    lapses[3:5] = True
    for success, human in [(True, True), (False, True), (False, False)]:
        kind = dict(interventions=np.full(10, human), attention=np.full(10, human), lapses=lapses & human)
        buffer.add(robot_episode(generator.normal(size=(10, 24)), success, source=int(human), **kind))
    found = labellings(model, buffer, positive_fraction=0.4, n_steps=[])
    human, lapse = buffer.interventions, buffer.lapses
    assert lapse.sum() == 4 and not lapse[~human].any()
    np.testing.assert_array_equal(found["human_no_lapses"] == POSITIVE, human & ~lapse)
    np.testing.assert_array_equal(found["human_successful"] == POSITIVE, human & buffer.successes[buffer.episode_index()])
    np.testing.assert_array_equal(found["recap_lapse_oracle"][lapse], NEGATIVE)
    np.testing.assert_array_equal(found["recap_lapse_oracle"][~lapse], found["recap"][~lapse])


def test_the_likelihood_filter_drops_the_human_actions_its_own_policy_finds_least_likely():
    model = RECAP(
        "MlpPolicy", "RecapReach-v0", n_demo_episodes=0, seed=0, critic_kwargs=dict(n_critics=2, critic_net_arch=[16])
    )
    buffer = EpisodeBuffer(observation_dim=24, action_dim=7)
    generator = np.random.default_rng(2)
    for human in (True, False):
        episode = robot_episode(generator.normal(size=(20, 24)), True, interventions=np.full(20, human), source=int(human))
        episode.actions[:] = 0.0
        if human:
            episode.actions[5:7] = 1.0  # two actions far from the policy's mean at its initialisation (about 0)
        buffer.add(episode)
    unlikely, log_likelihood = unlikely_human_steps(model, buffer, share=0.1)
    np.testing.assert_array_equal(np.flatnonzero(unlikely), [5, 6])  # the lowest tenth of the 20 human steps
    assert np.isnan(log_likelihood[~buffer.interventions]).all()
    found = labellings(model, buffer, positive_fraction=0.4, n_steps=[])
    assert (found["human_likely"][[5, 6]] == DISCARDED).all() and (found["human_likely"][:5] == POSITIVE).all()
    np.testing.assert_array_equal(found["recap_likelihood_filter"][[5, 6]], NEGATIVE)


def test_an_unlikely_share_outside_zero_and_one_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--unlikely-share", "1.5"])
    assert "--unlikely-share is a share of the human's steps" in capsys.readouterr().err


@pytest.mark.parametrize("human_weights", [(), (4.0,), (2.0, 10.0)])
def test_each_human_weight_weights_exactly_the_human_steps(human_weights):
    buffer = unrelated_outcomes(4)
    buffer.interventions[::3] = True
    weightings = loss_weightings(buffer, None, human_weights)
    assert weightings.pop("") is None and len(weightings) == len(human_weights)
    for weight in human_weights:
        weights = weightings[f" human x{weight:g}"]
        assert np.array_equal(weights[buffer.interventions], np.full(buffer.interventions.sum(), weight))
        assert np.all(weights[~buffer.interventions] == 1.0)


def test_only_a_weighted_fit_by_its_full_name_runs_that_fit_alone(tmp_path):
    save_small_run(tmp_path)
    argv = [str(tmp_path), "--human-weight", "4", "--only", "bc human x4", "--gradient-steps", "5", "--eval-episodes", "2"]
    main([*argv, "--output", str(tmp_path / "rows.jsonl")])
    rows = [json.loads(line) for line in (tmp_path / "rows.jsonl").read_text().splitlines()]
    assert [row["labels"] for row in rows] == ["bc human x4"]
