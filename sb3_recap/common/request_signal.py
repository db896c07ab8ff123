"""
The interface of a request signal, shared by every algorithm that asks for help: a name, a score per env
(``online_scores``, whose inputs each algorithm gives), a theta in force held by a model attribute, and its
calibration to a target request rate. RECAP's signals are in :mod:`sb3_recap.recap.requests`, SACfD's in
:mod:`sb3_recap.sacfd.sacfd`.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from sb3_recap.common.calibration import threshold_for_request_rate


class RequestSignal:
    """
    One reason to ask. The robot asks when the signal's score exceeds its theta.

    :cvar name: the signal's name (RECAP: the ``request_on`` value that names it alone).
    :cvar theta_attribute: the model's attribute holding the theta in force (saved in its zip and logged).
    :cvar reason_text: what a request's reason says the score is (``"<reason_text>=<score> > θ=<theta>"``).
    :cvar score_format: the format of the score and theta in that reason.
    """

    name: ClassVar[str]
    theta_attribute: ClassVar[str]
    reason_text: ClassVar[str]
    score_format: ClassVar[str] = ".4f"

    def reason(self, model: Any) -> str:
        """What a request's reason says the score is."""
        return self.reason_text

    def online_scores(self, model: Any, *inputs: np.ndarray) -> np.ndarray:
        """This step's score of each env, shape (n_envs,), from the inputs its algorithm gives."""
        raise NotImplementedError

    def describe(self, model: Any, score: float) -> str:
        """A request's reason: the score and the theta it exceeds."""
        return f"{self.reason(model)}={score:{self.score_format}} > θ={self.theta(model):{self.score_format}}"

    def theta(self, model: Any) -> float:
        return getattr(model, self.theta_attribute)

    def set_theta(self, model: Any, theta: float) -> None:
        setattr(model, self.theta_attribute, theta)

    def calibrate(self, model: Any, scores: np.ndarray, target_rate: float) -> None:
        """Set the theta in force so that a share ``target_rate`` of ``scores`` exceed it (``inf`` on no scores)."""
        self.set_theta(model, threshold_for_request_rate(scores, target_rate))
