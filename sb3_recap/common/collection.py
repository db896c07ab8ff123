"""
Episode collection, the part of :class:`~sb3_recap.common.episodic.EpisodicAlgorithm` that steps the envs: the
robot's or the human's action at each step (with a hook for the robot's decision to ask), whole episodes into the
buffer, the time limit, the human's budget, demonstrations, and the collection's logs.
"""

from __future__ import annotations

import multiprocessing.connection
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from sb3_recap.common import chunking
from sb3_recap.common.buffers import SOURCE_DEMONSTRATION, SOURCE_ROLLOUT, STEP_FIELDS, Episode, EpisodeBuffer
from sb3_recap.common.datasets import episodes_from
from sb3_recap.common.effort import human_effort
from sb3_recap.common.ray_vec_env import record_fleet_faults
from sb3_recap.common.utils import check_bool
from sb3_recap.common.wrappers import expert_action

FLOAT32_MAX = float(np.finfo(np.float32).max)


class EpisodeCollection:
    """
    The collection methods of :class:`~sb3_recap.common.episodic.EpisodicAlgorithm` (a mixin: it reads and sets the
    model's attributes, and a subclass overrides :meth:`_before_env_step` to ask for help).
    """

    def _new_episode_record(self) -> dict[str, list]:
        record: dict[str, Any] = {name: [] for name in STEP_FIELDS}
        record["help_reasons"] = []  # one per step that asked
        record["initial_distance"] = None  # read from the reset info at the episode's first step
        return record

    def collect_rollouts(self, env: VecEnv, callback: BaseCallback, n_steps: int, demonstration: bool = False) -> bool:
        """
        Step the envs ``n_steps`` times in total, summed over envs (for demonstrations: until ``n_demo_episodes``
        episodes end, or sooner at ``n_steps``), storing every finished episode in the buffer. An episode that reaches
        ``max_episode_steps`` without ending is truncated there, as gymnasium's TimeLimit would truncate it. Episodes
        still running carry over to the next call.

        :return: False when a callback asked to stop training.
        """
        assert self._last_obs is not None and self.episode_buffer is not None
        if len(self._in_progress) != env.num_envs:
            self._in_progress = [self._new_episode_record() for _ in range(env.num_envs)]
        if len(self._human_busy) != env.num_envs:
            self._human_busy = np.zeros(env.num_envs, dtype=bool)
            self._waiting_for_human = np.zeros(env.num_envs, dtype=bool)
        self.policy.set_training_mode(False)
        # the policy changed since the last rollout: the plans it queued then are dropped
        self._chunk_state = chunking.empty_chunk_state(env.num_envs, self.action_chunk, int(self.action_space.shape[0]))
        callback.on_rollout_start()
        if not demonstration:
            self._check_human_budget(env)
        steps = finished = 0
        human_steps_before = self.human_steps
        while steps < n_steps and (finished < self.n_demo_episodes or not demonstration):
            if demonstration and self.human_budget_spent:
                break
            observations = self._last_obs
            # what the buffer and the policy hold is float32: 1e300 is finite in float64 and inf there (the range is
            # checked only for wider observations, so the usual float32 step costs one isfinite as before)
            beyond_float32 = observations.dtype != np.float32 and np.abs(observations).max() > FLOAT32_MAX
            if beyond_float32 or not np.all(np.isfinite(observations)):
                raise ValueError(
                    "the env returned a non-finite observation (checked as float32, what the episode buffer and the "
                    f"policy hold: finite and within +-3.4e38): {observations}"
                )
            lapses = np.zeros(env.num_envs, dtype=bool)
            if demonstration:
                actions = np.empty((env.num_envs, *self.action_space.shape), dtype=np.float32)
                for index, obs in enumerate(observations):
                    actions[index] = expert_action(self.expert, obs, self.action_space)
                    lapses[index] = bool(getattr(self.expert, "lapsing", False))
            else:
                # the policy module directly, as SB3's collect_rollouts does: predict()'s checks cost more than the forward
                observation_tensor = th.as_tensor(observations, dtype=th.float32, device=self.device)
                deployed_guidance = self.policy.guidance
                if self.collection_guidance is not None:
                    self.policy.guidance = self.collection_guidance
                self.policy.noise_scale = self.collection_noise_scale
                try:
                    if self.action_chunk == 1:
                        with th.no_grad():
                            actions = self.policy(observation_tensor).cpu().numpy()
                    else:
                        actions, self._chunk_state = self._chunked_actions(observation_tensor, self._chunk_state, False)
                finally:  # predict() between steps (a callback's evaluation) acts as deployed
                    self.policy.guidance = deployed_guidance
                    self.policy.noise_scale = 1.0
                actions = np.clip(actions, self.action_space.low, self.action_space.high)
                self._before_env_step(env, observations)
            # the innermost VecEnv keeps the reset infos (a VecEnvWrapper's own copy is never filled)
            reset_infos = getattr(env.unwrapped, "reset_infos", None) or [{}] * env.num_envs
            for index, record in enumerate(self._in_progress):
                if record["initial_distance"] is None:  # an episode starts: the oracle distance at its reset, for the metrics
                    record["initial_distance"] = reset_infos[index].get("distance", np.nan)
            new_obs, rewards, dones, infos = env.step(actions)
            truncation_resets = self._truncate_long_episodes(env, new_obs, dones, infos)
            self.num_timesteps += env.num_envs
            steps += env.num_envs
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            for index, info in enumerate(infos):
                record = self._in_progress[index]
                intervened = demonstration or bool(info.get("intervention", False))
                record["observations"].append(observations[index])
                record["actions"].append(info.get("executed_action", actions[index]))
                record["rewards"].append(rewards[index])
                record["interventions"].append(intervened)
                record["attention"].append(demonstration or bool(info.get("attention", False)))
                record["help_requested"].append(bool(info.get("help_requested", False)))
                if record["help_requested"][-1]:
                    record["help_reasons"].append(str(info.get("help_reason", "")))
                record["paused"].append(bool(info.get("paused", False)))
                # a robot waiting in a fleet's queue has asked already, whether it holds still or acts meanwhile
                busy = bool(info.get("paused", False) or info.get("intervention", False) or info.get("waiting_for_human"))
                self._human_busy[index] = busy and not info.get("human_released", False) and not dones[index]
                self._waiting_for_human[index] = bool(info.get("waiting_for_human", False)) and not dones[index]
                record["distances"].append(info.get("distance", np.nan))
                record["lapses"].append(bool(lapses[index] or info.get("lapse", False)))
                self.human_steps += intervened
                if dones[index] and info.get("lost_episode", False):
                    # its robot's actor died (RayVecEnv): the episode was cut short by the fault, not by the task
                    self._in_progress[index] = self._new_episode_record()
                elif dones[index]:
                    finished += 1
                    self._finish_episode(index, info, SOURCE_DEMONSTRATION if demonstration else SOURCE_ROLLOUT)
                if index in truncation_resets:
                    self._in_progress[index]["initial_distance"] = truncation_resets[index].get("distance", np.nan)
            if self.action_chunk > 1:  # a new episode, or the human acted: the robot plans afresh
                human_acted = np.array([bool(info.get("intervention") or info.get("paused")) for info in infos])
                self._chunk_state = chunking.reset_chunk_state(self._chunk_state, dones | human_acted)
            if demonstration and np.any(dones) and callable(getattr(self.expert, "new_episode", None)):
                self.expert.new_episode()  # without a wrapper's reset to end it, a lapse must not run into the next episode
            self._last_obs = new_obs
            self._last_episode_starts = dones
            if not demonstration and self.human_steps != human_steps_before:  # only a human step can spend the budget
                human_steps_before = self.human_steps
                self._check_human_budget(env)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    @property
    def human_budget_spent(self) -> bool:
        """The human has controlled ``max_human_steps`` steps in this run and no longer comes."""
        return self.max_human_steps is not None and self.human_steps >= self.max_human_steps

    def _check_human_budget(self, env: VecEnv) -> None:
        # past the budget nobody takes over or answers; a takeover in progress ends (with several envs, a step of
        # each env that was in human control may pass the budget: at most n_envs - 1 steps)
        if self.human_budget_spent and self.corrections_enabled and any(env.get_attr("enabled")):
            env.env_method("set_enabled", False)

    def _before_env_step(self, env: VecEnv, observations: np.ndarray) -> None:
        """
        The robot's decision before each collected step, after its actions are chosen: a subclass may ask for the
        human here (``env.env_method("request_help", ...)`` on the envs it wants help on). The base never asks.
        """

    def _truncate_long_episodes(
        self, env: VecEnv, new_obs: np.ndarray, dones: np.ndarray, infos: list[dict[str, Any]]
    ) -> dict[int, dict[str, Any]]:
        """
        End every episode that reached ``max_episode_steps`` with this step without ending, as gymnasium's TimeLimit
        would: ``dones`` True, ``info["TimeLimit.truncated"]`` True, the final observation in
        ``info["terminal_observation"]`` and the env reset, its first observation in ``new_obs`` (all in place).
        Without it an env with no time limit of its own would run one episode, never stored, for ever.

        :return: the reset infos of the envs reset here, by env index.
        """
        if self.max_episode_steps is None:
            return {}
        lengths = np.array([len(record["actions"]) + 1 for record in self._in_progress])  # this step included
        resets = {}
        for index in np.flatnonzero((lengths >= self.max_episode_steps) & ~np.asarray(dones, dtype=bool)):
            if isinstance(env, VecEnvWrapper):  # a reset through env_method would bypass the wrapper (VecNormalize...)
                limit = self.max_episode_steps
                raise ValueError(
                    f"env {index}'s episode reached max_episode_steps={limit} without ending, and {type(self).__name__} "
                    f"cannot reset one env of a {type(env).__name__} without bypassing the wrapper: wrap each env in "
                    f"gymnasium's TimeLimit(max_episode_steps={limit}) (make_vec_env(..., wrapper_class=...)) below the VecEnv"
                )
            observation, reset_info = env.env_method("reset", indices=[int(index)])[0]
            infos[index]["terminal_observation"] = np.array(new_obs[index])
            infos[index]["TimeLimit.truncated"] = True
            new_obs[index] = observation
            dones[index] = True
            resets[int(index)] = reset_info
        return resets

    def _finish_episode(self, index: int, info: dict[str, Any], source: int) -> None:
        if "is_success" not in info:
            raise ValueError(
                f"{type(self).__name__} needs info['is_success'] at the end of every episode (RECAP's value is "
                "steps-to-success); this env does not provide it"
            )
        check_bool("info['is_success']", info["is_success"])
        truncated = info.get("TimeLimit.truncated", False)
        check_bool("info['TimeLimit.truncated'] (from the env's truncated)", truncated)
        record = self._in_progress[index]
        self.episode_buffer.add(
            Episode(
                observations=np.asarray(record["observations"], dtype=np.float32),
                actions=np.asarray(record["actions"], dtype=np.float32),
                rewards=np.asarray(record["rewards"], dtype=np.float64),
                interventions=np.asarray(record["interventions"], dtype=bool),
                attention=np.asarray(record["attention"], dtype=bool),
                help_requested=np.asarray(record["help_requested"], dtype=bool),
                paused=np.asarray(record["paused"], dtype=bool),
                distances=np.asarray(record["distances"], dtype=np.float64),
                lapses=np.asarray(record["lapses"], dtype=bool),
                success=bool(info["is_success"]),
                truncated=bool(truncated),
                source=source,
                iteration=self.iteration,
                initial_distance=float(record["initial_distance"]),
                final_observation=info.get("terminal_observation"),
                help_reasons=np.array(record["help_reasons"], dtype=np.str_),
            )
        )
        self._in_progress[index] = self._new_episode_record()

    def _log_collection(self) -> None:
        buffer = self.episode_buffer
        recent = buffer.iterations == self.iteration
        rollout = recent & (buffer.sources == SOURCE_ROLLOUT)
        episode_of_step = buffer.episode_index()
        effort = human_effort(buffer, rollout)
        self.logger.record("recap/interventions_per_episode", effort["interventions_per_episode"])
        self.logger.record("recap/human_steps", effort["expert_steps"])
        for key, value in effort.items():
            self.logger.record(f"human/{key}", value)
        robot_steps = ~buffer.interventions & ~buffer.paused & rollout[episode_of_step]
        request_rate = float(np.sum(buffer.help_requested & robot_steps)) / max(int(robot_steps.sum()), 1)
        self.logger.record("human/request_rate", request_rate)
        self.logger.record("recap/human_steps_total", int(buffer.interventions.sum()))
        self.logger.record("recap/iteration", self.iteration)
        record_fleet_faults(self.logger, self.env)

    def _import_demonstrations(self) -> None:
        """
        Add the episodes of ``demonstrations`` (a Minari dataset or a saved episode file) to the buffer, checked
        against this model's spaces and env. They are not this run's env steps, nor its human's: neither counter moves.
        """
        specs = self.env.get_attr("spec", indices=[0]) if self.env is not None else [None]
        env_id = getattr(specs[0], "id", None)
        imported = episodes_from(self.demonstrations, self.observation_space, self.action_space, env_id=env_id)
        for index in range(imported.n_episodes):
            self.episode_buffer.add(imported.episode(index))
        self.demonstrations_imported = True

    def _collect_demonstrations(self, callback: BaseCallback, n_steps: int) -> bool:
        if self.corrections_enabled:
            self.env.env_method("set_enabled", False)
        try:
            return self.collect_rollouts(self.env, callback, n_steps, demonstration=True)
        finally:
            if self.corrections_enabled:
                self.env.env_method("set_enabled", True)


