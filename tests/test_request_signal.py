"""sb3_recap/common/request_signal.py: RECAP's signals and SACfD's have one interface, and it calibrates and describes."""

import types

import numpy as np
import pytest

from sb3_recap.common.calibration import threshold_for_request_rate
from sb3_recap.common.request_signal import RequestSignal
from sb3_recap.recap.requests import SIGNALS
from sb3_recap.sacfd.sacfd import SACfD

EVERY_SIGNAL = {signal.name: signal for signals in SIGNALS.values() for signal in signals}
EVERY_SIGNAL["critic_disagreement"] = SACfD.request_signal


@pytest.mark.parametrize("name", sorted(EVERY_SIGNAL))
def test_every_signal_has_the_one_interface_and_calibrates_its_own_theta(name):
    signal = EVERY_SIGNAL[name]
    assert isinstance(signal, RequestSignal) and signal.name == name
    model = types.SimpleNamespace(progress_window=8, **{signal.theta_attribute: float("inf")})
    scores = np.random.default_rng(0).normal(size=500).astype(np.float32)
    signal.calibrate(model, scores, 0.1)
    theta = getattr(model, signal.theta_attribute)
    assert signal.theta(model) == theta == threshold_for_request_rate(scores, 0.1)
    assert np.mean(scores > theta) == pytest.approx(0.1, abs=0.01)
    described = signal.describe(model, float(scores.max()))
    assert described.startswith(signal.reason(model) + "=") and f"> θ={theta:{signal.score_format}}" in described
    signal.calibrate(model, np.array([], dtype=np.float32), 0.1)
    assert signal.theta(model) == float("inf")  # nothing to calibrate on: nobody is asked


def test_the_interface_leaves_the_score_to_each_signal():
    with pytest.raises(NotImplementedError):
        RequestSignal().online_scores(None, np.zeros(2))
