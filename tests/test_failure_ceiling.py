"""benchmarks/failure_ceiling.py: the copies start in the source's state, the failure share counts outcomes, the
successful episodes are drawn at random, and each score's AUROC reads its band."""

import pathlib
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_recap  # noqa: F401  (registers RecapReach-v0)
from benchmarks.failure_ceiling import aurocs, either, failure_share, measure, scores
from sb3_recap.recap.critics import ValueEnsemble


def reach(seed, **kwargs):
    env = gym.make("RecapReach-v0", disturbance_probability=0.0, **kwargs).unwrapped
    env.reset(seed=seed)
    return env


def test_a_copy_steps_as_its_source():
    source, copy = reach(0), reach(1)  # different targets and arms until copied
    generator = np.random.default_rng(0)
    for _ in range(5):
        source.step(generator.uniform(-1, 1, 7).astype(np.float32))
    copy.set_simulation_state(source.get_simulation_state())
    np.testing.assert_allclose(copy._get_obs(), source._get_obs())
    for _ in range(10):
        action = generator.uniform(-1, 1, 7).astype(np.float32)
        np.testing.assert_array_equal(copy.step(action)[0], source.step(action)[0])  # the whole state: bit for bit


class StillModel:
    """A stand-in for RECAP: a policy that always holds the arm still."""

    action_space = gym.spaces.Box(-1.0, 1.0, (7,), np.float32)

    def policy(self, observations):
        return th.zeros(len(observations), 7)


@pytest.mark.parametrize("target_at_hand, steps_left, expected", [(True, 5, 0.0), (False, 5, 1.0), (True, 0, 1.0)])
def test_failure_share_counts_successes_time_outs_and_an_exhausted_clock(target_at_hand, steps_left, expected):
    source = reach(0)
    if target_at_hand:  # the hand is already there: the first step succeeds
        source.target = source.end_effector.copy()
    copies = [reach(index + 1) for index in range(3)]
    state, observation = source.get_simulation_state(), source._get_obs()
    assert failure_share(StillModel(), state, observation, copies, steps_left) == expected


def test_aurocs_by_band():
    rows = {
        "step": np.array([0, 10, 40, 0, 50]),
        "ceiling": np.array([0.9, 0.8, 0.7, 0.1, 0.9]),
        "risk": np.array([0.1, 0.2, 0.3, 0.9, 0.4]),
        "novelty": np.array([0.5, 0.5, 0.5, 0.5, 0.5]),
        "progress": np.array([3.0, 2.0, 1.0, 0.0, 1.0]),
        "either": np.array([0.5, 0.5, 0.5, 0.5, 0.5]),
        "risk_time_left": np.array([0.5, 0.5, 0.5, 0.5, np.nan]),
        "clock": np.array([0.0, 10.0, 40.0, 0.0, 50.0]),
        "fails": np.array([True, True, True, False, False]),
    }
    figures = aurocs(rows)
    assert figures["risk_time_left_early"] == 0.5 and np.isnan(figures["risk_time_left_all"])  # a NaN score: none
    assert figures["clock_all"] == pytest.approx(2.5 / 6)
    assert figures["ceiling_early"] == 1.0 and figures["risk_early"] == 0.0 and figures["novelty_early"] == 0.5
    assert figures["states_early"] == 3 and figures["failing_states_early"] == 2
    assert figures["ceiling_all"] == pytest.approx(3.5 / 6) and figures["states_all"] == 5  # a tie counts half
    assert figures["progress_early"] == 1.0 and figures["either_all"] == 0.5


def test_either_is_the_higher_of_the_two_ranks():
    risk, novelty = np.array([0.1, 0.9, 0.5]), np.array([30.0, 10.0, 20.0])
    np.testing.assert_allclose(either(risk, novelty), [1.0, 1.0, 0.5])  # each the top of one, the middle of both
    assert either(np.zeros(0), np.zeros(0)).shape == (0,)


def test_scores_agree_with_the_request_path_and_read_the_clock():
    """risk and novelty from the one forward equal the collection's numpy scores; time-left counts the slow bins."""
    th.manual_seed(0)
    critics = ValueEnsemble(24, n_critics=3, net_arch=[16])
    observation = np.random.default_rng(0).standard_normal(24)
    steps_of_bin = -critics.bin_values.numpy() * 100
    risk, novelty, time_left, value = scores(SimpleNamespace(critics=critics), observation, 100, steps_of_bin)
    expected_novelty, expected_risk, _ = critics.request_scores_numpy(observation[None].astype(np.float32))
    assert risk == pytest.approx(expected_risk[0], rel=1e-5)
    # the members' values (near -0.5) agree to float32 rounding, so their spread does too; their variance does not in
    # relative terms when it is tiny (1e-6 here, and untrained members often agree that well): compare deviations
    assert np.sqrt(novelty) == pytest.approx(np.sqrt(expected_novelty[0]), abs=1e-6)
    assert value == pytest.approx(critics.values(observation.astype(np.float32))[0][0], rel=1e-5)
    assert time_left == pytest.approx(risk, rel=1e-5)  # 100 steps left: only the failure bin is that slow
    assert scores(SimpleNamespace(critics=critics), observation, 0, steps_of_bin)[2] == pytest.approx(1.0, rel=1e-5)


def test_measure_scores_every_failure_and_the_drawn_successes(monkeypatch):
    """Ten episodes, three failed: all three are scored, and two of the seven successes, drawn by the seed."""
    from benchmarks import failure_ceiling

    outcomes = iter([True, False, True, True, False, True, True, False, True, True])

    def play(model, env, every):
        success = next(outcomes)
        point = dict(step=0, state=None, observation=None, risk=0.0, novelty=0.0, progress=0.0, risk_time_left=0.0)
        return [point, point | {"step": 5}], success

    monkeypatch.setattr(failure_ceiling, "play", play)
    monkeypatch.setattr(failure_ceiling.RECAP, "load", lambda *args, **kwargs: SimpleNamespace(collection_guidance=None))
    rows = measure(pathlib.Path("run"), "RecapReach-v0", n_episodes=10, n_rollouts=0, every=5, seed=0, n_successes=2)
    assert rows["episodes"].tolist() == [10, 3, 2]
    assert rows["fails"].sum() == 3 * 2 and len(rows["fails"]) == 5 * 2  # two kept states an episode
    assert np.isnan(rows["ceiling"]).all()  # no copies, no ceiling
    assert set(rows) >= set(failure_ceiling.SCORES)
