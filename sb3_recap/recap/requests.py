"""
What makes the robot ask for help: one class a request signal, each with the same interface, and the signals a
``request_on`` names (``"either"`` is two of them, composed). A new signal is one class here and one entry in
:data:`SIGNALS`.

A signal scores each env's observation online (:meth:`RequestSignal.online_scores`), scores stored steps for the
calibration of its theta (:meth:`RequestSignal.stored_scores`) and names the model attribute that holds its theta
in force (``theta_attribute``: these stay the model's public attributes, saved in its zip and logged).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.recap import metrics

# the RECAP model a signal reads its settings and thetas from (not imported: recap.py imports this module)
_RECAP = Any


class RequestSignal:
    """
    One reason to ask. The robot asks when a signal's score exceeds its theta.

    :cvar name: the ``request_on`` value that names it alone.
    :cvar threshold_argument: RECAP's argument that fixes theta, or leaves it ``"auto"`` (recalibrated).
    :cvar theta_attribute: RECAP's attribute holding the theta in force.
    :cvar calibrates_by_false_negatives: whether ``threshold_calibration="false_negative_rate"`` can set its theta.
    """

    name: ClassVar[str]
    threshold_argument: ClassVar[str]
    theta_attribute: ClassVar[str]
    calibrates_by_false_negatives: ClassVar[bool] = True

    def reason(self, model: _RECAP) -> str:
        """What a request's reason says the score is (``"<reason>=<score> > θ=<theta>"``)."""
        raise NotImplementedError

    def online_scores(self, model: _RECAP, novelty: np.ndarray, risk: np.ndarray, value: np.ndarray) -> np.ndarray:
        """
        This step's score of each env, from the value ensemble's request scores of its observation.

        :param novelty: the members' disagreement, shape (n_envs,).
        :param risk: the probability of failure, shape (n_envs,).
        :param value: the ensemble's mean value, shape (n_envs,).
        """
        raise NotImplementedError

    def ensemble_scores(self, uncertainties: np.ndarray, risks: np.ndarray | None) -> np.ndarray:
        """Its score from the value ensemble's disagreement and failure risk of the same observations."""
        raise NotImplementedError(f"the {self.name} signal is not a score of the ensemble's output alone")

    def stored_scores(
        self,
        model: _RECAP,
        buffer: EpisodeBuffer,
        recent: np.ndarray,
        uncertainties: np.ndarray,
        risks: np.ndarray | None,
        values: np.ndarray,
    ) -> np.ndarray:
        """
        The score the ``recent`` steps of ``buffer`` had online: the sample its theta is calibrated on.

        :param recent: per step of ``buffer``, the newest iteration's robot steps.
        :param uncertainties: the ensemble's disagreement at every step of ``buffer`` (``risks``: its failure risk,
            ``values``: its mean value).
        """
        return self.ensemble_scores(uncertainties[recent], None if risks is None else risks[recent])

    def theta(self, model: _RECAP) -> float:
        return getattr(model, self.theta_attribute)

    def set_theta(self, model: _RECAP, theta: float) -> None:
        setattr(model, self.theta_attribute, theta)

    def calibrated(self, model: _RECAP) -> bool:
        """Whether its theta is recalibrated every iteration (its threshold argument is ``"auto"``)."""
        return getattr(model, self.threshold_argument) == "auto"


class _EnsembleSignal(RequestSignal):
    """A score the value ensemble gives beside its value: online and in the calibration, the same one."""

    reason_text: ClassVar[str]

    def reason(self, model: _RECAP) -> str:
        return self.reason_text

    def online_scores(self, model: _RECAP, novelty: np.ndarray, risk: np.ndarray, value: np.ndarray) -> np.ndarray:
        return self.ensemble_scores(novelty, risk)


class Novelty(_EnsembleSignal):
    """The value ensemble's disagreement ``u(s) = Var_i V_i(s)``, the seed's signal (needs >= 2 members)."""

    name, threshold_argument, theta_attribute = "novelty", "threshold", "uncertainty_threshold"
    reason_text = "value ensemble disagrees: u"

    def ensemble_scores(self, uncertainties: np.ndarray, risks: np.ndarray | None) -> np.ndarray:
        return uncertainties


class Risk(_EnsembleSignal):
    """The value's probability of failure from here, ``P(fail | s)``."""

    name, threshold_argument, theta_attribute = "risk", "risk_threshold", "failure_risk_threshold"
    reason_text = "failure risk: P(fail)"

    def ensemble_scores(self, uncertainties: np.ndarray, risks: np.ndarray | None) -> np.ndarray:
        assert risks is not None
        return risks


class Progress(RequestSignal):
    """The steps the robot lost over its last ``progress_window`` steps, by the value's steps-to-success."""

    name, threshold_argument, theta_attribute = "progress", "progress_threshold", "steps_lost_threshold"
    calibrates_by_false_negatives = False

    def reason(self, model: _RECAP) -> str:
        return f"no progress: steps lost over {model.progress_window}"

    def online_scores(self, model: _RECAP, novelty: np.ndarray, risk: np.ndarray, value: np.ndarray) -> np.ndarray:
        return model.steps_lost(value)

    def stored_scores(
        self,
        model: _RECAP,
        buffer: EpisodeBuffer,
        recent: np.ndarray,
        uncertainties: np.ndarray,
        risks: np.ndarray | None,
        values: np.ndarray,
    ) -> np.ndarray:
        steps_to_success = -values * model.max_episode_steps
        lost = metrics.steps_lost_over_window(buffer, steps_to_success, recent, model.progress_window)[recent]
        # a step without a full window cannot ask: it counts as the lowest score possible
        return np.nan_to_num(lost, nan=-float(model.max_episode_steps + model.progress_window + 1))


# each request_on and the signals it asks on, in the order a request's reason is chosen among them
SIGNALS: dict[str, tuple[RequestSignal, ...]] = {
    "novelty": (Novelty(),),
    "risk": (Risk(),),
    "either": (Novelty(), Risk()),  # ThriftyDAgger's: novel or risky
    "progress": (Progress(),),
}
