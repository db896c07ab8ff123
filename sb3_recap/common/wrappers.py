"""InterventionWrapper: a (scripted) human expert who takes over the robot, records its actions, and hands back."""

from __future__ import annotations

import importlib
import inspect
import sys
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

TRIGGERS = ("passive", "requests")


def load_expert(expert: Any, expert_kwargs: dict[str, Any] | None = None, from_saved_model: bool = False) -> Any:
    """
    An expert object from an object or an import string ``"package.module:ClassName"`` (instantiated with
    ``expert_kwargs``), so that a YAML file can name it. Anything with SB3's ``predict`` is an expert.

    The string must name a class that has ``predict``, checked before anything is called, so that a string can never
    call an arbitrary function (``"os:system"``). A string read from a saved model (``from_saved_model``) imports
    nothing either: its module must be sb3_recap's own or one already imported, since importing a module runs it.

    :raises ValueError: when the string does not name such a class or the object has no ``predict``.
    """
    if expert is None:
        return None
    if isinstance(expert, str):
        module_name, _, attribute = expert.partition(":")
        if not attribute:
            raise ValueError(f"an expert import string looks like 'package.module:ClassName', got {expert!r}")
        own_module = module_name == "sb3_recap" or module_name.startswith("sb3_recap.")
        if from_saved_model and not own_module and module_name not in sys.modules:
            raise ValueError(
                f"the saved model names the expert {expert!r}, whose module is not imported, and load() imports nothing a "
                f"file names: import {module_name} first if you trust it, or pass expert=... to load()"
            )
        try:
            expert_class = getattr(importlib.import_module(module_name), attribute)
        except (ImportError, AttributeError) as error:
            raise ValueError(f"cannot import the expert {expert!r}: {error}") from error
        if not inspect.isclass(expert_class) or not callable(getattr(expert_class, "predict", None)):
            found = f"{type(expert_class).__name__} {expert_class!r}"
            if inspect.isclass(expert_class):
                found = "a class without predict"
            raise ValueError(
                f"an expert import string must name a class with SB3's predict(obs, deterministic=True); {expert!r} is {found}"
            )
        expert = expert_class(**(expert_kwargs or {}))
    elif expert_kwargs:
        raise ValueError("expert_kwargs are only used with an expert given as an import string")
    if not callable(getattr(expert, "predict", None)):
        raise ValueError(f"an expert needs SB3's predict(obs, deterministic=True) -> (action, state); {expert!r} has none")
    return expert


def expert_action(expert: Any, observation: np.ndarray, action_space: gym.spaces.Box) -> np.ndarray:
    """The expert's action for one observation, checked for shape and finiteness, clipped to the action space."""
    try:
        action, _ = expert.predict(observation, deterministic=True)
    except Exception as error:
        raise RuntimeError(f"the expert {type(expert).__name__} failed on an observation: {error}") from error
    action = np.asarray(action, dtype=np.float32)
    if action.shape != action_space.shape:
        raise ValueError(
            f"the expert {type(expert).__name__} returned an action of shape {action.shape}, expected {action_space.shape}"
        )
    if not np.all(np.isfinite(action)):
        raise ValueError(f"the expert {type(expert).__name__} returned a non-finite action: {action}")
    return np.clip(action, action_space.low, action_space.high)


ROBOT, WAITING, PAUSED, EXPERT = "robot", "waiting", "paused", "expert"


def progress_judgement(
    best_distance: float, steps_since_progress: int, distance: float, tolerance: float
) -> tuple[float, int]:
    """
    The watching human's patience rule, one robot step at a time: the step is progress when it beats the best
    distance so far by more than ``tolerance``. The human steps in once the count reaches its patience.

    :return: the new best distance and steps without progress.
    """
    if distance < best_distance - tolerance:
        return distance, 0
    return best_distance, steps_since_progress + 1


