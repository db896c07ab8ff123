"""SB3 callbacks that measure any algorithm the same way: the human's effort, and success on a learning curve."""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize, sync_envs_normalization

from sb3_recap.common.evaluation import episode_outcomes
from sb3_recap.common.utils import episode_success


class HumanEffortCallback(BaseCallback):
    """
    Counts what the human spends, from the ``InterventionWrapper``'s ``info``, for any algorithm, with RECAP's
    accounting: a demonstration step (the collection's local ``demonstration`` is True) is an expert step and an
    attended step; otherwise ``info["intervention"]`` marks an expert step and ``info["attention"]`` an attended one.
    Interventions are expert-control segments of the robot's episodes.

    Also records, per robot episode, the first step a help request paused the robot and the first step a passive
    human would have taken over (``info["passive_would_take_over"]``), for the timing comparison of the study; and
    the first step a dry-run request was noted (``info["dry_run_request"]``, :meth:`InterventionWrapper.note_request`),
    in ``dry_run_timing`` with the same layout.

    :param log: record the figures under ``human/...`` in the algorithm's logger at every rollout end.
    """

    def __init__(self, log: bool = True, verbose: int = 0):
        super().__init__(verbose)
        self.log = log
        self.env_steps = self.expert_steps = self.attention_steps = self.paused_steps = self.robot_steps = 0
        self.demonstration_steps = self.interventions = self.requests = 0
        self.robot_episodes = self.demonstration_episodes = self.robot_successes = 0
        #: per robot episode: (length, first request step or -1, first passive takeover step or -1, success)
        self.takeover_timing: list[tuple[int, int, int, bool]] = []
        #: per robot episode: (length, first dry-run request step or -1, first passive takeover step or -1, success)
        self.dry_run_timing: list[tuple[int, int, int, bool]] = []

    def _init_callback(self) -> None:
        if getattr(self, "_position", np.zeros(0)).shape != (self.training_env.num_envs,):
            self._reset_episode_state()

    def _on_training_start(self) -> None:
        # Per-env episode state carries over a learn(reset_num_timesteps=False), as the envs do; counts always do.
        if self.locals.get("reset_num_timesteps", True):
            self._reset_episode_state()

    def _reset_episode_state(self) -> None:
        n_envs = self.training_env.num_envs
        self._expert_before = np.zeros(n_envs, dtype=bool)
        self._position = np.zeros(n_envs, dtype=np.int64)
        self._first_request = np.full(n_envs, -1, dtype=np.int64)
        self._first_passive = np.full(n_envs, -1, dtype=np.int64)
        self._first_dry_run = np.full(n_envs, -1, dtype=np.int64)

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        demonstration = bool(self.locals.get("demonstration", False))
        self.env_steps += len(infos)
        for index, info in enumerate(infos):
            expert = demonstration or bool(info.get("intervention", False))
            self.expert_steps += expert
            self.attention_steps += demonstration or bool(info.get("attention", False))
            if demonstration:
                self.demonstration_steps += 1
            else:
                self.robot_steps += 1
                self.paused_steps += bool(info.get("paused", False))
                self.interventions += expert and not self._expert_before[index]
                if info.get("help_requested", False):
                    self.requests += 1
                    if self._first_request[index] < 0:
                        self._first_request[index] = self._position[index]
                if info.get("dry_run_request", False) and self._first_dry_run[index] < 0:
                    self._first_dry_run[index] = self._position[index]
                if info.get("passive_would_take_over", False) and self._first_passive[index] < 0:
                    self._first_passive[index] = self._position[index] + 1  # the human acts from the next step
            self._expert_before[index] = expert
            self._position[index] += 1
            if dones[index]:
                success = episode_success(info)
                if demonstration:
                    self.demonstration_episodes += 1
                else:
                    self.robot_episodes += 1
                    self.robot_successes += success
                    timing = (int(self._position[index]), int(self._first_request[index]), int(self._first_passive[index]))
                    self.takeover_timing.append((*timing, success))
                    self.dry_run_timing.append((timing[0], int(self._first_dry_run[index]), timing[2], success))
                self._expert_before[index] = False
                self._position[index], self._first_request[index], self._first_passive[index] = 0, -1, -1
                self._first_dry_run[index] = -1
        return True

    def summary(self) -> dict[str, float]:
        """The figures so far; per-episode ones are over the robot's episodes (demonstrations excluded)."""
        episodes = max(self.robot_episodes, 1)
        robot_expert_steps = self.expert_steps - self.demonstration_steps
        return {
            "env_steps": self.env_steps,
            "human_steps": self.expert_steps,
            "human_attention_steps": self.attention_steps,
            "demonstration_steps": self.demonstration_steps,
            "interventions_per_episode": self.interventions / episodes,
            "expert_steps": robot_expert_steps,
            "expert_steps_per_episode": robot_expert_steps / episodes,
            "attention_steps": self.attention_steps - self.demonstration_steps,
            "attention_fraction": (self.attention_steps - self.demonstration_steps) / max(self.robot_steps, 1),
            "requests_per_episode": self.requests / episodes,
            "paused_steps": self.paused_steps,
            "robot_episodes": self.robot_episodes,
            "robot_success_rate": self.robot_successes / episodes,
        }

    def _on_rollout_end(self) -> None:
        if self.log:
            for key, value in self.summary().items():
                self.logger.record(f"human/{key}", value)


