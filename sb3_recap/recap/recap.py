"""RECAP: collect episodes -> fit the value ensemble -> label every step -> fit the advantage-conditioned policy."""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.vec_env import VecEnv

from sb3_recap.common import calibration
from sb3_recap.common.buffers import SOURCE_DEMONSTRATION, EpisodeBuffer
from sb3_recap.common.episodic import EpisodicAlgorithm
from sb3_recap.common.policies import FlowMatchingPolicy, GaussianActorPolicy, IndicatorConditionedPolicy
from sb3_recap.common.utils import check_choice, check_fraction, check_guidance, check_number
from sb3_recap.recap import critics, metrics, requests
from sb3_recap.recap import labeling as labeling_module
from sb3_recap.recap.critics import ValueEnsemble

SelfRECAP = TypeVar("SelfRECAP", bound="RECAP")

# what makes the robot ask: the ensemble's disagreement (novelty), the value's failure probability (risk), either of
# the two, or the value's own account of the robot's last steps (progress: it has stopped getting closer)
REQUEST_SIGNALS = tuple(requests.SIGNALS)  # "novelty", "risk", "either", "progress"


class RECAP(EpisodicAlgorithm):
    """
    RECAP (RL with Experience and Corrections via Advantage-conditioned Policies), after pi*0.6
    (Physical Intelligence 2025, https://arxiv.org/abs/2511.14759), with failure point detection and active
    intervention requests (Sarrocco 2026, "Improving RECAP"); ``request_on="either"`` asks as ThriftyDAgger does
    (Hoque et al. 2021, https://arxiv.org/abs/2109.08273). Episode collection, the human, the learn loop, files and
    the policy fit are :class:`~sb3_recap.common.episodic.EpisodicAlgorithm`'s.

    The defaults of the policy fit and the labelling (``learning_rate``, ``policy_epochs``, ``policy_reset``,
    ``pretrain_gradient_steps``, ``advantage_n_steps``, ``positive_fraction``, ``indicator_dropout``) come from an
    rl_zoo3 ``-optimize`` search on RecapReach-v0 (tuning seeds 1000/1001; benchmarks/results/search_recap.md).
    ``policy_ema_decay`` (0.99) and the deployed ``guidance`` (1.5, with ``collection_guidance`` 1: the robot collects
    with plain conditioning) were chosen on seeds 1000-1003 and 0-9 and confirmed on seeds 100-105
    (benchmarks/results/deployment_guidance.md). ``final_policy_epochs`` (80: the last fit, the policy ``learn``
    returns, passes 4x as often over the labelled steps) came from offline refits on seeds 0-9 and was confirmed on
    seeds 200-204 (the same file).

    Each iteration collects ``n_steps`` env steps with the policy conditioned on "positive" (a human expert may take
    over, see ``intervention``), fits an ensemble of distributional value functions of the normalised step-count
    return on all episodes so far, binarises the advantages so that ``positive_fraction`` of the steps not forced
    positive are positive (human corrections always are), and fits the policy by likelihood on all labelled steps
    with the indicator dropped ``indicator_dropout`` of the time.

    RECAP's reward is its own: -1 a step, 0 at success, ``-failure_cost`` at failure (including the time limit),
    rebuilt from ``info["is_success"]``; the env's reward is stored but not used.

    :param policy: ``"MlpPolicy"`` or a policy class.
    :param env: env id, gymnasium env or VecEnv (Box observations and actions).
    :param learning_rate: policy learning rate (or schedule).
    :param n_steps: env steps collected per iteration, summed over envs.
    :param batch_size: minibatch size of both fits.
    :param policy_epochs: passes over the labelled steps per iteration instead of a fixed step count, so the fit grows
        with the data: ``ceil(policy_epochs * labelled steps / batch_size)`` minibatches; None: fixed count.
    :param pretrain_gradient_steps: minibatch steps of each fit on the demonstrations before the first iteration.
    :param positive_fraction: share of the robot's labelled steps marked positive, in (0, 1).
    :param labeling: ``"trajectory"`` (original RECAP) or ``"failure_point"`` (failure point detection: in a failed
        episode the steps before K, the argmax of the value, are discarded and the steps from K on are negative).
    :param intervention: ``"none"``, ``"passive"`` (a human watching every step takes over by its own judgement) or
        ``"requests"`` (active intervention requests: the robot pauses and asks when the value ensemble disagrees);
        needs an expert: with ``expert=None`` RECAP runs autonomously (``"requests"`` then is an error).
    :param expert: the (scripted) human: anything with SB3's ``predict``, an import string ``"package.module:Class"``,
        or None (autonomous RECAP: no demonstrations, no corrections).
    :param expert_kwargs: keyword arguments for an expert given as an import string.
    :param n_demo_episodes: demonstrations collected with the expert before the first iteration; the policy is
        pre-trained on them, all positive (the SFT stage).
    :param max_human_steps: the human's budget for the run, in steps it controls (demonstrations included); past it the
        human no longer comes and the robot learns from its own steps alone. None: no limit.
    :param demonstrations: episodes to learn from beside (or, with ``expert=None``, instead of) the expert's: a Minari
        dataset id or ``MinariDataset``, or a saved episode file (``.npz``). Checked against this env's spaces and id,
        added to the buffer before the first fit, and counted neither as env steps nor as human steps
        (:mod:`sb3_recap.datasets`).
    :param n_iterations: RECAP iterations after which ``learn`` stops though budget is left (counted as ``iteration``
        is, over the model's life); 0: the demonstrations and pre-training alone (behaviour cloning); None: until the
        budget is spent.
    :param max_episode_steps: normaliser of returns; None takes the env's time limit.
    :param critic_kwargs: the value ensemble: ``critic_learning_rate``, ``critic_gradient_steps``, ``n_critics``,
        ``n_bins``, ``critic_net_arch``, ``critic_bootstrap``, ``critic_prior_scale``, ``value_training_data``
        (:func:`~sb3_recap.recap.critics.check_critic_settings` says what each does; defaults: ``argument_groups``).
    :param labeling_kwargs: how the value's advantages become labels: ``min_advantage``, ``advantage_n_steps``,
        ``failure_cost``, ``success_labels``, ``failure_point_smoothing``, ``failure_margin``, ``margin_steps``,
        ``margin_decay``, ``demonstration_labels``, ``correction_labels``
        (:func:`~sb3_recap.recap.labeling.check_labeling_settings`).
    :param request_kwargs: when the robot asks, with ``intervention="requests"`` or ``dry_run_requests``:
        ``request_on``, ``dry_run_requests``, ``threshold``, ``risk_threshold``, ``progress_window``,
        ``progress_threshold``, ``threshold_calibration``, ``target_request_rate``, ``target_false_negative_rate``,
        ``failure_horizon`` (:func:`~sb3_recap.recap.requests.check_request_settings`).
    :param fit_kwargs: the policy fit: :class:`~sb3_recap.common.episodic.EpisodicAlgorithm`'s keys
        (``policy_gradient_steps``, ``final_policy_epochs``, ``policy_reset``, ``relabel_steps``, ``policy_ema_decay``;
        ``policy_reset`` refits on all labelled steps, the demonstrations included, and the value ensemble is fitted
        on every episode whatever ``relabel_steps`` is), and:

        - ``indicator_dropout``: probability of training a step unconditionally, in [0, 1).
        - ``human_weight``: policy-loss weight of the human's steps (demonstrations and corrections) relative to the
          robot's own (1: the same).
    :param acting_kwargs: how the actor acts: the base's action chunks (``action_chunk``, whose label and advantage
        apply to the whole chunk, ``chunk_execution``, ``temporal_ensemble_decay``), and:

        - ``guidance``: classifier-free guidance weight beta >= 1 of ``predict``, the deployed policy (1: plain
          conditioning).
        - ``collection_guidance``: beta >= 1 the robot acts with while collecting in ``learn``; None: ``guidance``
          (what a model saved before this argument existed loads with).
        - ``collection_noise_scale``: the actor's sampling noise while collecting in ``learn``, times this (a
          temperature, >= 0: 1 samples as fitted, 0 collects with the deployed, deterministic actor). A policy
          fitted on a noisy human keeps its noise, and its own attempts fail more often than it does once deployed.
    :param intervention_kwargs: keyword arguments of the ``InterventionWrapper`` RECAP puts around an env it makes.
    :param stats_window_size: episodes averaged in the rollout logs.
    :param tensorboard_log: tensorboard log folder.
    :param policy_kwargs: policy keyword arguments (``net_arch``, ``activation_fn``, ...).
    :param verbose: 0, 1 (info) or 2 (debug).
    :param seed: random seed.
    :param device: torch device.
    :param _init_setup_model: build the networks at construction.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": GaussianActorPolicy,
        "FlowMlpPolicy": FlowMatchingPolicy,
    }
    policy: IndicatorConditionedPolicy
    saved_parts: ClassVar[tuple[str, ...]] = ("policy.pth", "critics.pth")  # the policy and the value ensemble
    added_since_first_save: ClassVar[dict[str, Any]] = {
        **EpisodicAlgorithm.added_since_first_save,
        "dry_run_requests": False,
        "critic_bootstrap": False,
        "critic_prior_scale": 0.0,
        "min_advantage": None,
        # used only with request_on="progress", which came with them: an older zip asks on novelty or risk
        "progress_window": 8,
        "progress_threshold": "auto",
    }

    argument_groups: ClassVar[dict[str, dict[str, Any]]] = {
        "critic_kwargs": critics.CRITIC_SETTINGS,
        "labeling_kwargs": labeling_module.LABELING_SETTINGS,
        "request_kwargs": requests.REQUEST_SETTINGS,
        "fit_kwargs": {
            **EpisodicAlgorithm.argument_groups["fit_kwargs"],
            "final_policy_epochs": 80.0,
            "policy_ema_decay": 0.99,
            "indicator_dropout": 0.2,
            "human_weight": 1.0,
        },
        "acting_kwargs": {
            "guidance": 1.5,
            "collection_guidance": 1.0,
            "collection_noise_scale": 1.0,
            **EpisodicAlgorithm.argument_groups["acting_kwargs"],
        },
    }

    def __init__(
        self,
        policy: str | type[IndicatorConditionedPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 7e-4,
        n_steps: int = 2000,
        batch_size: int = 256,
        policy_epochs: float | None = 20.0,
        pretrain_gradient_steps: int = 500,
        positive_fraction: float = 0.4,
        labeling: str = "trajectory",
        intervention: str = "passive",
        expert: Any = None,
        expert_kwargs: dict[str, Any] | None = None,
        n_demo_episodes: int = 20,
        max_human_steps: int | None = None,
        demonstrations: Any = None,
        n_iterations: int | None = None,
        max_episode_steps: int | None = None,
        critic_kwargs: dict[str, Any] | None = None,
        labeling_kwargs: dict[str, Any] | None = None,
        request_kwargs: dict[str, Any] | None = None,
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
        critic = critics.check_critic_settings(self._argument_group("critic_kwargs", critic_kwargs))
        labels = labeling_module.check_labeling_settings(self._argument_group("labeling_kwargs", labeling_kwargs))
        asking = requests.check_request_settings(self._argument_group("request_kwargs", request_kwargs))
        fit = self._argument_group("fit_kwargs", fit_kwargs)
        acting = self._argument_group("acting_kwargs", acting_kwargs)
        check_fraction("positive_fraction", positive_fraction)
        check_choice("labeling", labeling, labeling_module.LABELING_MODES)
        if intervention == "requests" and expert is None:
            raise ValueError("intervention='requests' needs an expert to answer the requests")
        request_on, dry_run = asking["request_on"], asking["dry_run_requests"]
        if request_on in ("novelty", "either") and (intervention == "requests" or dry_run) and critic["n_critics"] < 2:
            raise ValueError(
                f"request_on={request_on!r} asks when the value ensemble's members disagree, which needs n_critics >= 2, "
                f"got n_critics={critic['n_critics']}; use more members, or request_on='risk' or 'progress'"
            )
        if dry_run and (intervention != "passive" or expert is None):
            raise ValueError(
                "dry_run_requests=True needs intervention='passive' and an expert (a watching human to time the requests "
                f"against), got intervention={intervention!r} and expert={expert!r}"
            )
        check_number("human_weight", fit["human_weight"], low=0, low_open=True)
        check_fraction("indicator_dropout", fit["indicator_dropout"], low_open=False)
        check_guidance(acting["guidance"])
        if acting["collection_guidance"] is not None:
            check_guidance(acting["collection_guidance"], "collection_guidance")
        check_number("collection_noise_scale", acting["collection_noise_scale"], low=0)
        # set before the base class builds anything: its policy is made with guidance
        self.indicator_dropout = fit["indicator_dropout"]
        self.human_weight = float(fit["human_weight"])
        self.guidance = float(acting["guidance"])
        collection_guidance = acting["collection_guidance"]
        self.collection_guidance = None if collection_guidance is None else float(collection_guidance)
        self.collection_noise_scale = float(acting["collection_noise_scale"])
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
            fit_kwargs=fit,
            acting_kwargs=acting,
        )
        for settings in (critic, labels, asking):  # each key is the attribute of its name, as a zip holds it
            for key, value in settings.items():
                setattr(self, key, value)
        self.positive_fraction = positive_fraction
        self.labeling = labeling
        # the predicted steps-to-success of each env's last progress_window + 1 robot steps (NaN: none yet)
        self._progress_history: np.ndarray | None = None
        # the theta in force: fixed, or recalibrated every iteration with threshold="auto"
        for signal in requests.SIGNALS["either"] + requests.SIGNALS["progress"]:
            fixed = asking[signal.threshold_argument]
            signal.set_theta(self, float("inf") if fixed == "auto" else float(fixed))
        self.critics: ValueEnsemble | None = None
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.unlikely_human_share is not None and not hasattr(self.policy, "log_prob"):
            raise ValueError(
                f"unlikely_human_share needs a policy with a likelihood (MlpPolicy), got {type(self.policy).__name__}"
            )
        self.critics = self.new_value_ensemble()

    def new_value_ensemble(self, observation_dim: int | None = None) -> ValueEnsemble:
        """
        A fresh, unfitted value ensemble with this model's critic settings, on its device.

        :param observation_dim: its input size; None: the flat observation's (another, e.g. with a time feature).
        """
        return ValueEnsemble(
            int(np.prod(self.observation_space.shape)) if observation_dim is None else observation_dim,
            n_critics=self.n_critics,
            n_bins=self.n_bins,
            net_arch=self.critic_net_arch,
            learning_rate=self.critic_learning_rate,
            bootstrap=self.critic_bootstrap,
            prior_scale=self.critic_prior_scale,
        ).to(self.device)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "critics", "_progress_history"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer", "critics", "critics.optimizer"], []

    def values(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value ensemble ``(mean, variance, per_member)`` of observations (normalised returns in [-1, 0])."""
        assert self.critics is not None
        return self.critics.values(observation)

    # -- asking for help ------------------------------------------------------------------------------------------

    def _before_env_step(self, env: VecEnv, observations: np.ndarray) -> None:
        """With requests (or their dry run): the signals of the same observations, all members in one batched forward."""
        if self._scores_requests() and self.corrections_enabled:
            requests.ask_for_help(self, env, *self.critics.request_scores_numpy(observations))

    def _scores_requests(self) -> bool:
        """Whether the request signals are computed and their thetas calibrated: requests, or their dry run."""
        return self.intervention == "requests" or self.dry_run_requests

    def steps_lost(self, value: np.ndarray) -> np.ndarray:
        """
        Record each env's predicted steps-to-success ``-V(s) * max_episode_steps`` (the value of this step's
        observation) and return the steps lost over the last ``progress_window`` robot steps:
        ``window - (T(s_{t-window}) - T(s_t))``, NaN until an env has a full window. An env's count restarts at a new
        episode and while the human has it (paused or in control), so it measures the robot alone.

        :param value: the value ensemble's mean of each env's observation, shape (n_envs,).
        :return: shape (n_envs,).
        """
        n_envs, window = len(value), self.progress_window
        if self._progress_history is None or self._progress_history.shape[0] != n_envs:
            self._progress_history = np.full((n_envs, window + 1), np.nan)
        history = self._progress_history
        history[np.asarray(self._last_episode_starts, dtype=bool)] = np.nan
        history[:, :-1] = history[:, 1:]
        history[:, -1] = -np.asarray(value, dtype=np.float64) * self.max_episode_steps
        history[self._human_busy] = np.nan
        return metrics.steps_lost(history[:, 0], history[:, -1], window)

    # -- training -------------------------------------------------------------------------------------------------

    @property
    def failure_cost_value(self) -> float:
        """``failure_cost`` as a number: ``"auto"`` is the time limit."""
        if isinstance(self.failure_cost, str):
            if self.max_episode_steps is None:
                raise ValueError("failure_cost='auto' is the episode time limit, and it is not known yet: set an env")
            return float(self.max_episode_steps)
        return self.failure_cost

    def value_targets(self, buffer: EpisodeBuffer | None = None) -> np.ndarray:
        """Normalised Monte Carlo step-count return of every step of ``buffer`` (default: the episode buffer)."""
        buffer = self.episode_buffer if buffer is None else buffer
        return labeling_module.step_count_targets(
            buffer.episode_starts, buffer.episode_lengths, buffer.successes, self.failure_cost_value, self.max_episode_steps
        )

    def forced_positive_steps(self, buffer: EpisodeBuffer | None = None) -> np.ndarray:
        """
        Steps labelled positive whatever their advantage: the human's, demonstrations and corrections each unless
        ``demonstration_labels`` / ``correction_labels`` say ``"advantage"``.
        """
        buffer = self.episode_buffer if buffer is None else buffer
        demonstration = buffer.sources[buffer.episode_index()] == SOURCE_DEMONSTRATION
        forced = buffer.interventions.copy()
        if self.demonstration_labels == "advantage":
            forced &= ~demonstration
        if self.correction_labels == "advantage":
            forced &= demonstration
        return forced

    def compute_labels(
        self, values: np.ndarray, targets: np.ndarray, buffer: EpisodeBuffer | None = None
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """
        Advantages, labels and the threshold epsilon of every step of ``buffer``, from the critics' mean values.

        :param values: the critics' mean value of each step.
        :param targets: each step's value target (:meth:`value_targets`).
        :param buffer: the episodes labelled; default: the whole episode buffer.
        """
        buffer = self.episode_buffer if buffer is None else buffer
        if self.advantage_n_steps is None:
            advantages = labeling_module.monte_carlo_advantages(targets, values)
        else:
            advantages = np.concatenate(
                [
                    labeling_module.n_step_advantages(
                        labeling_module.step_count_rewards(int(length), bool(success), self.failure_cost_value),
                        values[start : start + length],
                        self.advantage_n_steps,
                        self.max_episode_steps,
                    )
                    for start, length, success in zip(
                        buffer.episode_starts, buffer.episode_lengths, buffer.successes, strict=True
                    )
                ]
            )
        forced_positive = self.forced_positive_steps(buffer)
        eligible = ~forced_positive & ~buffer.paused
        indicator, threshold = labeling_module.binarize_advantages(
            advantages, self.positive_fraction, eligible=eligible, min_advantage=self.min_advantage
        )
        labels = labeling_module.label_steps(
            indicator,
            forced_positive,
            buffer.episode_starts,
            buffer.episode_lengths,
            buffer.successes,
            values,
            labeling=self.labeling,
            success_labels=self.success_labels,
            failure_point_smoothing=self.failure_point_smoothing,
        )
        labels[buffer.paused] = labeling_module.DISCARDED  # nobody chose the hold action while waiting for the human
        return advantages, labels, threshold

    def loss_weights(
        self, labels: np.ndarray, values: np.ndarray, buffer: EpisodeBuffer | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """
        Per-step policy-loss weights, and the labels they go with: ones, ``human_weight`` on the human's steps;
        with failure point detection and ``failure_margin="soft"``, failed episodes' negatives are weighted by how fast
        the value fell and the ``margin_steps`` before K rejoin as decaying negatives.
        """
        buffer = self.episode_buffer if buffer is None else buffer
        human = np.where(buffer.interventions, self.human_weight, 1.0)
        if self.labeling != "failure_point" or self.failure_margin == "hard":
            return human, labels
        k = labeling_module.failure_points(values, buffer.episode_starts, buffer.episode_lengths, self.failure_point_smoothing)
        weights, in_margin = labeling_module.soft_negative_weights(
            values,
            buffer.episode_starts,
            buffer.episode_lengths,
            buffer.successes,
            k,
            margin_steps=self.margin_steps,
            margin_decay=self.margin_decay,
        )
        labels = labels.copy()
        forced = self.forced_positive_steps(buffer)
        labels[in_margin & ~forced] = labeling_module.NEGATIVE
        weights[forced] = 1.0
        return weights * human, labels

    def train(self, policy_gradient_steps: int | None = None, critic_gradient_steps: int | None = None) -> dict[str, float]:
        """
        The RECAP box: fit the value ensemble on all episodes, take the :meth:`relabelled_episodes` (every step unless
        the buffer outgrew ``relabel_steps``), recalibrate the request thresholds, label the steps (before the first
        iteration: the supervised stage, every demonstration step positive) and fit the policy on them. Returns the
        logged figures; the ``labels/`` and ``human/`` AUROC figures are of the relabelled episodes.
        """
        if self.episode_buffer is None or self.episode_buffer.n_steps == 0:
            raise RuntimeError("RECAP.train() needs collected episodes; the episode buffer is empty")
        value_loss = self._fit_critics(critic_gradient_steps)
        self._progress_history = None  # the refitted value's steps are not the old one's
        relabelled, buffer = self._relabel_set()
        values, uncertainties, _, risks = self.critics.values_and_risk(buffer.observations)
        risks = risks if self._scores_requests() else None
        self._calibrate_request_rate(buffer, uncertainties, risks, values)
        _, labels, threshold = self.compute_labels(values, self.value_targets(buffer), buffer)
        if self.iteration == 0:
            labels = np.full_like(labels, labeling_module.POSITIVE)
        elif self.unlikely_human_share is not None:  # a lapse the value cannot see: an action unusual where it stands
            unlikely = labeling_module.least_likely(self.human_action_log_likelihood(buffer), self.unlikely_human_share)
            labels = np.where(unlikely, labeling_module.NEGATIVE, labels).astype(labels.dtype)
        weights, labels = self.loss_weights(labels, values, buffer)
        self._reset_policy_for_fit()
        policy_loss = self.fit_policy(labels, buffer, weights, policy_gradient_steps)
        self.last_labels, self.last_values, self.last_relabelled = labels, values, relabelled
        losses = {"train/value_loss": value_loss, "train/policy_loss": policy_loss, "recap/advantage_threshold": threshold}
        return self._log_training(buffer, labels, values, uncertainties, risks, losses)

    def _fit_critics(self, gradient_steps: int | None = None) -> float:
        """Fit the value ensemble on every stored episode (or the successful ones); returns the mean loss."""
        buffer = self.episode_buffer
        if self._calibrating() and self.threshold_calibration == "false_negative_rate" and self.iteration > 0:
            # held out: the newest episodes, scored by the critics before they are refitted on them
            self._calibrate_false_negative_rate()
        targets, fit_on = self.value_targets(), self.value_training_steps()
        episodes = buffer.episode_index() if self.critic_bootstrap else None
        # fitting on everything takes the buffer's arrays as they are: a masked copy would double the peak memory
        if not fit_on.all():
            observations, targets = buffer.observations[fit_on], targets[fit_on]
            episodes = None if episodes is None else episodes[fit_on]
        else:
            observations = buffer.observations
        steps = self.critic_gradient_steps if gradient_steps is None else gradient_steps
        return self.critics.fit(observations, targets, steps, self.batch_size, self._rng, episodes=episodes)

    def _calibrating(self) -> bool:
        return self._scores_requests() and "auto" in (self.threshold, self.risk_threshold, self.progress_threshold)

    def _calibrate_request_rate(
        self, buffer: EpisodeBuffer, uncertainties: np.ndarray, risks: np.ndarray | None, values: np.ndarray
    ) -> None:
        """Set each ``"auto"`` theta of ``request_on`` to ask on ``target_request_rate`` of the newest robot steps."""
        if not (self._calibrating() and (self.threshold_calibration == "request_rate" or self.iteration == 0)):
            return
        recent = self._recent_robot_steps(buffer)
        # "either" asks on two signals: each gets half the rate, so that together they ask at most the target
        rate = self.target_request_rate / len(self.request_signals)
        for signal in self._calibrated_signals():
            scores = signal.stored_scores(self, buffer, recent, uncertainties, risks, values)
            signal.calibrate(self, scores, rate)

    def _log_training(
        self,
        buffer: EpisodeBuffer,
        labels: np.ndarray,
        values: np.ndarray,
        uncertainties: np.ndarray,
        risks: np.ndarray | None,
        losses: dict[str, float],
    ) -> dict[str, float]:
        """Record (and return) the iteration's figures: the losses, the labels, the thresholds and their AUROC."""
        robot = ~self.forced_positive_steps(buffer)
        figures = {
            **losses,
            "train/n_updates": self._n_updates,
            "recap/positive_fraction": float(np.mean(labels[robot] == labeling_module.POSITIVE)) if robot.any() else np.nan,
            "recap/negative_fraction": float(np.mean(labels == labeling_module.NEGATIVE)),
            "recap/buffer_episodes": self.episode_buffer.n_episodes,
            "recap/buffer_steps": self.episode_buffer.n_steps,
            "recap/relabelled_steps": buffer.n_steps,
        }
        if self._scores_requests():
            recent, fails_soon = self._recent_robot_steps(buffer), metrics.fails_within(buffer, self.failure_horizon)
            figures["human/threshold"] = self.uncertainty_threshold
            figures["human/risk_threshold"] = self.failure_risk_threshold
            figures["human/progress_threshold"] = self.steps_lost_threshold
            figures["human/uncertainty_auroc"] = metrics.uncertainty_auroc(buffer, uncertainties, self.failure_horizon)
            figures["human/risk_auroc"] = metrics.uncertainty_auroc(buffer, risks, self.failure_horizon)
            figures["human/false_negative_rate"] = calibration.false_negative_rate(
                uncertainties[recent], fails_soon[recent], self.uncertainty_threshold
            )
        if self.iteration > 0 and np.isfinite(buffer.distances).any():
            accuracy = metrics.label_accuracy(buffer, labels, values, smoothing=self.failure_point_smoothing)
            figures.update({f"labels/{key}": value for key, value in accuracy.items()})
        for key, value in figures.items():
            self.logger.record(key, value)
        return figures

    def _pretrain(self) -> None:
        self.train(self.pretrain_gradient_steps, self.pretrain_gradient_steps)

    def _recent_robot_steps(self, buffer: EpisodeBuffer | None = None) -> np.ndarray:
        """Robot-controlled steps of the newest iteration's episodes (the demonstrations' before any iteration)."""
        buffer = self.episode_buffer if buffer is None else buffer
        episode_of_step = buffer.episode_index()
        if self.iteration == 0:
            return buffer.sources[episode_of_step] == SOURCE_DEMONSTRATION
        recent = buffer.iterations[episode_of_step] == buffer.iterations.max()
        return recent & ~buffer.interventions & ~buffer.paused

    @property
    def request_signals(self) -> tuple[requests.RequestSignal, ...]:
        """The signals ``request_on`` asks on (:mod:`sb3_recap.recap.requests`)."""
        return requests.SIGNALS[self.request_on]

    def _calibrated_signals(self) -> list[requests.RequestSignal]:
        """The signals whose theta is recalibrated: ``request_on`` uses them and their threshold is ``"auto"``."""
        return [signal for signal in self.request_signals if signal.calibrated(self)]

    def _calibrate_false_negative_rate(self) -> None:
        signals = [signal for signal in self._calibrated_signals() if signal.calibrates_by_false_negatives]
        if not signals:
            return
        buffer = self.episode_buffer
        recent = self._recent_robot_steps()
        fails_soon = metrics.fails_within(buffer, self.failure_horizon)[recent]
        target = self.target_false_negative_rate
        _, uncertainties, _, risks = self.critics.values_and_risk(buffer.observations[recent])  # one forward for both
        for signal in signals:
            theta = calibration.threshold_for_false_negative_rate(
                signal.ensemble_scores(uncertainties, risks), fails_soon, target
            )
            if np.isfinite(theta):
                signal.set_theta(self, theta)

    def value_training_steps(self) -> np.ndarray:
        """Steps the value ensemble is fitted on: all, or (``value_training_data="success"``) successful episodes'."""
        buffer = self.episode_buffer
        if self.value_training_data == "all":
            return np.ones(buffer.n_steps, dtype=bool)
        successful = buffer.successes[buffer.episode_index()]
        if not successful.any():
            # nothing to fit on yet: all data is better than an untrained ensemble
            return np.ones(buffer.n_steps, dtype=bool)
        return successful

    def learn(
        self: SelfRECAP,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "RECAP",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfRECAP:
        """RECAP iterations until ``total_timesteps`` env steps: :meth:`EpisodicAlgorithm.learn`."""
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

    def _describe_setup(self) -> str:
        if not self.uses_expert:
            return "RECAP: autonomous (expert=None): no demonstrations, no corrections"
        corrections = "no corrections" if self.intervention == "none" else f"{self.intervention} human corrections"
        return f"RECAP: expert {type(self.expert).__name__}, {self.n_demo_episodes} demonstrations, {corrections}"
