"""The request signals as objects: one interface, "either" composed of two, and a new signal as one class."""

import numpy as np
import pytest
from helpers import TINY_RECAP

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.envs import ReachExpert
from sb3_recap.recap import metrics, requests
from sb3_recap.recap.recap import REQUEST_SIGNALS

SMALL = {**TINY_RECAP, "n_critics": 3}


def test_every_request_on_names_its_signals():
    assert tuple(requests.SIGNALS) == REQUEST_SIGNALS
    assert [signal.name for signal in requests.SIGNALS["either"]] == ["novelty", "risk"]
    for request_on in ("novelty", "risk", "progress"):
        assert [signal.name for signal in requests.SIGNALS[request_on]] == [request_on]


@pytest.mark.parametrize("request_on", ["novelty", "risk", "either", "progress"])
def test_a_signals_theta_is_the_models_attribute_and_follows_its_threshold_argument(request_on):
    model = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(),
        intervention="requests",
        **group_arguments(RECAP, {**SMALL, "request_on": request_on}),
    )
    for signal in model.request_signals:
        assert signal.theta(model) == np.inf and signal.calibrated(model)
        signal.set_theta(model, 0.5)
        assert getattr(model, signal.theta_attribute) == 0.5
    fixed = {"novelty": {"threshold": 0.1}, "risk": {"risk_threshold": 0.1}, "progress": {"progress_threshold": 0.1}}
    for signal in requests.SIGNALS[request_on]:
        model = RECAP(
            "MlpPolicy",
            "RecapReach-v0",
            expert=ReachExpert(),
            **group_arguments(RECAP, {**SMALL, **fixed[signal.name], "request_on": request_on}),
        )
        assert signal.theta(model) == 0.1 and not signal.calibrated(model)


def test_the_progress_signals_stored_scores_are_the_online_formula():
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(seed=0), seed=0, **group_arguments(RECAP, SMALL))
    model.learn(600)
    buffer = model.episode_buffer
    values = model.values(buffer.observations)[0]
    robot = ~buffer.interventions & ~buffer.paused
    scores = requests.Progress().stored_scores(model, buffer, robot, values, None, values)
    lost = metrics.steps_lost_over_window(buffer, -values * model.max_episode_steps, robot, model.progress_window)[robot]
    full = np.isfinite(lost)
    np.testing.assert_array_equal(scores[full], lost[full])
    assert np.all(scores[~full] < -model.max_episode_steps)  # no full window: lower than any real score
    assert metrics.steps_lost(np.array([10.0]), np.array([2.0]), 8)[0] == 0.0  # one step of progress a step


class Always(requests.RequestSignal):
    """A new signal is one class: ask wherever the robot is (score 1 > theta 0.5)."""

    name, threshold_argument, theta_attribute = "always", "threshold", "uncertainty_threshold"

    def reason(self, model):
        return "always"

    def online_scores(self, model, novelty, risk, value):
        return np.ones_like(novelty)

    def ensemble_scores(self, uncertainties, risks):
        return np.ones_like(uncertainties)


def test_a_new_signal_is_one_class(monkeypatch):
    monkeypatch.setitem(requests.SIGNALS, "always", (Always(),))
    model = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(seed=0),
        seed=0,
        intervention="requests",
        **group_arguments(RECAP, {**SMALL, "request_on": "always", "threshold": 0.5}),
    )
    model.learn(600)
    assert model.episode_buffer.help_requested.any()
