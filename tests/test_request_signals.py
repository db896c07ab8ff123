"""study/diagnoses/request_signals.py's split by iteration: which policy's failures a signal foresees."""

import numpy as np
import pytest
from helpers import robot_episode

from sb3_recap.common.buffers import SOURCE_DEMONSTRATION, SOURCE_ROLLOUT, EpisodeBuffer
from study.diagnoses.request_signals import by_iteration


def episode(length, success, iteration, source=SOURCE_ROLLOUT):
    return robot_episode(np.zeros((length, 2)), success, action_dim=1, source=source, iteration=iteration)


def test_by_iteration_judges_the_first_and_last_iterations_apart():
    buffer = EpisodeBuffer(observation_dim=2, action_dim=1)
    layout = [(3, False, 0, SOURCE_DEMONSTRATION), (2, False, 1, SOURCE_ROLLOUT), (2, True, 1, SOURCE_ROLLOUT)]
    layout += [(2, True, 2, SOURCE_ROLLOUT), (2, False, 3, SOURCE_ROLLOUT), (2, True, 3, SOURCE_ROLLOUT)]
    for length, success, iteration, source in layout:
        buffer.add(episode(length, success, iteration, source))
    # the score foresees iteration 1's failure (high on it) and is wrong on iteration 3's (low on it)
    score = np.array([9, 9, 9, 0.9, 0.8, 0.1, 0.2, 0.5, 0.5, 0.1, 0.1, 0.9, 0.9])
    row = by_iteration({"risk": score}, buffer, 1)
    assert row["failed episodes, first 1 iterations"] == 0.5 and row["failed episodes, last 1 iterations"] == 0.5
    assert row["risk | fails from here, first 1 iterations"] == 1.0  # the demonstration is not judged
    assert row["risk | fails from here, last 1 iterations"] == 0.0
    assert row["risk | fails from here, first 30 steps, last 1 iterations"] == 0.0
    two = by_iteration({"risk": score}, buffer, 2)
    assert two["failed episodes, first 2 iterations"] == pytest.approx(1 / 3)
    assert two["risk | fails from here, first 2 iterations"] == 1.0  # 0.9, 0.8 against 0.1, 0.2, 0.5, 0.5
    assert two["failed episodes, last 2 iterations"] == pytest.approx(1 / 3)
    assert two["risk | fails from here, last 2 iterations"] == 0.0  # 0.1, 0.1 against 0.5, 0.5, 0.9, 0.9