def dead_worker_error(env: VecEnv, error: Exception, buffer: EpisodeBuffer | None) -> RuntimeError | None:
    """
    The error to raise for a pipe ``error`` from a SubprocVecEnv: which envs' workers have exited, or that any of
    them may be the one; None when ``env`` has no worker processes (the error is the env's own).
    """
    processes = getattr(env.unwrapped, "processes", None)
    if not processes:
        return None
    sentinels = {process.sentinel: index for index, process in enumerate(processes)}
    # a killed worker's pipe closes a moment before its process is seen to end: give it that moment
    dead = sorted(sentinels[sentinel] for sentinel in multiprocessing.connection.wait(list(sentinels), timeout=1.0))
    if dead:
        ends = []
        for index in dead:
            code = processes[index].exitcode
            how = "ended" if code is None else f"killed by signal {-code}" if code < 0 else f"exited with code {code}"
            ends.append(f"env {index} ({how})")
        which = f"The SubprocVecEnv worker of {ends[0]} has died" if len(ends) == 1 else f"SubprocVecEnv workers died: {ends}"
    else:
        which = f"A SubprocVecEnv worker stopped answering (none has exited yet: any of envs 0-{len(processes) - 1})"
    n_episodes = 0 if buffer is None else buffer.n_episodes
    return RuntimeError(
        f"{which} ({type(error).__name__}: {error}). The {n_episodes} finished episodes are kept in model.episode_buffer: "
        "save them with model.save_episode_buffer(path); the episodes still running are lost. To go on, give the model "
        "a new env with model.set_env(env) and call model.learn(..., reset_num_timesteps=False)."
    )
