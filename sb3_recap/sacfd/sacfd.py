"""
SAC from demonstrations and corrections (HIL-SERL / RLPD style), the human-in-the-loop peer of RECAP.

SB3's own SAC with two changes: a replay buffer that keeps the human's transitions (demonstrations and
interventions) apart and samples them half-and-half with the online ones, and a demonstration phase before the
first robot step. The human is the same ``InterventionWrapper`` (passive trigger) RECAP uses, so demonstrations,
corrections and the human-effort accounting are the same.
"""

from __future__ import annotations

import collections
import pathlib
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, ReplayBufferSamples, RolloutReturn, TrainFreq
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_recap.common.callbacks import HumanEffortCallback
from sb3_recap.common.datasets import episodes_from
from sb3_recap.common.files import save_atomically
from sb3_recap.common.ray_vec_env import record_fleet_faults
from sb3_recap.common.request_signal import RequestSignal
from sb3_recap.common.utils import check_episode_successes, check_fraction, check_int
from sb3_recap.common.wrappers import InterventionWrapper


class MixedReplayBuffer(ReplayBuffer):
    """
    Online transitions, plus a second buffer of the human's (demonstrations and interventions) from which a fixed
    share of every minibatch is drawn. Interventions enter both buffers, demonstrations only the human one.

    :param demonstration_fraction: share of each minibatch drawn from the human's transitions, in [0, 1).
    :param demonstration_buffer_size: capacity of the human buffer (default: ``buffer_size``).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        demonstration_fraction: float = 0.5,
        demonstration_buffer_size: int | None = None,
    ):
        if not 0.0 <= demonstration_fraction < 1.0:
            raise ValueError(f"demonstration_fraction must be in [0, 1), got {demonstration_fraction!r}")
        super().__init__(
            buffer_size, observation_space, action_space, device, n_envs, optimize_memory_usage, handle_timeout_termination
        )
        self.demonstration_fraction = demonstration_fraction
        self.demonstrations = ReplayBuffer(
            demonstration_buffer_size or buffer_size,
            observation_space,
            action_space,
            device,
            n_envs=1,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.collecting_demonstrations = False  # demonstrations go to the human buffer only

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store a step of every env; rows the expert acted in (``info["intervention"]``) also go to the human buffer."""
        for index, info in enumerate(infos):
            if self.collecting_demonstrations or info.get("intervention", False):
                row = slice(index, index + 1)
                self.demonstrations.add(obs[row], next_obs[row], action[row], reward[row], done[row], [info])
        if not self.collecting_demonstrations:
            super().add(obs, next_obs, action, reward, done, infos)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """``demonstration_fraction`` of the batch from the human buffer (while it has data), the rest online."""
        n_human = int(round(batch_size * self.demonstration_fraction)) if self.demonstrations.size() > 0 else 0
        if self.size() == 0:
            n_human = batch_size
        online = super().sample(batch_size - n_human, env) if n_human < batch_size else None
        human = self.demonstrations.sample(n_human, env) if n_human > 0 else None
        if online is None or human is None:
            return online if human is None else human
        return ReplayBufferSamples(
            *(None if a is None else th.cat([a, b]) for a, b in zip(online, human, strict=True))  # type: ignore[arg-type]
        )


class CriticDisagreement(RequestSignal):
    """SAC's critics' disagreement ``u = Var_i Q_i(s, a)`` at the action about to be taken."""

    name, theta_attribute = "critic_disagreement", "uncertainty_threshold"
    reason_text, score_format = "critics disagree: u", ".4g"

    def online_scores(self, model: SACfD, *inputs: np.ndarray) -> np.ndarray:
        observations, scaled_actions = inputs
        return model.critic_disagreement(observations, scaled_actions)


