"""
What makes RECAP ask for help: one class a request signal, each with the interface of
:class:`sb3_recap.common.request_signal.RequestSignal` (SACfD's signal has it too), and the signals a ``request_on``
names (``"either"`` is two of them, composed). A new signal is one class here and one entry in :data:`SIGNALS`.

A signal scores each env's observation online from the value ensemble's request scores
(:meth:`RequestSignal.online_scores`), scores stored steps for the calibration of its theta
(:meth:`RequestSignal.stored_scores`) and names the model attribute that holds its theta in force
(``theta_attribute``: these stay the model's public attributes, saved in its zip and logged).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_recap.common import request_signal
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.utils import check_bool, check_choice, check_fraction, check_int, check_number
from sb3_recap.recap import metrics

# the RECAP model a signal reads its settings and thetas from (not imported: recap.py imports this module)
_RECAP = Any


class RequestSignal(request_signal.RequestSignal):
    """
    One reason for RECAP to ask. The robot asks when a signal's score exceeds its theta.

    :cvar threshold_argument: RECAP's argument that fixes theta, or leaves it ``"auto"`` (recalibrated).
    :cvar calibrates_by_false_negatives: whether ``threshold_calibration="false_negative_rate"`` can set its theta.
    """

    threshold_argument: ClassVar[str]
    calibrates_by_false_negatives: ClassVar[bool] = True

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

    def calibrated(self, model: _RECAP) -> bool:
        """Whether its theta is recalibrated every iteration (its threshold argument is ``"auto"``)."""
        return getattr(model, self.threshold_argument) == "auto"


class _EnsembleSignal(RequestSignal):
    """A score the value ensemble gives beside its value: online and in the calibration, the same one."""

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


def ask_for_help(model: _RECAP, env: VecEnv, novelty: np.ndarray, risk: np.ndarray, value: np.ndarray) -> None:
    """
    RECAP's step hook with requests (or their dry run): ask for the human on every robot-controlled env where a
    signal of ``request_on`` exceeds its theta. The reason names the signal (the one furthest above its theta when
    both fire); the priority is that ratio to theta, so a fleet serves the robot most beyond its threshold first. A
    robot waiting in a fleet's queue sends its ratio every step, and whether a signal is still above its theta
    (``update_request``): the :class:`Fleet` may re-rank or withdraw its request. In a dry run the request is only
    noted and the robot goes on acting, so it may be noted again on later steps.

    :param model: the RECAP model (its signals, thetas and which of its envs the human has or is waited for).
    :param env: its VecEnv, whose wrappers take the requests.
    :param novelty: the ensemble's disagreement at each env's observation (``risk``: its failure risk, ``value``:
        its mean value), shape (n_envs,).
    """
    fired = [
        (signal, signal.online_scores(model, novelty, risk, value), signal.theta(model)) for signal in model.request_signals
    ]
    # Python lists and floats, not numpy: on a cold cache each numpy comparison or reduction costs microseconds,
    # and most steps ask nobody. A calibrated theta is one of the float32 scores (or the float32 just below one),
    # so comparing in float64 decides as numpy's float32 comparison did (a theta set by hand may decide otherwise
    # only for a score equal to its float32 rounding).
    above_any = [score > fired[0][2] for score in fired[0][1].tolist()]
    for _, scores, theta in fired[1:]:
        above_any = [above or score > theta for above, score in zip(above_any, scores.tolist(), strict=True)]

    def ratios(index: int) -> list[tuple[float, str, float, float, int]]:
        """Each signal's (ratio to its theta, reason, score, theta, position in ``fired``) at env ``index``."""
        return [
            (score[index] / max(theta, 1e-12), signal.reason(model), score[index], theta, which)
            for which, (signal, score, theta) in enumerate(fired)
        ]

    waiting = model._waiting_for_human.tolist()
    if not model.dry_run_requests and True in waiting:
        # a fleet's waiting robots tell it how they stand now; the Fleet decides whether to re-rank or withdraw
        for index in (index for index, robot_waits in enumerate(waiting) if robot_waits):
            ratio = max(ratios(index))[0]
            if np.isfinite(ratio):  # progress has no window while the robot waits: it keeps its request as it is
                env.env_method("update_request", float(ratio), still_needed=above_any[index], indices=[index])
    if True not in above_any:
        return
    for index in (index for index, robot_asks in enumerate(above_any) if robot_asks):
        if model._human_busy[index]:
            continue
        above = [entry for entry in ratios(index) if entry[2] > entry[3]]
        ratio, _, score, _, which = max(above)
        reason = fired[which][0].describe(model, score)
        if model.dry_run_requests:
            env.env_method("note_request", reason, indices=[index])
            continue
        env.env_method("request_help", reason, priority=float(ratio), indices=[index])
        model._human_busy[index] = True