class InterventionWrapper(gym.Wrapper):
    """
    A human expert beside the robot, who takes control and hands it back; the expert's steps are recorded.

    ``trigger="passive"``: the human watches every step (``info["attention"]`` is always True) and takes over when
    the robot makes no progress (the best distance to the goal has not improved by ``progress_tolerance`` in
    ``patience`` steps) or when a push sent it away (the distance grew by ``drift_tolerance`` since the last
    disturbance).

    ``trigger="requests"``: nobody watches; the algorithm calls :meth:`request_help` (through ``env_method``, which
    works across SubprocVecEnv) when it is unsure. The robot then pauses (``pause_action``, by default zeros: hold
    the joint targets) for ``response_delay`` steps while the human comes, and the expert takes over. With
    ``defer=True`` (a fleet with fewer humans than robots) the robot waits, paused, until :meth:`grant_human`; with
    ``act_while_waiting`` it goes on acting by its own policy while it waits, and holds still once the human comes.
    Attention is counted only while the human responds or controls. The passive human's judgement still runs
    on the robot's steps, unseen and without acting, so ``info["passive_would_take_over"]`` tells when a watching
    human would have stepped in (to compare request timing with the passive human's on the same episodes).

    In both, the expert controls for at least ``min_takeover_steps`` and at most ``max_takeover_steps``, handing
    back once it has halved the distance it took over at. An episode end or a reset ends any takeover.

    ``info`` gains ``intervention`` (the expert chose this step's action), ``executed_action`` (the action actually
    executed), ``attention`` (a human attended this step), ``paused`` (the robot held still, waiting for a human),
    ``lapse`` (the expert's action was one of its lapses, where it has a ``lapsing`` flag: an oracle, never a feature),
    ``takeover`` (a passive takeover begins with the next step), ``passive_would_take_over`` (a passive human would
    take over from the next step: ``takeover`` in passive mode, the unseen judgement in requests mode),
    ``help_requested`` and ``help_reason`` (a request was accepted on this step, and why), ``dry_run_request`` and
    ``dry_run_reason`` (a request was only noted, :meth:`note_request`) and ``human_released`` (the human handed back
    after this step).

    :param env: the environment; its ``info`` must carry ``distance`` (or ``progress_key``) for the human to judge.
    :param expert: anything with SB3's ``predict``, or an import string.
    :param trigger: ``"passive"`` or ``"requests"``.
    :param patience: passive: steps without progress before the human steps in.
    :param progress_tolerance: passive: improvement of the best distance that counts as progress.
    :param drift_tolerance: passive: growth of the distance after a push that makes the human step in.
    :param response_delay: requests: steps the robot stays paused before the expert acts.
    :param act_while_waiting: requests deferred in a fleet: while no human is free, the robot keeps acting by its
        own policy instead of holding still, so that the fleet's env steps are not spent on waiting.
    :param min_takeover_steps: shortest takeover.
    :param max_takeover_steps: longest takeover.
    :param pause_action: the action that holds the robot still (zeros by default).
    :param progress_key: the ``info`` key the human judges by.
    :param expert_kwargs: keyword arguments for an expert given as an import string.
    """

    def __init__(
        self,
        env: gym.Env,
        expert: Any,
        trigger: str = "passive",
        patience: int = 10,
        progress_tolerance: float = 0.01,
        drift_tolerance: float = 0.05,
        response_delay: int = 2,
        min_takeover_steps: int = 5,
        max_takeover_steps: int = 25,
        pause_action: np.ndarray | None = None,
        progress_key: str = "distance",
        expert_kwargs: dict[str, Any] | None = None,
        act_while_waiting: bool = False,
    ):
        super().__init__(env)
        if trigger not in TRIGGERS:
            raise ValueError(f"trigger must be one of {TRIGGERS}, got {trigger!r}")
        if not isinstance(env.action_space, gym.spaces.Box):
            raise ValueError(f"InterventionWrapper needs a Box action space, got {env.action_space}")
        if not 1 <= min_takeover_steps <= max_takeover_steps:
            raise ValueError(
                f"need 1 <= min_takeover_steps <= max_takeover_steps, got {min_takeover_steps} and {max_takeover_steps}"
            )
        if patience < 1:
            raise ValueError(f"patience must be >= 1, got {patience}")
        if response_delay < 0:
            raise ValueError(f"response_delay must be >= 0, got {response_delay}")
        if not isinstance(act_while_waiting, (bool, np.bool_)):
            raise ValueError(f"act_while_waiting must be True or False, got {act_while_waiting!r}")
        self.pause_action = np.zeros(env.action_space.shape, dtype=np.float32) if pause_action is None else pause_action
        self.pause_action = np.asarray(self.pause_action, dtype=np.float32)
        if self.pause_action.shape != env.action_space.shape:
            raise ValueError(f"pause_action has shape {self.pause_action.shape}, the action space {env.action_space.shape}")
        self.expert = load_expert(expert, expert_kwargs)
        if self.expert is None:
            raise ValueError("InterventionWrapper needs an expert")
        self.trigger = trigger
        self.patience = patience
        self.progress_tolerance = progress_tolerance
        self.drift_tolerance = drift_tolerance
        self.response_delay = response_delay
        self.act_while_waiting = bool(act_while_waiting)
        self.min_takeover_steps = min_takeover_steps
        self.max_takeover_steps = max_takeover_steps
        self.progress_key = progress_key
        self.enabled = True
        self._warned_no_disturbed = False
        self.expert_control = False  # a demonstration: the expert controls every step
        #: keep the episode's state at each accepted request in :attr:`request_snapshot` (RequestReplayCallback)
        self.snapshot_requests = False
        self.request_snapshot: dict[str, Any] | None = None
        self._last_obs: np.ndarray | None = None
        self._distance = np.inf
        self._reset_state()

    def _reset_state(self) -> None:
        self.mode = ROBOT
        self._mode_steps = 0
        self._takeover_distance = np.inf
        self._best_distance = np.inf
        self._steps_since_progress = 0
        self._distance_at_push: float | None = None
        self._pending_request: str | None = None
        self._pending_note: str | None = None

    @property
    def in_takeover(self) -> bool:
        """A human has been asked for or is in control (waiting, responding or controlling)."""
        return self.mode != ROBOT

    def set_enabled(self, enabled: bool) -> None:
        """Switch interventions on or off (``env_method`` works across SubprocVecEnv)."""
        self.enabled = bool(enabled)
        if not self.enabled:
            self.mode = ROBOT

    def keep_request_snapshots(self, keep: bool = True) -> None:
        """Keep the episode's :meth:`snapshot` at each accepted request in :attr:`request_snapshot` (a replay of it
        with nothing honoured: :class:`~sb3_recap.common.request_replay.RequestReplayCallback`)."""
        self.snapshot_requests = bool(keep)

    def set_expert_control(self, expert_control: bool) -> None:
        """Let the expert control every step (demonstrations) or give control back to the robot."""
        self.expert_control = bool(expert_control)

    def request_help(self, reason: str = "", defer: bool = False, priority: float = 0.0) -> bool:
        """
        Ask for the human (``trigger="requests"``): the robot pauses from the next step on. Ignored while a human
        is already asked for or in control.

        :param reason: a short human-readable reason, reported in ``info["help_reason"]``.
        :param defer: wait, paused, for :meth:`grant_human` instead of the human coming at once (fleets).
        :param priority: how urgent the request is; a fleet serves the highest first, a single robot ignores it.
        :return: whether the request was accepted.
        """
        if self.trigger != "requests":
            raise RuntimeError(f"request_help needs trigger='requests', this wrapper's trigger is {self.trigger!r}")
        if not self.enabled or self.expert_control or self.in_takeover:
            return False
        if self.snapshot_requests:
            self.request_snapshot = self.snapshot()
        self._set_mode(WAITING if defer else PAUSED)
        where = f" at {self.progress_key} {self._distance:.2f} m" if np.isfinite(self._distance) else ""
        self._pending_request = (reason or "help requested") + where
        return True

    def snapshot(self) -> dict[str, Any]:
        """
        The episode as it stands, for a replay in another wrapper (:meth:`restore`): the simulator's state (the env
        must have ``get_simulation_state``), the last observation, the unseen judgement's state and the time limit's
        step count.
        """
        if self._last_obs is None:
            raise gym.error.ResetNeeded("call reset() before snapshot()")
        simulator = self.env.unwrapped
        if not callable(getattr(simulator, "get_simulation_state", None)):
            raise TypeError(
                f"a snapshot needs an env with get_simulation_state() and set_simulation_state(); "
                f"{type(simulator).__name__} has none"
            )
        time_limit = _time_limit(self.env)
        return {
            "state": simulator.get_simulation_state(),
            "observation": np.array(self._last_obs),
            "judgement": (self._distance, self._best_distance, self._steps_since_progress, self._distance_at_push),
            "elapsed_steps": None if time_limit is None else time_limit._elapsed_steps,
        }

    def restore(self, snapshot: dict[str, Any]) -> np.ndarray:
        """
        Put this wrapper's env where :meth:`snapshot` found another's (the same env id), the robot in control and the
        judgement where it was; this env must have been reset once.

        :return: the observation to act on.
        """
        if self._last_obs is None:
            raise gym.error.ResetNeeded("call reset() once before restore()")
        self.env.unwrapped.set_simulation_state(snapshot["state"])
        self._reset_state()
        self._distance, self._best_distance, self._steps_since_progress, self._distance_at_push = snapshot["judgement"]
        time_limit = _time_limit(self.env)
        if time_limit is not None and snapshot["elapsed_steps"] is not None:
            time_limit._elapsed_steps = snapshot["elapsed_steps"]
        self._last_obs = np.array(snapshot["observation"])
        return self._last_obs

    def note_request(self, reason: str = "") -> bool:
        """
        A dry run of :meth:`request_help`, for any trigger: the request is only noted, in the next step's
        ``info["dry_run_request"]`` and ``info["dry_run_reason"]``; nobody is called and the robot does not pause.
        With ``trigger="passive"`` the watching human goes on acting by its own judgement, so the note tells when the
        robot would have asked on the very episodes where the human stepped in, unchanged by the request. Ignored while
        the human controls (the robot is not acting then).

        :param reason: a short human-readable reason, reported in ``info["dry_run_reason"]``.
        :return: whether the note was taken.
        """
        if not self.enabled or self.expert_control or self.in_takeover:
            return False
        self._pending_note = reason or "help requested"
        return True

    def withdraw_request(self) -> bool:
        """
        Take back a request still waiting for a human (a fleet's robot whose signal fell back below its theta): the
        robot is in control again and may ask anew. Ignored once a human has been granted.

        :return: whether a waiting request was withdrawn.
        """
        if self.mode != WAITING:
            return False
        self._set_mode(ROBOT)
        return True

    def grant_human(self) -> None:
        """A human becomes free for a waiting robot: the response delay starts."""
        if self.mode == WAITING:
            self._set_mode(PAUSED)

    def _set_mode(self, mode: str) -> None:
        self.mode = mode
        self._mode_steps = 0
        if mode == EXPERT:
            self._takeover_distance = self._distance
        if mode == PAUSED and self.response_delay == 0:
            self._set_mode(EXPERT)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None and callable(getattr(self.expert, "seed", None)):
            self.expert.seed(seed)  # a seeded env gets a seeded human: the same corrections on a rerun
        if callable(getattr(self.expert, "new_episode", None)):
            self.expert.new_episode()  # a human's lapse in progress (MetaWorldExpert) ends with the episode
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_obs = obs
        self._reset_state()
        self._distance = self._best_distance = float(info.get(self.progress_key, np.inf))
        info.update(intervention=False, attention=self.enabled and self.trigger == "passive", paused=False, takeover=False)
        return obs, info

    def step(self, action: np.ndarray):
        if self._last_obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        mode = ROBOT if not self.enabled else self.mode
        intervention = self.expert_control or mode == EXPERT
        paused = not self.expert_control and (mode == PAUSED or (mode == WAITING and not self.act_while_waiting))
        lapse = False
        if intervention:
            action = expert_action(self.expert, self._last_obs, self.action_space)
            lapse = bool(getattr(self.expert, "lapsing", False))
        elif paused:
            action = self.pause_action
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._last_obs = obs
        if self.progress_key not in info:
            raise KeyError(f"the human judges progress by info[{self.progress_key!r}], which this env does not provide")
        self._distance = float(info[self.progress_key])
        if self.trigger == "passive":
            attention = self.enabled or self.expert_control
        else:
            attention = self.expert_control or mode in (PAUSED, EXPERT)
        released = takeover = would_take_over = False
        if "disturbed" not in info and not self._warned_no_disturbed:
            self._warned_no_disturbed = True
            warnings.warn(
                "InterventionWrapper: the env's info has no 'disturbed' flag, so the passive human's push rule (take over "
                "when the robot drifts after a push) never fires; only the patience rule does",
                stacklevel=2,
            )
        if self.enabled and not self.expert_control:
            released, takeover = self._advance(mode, bool(info.get("disturbed", False)))
            if self.trigger == "requests" and mode == ROBOT and self.mode == ROBOT:
                would_take_over = self._judge(self._distance, bool(info.get("disturbed", False)))
        if terminated or truncated:
            released = released or mode in (PAUSED, EXPERT)
        info.update(
            intervention=bool(intervention),
            executed_action=np.asarray(action, dtype=np.float32),
            attention=bool(attention),
            paused=bool(paused),
            lapse=lapse,
            takeover=takeover,
            passive_would_take_over=bool(takeover or would_take_over),
            human_released=bool(released),
        )
        if self._pending_request is not None:
            info.update(help_requested=True, help_reason=self._pending_request)
            self._pending_request = None
        if self._pending_note is not None:
            info.update(dry_run_request=True, dry_run_reason=self._pending_note)
            self._pending_note = None
        return obs, reward, terminated, truncated, info

    def _advance(self, mode: str, disturbed: bool) -> tuple[bool, bool]:
        """Move the state machine on after a step; returns (the human handed back, a passive takeover begins)."""
        self._mode_steps += 1
        distance = self._distance
        if mode == PAUSED and self._mode_steps >= self.response_delay:
            self._set_mode(EXPERT)
        elif mode == EXPERT:
            recovered = distance <= 0.5 * self._takeover_distance
            long_enough = self._mode_steps >= self.min_takeover_steps
            if self._mode_steps >= self.max_takeover_steps or (long_enough and recovered):
                self._set_mode(ROBOT)
                self._best_distance, self._steps_since_progress, self._distance_at_push = distance, 0, None
                return True, False
        elif mode == ROBOT and self.trigger == "passive" and self._judge(distance, disturbed):
            self._set_mode(EXPERT)
            return False, True
        return False, False

    def _judge(self, distance: float, disturbed: bool) -> bool:
        """The passive human's view after a robot step; True when it would take over from the next step."""
        self._best_distance, self._steps_since_progress = progress_judgement(
            self._best_distance, self._steps_since_progress, distance, self.progress_tolerance
        )
        if disturbed:
            self._distance_at_push = distance
        drifted = self._distance_at_push is not None and distance > self._distance_at_push + self.drift_tolerance
        if self._steps_since_progress >= self.patience or drifted:
            # judged afresh from here, as after a hand-back
            self._best_distance, self._steps_since_progress, self._distance_at_push = distance, 0, None
            return True
        return False


def _time_limit(env: gym.Env) -> gym.wrappers.TimeLimit | None:
    """The ``TimeLimit`` among ``env``'s wrappers, or None."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, gym.wrappers.TimeLimit):
            return env
        env = env.env
    return None
