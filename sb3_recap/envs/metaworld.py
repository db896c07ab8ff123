"""
Meta-World v3 (Farama) as a task family of sb3_recap: ``RecapMW-<task>`` envs and a human who lapses.

Meta-World is an optional extra (``pip install --no-deps metaworld==3.1.2``: its ``mujoco==3.3.0`` pin is stale, it
runs on mujoco 4.x). Nothing here imports it until an env or an expert is built.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_recap.common.utils import check_choice

# Every Meta-World v3 task (metaworld.env_dict.ALL_V3_ENVIRONMENTS; a test checks the list against it), so that the
# envs can be registered without importing Meta-World.
TASKS = (
    "assembly-v3",
    "basketball-v3",
    "bin-picking-v3",
    "box-close-v3",
    "button-press-topdown-v3",
    "button-press-topdown-wall-v3",
    "button-press-v3",
    "button-press-wall-v3",
    "coffee-button-v3",
    "coffee-pull-v3",
    "coffee-push-v3",
    "dial-turn-v3",
    "disassemble-v3",
    "door-close-v3",
    "door-lock-v3",
    "door-open-v3",
    "door-unlock-v3",
    "drawer-close-v3",
    "drawer-open-v3",
    "faucet-close-v3",
    "faucet-open-v3",
    "hammer-v3",
    "hand-insert-v3",
    "handle-press-side-v3",
    "handle-press-v3",
    "handle-pull-side-v3",
    "handle-pull-v3",
    "lever-pull-v3",
    "peg-insert-side-v3",
    "peg-unplug-side-v3",
    "pick-out-of-hole-v3",
    "pick-place-v3",
    "pick-place-wall-v3",
    "plate-slide-back-side-v3",
    "plate-slide-back-v3",
    "plate-slide-side-v3",
    "plate-slide-v3",
    "push-back-v3",
    "push-v3",
    "push-wall-v3",
    "reach-v3",
    "reach-wall-v3",
    "shelf-place-v3",
    "soccer-v3",
    "stick-pull-v3",
    "stick-push-v3",
    "sweep-into-v3",
    "sweep-v3",
    "window-close-v3",
    "window-open-v3",
)

# The episode limit per task: the shortest of 100, 150, ..., 500 steps at which the default human
# (MetaWorldExpert(task): noise 0.3, lapses) succeeds in >= 0.8 of 100 seeded episodes; where it never does, the
# shortest within 0.05 of its success at 500 steps (Meta-World's own limit). Measured by
# benchmarks/metaworld_horizons.py (rows in benchmarks/results/metaworld_horizons.jsonl).
HORIZONS: dict[str, int] = {
    "assembly-v3": 200,
    "basketball-v3": 250,
    "bin-picking-v3": 300,
    "box-close-v3": 350,
    "button-press-topdown-v3": 100,
    "button-press-topdown-wall-v3": 100,
    "button-press-v3": 100,
    "button-press-wall-v3": 100,
    "coffee-button-v3": 100,
    "coffee-pull-v3": 150,
    "coffee-push-v3": 100,
    "dial-turn-v3": 150,
    "disassemble-v3": 300,
    "door-close-v3": 100,
    "door-lock-v3": 150,
    "door-open-v3": 150,
    "door-unlock-v3": 100,
    "drawer-close-v3": 100,
    "drawer-open-v3": 150,
    "faucet-close-v3": 100,
    "faucet-open-v3": 100,
    "hammer-v3": 150,
    "hand-insert-v3": 450,
    "handle-press-side-v3": 100,
    "handle-press-v3": 100,
    "handle-pull-side-v3": 450,
    "handle-pull-v3": 150,
    "lever-pull-v3": 150,
    "peg-insert-side-v3": 150,
    "peg-unplug-side-v3": 300,
    "pick-out-of-hole-v3": 250,
    "pick-place-v3": 100,
    "pick-place-wall-v3": 300,
    "plate-slide-back-side-v3": 100,
    "plate-slide-back-v3": 200,
    "plate-slide-side-v3": 100,
    "plate-slide-v3": 100,
    "push-back-v3": 200,
    "push-v3": 450,
    "push-wall-v3": 250,
    "reach-v3": 100,
    "reach-wall-v3": 100,
    "shelf-place-v3": 250,
    "soccer-v3": 150,
    "stick-pull-v3": 400,
    "stick-push-v3": 150,
    "sweep-into-v3": 100,
    "sweep-v3": 200,
    "window-close-v3": 100,
    "window-open-v3": 100,
}
DEFAULT_HORIZON = 500

# tasks whose goal is the hand's own (the object in the observation plays no part)
HAND_GOAL_TASKS = ("reach-v3", "reach-wall-v3")


def remaining_path(observation: np.ndarray, hand_goal: bool = False) -> float:
    """
    What a person at the robot sees is left to do, in metres: hand to object plus object to goal (hand to goal where
    the goal is the hand's own). It shrinks through the approach, the carry and the place, not only once the object
    moves; it holds still while the gripper closes, a few steps.

    :param observation: a Meta-World observation (hand 0:3, first object 4:7, goal -3:).
    :param hand_goal: the goal is the hand's (reach tasks).
    """
    hand, item, goal = observation[0:3], observation[4:7], observation[-3:]
    if hand_goal:
        return float(np.linalg.norm(hand - goal))
    return float(np.linalg.norm(hand - item) + np.linalg.norm(item - goal))


REWARD_TYPES = ("recap", "dense")
LAPSE_KINDS = ("release", "shove")


def import_metaworld() -> Any:
    """Meta-World, or an ImportError that says how to install it beside mujoco 4.x."""
    try:
        import metaworld
    except ImportError as error:
        raise ImportError(
            "the Meta-World tasks need Meta-World: pip install --no-deps metaworld==3.1.2 (its mujoco==3.3.0 pin is "
            "stale; it runs on this project's mujoco 4.x), or make install"
        ) from error
    return metaworld


def _check_task(task: str) -> str:
    if task not in TASKS:
        raise ValueError(f"unknown Meta-World task {task!r}; the v3 tasks are {list(TASKS)}")
    return task


def horizon(task: str) -> int:
    """The measured episode limit of ``task`` (see :data:`HORIZONS`)."""
    return HORIZONS.get(_check_task(task), DEFAULT_HORIZON)


class MetaWorldEnv(gym.Env):
    """
    One Meta-World v3 task with a fresh random layout at every reset, as gymnasium and SB3 expect it:
    ``reset(seed=)`` seeds the layouts (Meta-World ignores it), the goal is observed and its bounds declared (Meta-World
    declares them [0, 0], so ``check_env`` fails), the episode terminates on success with ``info["is_success"]`` a bool,
    and observations are float32.

    ``info["distance"]`` is what the watching human judges progress by (:func:`remaining_path`: hand to object plus
    object to goal, in metres), which shrinks through every stage (reach, grasp, carry, place) and not only once the
    object moves. Only the human and the metrics read it. All failures are time-outs (``truncated``, from
    the registered time limit).

    :param task: a Meta-World v3 task name, e.g. ``"pick-place-v3"`` (:data:`TASKS`).
    :param reward_type: ``"recap"``: -1 a step, 0 at success (RECAP rebuilds its own reward anyway);
        ``"dense"``: Meta-World's shaped reward, for the SB3 RL baselines.
    :param render_mode: ``None`` or ``"rgb_array"``.
    :param camera_name: Meta-World camera for ``rgb_array`` (e.g. ``"corner"``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 80}

    def __init__(
        self,
        task: str = "pick-place-v3",
        reward_type: str = "recap",
        render_mode: str | None = None,
        camera_name: str | None = "corner",
    ):
        _check_task(task)
        check_choice("reward_type", reward_type, REWARD_TYPES)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        import_metaworld()
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS, ML1_ARGS_KWARGS

        self.task = task
        self.reward_type = reward_type
        self.render_mode = render_mode
        self._hand_goal = task in HAND_GOAL_TASKS
        self._env = ALL_V3_ENVIRONMENTS[task](render_mode=render_mode, camera_name=camera_name)
        # what Meta-World's MT1 does through set_task, without its 50 fixed layouts: the goal observed, a layout drawn
        # from the env's own seeded generator at each reset
        self._env._partially_observable = False
        self._env.__dict__.pop("sawyer_observation_space", None)  # a cached property of the old observability
        self._env._freeze_rand_vec = False
        self._env.seeded_rand_vec = True
        self._env._set_task_called = True
        task_kwargs = dict(ML1_ARGS_KWARGS[task]["kwargs"])
        task_kwargs.pop("task_id", None)
        self._env._set_task_inner(**task_kwargs)
        self._env.max_path_length = np.iinfo(np.int64).max  # the registered TimeLimit ends episodes, not Meta-World
        bounds = self._env.sawyer_observation_space
        self._low, self._high = bounds.low, bounds.high
        self.observation_space = spaces.Box(bounds.low.astype(np.float32), bounds.high.astype(np.float32), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self._seeded = False

    def _observation(self, observation: np.ndarray) -> np.ndarray:
        # Meta-World clips its step observations to these bounds but not its reset ones
        return np.clip(observation, self._low, self._high).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None or not self._seeded:
            # the layouts' generator; unseeded, from gymnasium's own draw so that a run is still reproducible by seed
            self._env.seed(int(seed) if seed is not None else int(self.np_random.integers(2**31)))
            self._seeded = True
        observation, _ = self._env.reset()
        info = {"distance": remaining_path(observation, self._hand_goal), "is_success": False}
        return self._observation(observation), info

    def step(self, action: np.ndarray):
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        observation, shaped_reward, _, _, info = self._env.step(action)
        success = bool(info.get("success", 0.0) >= 1.0)
        info = {key: float(value) for key, value in info.items() if np.isscalar(value) or np.ndim(value) == 0}
        info.update(
            is_success=success,
            distance=remaining_path(observation, self._hand_goal),
            shaped_reward=float(shaped_reward),
        )
        reward = float(shaped_reward) if self.reward_type == "dense" else (0.0 if success else -1.0)
        return self._observation(observation), reward, success, False, info

    def render(self) -> np.ndarray | None:
        return self._env.render()

    def close(self) -> None:
        self._env.close()

    # the full simulator state, for the failure ceiling's copies (as RecapReachEnv has)
    def get_simulation_state(self) -> dict[str, Any]:
        """
        A copy of everything a step depends on, so that another env of the same task put in it steps on bit for bit:
        MuJoCo's integration state, the layout the last reset wrote into the model (object bodies and goal sites),
        and the task's plain attributes (the target, the object's initial pose, the previous frame of the
        observation, the step count). The episode's time limit lives in the ``TimeLimit`` wrapper, not here.
        """
        import mujoco

        model, data = self._env.model, self._env.data
        state = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        attributes = {
            name: np.array(value) if isinstance(value, np.ndarray) else value
            for name, value in vars(self._env).items()
            if isinstance(value, _PLAIN_ATTRIBUTES)
        }
        layout = {name: getattr(model, name).copy() for name in _LAYOUT_FIELDS}
        return {"task": self.task, "mujoco": state, "layout": layout, "attributes": attributes}

    def set_simulation_state(self, state: dict[str, Any]) -> None:
        """
        Restore a state from :meth:`get_simulation_state` of this env or another of the same task.

        :param state: the dict ``get_simulation_state`` returned
        """
        import mujoco

        if not isinstance(state, dict) or set(state) != {"task", "mujoco", "layout", "attributes"}:
            raise ValueError("a Meta-World simulation state is the dict get_simulation_state() returns")
        if state["task"] != self.task:
            raise ValueError(f"this env is {self.task!r}; the state is of {state['task']!r}")
        model, data = self._env.model, self._env.data
        mujoco.mj_setState(model, data, np.asarray(state["mujoco"], dtype=np.float64), mujoco.mjtState.mjSTATE_INTEGRATION)
        for name in _LAYOUT_FIELDS:
            getattr(model, name)[:] = state["layout"][name]
        for name, value in state["attributes"].items():
            setattr(self._env, name, np.array(value) if isinstance(value, np.ndarray) else value)
        mujoco.mj_forward(model, data)  # the derived quantities (hand and pad positions, contacts) of the new state


# what a Meta-World reset writes into the model (object bodies and goal sites) and which plain attributes of the task
# a step reads: arrays and numbers only, never the model, the data, the renderer or the random generator
_LAYOUT_FIELDS = ("body_pos", "body_quat", "site_pos", "site_quat")
_PLAIN_ATTRIBUTES = (np.ndarray, bool, int, float, np.number)


def make_metaworld(
    task: str,
    seed: int | None = None,
    max_episode_steps: int | None = None,
    **env_kwargs: Any,
) -> gym.Env:
    """
    The Meta-World v3 ``task`` as a gymnasium env (:class:`MetaWorldEnv`), ``gym.make("RecapMW-<task>")`` with a
    time limit: ``max_episode_steps``, or the task's measured horizon (:func:`horizon`) when None.

    :param task: a Meta-World v3 task name (:data:`TASKS`).
    :param seed: seed of the layouts, applied at the first reset (``reset(seed=)`` works as well).
    :param max_episode_steps: the time limit; None: :func:`horizon` of the task.
    :param env_kwargs: :class:`MetaWorldEnv` keywords (``reward_type``, ``render_mode``...).
    """
    _check_task(task)
    limit = horizon(task) if max_episode_steps is None else max_episode_steps
    env = gym.make(f"RecapMW-{task}", max_episode_steps=limit, **env_kwargs)
    if seed is not None:
        env.reset(seed=seed)
    return env


def register_metaworld() -> None:
    """Register every v3 task as ``RecapMW-<task>`` with its horizon (Meta-World itself is imported only on make)."""
    for task in TASKS:
        env_id = f"RecapMW-{task}"
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="sb3_recap.envs.metaworld:MetaWorldEnv",
                max_episode_steps=horizon(task),
                kwargs={"task": task},
            )


class MetaWorldExpert:
    """
    A human for a Meta-World task: the task's scripted policy (``metaworld.policies``) with Gaussian noise and
    *lapses*, occasional short bursts of one specific wrong action: the gripper opened (``"release"``: it drops what it
    carries) or a sideways shove at full speed (``"shove"``). These are failures with a cause, which imitation
    copies and advantage labels should filter. The scripted policy reads the raw observation alone.

    ``lapsing`` tells whether the last action returned was a lapse; :class:`~sb3_recap.common.wrappers
    .InterventionWrapper` and the demonstrations record it per step (``EpisodeBuffer.lapses``), an oracle the learner
    never reads. A lapse in progress ends with the episode (:meth:`new_episode`).

    :param task: the Meta-World v3 task whose scripted policy acts.
    :param noise: standard deviation of the Gaussian noise added to every action (before clipping to [-1, 1]).
    :param lapse_rate: per-step probability that a lapse begins, in [0, 1).
    :param lapse_steps: shortest and longest lapse, in steps.
    :param lapse_kinds: the kinds of lapse drawn from, uniformly: ``"release"`` and/or ``"shove"``.
    :param seed: seed of the noise and the lapses.
    """

    def __init__(
        self,
        task: str,
        noise: float = 0.3,
        lapse_rate: float = 0.01,
        lapse_steps: tuple[int, int] = (5, 8),
        lapse_kinds: tuple[str, ...] = LAPSE_KINDS,
        seed: int | None = None,
    ):
        _check_task(task)
        if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not 0 <= noise < np.inf:
            raise ValueError(f"noise must be a finite number >= 0, got {noise!r}")
        if isinstance(lapse_rate, bool) or not isinstance(lapse_rate, (int, float)) or not 0 <= lapse_rate < 1:
            raise ValueError(f"lapse_rate must be a probability in [0, 1), got {lapse_rate!r}")
        lapse_steps = tuple(lapse_steps)
        if (
            len(lapse_steps) != 2
            or not all(isinstance(n, (int, np.integer)) for n in lapse_steps)
            or not (1 <= lapse_steps[0] <= lapse_steps[1])
        ):
            raise ValueError(f"lapse_steps must be two integers 1 <= shortest <= longest, got {lapse_steps!r}")
        lapse_kinds = tuple(lapse_kinds)
        if not lapse_kinds:
            raise ValueError(f"lapse_kinds must name at least one of {LAPSE_KINDS}")
        for kind in lapse_kinds:
            check_choice("lapse kind", kind, LAPSE_KINDS)
        import_metaworld()
        from metaworld.policies import ENV_POLICY_MAP

        self.task = task
        self.noise = float(noise)
        self.lapse_rate = float(lapse_rate)
        self.lapse_steps = (int(lapse_steps[0]), int(lapse_steps[1]))
        self.lapse_kinds = lapse_kinds
        self.policy = ENV_POLICY_MAP[task]()
        self.seed(seed)

    def seed(self, seed: int | None = None) -> None:
        """Reseed the noise and the lapses; any lapse in progress ends."""
        self.rng = np.random.default_rng(seed)
        self.new_episode()

    def new_episode(self) -> None:
        """A new episode begins: a lapse in progress ends."""
        self._lapse_left = 0
        self._lapse_kind = ""
        self._shove = np.zeros(3)
        self.lapsing = False

    def _action(self, observation: np.ndarray) -> np.ndarray:
        action = np.asarray(self.policy.get_action(np.asarray(observation, dtype=np.float64)), dtype=np.float64)
        if self._lapse_left == 0 and self.lapse_rate > 0 and self.rng.random() < self.lapse_rate:
            self._lapse_left = int(self.rng.integers(self.lapse_steps[0], self.lapse_steps[1] + 1))
            self._lapse_kind = self.lapse_kinds[int(self.rng.integers(len(self.lapse_kinds)))]
            angle = self.rng.uniform(0, 2 * np.pi)
            self._shove = np.array([np.cos(angle), np.sin(angle), 0.0])
        self.lapsing = self._lapse_left > 0
        if self.lapsing:
            self._lapse_left -= 1
            if self._lapse_kind == "release":
                action[3] = -1.0
            else:
                action[:3] = self._shove
        if self.noise > 0:
            action = action + self.rng.normal(0.0, self.noise, size=action.shape)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3's signature: one observation (39,) or a batch (n, 39); ``deterministic`` does not turn the noise off."""
        observation = np.asarray(observation)
        if observation.ndim == 1:
            return self._action(observation), None
        return np.stack([self._action(row) for row in observation]), None