class LearningCurveCallback(HumanEffortCallback):
    """
    Success rate without a human every ``eval_freq`` env steps (summed over envs), on the same seeded episodes each
    time, next to the env steps and human steps spent so far: the study's learning curves. Observation
    statistics of a ``VecNormalize`` training env are copied (frozen) before each evaluation.

    :param eval_freq: env steps between evaluations.
    :param n_eval_episodes: episodes per evaluation.
    :param eval_seed: seeds the evaluation episodes.
    :param env_id: evaluation env (no interventions).
    :param env_kwargs: its keyword arguments.
    """

    def __init__(
        self,
        eval_freq: int = 2000,
        n_eval_episodes: int = 50,
        eval_seed: int = 10_000,
        env_id: str = "RecapReach-v0",
        env_kwargs: dict[str, Any] | None = None,
        log: bool = False,
        verbose: int = 0,
    ):
        super().__init__(log=log, verbose=verbose)
        if eval_freq < 1 or n_eval_episodes < 1:
            raise ValueError(f"eval_freq and n_eval_episodes must be >= 1, got {eval_freq} and {n_eval_episodes}")
        self.eval_freq = eval_freq
        self.n_eval_episodes = n_eval_episodes
        self.eval_seed = eval_seed
        self.env_id = env_id
        self.env_kwargs = env_kwargs or {}
        #: rows of (env steps, human steps, attention steps incl. demonstrations, success rate, training seconds)
        self.curve: list[tuple[int, int, int, float, float]] = []
        self.evaluation_seconds = 0.0

    def _init_callback(self) -> None:
        super()._init_callback()
        if not hasattr(self, "eval_env"):  # once: a later learn() call continues the same curve
            self.eval_env: Any = DummyVecEnv([lambda: gym.make(self.env_id, **self.env_kwargs)])
            if self.model.get_vec_normalize_env() is not None:
                self.eval_env = VecNormalize(self.eval_env, training=False, norm_reward=False)
            self._start = time.perf_counter()
        self._next_evaluation = (self.env_steps // self.eval_freq + 1) * self.eval_freq

    def evaluate(self, n_episodes: int | None = None) -> float:
        """Success rate now, on the seeded evaluation episodes; appended to :attr:`curve`."""
        started = time.perf_counter()
        if isinstance(self.eval_env, VecNormalize):
            sync_envs_normalization(self.training_env, self.eval_env)
        self.eval_env.seed(self.eval_seed)
        #: success flags and lengths of the last evaluation's episodes
        self.last_outcomes = episode_outcomes(self.model, self.eval_env, n_episodes or self.n_eval_episodes)
        rate = float(np.mean(self.last_outcomes[0]))
        self.evaluation_seconds += time.perf_counter() - started
        self.curve.append((self.env_steps, self.expert_steps, self.attention_steps, rate, self.training_seconds))
        if self.verbose >= 1:
            print(f"{self.env_steps} env steps, {self.expert_steps} human steps: success rate {rate:.2f}")
        return rate

    @property
    def training_seconds(self) -> float:
        """Wall-clock since training started, evaluations excluded."""
        return time.perf_counter() - self._start - self.evaluation_seconds

    def _on_step(self) -> bool:
        super()._on_step()
        if self.env_steps >= self._next_evaluation:
            self._next_evaluation += self.eval_freq
            self.evaluate()
        return True
