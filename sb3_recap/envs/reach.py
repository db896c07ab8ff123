"""RecapReach-v0: a MuJoCo 7-DoF arm that must bring its hand to a random target, and its scripted expert."""

from __future__ import annotations

import os
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco import MujocoEnv

ASSET_PATH = os.path.join(os.path.dirname(__file__), "assets", "reach_arm.xml")
N_JOINTS = 7
OBS_DIM = 24
# Layout of the observation vector, shared by the env, the expert and the metrics.
OBS_QPOS = slice(0, 7)
OBS_QVEL = slice(7, 14)
OBS_EE = slice(14, 17)
OBS_TARGET = slice(17, 20)
OBS_DELTA = slice(20, 23)
OBS_DISTANCE = 23

TABLE_HEIGHT = 0.0
# The hand may not leave this box (metres, world frame): behind the base or far outside the reach is unsafe.
WORKSPACE_LOW = np.array([-0.35, -0.85, TABLE_HEIGHT])
WORKSPACE_HIGH = np.array([0.95, 0.85, 1.05])
HOME_QPOS = np.array([0.0, 0.6, 0.0, 1.3, 0.0, 0.9, 0.0])

REWARD_TYPES = ("recap", "dense")


def _check_probability(name: str, value: float) -> float:
    if not np.isfinite(value) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
    return float(value)


def _check_positive(name: str, value: float, allow_zero: bool = False) -> float:
    ok = value >= 0 if allow_zero else value > 0
    if not np.isfinite(value) or not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    return float(value)