class SACfD(SAC):
    """
    SAC with demonstrations and human corrections in its replay, in the style of RLPD (Ball et al. 2023,
    https://arxiv.org/abs/2302.02948) and HIL-SERL (Luo et al. 2024, https://arxiv.org/abs/2410.21845).

    The env must be wrapped in :class:`~sb3_recap.common.wrappers.InterventionWrapper` with ``trigger=intervention``:
    before the first robot step its expert records ``n_demo_episodes`` demonstrations; afterwards a passive human
    corrects the robot by its own judgement, or, with ``intervention="requests"``, the robot asks when SAC's own
    critics disagree: ``u = Var_i Q_i(s, a)`` over the critic ensemble (``policy_kwargs=dict(n_critics=...)``, 2
    by default) at the action about to be taken, above the quantile of the last ``request_window`` collection steps'
    u that makes ``target_request_rate`` of them ask. The action stored is the one executed (the expert's during a
    correction). Every env step, the human's included, counts in ``total_timesteps``. The human's effort is logged
    under ``human/...`` as RECAP logs it. All other arguments are SB3 ``SAC``'s.

    :param n_demo_episodes: demonstrations recorded before the first robot step.
    :param demonstrations: episodes for the human buffer beside (or, with ``n_demo_episodes=0``, instead of) the
        expert's: a Minari dataset id or ``MinariDataset``, or a saved episode file (``.npz``), with their own rewards.
        They are not this run's env steps (:mod:`sb3_recap.datasets`).
    :param demonstration_fraction: share of every minibatch drawn from the human's transitions.
    :param intervention: ``"passive"`` or ``"requests"`` (must match the wrapper's trigger).
    :param target_request_rate: requests: share of the recent u values above the threshold, in (0, 1).
    :param request_window: requests: how many recent u values (one per env and step) calibrate the threshold,
        recalibrated each time a tenth of them is new; no request before that first tenth.
    :param max_human_steps: the human's budget for the run, in steps it controls (demonstrations included), as
        RECAP's: past it the demonstrations stop, nobody corrects or answers, and SAC learns from its own steps alone
        (with several envs, up to ``n_envs - 1`` steps past it). Counted over this process's ``learn`` calls; None: no
        limit.
    """

    # the signal it asks on: RECAP's signals' interface (sb3_recap.common.request_signal), its theta in
    # uncertainty_threshold
    request_signal: ClassVar[RequestSignal] = CriticDisagreement()

    def __init__(
        self,
        policy: str | type,
        env: GymEnv | str,
        n_demo_episodes: int = 20,
        demonstration_fraction: float = 0.5,
        intervention: str = "passive",
        target_request_rate: float = 0.02,
        request_window: int = 2000,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        demonstrations: Any = None,
        max_human_steps: int | None = None,
        **kwargs: Any,
    ):
        check_int("n_demo_episodes", n_demo_episodes, minimum=0)
        if max_human_steps is not None:
            check_int("max_human_steps", max_human_steps, minimum=0)
        self.max_human_steps = max_human_steps
        replay_buffer_class = replay_buffer_class or MixedReplayBuffer
        if not issubclass(replay_buffer_class, MixedReplayBuffer):
            raise ValueError(f"SACfD needs a MixedReplayBuffer (sub)class, got {replay_buffer_class.__name__}")
        replay_buffer_kwargs = {"demonstration_fraction": demonstration_fraction, **(replay_buffer_kwargs or {})}
        if intervention not in ("passive", "requests"):
            raise ValueError(f"intervention must be 'passive' or 'requests', got {intervention!r}")
        check_fraction("target_request_rate", target_request_rate)
        check_int("request_window", request_window, minimum=10)
        self.intervention = intervention
        self.target_request_rate = float(target_request_rate)
        self.request_window = int(request_window)
        self.uncertainty_threshold = float("inf")
        self.n_demo_episodes = int(n_demo_episodes)
        self.demonstration_fraction = demonstration_fraction
        self.demonstrations_collected = False
        self.demonstrations = demonstrations
        self.demonstrations_imported = False
        super().__init__(
            policy, env, replay_buffer_class=replay_buffer_class, replay_buffer_kwargs=replay_buffer_kwargs, **kwargs
        )

    def _setup_model(self) -> None:
        super()._setup_model()
        self._recent_uncertainties: collections.deque[float] = collections.deque(maxlen=self.request_window)
        self._since_calibration = 0
        if self.env is not None:  # here rather than in __init__: load() restores `intervention` before this runs
            self._check_env(self.env)

    def _check_env(self, env: VecEnv) -> None:
        if not all(env.env_is_wrapped(InterventionWrapper)):
            raise ValueError(
                "SACfD needs its env wrapped in sb3_recap.common.wrappers.InterventionWrapper(expert, "
                f"trigger={self.intervention!r}) (in a zoo config: env_wrapper): its expert demonstrates and corrects"
            )
        triggers = env.get_attr("trigger")
        if any(trigger != self.intervention for trigger in triggers):
            raise ValueError(
                f"intervention={self.intervention!r} but the InterventionWrapper trigger is {triggers}; they must match"
            )

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        super().set_env(env, force_reset)
        self._check_env(self.env)
        self._human_sent_away_at = None  # a new env's human is told of a spent budget too

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False):
        # the human-effort figures belong in this algorithm's logs as in RECAP's; one counter for the model's lifetime,
        # so that a continued learn() keeps counting, as RECAP's buffer-based figures do
        if getattr(self, "_human_effort", None) is None:
            self._human_effort = HumanEffortCallback(log=True)
        callbacks = [] if callback is None else list(callback) if isinstance(callback, list) else [callback]
        return super()._init_callback([self._human_effort, *callbacks], progress_bar)

    def save(self, path: str | pathlib.Path | Any, exclude: Any = None, include: Any = None) -> None:
        """
        SB3's save, written atomically as RECAP's is: to a temporary file in the same folder, flushed, then renamed
        (a Ctrl-C during it takes effect once the file is whole), so a crash never leaves half a zip.
        """
        if not isinstance(path, (str, pathlib.Path)):
            super().save(path, exclude, include)
            return
        save_atomically(lambda temporary: super(SACfD, self).save(temporary, exclude, include), path)

    def _excluded_save_params(self) -> list[str]:
        excluded = ["_human_effort", "_human_sent_away_at", "_recent_uncertainties", "_since_calibration", "demonstrations"]
        return [*super()._excluded_save_params(), *excluded]

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: ActionNoise | None = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        """SAC's collection, preceded once by the demonstrations."""
        if getattr(self, "demonstrations", None) is not None and not getattr(self, "demonstrations_imported", True):
            self._import_demonstrations(replay_buffer)
        wants_demonstrations = not self.demonstrations_collected and self.n_demo_episodes > 0
        if wants_demonstrations and not self._collect_demonstrations(env, callback, replay_buffer):
            return RolloutReturn(0, 0, continue_training=False)
        self.demonstrations_collected = True
        if self.num_timesteps >= self._total_timesteps:  # the demonstrations took the whole budget
            return RolloutReturn(0, 0, continue_training=True)
        return super().collect_rollouts(env, callback, train_freq, replay_buffer, action_noise, learning_starts, log_interval)

    def _collect_demonstrations(self, env: VecEnv, callback: BaseCallback, replay_buffer: ReplayBuffer) -> bool:
        assert isinstance(replay_buffer, MixedReplayBuffer) and self._last_obs is not None
        demonstration = True  # noqa: F841  (read by callbacks through update_locals, as in RECAP's collection)
        env.env_method("set_expert_control", True)
        replay_buffer.collecting_demonstrations = True
        try:
            finished = 0
            # the budget ends the demonstrations too: an env whose episodes never end would hold them for ever
            while (
                finished < self.n_demo_episodes and self.num_timesteps < self._total_timesteps and not self.human_budget_spent
            ):
                actions = np.zeros((env.num_envs, *self.action_space.shape), dtype=np.float32)  # the expert replaces them
                new_obs, rewards, dones, infos = env.step(actions)
                self.num_timesteps += env.num_envs
                callback.update_locals(locals())
                if not callback.on_step():
                    return False
                self._update_info_buffer(infos, dones)
                self._store_transition(replay_buffer, actions, new_obs, rewards, dones, infos)
                finished += int(np.sum(dones))
        finally:
            replay_buffer.collecting_demonstrations = False
            env.env_method("set_expert_control", False)
            callback.update_locals({"demonstration": False})  # callbacks keep the locals they were given last
        self._check_human_budget()  # a budget the demonstrations spent: the robot's first step is its own
        self.demonstrations_collected = True
        return True

    @property
    def human_effort(self) -> dict[str, float]:
        """The human's effort in this process's ``learn`` calls so far (:meth:`HumanEffortCallback.summary`)."""
        effort = getattr(self, "_human_effort", None)
        return (effort or HumanEffortCallback()).summary()

    @property
    def human_steps(self) -> int:
        """Steps the human controlled (demonstrations included), as RECAP's ``human_steps``."""
        effort = getattr(self, "_human_effort", None)
        return 0 if effort is None else int(effort.expert_steps)

    @property
    def human_budget_spent(self) -> bool:
        """The human has controlled ``max_human_steps`` steps (this process's count) and no longer comes."""
        return self.max_human_steps is not None and self.human_steps >= self.max_human_steps

    def _on_step(self) -> None:
        super()._on_step()
        self._check_human_budget()

    def _check_human_budget(self) -> None:
        # past the budget nobody takes over or answers: a takeover in progress ends (RECAP's rule). The envs are told
        # once, and again only after a human step since (asking them every step is a round trip to each worker)
        sent_away_at = getattr(self, "_human_sent_away_at", None)
        if not self.human_budget_spent or self.env is None or sent_away_at == self.human_steps:
            return
        self.env.env_method("set_enabled", False)
        self._human_sent_away_at = self.human_steps

    def _import_demonstrations(self, replay_buffer: ReplayBuffer) -> None:
        """The ``demonstrations``' transitions into the human buffer, next observations from each episode's own."""
        spec = self.env.get_attr("spec", indices=[0])[0] if self.env is not None else None
        episodes = episodes_from(self.demonstrations, self.observation_space, self.action_space, getattr(spec, "id", None))
        if np.isnan(episodes.final_observations).any():
            raise ValueError("SACfD's demonstrations need each episode's final observation (episode files of version >= 4)")
        human = replay_buffer.demonstrations
        for index in range(episodes.n_episodes):
            episode = episodes.episode(index)
            next_observations = np.concatenate([episode.observations[1:], episode.final_observation[None]])
            actions = self.policy.scale_action(episode.actions)
            last = len(episode) - 1
            for step in range(len(episode)):
                done = step == last
                info = {"TimeLimit.truncated": done and episode.truncated}
                row = slice(step, step + 1)
                human.add(
                    episode.observations[row],
                    next_observations[row],
                    actions[row],
                    episode.rewards[row],
                    np.array([done]),
                    [info],
                )
        self.demonstrations_imported = True

    def dump_logs(self) -> None:
        record_fleet_faults(self.logger, self.env)
        super().dump_logs()

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        check_episode_successes(infos, dones)  # SB3 keeps them for rollout/success_rate: a string fails only at the log dump
        super()._update_info_buffer(infos, dones)

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """SAC's action; with requests, ask for help where the critics disagree about it."""
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
        if self.intervention == "requests" and self.num_timesteps >= learning_starts:
            self._request_help(self.request_signal.online_scores(self, self._last_obs, buffer_action))
        return action, buffer_action

    def critic_disagreement(self, observations: np.ndarray, scaled_actions: np.ndarray) -> np.ndarray:
        """``u = Var_i Q_i(s, a)`` over SAC's critic ensemble, per row (actions scaled to [-1, 1])."""
        with th.no_grad():
            observation_tensor, _ = self.policy.obs_to_tensor(observations)
            action_tensor = th.as_tensor(scaled_actions, dtype=th.float32, device=self.device)
            values = th.cat(self.critic(observation_tensor, action_tensor), dim=1)
        return values.var(dim=1, unbiased=False).cpu().numpy()

    def _request_help(self, uncertainties: np.ndarray) -> None:
        assert self.env is not None
        recalibrate_every = max(self.request_window // 10, 10)
        self._recent_uncertainties.extend(float(uncertainty) for uncertainty in uncertainties)
        self._since_calibration += len(uncertainties)
        # theta follows the window in steps of a tenth of it: a sort of the window every env step would sit on the hot path
        if self._since_calibration >= recalibrate_every and len(self._recent_uncertainties) >= recalibrate_every:
            self.request_signal.calibrate(self, np.asarray(self._recent_uncertainties), self.target_request_rate)
            self._since_calibration = 0
        for index, uncertainty in enumerate(uncertainties):
            if uncertainty > self.request_signal.theta(self):
                reason = self.request_signal.describe(self, uncertainty)
                self.env.env_method("request_help", reason, priority=float(uncertainty), indices=[index])

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store what was executed: the expert's action replaces the policy's where the expert acted."""
        buffer_action = np.array(buffer_action, dtype=np.float32, copy=True)
        for index, info in enumerate(infos):
            if info.get("intervention", False):
                buffer_action[index] = self.policy.scale_action(np.asarray(info["executed_action"], dtype=np.float32))
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
