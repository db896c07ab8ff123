"""
HG-DAgger (Kelly et al. 2019, https://arxiv.org/abs/1810.02890), the imitation peer of RECAP on the same loop.

A human watches the robot and takes over when it goes wrong; the policy is fitted by likelihood on the
human-controlled steps only (demonstrations and corrections), all data so far, and the robot acts from it. It is
RECAP with its value and its labels taken away: the same collection, human, budget, policy class and policy fit
(:class:`~sb3_recap.common.episodic.EpisodicAlgorithm`), so that any gain RECAP shows over it comes from learning
from the robot's own steps.
"""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.episodic import EpisodicAlgorithm
from sb3_recap.common.policies import DISCARDED, POSITIVE, FlowMatchingPolicy, GaussianActorPolicy, IndicatorConditionedPolicy

SelfHGDAgger = TypeVar("SelfHGDAgger", bound="HGDAgger")


def human_labels(buffer: EpisodeBuffer) -> np.ndarray:
    """HG-DAgger's labels: the human's steps positive, every robot step (and pause) discarded."""
    labels = np.full(buffer.n_steps, DISCARDED, dtype=np.int8)
    labels[buffer.interventions & ~buffer.paused] = POSITIVE
    return labels


class HGDAgger(EpisodicAlgorithm):
    """
    HG-DAgger (Kelly et al. 2019, https://arxiv.org/abs/1810.02890): human-gated corrections, the policy fitted on
    the human's steps only.

    It takes RECAP's collection, human and policy-fit arguments (those of
    :class:`~sb3_recap.common.episodic.EpisodicAlgorithm`); it has no value function and no labelling, so RECAP's
    value, labelling and request arguments do not exist here. The defaults of its fit
    (``learning_rate``, ``policy_epochs``, ``policy_reset``, ``pretrain_gradient_steps``, ``batch_size``, ``n_steps``)
    come from a search of the same size as RECAP's (benchmarks/results/search_hg_dagger.md); ``policy_ema_decay`` is
    0.995, the moving average of the weights over each fit: chosen on tuning seeds and confirmed on the study's seeds
    against the last iterate, where RECAP's was not (benchmarks/results/policy_ema_tuning.md). The human is passive (it
    watches every step and takes over by its own judgement, the "human-gated" of the name) or absent (``"none"``:
    behaviour cloning of the demonstrations, refitted every iteration).

    :param policy: ``"MlpPolicy"`` or ``"FlowMlpPolicy"`` (the indicator is always "positive" here).
    :param env: env id, gymnasium env or VecEnv (Box observations and actions).
    :param learning_rate: policy learning rate (or schedule).
    :param n_steps: env steps collected per iteration, summed over envs.
    :param batch_size: minibatch size of the policy fit.
    :param policy_epochs: passes over the human's steps per iteration instead of a fixed step count.
    :param pretrain_gradient_steps: minibatch steps of the fit on the demonstrations before the first iteration.
    :param intervention: ``"passive"`` (the human watches and corrects) or ``"none"``.
    :param expert: the (scripted) human: anything with SB3's ``predict``, or an import string.
    :param expert_kwargs: keyword arguments for an expert given as an import string.
    :param n_demo_episodes: demonstrations collected before the first iteration.
    :param max_human_steps: the human's budget for the run, in steps it controls (demonstrations included); past
        it the human no longer comes and the robot learns from its own steps alone. None: no limit.
    :param demonstrations: episodes to learn from beside (or, with ``expert=None``, instead of) the expert's: a
        Minari dataset id or ``MinariDataset``, or a saved episode file (``.npz``). Checked against this env's spaces
        and id, added to the buffer before the first fit, and counted neither as env steps nor as human steps
        (:mod:`sb3_recap.datasets`).
    :param n_iterations: iterations after which ``learn`` stops though budget is left; 0: behaviour cloning of the
        demonstrations alone; None: until the budget is spent.
    :param max_episode_steps: the env's time limit (None: from the env).
    :param fit_kwargs: the policy fit, as :class:`~sb3_recap.common.episodic.EpisodicAlgorithm`'s
        (``policy_gradient_steps``, ``final_policy_epochs``, ``policy_reset``, ``relabel_steps``, ``policy_ema_decay``;
        defaults: ``argument_groups``). ``policy_ema_decay`` 0.995 is measured; RECAP's is 0.99.
    :param acting_kwargs: action chunks, as :class:`~sb3_recap.common.episodic.EpisodicAlgorithm`'s
        (``action_chunk``, ``chunk_execution``, ``temporal_ensemble_decay``).
    :param intervention_kwargs: keyword arguments of the ``InterventionWrapper`` put around an env it makes.
    :param stats_window_size: episodes averaged in the rollout logs.
    :param tensorboard_log: tensorboard log folder.
    :param policy_kwargs: policy keyword arguments.
    :param verbose: 0, 1 (info) or 2 (debug).
    :param seed: random seed.
    :param device: torch device.
    :param _init_setup_model: build the networks at construction.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": GaussianActorPolicy,
        "FlowMlpPolicy": FlowMatchingPolicy,
    }

    argument_groups: ClassVar[dict[str, dict[str, Any]]] = {
        "fit_kwargs": {**EpisodicAlgorithm.argument_groups["fit_kwargs"], "policy_ema_decay": 0.995},
        "acting_kwargs": EpisodicAlgorithm.argument_groups["acting_kwargs"],
    }

    def __init__(
        self,
        policy: str | type[IndicatorConditionedPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 3e-4,
        n_steps: int = 1000,
        batch_size: int = 256,
        policy_epochs: float | None = 40.0,
        pretrain_gradient_steps: int = 500,
        intervention: str = "passive",
        expert: Any = None,
        expert_kwargs: dict[str, Any] | None = None,
        n_demo_episodes: int = 20,
        max_human_steps: int | None = None,
        demonstrations: Any = None,
        n_iterations: int | None = None,
        max_episode_steps: int | None = None,
        fit_kwargs: dict[str, Any] | None = None,
        acting_kwargs: dict[str, Any] | None = None,
        intervention_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if intervention not in ("passive", "none"):
            raise ValueError(
                f"HGDAgger's human is 'passive' (it watches and takes over) or 'none', got intervention={intervention!r}; "
                "requests need a value function, which HG-DAgger does not have"
            )
        if expert is None and _init_setup_model:  # load() builds the model first and sets the expert after
            raise ValueError("HGDAgger imitates a human: pass expert=... (an object with SB3's predict, or an import string)")
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            policy_epochs=policy_epochs,
            pretrain_gradient_steps=pretrain_gradient_steps,
            max_episode_steps=max_episode_steps,
            intervention=intervention,
            expert=expert,
            expert_kwargs=expert_kwargs,
            n_demo_episodes=n_demo_episodes,
            max_human_steps=max_human_steps,
            demonstrations=demonstrations,
            n_iterations=n_iterations,
            intervention_kwargs=intervention_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            fit_kwargs=fit_kwargs,
            acting_kwargs=acting_kwargs,
        )
        if _init_setup_model:
            self._setup_model()

    def train(self, policy_gradient_steps: int | None = None) -> dict[str, float]:
        """Fit the policy on the human's steps of the :meth:`relabelled_episodes`. Returns the logged figures."""
        buffer = self.episode_buffer
        if buffer is None or buffer.n_steps == 0:
            raise RuntimeError("HGDAgger.train() needs collected episodes; the episode buffer is empty")
        relabelled, buffer = self._relabel_set()
        labels = human_labels(buffer)
        self._reset_policy_for_fit()
        policy_loss = self.fit_policy(labels, buffer, gradient_steps=policy_gradient_steps)
        self.last_labels, self.last_values, self.last_relabelled = labels, None, relabelled
        figures = {
            "train/policy_loss": policy_loss,
            "train/n_updates": self._n_updates,
            "hg_dagger/human_steps_fitted": int(np.sum(labels == POSITIVE)),
            "recap/buffer_episodes": self.episode_buffer.n_episodes,
            "recap/buffer_steps": self.episode_buffer.n_steps,
        }
        for key, value in figures.items():
            self.logger.record(key, value)
        return figures

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: th.device | str = "auto") -> None:
        """SB3's, for zips saved before version 0.2 too: HG-DAgger was then built on RECAP and saved an unused critic."""
        if isinstance(load_path_or_dict, dict):
            load_path_or_dict = {k: v for k, v in load_path_or_dict.items() if k not in ("critics", "critics.optimizer")}
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)

    def learn(
        self: SelfHGDAgger,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "HGDAgger",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfHGDAgger:
        """HG-DAgger iterations until ``total_timesteps`` env steps: :meth:`EpisodicAlgorithm.learn`."""
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

    def _describe_setup(self) -> str:
        human = "passive human corrections" if self.intervention == "passive" else "no corrections"
        return f"HG-DAgger: expert {type(self.expert).__name__}, {self.n_demo_episodes} demonstrations, {human}"