class RecapReachEnv(MujocoEnv):
    """
    A 7-DoF arm on a table reaches for a random target.

    Observation (24): joint positions (7), joint velocities (7), end-effector position (3),
    target position (3), target - end-effector (3), distance (1).
    Action: ``Box(-1, 1, (7,))``, scaled by ``action_scale`` to a change of the joint-position targets
    (relative to the current joint positions) of position servos with gravity compensation.

    Episodes end with success (hand within ``success_threshold`` of the target: ``terminated``,
    ``info["is_success"] = True``), with a safety failure (an arm link touches the table or the hand leaves
    the workspace: ``terminated``, ``info["failure"]`` names the reason), or at the time limit (``truncated``,
    set by the registration's ``max_episode_steps``).

    :param reward_type: ``"recap"``: -1 a step, 0 at success, ``-C_fail`` at failure (the RECAP step-count
        reward); ``"dense"``: minus the distance each step, ``success_bonus`` at success, ``-dense_failure_penalty``
        at failure (for the SB3 RL baselines).
    :param C_fail: cost of a safety failure with ``reward_type="recap"``; with a value at least the episode
        length a failure normalises to the worst return, as in pi*0.6.
    :param disturbance_probability: per-step probability of a push: a random joint gets a velocity kick of
        ``disturbance_strength`` rad/s (random sign, 50-100% of the strength), which moves the arm off its path.
    :param disturbance_strength: the largest velocity kick of a push, rad/s.
    :param action_scale: joint-target change (rad) of a full-scale action.
    :param success_threshold: success distance, metres.
    :param min_target_distance: targets closer than this to the initial hand position are resampled.
    :param success_bonus: success reward with ``reward_type="dense"``.
    :param dense_failure_penalty: failure cost with ``reward_type="dense"``.
    :param initial_noise: half-width of the uniform noise on the initial joint positions, rad.
    :param frame_skip: physics steps (5 ms each) per env step.
    :param render_mode: ``None`` or ``"rgb_array"``.
    :param width: rendered image width.
    :param height: rendered image height.
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 20}

    def __init__(
        self,
        reward_type: str = "recap",
        C_fail: float = 100.0,  # noqa: N803 (the method's own symbol)
        disturbance_probability: float = 0.02,
        disturbance_strength: float = 3.0,
        action_scale: float = 0.1,
        success_threshold: float = 0.08,
        min_target_distance: float = 0.25,
        success_bonus: float = 10.0,
        dense_failure_penalty: float = 10.0,
        initial_noise: float = 0.1,
        frame_skip: int = 10,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
        **unknown_kwargs: Any,
    ):
        if unknown_kwargs:
            allowed = sorted(
                name for name in RecapReachEnv.__init__.__code__.co_varnames[1:] if name not in ("unknown_kwargs", "allowed")
            )
            raise TypeError(f"RecapReachEnv got unknown keyword argument(s) {sorted(unknown_kwargs)}; allowed: {allowed}")
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if not isinstance(frame_skip, (int, np.integer)) or frame_skip < 1:
            raise ValueError(f"frame_skip must be a positive integer, got {frame_skip!r}")
        self.reward_type = reward_type
        self.C_fail = _check_positive("C_fail", C_fail, allow_zero=True)
        self.disturbance_probability = _check_probability("disturbance_probability", disturbance_probability)
        self.disturbance_strength = _check_positive("disturbance_strength", disturbance_strength, allow_zero=True)
        self.action_scale = _check_positive("action_scale", action_scale)
        self.success_threshold = _check_positive("success_threshold", success_threshold)
        self.min_target_distance = _check_positive("min_target_distance", min_target_distance, allow_zero=True)
        self.success_bonus = _check_positive("success_bonus", success_bonus, allow_zero=True)
        self.dense_failure_penalty = _check_positive("dense_failure_penalty", dense_failure_penalty, allow_zero=True)
        self.initial_noise = _check_positive("initial_noise", initial_noise, allow_zero=True)

        observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)
        # render_fps must match dt = 5 ms * frame_skip, which MujocoEnv asserts.
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / (0.005 * frame_skip)))}
        super().__init__(
            ASSET_PATH,
            int(frame_skip),
            observation_space=observation_space,
            render_mode=render_mode,
            width=width,
            height=height,
            camera_name="overview",
        )
        # The policy acts in [-1, 1]; the servos' control range is the joint range (MujocoEnv set it from ctrlrange).
        self.action_space = spaces.Box(-1.0, 1.0, shape=(N_JOINTS,), dtype=np.float32)
        self._joint_low, self._joint_high = self.model.jnt_range[:N_JOINTS].T.copy()
        self._site_id = self.model.site("end_effector").id
        self._target_mocap = self.model.body("target").mocapid[0]
        self._table_geom = self.model.geom("table").id
        self._target = np.zeros(3)

    # -- helpers -------------------------------------------------------------------------------------------------

    @property
    def end_effector(self) -> np.ndarray:
        """World position of the hand's tool point (metres)."""
        return self.data.site_xpos[self._site_id]

    @property
    def target(self) -> np.ndarray:
        """World position of this episode's target (metres)."""
        return self._target.copy()

    @target.setter
    def target(self, position: np.ndarray) -> None:
        position = np.asarray(position, dtype=np.float64)
        if position.shape != (3,) or not np.isfinite(position).all():
            raise ValueError(f"the target must be a finite world position of shape (3,), got {position!r}")
        self._target = position.copy()
        self.data.mocap_pos[self._target_mocap] = position

    def get_simulation_state(self) -> np.ndarray:
        """
        The whole simulator state, as MuJoCo's ``mj_getState`` gives it with ``mjSTATE_INTEGRATION``: the time, joint
        positions and velocities, the servos' controls, the target (a mocap body) and the solver's warm start. An env
        with the same settings put in it by :meth:`set_simulation_state` steps on exactly as this one would, with its
        own pushes; the episode's step count lives in the ``TimeLimit`` wrapper, not here.
        """
        state = np.empty(mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        return state

    def set_simulation_state(self, state: np.ndarray) -> None:
        """
        Restore a state from :meth:`get_simulation_state` (of this env or another with the same model).

        :param state: the flat state vector
        """
        state = np.asarray(state, dtype=np.float64)
        size = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_INTEGRATION)
        if state.shape != (size,) or not np.isfinite(state).all():
            raise ValueError(
                f"a RecapReach-v0 simulation state is a finite vector of shape ({size},) from get_simulation_state(), "
                f"got shape {state.shape}" + ("" if state.shape != (size,) else " with non-finite values")
            )
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)  # the derived quantities (hand position, contacts) of the new state
        self._target = self.data.mocap_pos[self._target_mocap].copy()

    def _distance(self) -> float:
        return float(np.linalg.norm(self._target - self.end_effector))

    def _get_obs(self) -> np.ndarray:
        obs = np.empty(OBS_DIM)
        obs[OBS_QPOS] = self.data.qpos
        obs[OBS_QVEL] = self.data.qvel
        obs[OBS_EE] = ee = self.data.site_xpos[self._site_id]
        obs[OBS_TARGET] = self._target
        delta = obs[OBS_DELTA]
        np.subtract(self._target, ee, out=delta)
        obs[OBS_DISTANCE] = np.sqrt(delta @ delta)
        return obs

    def _sample_target(self, start_ee: np.ndarray) -> np.ndarray:
        """A reachable target: forward kinematics of a random joint configuration in front of the robot."""
        scratch = mujoco.MjData(self.model)
        low = np.array([-1.4, -0.3, -1.5, 0.0, -1.5, -1.2, 0.0])
        high = np.array([1.4, 1.3, 1.5, 2.2, 1.5, 1.6, 0.0])
        for _ in range(1000):
            scratch.qpos[:] = self.np_random.uniform(low, high)
            mujoco.mj_kinematics(self.model, scratch)
            point = scratch.site_xpos[self._site_id].copy()
            lowest_link = scratch.xpos[2:, 2].min()
            if (
                point[0] > 0.15
                and 0.08 <= point[2] <= 0.75
                and lowest_link > 0.05
                and np.all(point > WORKSPACE_LOW + 0.05)
                and np.all(point < WORKSPACE_HIGH - 0.05)
                and np.linalg.norm(point - start_ee) >= self.min_target_distance
            ):
                return point
        raise RuntimeError("could not sample a reachable target; is min_target_distance too large?")

    def _failure_reason(self) -> str | None:
        # Only arm-table pairs can collide (contype/conaffinity in the MJCF), but check the geoms to be exact.
        if self.data.ncon and np.any(self.data.contact.geom == self._table_geom):
            return "table_collision"
        x, y, z = self.end_effector
        low, high = WORKSPACE_LOW, WORKSPACE_HIGH
        if not (low[0] <= x <= high[0] and low[1] <= y <= high[1] and low[2] <= z <= high[2]):
            return "workspace"
        return None

    def _step_mujoco_simulation(self, ctrl, n_frames) -> None:
        self.data.ctrl[:] = ctrl
        mujoco.mj_step(self.model, self.data, nstep=n_frames)
        # mj_step leaves positions of the last substep's start in site_xpos: refresh them for an exact observation.
        mujoco.mj_kinematics(self.model, self.data)

    # -- gymnasium API -------------------------------------------------------------------------------------------

    def reset_model(self) -> np.ndarray:
        noise = self.np_random.uniform(-self.initial_noise, self.initial_noise, size=N_JOINTS)
        qpos = np.clip(HOME_QPOS + noise, self._joint_low, self._joint_high)
        self.set_state(qpos, np.zeros(self.model.nv))
        self.data.ctrl[:] = qpos
        self.target = self._sample_target(self.end_effector.copy())
        return self._get_obs()

    def _get_reset_info(self) -> dict[str, Any]:
        return {"distance": self._distance(), "is_success": False, "failure": None}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (N_JOINTS,):
            raise ValueError(f"RecapReach-v0 expects an action of shape ({N_JOINTS},), got shape {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"RecapReach-v0 got a non-finite action: {action}")

        disturbed = bool(self.disturbance_probability > 0 and self.np_random.random() < self.disturbance_probability)
        if disturbed:
            joint = self.np_random.integers(N_JOINTS)
            sign = self.np_random.choice((-1.0, 1.0))
            self.data.qvel[joint] += sign * self.disturbance_strength * self.np_random.uniform(0.5, 1.0)

        # (minimum/maximum with out= instead of np.clip: this is the hot path, and np.clip's wrapper costs more here)
        joint_targets = np.minimum(np.maximum(action, -1.0), 1.0)
        joint_targets *= self.action_scale
        joint_targets += self.data.qpos
        np.minimum(np.maximum(joint_targets, self._joint_low, out=joint_targets), self._joint_high, out=joint_targets)
        self._step_mujoco_simulation(joint_targets, self.frame_skip)

        observation = self._get_obs()
        distance = float(observation[OBS_DISTANCE])
        failure = self._failure_reason()
        success = failure is None and distance < self.success_threshold
        terminated = success or failure is not None
        if self.reward_type == "recap":
            reward = 0.0 if success else (-self.C_fail if failure is not None else -1.0)
        else:
            reward = -distance + (self.success_bonus if success else 0.0) - (self.dense_failure_penalty if failure else 0.0)
        info = {"distance": distance, "is_success": success, "failure": failure, "disturbed": disturbed}
        return observation, float(reward), terminated, False, info


class ReachExpert:
    """
    Scripted expert for RecapReach-v0: damped least-squares inverse kinematics from the observation alone.

    It keeps its own copy of the arm's model, sets the observed joint positions, computes the hand's Jacobian
    and moves the joints along ``J^T (J J^T + damping^2 I)^-1 (target - hand)``, with the Cartesian step
    limited to ``max_step`` metres. It has SB3's ``predict`` signature, so it can stand wherever a model can.

    :param noise: standard deviation of Gaussian noise added to its actions (before clipping to [-1, 1]):
        0 is a near-perfect expert; around 0.5-1.0 gives imperfect demonstrations.
    :param damping: damping of the least-squares solve (metres).
    :param max_step: largest Cartesian displacement asked for in one step, metres.
    :param gain: fraction of the remaining error to correct per step.
    :param action_scale: must match the env's ``action_scale``.
    :param seed: seed of the noise generator.
    """

    def __init__(
        self,
        noise: float = 0.0,
        damping: float = 0.05,
        max_step: float = 0.06,
        gain: float = 0.8,
        action_scale: float = 0.1,
        seed: int | None = None,
    ):
        self.noise = _check_positive("noise", noise, allow_zero=True)
        self.damping = _check_positive("damping", damping)
        self.max_step = _check_positive("max_step", max_step)
        self.gain = _check_positive("gain", gain)
        self.action_scale = _check_positive("action_scale", action_scale)
        self.model = mujoco.MjModel.from_xml_path(ASSET_PATH)
        self.data = mujoco.MjData(self.model)
        self._site_id = self.model.site("end_effector").id
        self._jacobian = np.zeros((3, self.model.nv))
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int | None = None) -> None:
        """Reseed the action-noise generator."""
        self.rng = np.random.default_rng(seed)

    def _jacobians(self, joint_positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(joint_positions)
        jacobians = np.empty((n, 3, N_JOINTS))
        hands = np.empty((n, 3))
        for i, qpos in enumerate(joint_positions):
            self.data.qpos[:] = qpos
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_comPos(self.model, self.data)
            mujoco.mj_jacSite(self.model, self.data, self._jacobian, None, self._site_id)
            jacobians[i] = self._jacobian[:, :N_JOINTS]
            hands[i] = self.data.site_xpos[self._site_id]
        return jacobians, hands

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """
        Actions for one observation of shape (24,) or a batch of shape (n, 24).

        :param observation: RecapReach-v0 observation(s).
        :param state: unused (SB3 signature).
        :param episode_start: unused (SB3 signature).
        :param deterministic: unused; the expert's imperfection is set by ``noise``, not by this flag.
        :return: actions in [-1, 1] of shape (7,) or (n, 7), and ``None``.
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != OBS_DIM:
            raise ValueError(f"ReachExpert expects observations of shape ({OBS_DIM},) or (n, {OBS_DIM}), got {obs.shape}")
        if not np.all(np.isfinite(batch)):
            raise ValueError("ReachExpert got a non-finite observation")
        jacobians, hands = self._jacobians(batch[:, OBS_QPOS])
        error = batch[:, OBS_TARGET] - hands
        norm = np.linalg.norm(error, axis=1, keepdims=True)
        step = self.gain * error * np.minimum(1.0, self.max_step / np.maximum(norm, 1e-9))
        gram = jacobians @ jacobians.transpose(0, 2, 1) + (self.damping**2) * np.eye(3)
        joint_step = (jacobians.transpose(0, 2, 1) @ np.linalg.solve(gram, step[..., None]))[..., 0]
        # Damp the observed joint velocity too, so that the expert brakes after a push instead of riding it.
        joint_step -= 0.05 * batch[:, OBS_QVEL]
        actions = joint_step / self.action_scale
        if self.noise > 0:
            actions = actions + self.rng.normal(0.0, self.noise, size=actions.shape)
        actions = np.clip(actions, -1.0, 1.0).astype(np.float32)
        return (actions[0] if single else actions), None
