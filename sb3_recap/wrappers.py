"""InterventionWrapper: a (scripted) human expert who takes over the robot, records its actions, and hands back."""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym
import numpy as np

TRIGGERS = ("passive",)


def load_expert(expert: Any, expert_kwargs: dict[str, Any] | None = None) -> Any:
    """
    An expert object from an object or an import string ``"package.module:ClassName"`` (instantiated with
    ``expert_kwargs``), so that a YAML file can name it. Anything with SB3's ``predict`` is an expert.

    :raises ValueError: when the string does not name an importable class or the object has no ``predict``.
    """
    if expert is None:
        return None
    if isinstance(expert, str):
        module_name, _, attribute = expert.partition(":")
        if not attribute:
            raise ValueError(f"an expert import string looks like 'package.module:ClassName', got {expert!r}")
        try:
            expert = getattr(importlib.import_module(module_name), attribute)(**(expert_kwargs or {}))
        except (ImportError, AttributeError) as error:
            raise ValueError(f"cannot import the expert {expert!r}: {error}") from error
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


class InterventionWrapper(gym.Wrapper):
    """
    A human expert beside the robot, who takes control by its own judgement and hands it back.

    ``trigger="passive"``: the human watches every step (``info["attention"]`` is always True) and takes over when
    the robot makes no progress (the best distance to the goal has not improved by ``progress_tolerance`` in
    ``patience`` steps) or when a push sent it away (the distance grew by ``drift_tolerance`` since the last
    disturbance). The expert then controls for at least ``min_takeover_steps`` and at most ``max_takeover_steps``,
    handing back once it has halved the distance it took over at.

    ``info`` gains ``intervention`` (the expert chose this step's action), ``executed_action`` (the action actually
    executed), ``attention`` (a human watched this step) and ``takeover`` (a takeover began after this step).

    :param env: the environment; its ``info`` must carry ``distance`` (or ``progress_key``) for the human to judge.
    :param expert: anything with SB3's ``predict``, or an import string.
    :param trigger: ``"passive"``.
    :param patience: steps without progress before the human steps in.
    :param progress_tolerance: improvement of the best distance that counts as progress.
    :param drift_tolerance: growth of the distance after a push that makes the human step in.
    :param min_takeover_steps: shortest takeover.
    :param max_takeover_steps: longest takeover.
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
        min_takeover_steps: int = 5,
        max_takeover_steps: int = 25,
        progress_key: str = "distance",
        expert_kwargs: dict[str, Any] | None = None,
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
        self.expert = load_expert(expert, expert_kwargs)
        if self.expert is None:
            raise ValueError("InterventionWrapper needs an expert")
        self.trigger = trigger
        self.patience = patience
        self.progress_tolerance = progress_tolerance
        self.drift_tolerance = drift_tolerance
        self.min_takeover_steps = min_takeover_steps
        self.max_takeover_steps = max_takeover_steps
        self.progress_key = progress_key
        self.enabled = True
        self.expert_control = False  # a demonstration: the expert controls every step
        self._last_obs: np.ndarray | None = None
        self._reset_judgement()

    def _reset_judgement(self) -> None:
        self._in_takeover = False
        self._takeover_steps = 0
        self._takeover_distance = np.inf
        self._best_distance = np.inf
        self._steps_since_progress = 0
        self._distance_at_push: float | None = None

    def set_enabled(self, enabled: bool) -> None:
        """Switch the human's own judgement on or off (``env_method`` works across SubprocVecEnv)."""
        self.enabled = bool(enabled)
        if not self.enabled:
            self._in_takeover = False

    def set_expert_control(self, expert_control: bool) -> None:
        """Let the expert control every step (demonstrations) or give control back to the robot."""
        self.expert_control = bool(expert_control)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_obs = obs
        self._reset_judgement()
        self._best_distance = float(info.get(self.progress_key, np.inf))
        info.update(intervention=False, attention=self.enabled, takeover=False)
        return obs, info

    def step(self, action: np.ndarray):
        if self._last_obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        intervention = self.expert_control or (self.enabled and self._in_takeover)
        if intervention:
            action = expert_action(self.expert, self._last_obs, self.action_space)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._last_obs = obs
        takeover = False
        if self.enabled and not self.expert_control:
            takeover = self._judge(info)
        info.update(
            intervention=bool(intervention),
            executed_action=np.asarray(action, dtype=np.float32),
            attention=bool(self.enabled or self.expert_control),
            takeover=takeover,
        )
        return obs, reward, terminated, truncated, info

    def _judge(self, info: dict[str, Any]) -> bool:
        """Update the human's view after a step; True when a takeover begins with the next step."""
        if self.progress_key not in info:
            raise KeyError(f"the passive human judges by info[{self.progress_key!r}], which this env does not provide")
        distance = float(info[self.progress_key])
        if self._in_takeover:
            self._takeover_steps += 1
            recovered = distance <= 0.5 * self._takeover_distance
            long_enough = self._takeover_steps >= self.min_takeover_steps
            if self._takeover_steps >= self.max_takeover_steps or (long_enough and recovered):
                self._in_takeover = False
                self._best_distance, self._steps_since_progress, self._distance_at_push = distance, 0, None
            return False
        if distance < self._best_distance - self.progress_tolerance:
            self._best_distance, self._steps_since_progress = distance, 0
        else:
            self._steps_since_progress += 1
        if info.get("disturbed"):
            self._distance_at_push = distance
        drifted = self._distance_at_push is not None and distance > self._distance_at_push + self.drift_tolerance
        if self._steps_since_progress >= self.patience or drifted:
            self._in_takeover = True
            self._takeover_steps = 0
            self._takeover_distance = distance
            return True
        return False