THRESHOLD_CALIBRATIONS = ("request_rate", "false_negative_rate")
# RECAP's request_kwargs, each key with its default
REQUEST_SETTINGS = {
    "request_on": "novelty",
    "dry_run_requests": False,
    "threshold": "auto",
    "risk_threshold": "auto",
    "progress_window": 8,
    "progress_threshold": "auto",
    "threshold_calibration": "request_rate",
    "target_request_rate": 0.02,
    "target_false_negative_rate": 0.2,
    "failure_horizon": 10,
}


def check_request_settings(settings: dict) -> dict:
    """
    RECAP's ``request_kwargs`` (all of :data:`REQUEST_SETTINGS`), checked, as the model keeps them.

    - ``request_on``: with ``intervention="requests"``, the signal that makes the robot ask: ``"novelty"``, the
      value ensemble's disagreement ``u(s) = Var_i V_i(s)``; ``"risk"``, the value's own failure probability (the
      members' mean probability of the lowest bin, where every failed step's target lies); or ``"either"``
      (ThriftyDAgger), each signal with its own theta, each calibrated to half the target request rate; or
      ``"progress"``, the steps the value says the robot has lost over its last ``progress_window`` steps: the
      predicted steps-to-success should fall by one a step, and the robot asks when it fell short of that by more
      than ``progress_threshold`` steps (minus the sum of the advantages of its last actions, in steps). A stall or
      a drift shows there before the distance tells a watching human.
    - ``dry_run_requests``: with ``intervention="passive"``: compute the signals of ``request_on``, calibrate their
      thetas and note where the robot would have asked (``InterventionWrapper.note_request``,
      ``info["dry_run_request"]``), as ``"requests"`` would, but never ask: the watching human acts as without it,
      so the episodes are the passive run's own and the request timing is measured on them, not changed by the
      requests themselves (``HumanEffortCallback.dry_run_timing``). A measurement mode: the human still watches
      every step.
    - ``threshold``: ``"auto"`` (recalibrated every iteration) or a fixed theta of the novelty: the robot asks where
      ``u(s)`` exceeds it.
    - ``risk_threshold``: the same for the risk: ``"auto"`` or a fixed failure probability in [0, 1].
    - ``progress_window``: ``request_on="progress"``: robot-controlled steps the progress is measured over; the
      count restarts with each episode, after each human hand-back and after each refit of the value.
    - ``progress_threshold``: ``request_on="progress"``: ``"auto"`` (recalibrated every iteration to ask on
      ``target_request_rate`` of the robot's steps, as the other signals are; ``threshold_calibration`` must then be
      ``"request_rate"``) or a fixed number of steps lost over the window, > 0.
    - ``threshold_calibration``: ``"request_rate"``: theta is the quantile of u over the last iteration's
      robot-controlled states that makes ``target_request_rate`` of them ask (ThriftyDAgger's rule);
      ``"false_negative_rate"``: the largest theta under which at most ``target_false_negative_rate`` of the states
      that failed within ``failure_horizon`` steps would not have asked, on the last iteration's episodes before the
      critics are refitted on them (held out).
    - ``target_request_rate``: share of robot-controlled steps that should ask for help, in (0, 1).
    - ``target_false_negative_rate``: allowed share of missed soon-failing states, in (0, 1).
    - ``failure_horizon``: k of "fails within k steps" (calibration and the uncertainty AUROC).
    """
    check_choice("request_on", settings["request_on"], tuple(SIGNALS))
    check_bool("dry_run_requests", settings["dry_run_requests"])
    if settings["threshold"] != "auto":
        check_number("threshold (or 'auto')", settings["threshold"], low=0)
    if settings["risk_threshold"] != "auto":
        check_number("risk_threshold (or 'auto')", settings["risk_threshold"], low=0, high=1)
    check_int("progress_window", settings["progress_window"])
    progress_threshold, calibration = settings["progress_threshold"], settings["threshold_calibration"]
    if progress_threshold != "auto":
        check_number("progress_threshold (steps, or 'auto')", progress_threshold, low=0, low_open=True)
    if settings["request_on"] == "progress" and progress_threshold == "auto" and calibration != "request_rate":
        raise ValueError(
            "progress_threshold='auto' is calibrated by request rate only: use threshold_calibration='request_rate' "
            f"or a fixed progress_threshold (got threshold_calibration={calibration!r})"
        )
    check_choice("threshold_calibration", calibration, THRESHOLD_CALIBRATIONS)
    check_fraction("target_request_rate", settings["target_request_rate"])
    check_fraction("target_false_negative_rate", settings["target_false_negative_rate"])
    check_int("failure_horizon", settings["failure_horizon"])
    return {**settings, "dry_run_requests": bool(settings["dry_run_requests"])}
