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
from sb3_recap.common.utils import (
    check_bool,
    check_choice,
    check_fraction,
    check_guidance,
    check_int,
    check_net_arch,
    check_number,
)
from sb3_recap.recap import labeling as labeling_module
from sb3_recap.recap import metrics, requests
from sb3_recap.recap.critics import DEFAULT_CRITIC_NET_ARCH, ValueEnsemble

SelfRECAP = TypeVar("SelfRECAP", bound="RECAP")

THRESHOLD_CALIBRATIONS = ("request_rate", "false_negative_rate")
# what makes the robot ask: the ensemble's disagreement (novelty), the value's failure probability (risk), either of
# the two, or the value's own account of the robot's last steps (progress: it has stopped getting closer)
REQUEST_SIGNALS = tuple(requests.SIGNALS)  # "novelty", "risk", "either", "progress"
FAILURE_MARGINS = ("hard", "soft")
VALUE_TRAINING_DATA = ("all", "success")
HUMAN_LABELS = ("advantage", "positive")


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
    :param critic_kwargs: the value ensemble (defaults: ``argument_groups``):

        - ``critic_learning_rate``: value-ensemble learning rate.
        - ``critic_gradient_steps``: value-ensemble minibatch steps per iteration.
        - ``n_critics``: ensemble size M.
        - ``n_bins``: value bins on [-1, 0].
        - ``critic_net_arch``: hidden layers of each critic.
        - ``critic_bootstrap``: each critic weighs each episode by its own fixed Poisson(1) draw (bootstrapped DQN), so
          that the members' disagreement, the novelty, comes from the data as well as from their initialisations.
        - ``critic_prior_scale``: beta >= 0 of randomized prior functions (Osband et al. 2018): each critic's logits add
          beta times those of its own fixed random network; 0: none (the collection's scores then stay in numpy).
        - ``value_training_data``: fit the value ensemble on ``"all"`` episodes or on ``"success"``-ful ones only.
    :param labeling_kwargs: how the value's advantages become labels (defaults: ``argument_groups``):

        - ``min_advantage``: a positive step's advantage must also exceed this (finite), so that the positive share is
          at most ``positive_fraction``; None: the share alone decides (original RECAP).
        - ``advantage_n_steps``: N for n-step advantages ``sum_{t..t+N-1} r / T_max + V(s_{t+N}) - V(s_t)``, or None for
          Monte Carlo advantages ``G_t - V(s_t)``. pi*0.6 uses N = 50 on episodes of thousands of steps; here episodes
          are 20-100 steps, and a short N credits each action rather than its whole episode.
        - ``failure_cost``: C_fail of RECAP's step-count reward, >= 0, or ``"auto"``: the time limit
          (``max_episode_steps``). Returns are divided by the time limit and clipped at -1, so a cost below it lets a
          failed step late in an episode look better than a success far away; at the limit every failed step is -1.
        - ``success_labels``: with failure point detection, successful episodes keep their advantage labels
          (``"advantage"``) or are all positive (``"all_positive"``, the method's pipeline box).
        - ``failure_point_smoothing``: moving-average window over the values before taking K (None: off).
        - ``failure_margin``: ``"hard"`` cut at K, or ``"soft"``: negatives weighted by how fast the value fell, and
          ``margin_steps`` steps before K rejoin as negatives with weight ``margin_decay ** (K - t)``.
        - ``margin_steps``: soft margin length before K.
        - ``margin_decay``: soft margin decay per step, in (0, 1).
        - ``demonstration_labels``: how demonstrations are labelled in the RECAP iterations after pre-training:
          ``"advantage"`` like the robot's own steps (an imperfect demonstrator's better actions become positive), or
          ``"positive"`` always, like corrections.
        - ``correction_labels``: how the human's corrections are labelled: ``"positive"`` always (RECAP), or
          ``"advantage"``, ranked with the robot's steps, so that only a noisy human's better actions become positive.
    :param request_kwargs: when the robot asks, with ``intervention="requests"`` or ``dry_run_requests`` (defaults:
        ``argument_groups``):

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
    :param fit_kwargs: the policy fit (defaults: ``argument_groups``):

        - ``policy_gradient_steps``: policy minibatch steps per iteration (when ``policy_epochs`` is None).
        - ``final_policy_epochs``: ``policy_epochs`` of the last iteration's fit in ``learn``, the policy ``learn``
          returns; None: the same as every iteration.
        - ``policy_reset``: fit each iteration's policy from freshly initialised weights (and optimizer) on all its
          labelled steps (the demonstrations included) instead of continuing the last iteration's fit; the pre-trained
          policy collects the first iteration only.
        - ``relabel_steps``: most stored steps labelled (and fitted on by the policy) per iteration, so an iteration
          costs the same however large the buffer grows: above it, the newest iteration's episodes and a uniform random
          sample of the older ones, whole episodes, up to this many steps. The value ensemble is always fitted on every
          episode. None relabels every stored step every iteration.
        - ``policy_ema_decay``: decay of the moving average of the policy's weights over each fit, which becomes the
          fitted policy (0: the last iterate; see :class:`~sb3_recap.common.episodic.EpisodicAlgorithm`).
        - ``indicator_dropout``: probability of training a step unconditionally, in [0, 1).
        - ``human_weight``: policy-loss weight of the human's steps (demonstrations and corrections) relative to the
          robot's own (1: the same).
    :param acting_kwargs: how the actor acts, deployed and while collecting (defaults: ``argument_groups``):

        - ``guidance``: classifier-free guidance weight beta >= 1 of ``predict``, the deployed policy (1: plain
          conditioning).
        - ``collection_guidance``: beta >= 1 the robot acts with while collecting in ``learn``; None: ``guidance`` (what
          a model saved before this argument existed loads with).
        - ``collection_noise_scale``: the actor's sampling noise while collecting in ``learn``, times this (a
          temperature, >= 0: 1 samples as fitted, 0 collects with the deployed, deterministic actor). A policy fitted on
          a noisy human keeps its noise, and its own attempts fail more often than it does once deployed.
        - ``action_chunk``: H, the future actions the actor predicts per observation (pi0-style action chunks). Each
          stored step's chunk is its action and the H - 1 executed after it in its episode (padded, and not learned,
          past the end or a pause); the step's label and advantage apply to the chunk.
        - ``chunk_execution``: ``"open_loop"``: a chunk's H actions are executed before the actor is asked again;
          ``"temporal_ensemble"``: the actor is asked every step and the action executed is the weighted mean of the
          plans for that step (ACT's temporal ensembling). A new episode or a human takeover starts a new plan.
          ``predict`` carries the plans in SB3's ``state`` (pass it back, as for recurrent policies).
        - ``temporal_ensemble_decay``: m of ACT's weights ``exp(-m i)``, i = 0 the oldest plan; >= 0.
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
        "critic_kwargs": {
            "critic_learning_rate": 3e-4,
            "critic_gradient_steps": 300,
            "n_critics": 5,
            "n_bins": 201,
            "critic_net_arch": None,
            "critic_bootstrap": False,
            "critic_prior_scale": 0.0,
            "value_training_data": "all",
        },
        "labeling_kwargs": {
            "min_advantage": None,
            "advantage_n_steps": 3,
            "failure_cost": "auto",
            "success_labels": "advantage",
            "failure_point_smoothing": None,
            "failure_margin": "hard",
            "margin_steps": 5,
            "margin_decay": 0.5,
            "demonstration_labels": "advantage",
            "correction_labels": "positive",
        },
        "request_kwargs": {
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
        },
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
        critic = self._argument_group("critic_kwargs", critic_kwargs)
        critic_learning_rate, critic_gradient_steps = critic["critic_learning_rate"], critic["critic_gradient_steps"]
        n_critics, n_bins, critic_net_arch = critic["n_critics"], critic["n_bins"], critic["critic_net_arch"]
        critic_bootstrap, critic_prior_scale = critic["critic_bootstrap"], critic["critic_prior_scale"]
        value_training_data = critic["value_training_data"]
        labels = self._argument_group("labeling_kwargs", labeling_kwargs)
        min_advantage, advantage_n_steps = labels["min_advantage"], labels["advantage_n_steps"]
        failure_cost = labels["failure_cost"]
        success_labels, failure_point_smoothing = labels["success_labels"], labels["failure_point_smoothing"]
        failure_margin, margin_steps, margin_decay = labels["failure_margin"], labels["margin_steps"], labels["margin_decay"]
        demonstration_labels, correction_labels = labels["demonstration_labels"], labels["correction_labels"]
        asking = self._argument_group("request_kwargs", request_kwargs)
        request_on, dry_run_requests = asking["request_on"], asking["dry_run_requests"]
        threshold, risk_threshold = asking["threshold"], asking["risk_threshold"]
        progress_window, progress_threshold = asking["progress_window"], asking["progress_threshold"]
        threshold_calibration, target_request_rate = asking["threshold_calibration"], asking["target_request_rate"]
        target_false_negative_rate, failure_horizon = asking["target_false_negative_rate"], asking["failure_horizon"]
        fit = self._argument_group("fit_kwargs", fit_kwargs)
        indicator_dropout, human_weight = fit["indicator_dropout"], fit["human_weight"]
        acting = self._argument_group("acting_kwargs", acting_kwargs)
        guidance, collection_guidance = acting["guidance"], acting["collection_guidance"]
        collection_noise_scale = acting["collection_noise_scale"]
        check_int("critic_gradient_steps", critic_gradient_steps, minimum=0)
        check_int("n_critics", n_critics)
        check_int("n_bins", n_bins, minimum=2)
        check_net_arch("critic_net_arch", critic_net_arch)
        check_number("critic_learning_rate", critic_learning_rate, low=0, low_open=True)
        check_bool("critic_bootstrap", critic_bootstrap)
        check_number("critic_prior_scale", critic_prior_scale, low=0)
        check_fraction("positive_fraction", positive_fraction)
        check_number("min_advantage", min_advantage, optional=True)
        if advantage_n_steps is not None:
            check_int("advantage_n_steps", advantage_n_steps)
        if not (isinstance(failure_cost, str) and failure_cost == "auto"):
            check_number("failure_cost (a number >= 0, or 'auto')", failure_cost, low=0)
        check_choice("labeling", labeling, labeling_module.LABELING_MODES)
        check_choice("success_labels", success_labels, labeling_module.SUCCESS_LABELS)
        check_choice("failure_margin", failure_margin, FAILURE_MARGINS)
        check_choice("value_training_data", value_training_data, VALUE_TRAINING_DATA)
        if failure_point_smoothing is not None:
            check_int("failure_point_smoothing", failure_point_smoothing)
        check_int("margin_steps", margin_steps, minimum=0)
        check_fraction("margin_decay", margin_decay)
        if intervention == "requests" and expert is None:
            raise ValueError("intervention='requests' needs an expert to answer the requests")
        if threshold != "auto":
            check_number("threshold (or 'auto')", threshold, low=0)
        check_choice("request_on", request_on, tuple(requests.SIGNALS))
        check_bool("dry_run_requests", dry_run_requests)
        asks_on_disagreement = request_on in ("novelty", "either") and (intervention == "requests" or bool(dry_run_requests))
        if asks_on_disagreement and n_critics < 2:
            raise ValueError(
                f"request_on={request_on!r} asks when the value ensemble's members disagree, which needs n_critics >= 2, "
                f"got n_critics={n_critics}; use more members, or request_on='risk' or 'progress'"
            )
        if dry_run_requests and (intervention != "passive" or expert is None):
            raise ValueError(
                "dry_run_requests=True needs intervention='passive' and an expert (a watching human to time the requests "
                f"against), got intervention={intervention!r} and expert={expert!r}"
            )
        if risk_threshold != "auto":
            check_number("risk_threshold (or 'auto')", risk_threshold, low=0, high=1)
        check_int("progress_window", progress_window)
        if progress_threshold != "auto":
            check_number("progress_threshold (steps, or 'auto')", progress_threshold, low=0, low_open=True)
        if request_on == "progress" and progress_threshold == "auto" and threshold_calibration != "request_rate":
            raise ValueError(
                "progress_threshold='auto' is calibrated by request rate only: use threshold_calibration='request_rate' "
                f"or a fixed progress_threshold (got threshold_calibration={threshold_calibration!r})"
            )
        check_choice("threshold_calibration", threshold_calibration, THRESHOLD_CALIBRATIONS)
        check_fraction("target_request_rate", target_request_rate)
        check_fraction("target_false_negative_rate", target_false_negative_rate)
        check_int("failure_horizon", failure_horizon)
        check_choice("demonstration_labels", demonstration_labels, HUMAN_LABELS)
        check_choice("correction_labels", correction_labels, HUMAN_LABELS)
        check_number("human_weight", human_weight, low=0, low_open=True)
        check_fraction("indicator_dropout", indicator_dropout, low_open=False)
        check_guidance(guidance)
        if collection_guidance is not None:
            check_guidance(collection_guidance, "collection_guidance")
        check_number("collection_noise_scale", collection_noise_scale, low=0)
        # set before the base class builds anything: its policy is made with guidance
        self.indicator_dropout = indicator_dropout
        self.guidance = float(guidance)
        self.collection_guidance = None if collection_guidance is None else float(collection_guidance)
        self.collection_noise_scale = float(collection_noise_scale)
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
        self.critic_learning_rate = critic_learning_rate
        self.critic_gradient_steps = critic_gradient_steps
        self.n_critics = n_critics
        self.n_bins = n_bins
        self.critic_net_arch = list(DEFAULT_CRITIC_NET_ARCH if critic_net_arch is None else critic_net_arch)
        self.critic_bootstrap = bool(critic_bootstrap)
        self.critic_prior_scale = float(critic_prior_scale)
        self.positive_fraction = positive_fraction
        self.min_advantage = None if min_advantage is None else float(min_advantage)
        self.advantage_n_steps = advantage_n_steps
        self.failure_cost = failure_cost if isinstance(failure_cost, str) else float(failure_cost)
        self.labeling = labeling
        self.success_labels = success_labels
        self.failure_point_smoothing = failure_point_smoothing
        self.failure_margin = failure_margin
        self.margin_steps = margin_steps
        self.margin_decay = margin_decay
        self.value_training_data = value_training_data
        self.request_on = request_on
        self.dry_run_requests = bool(dry_run_requests)
        self.threshold = threshold
        self.risk_threshold = risk_threshold
        self.progress_window = progress_window
        self.progress_threshold = progress_threshold
        # the predicted steps-to-success of each env's last progress_window + 1 robot steps (NaN: none yet)
        self._progress_history: np.ndarray | None = None
        self.threshold_calibration = threshold_calibration
        self.target_request_rate = target_request_rate
        self.target_false_negative_rate = target_false_negative_rate
        self.failure_horizon = failure_horizon
        # the theta in force: fixed, or recalibrated every iteration with threshold="auto"
        self.uncertainty_threshold = float("inf") if threshold == "auto" else float(threshold)
        self.failure_risk_threshold = float("inf") if risk_threshold == "auto" else float(risk_threshold)
        self.steps_lost_threshold = float("inf") if progress_threshold == "auto" else float(progress_threshold)
        self.demonstration_labels = demonstration_labels
        self.correction_labels = correction_labels
        self.human_weight = float(human_weight)
        self.critics: ValueEnsemble | None = None
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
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
            self._request_help(env, *self.critics.request_scores_numpy(observations))

    def _scores_requests(self) -> bool:
        """Whether the request signals are computed and their thetas calibrated: requests, or their dry run."""
        return self.intervention == "requests" or self.dry_run_requests

    def _request_help(self, env: VecEnv, novelty: np.ndarray, risk: np.ndarray, value: np.ndarray) -> None:
        """
        Ask for the human on every robot-controlled env where a signal of ``request_on`` exceeds its theta. The reason
        names the signal (the one furthest above its theta when both fire); the priority is that ratio to theta, so a
        fleet serves the robot most beyond its threshold first. A robot waiting in a fleet's queue sends its ratio
        every step, and whether a signal is still above its theta (``update_request``): the :class:`Fleet` may re-rank
        or withdraw its request. In a dry run the request is only noted and the robot goes on acting, so it may be
        noted again on later steps.
        """
        fired = [
            (signal.reason(self), signal.online_scores(self, novelty, risk, value), signal.theta(self))
            for signal in self.request_signals
        ]
        # Python lists and floats, not numpy: on a cold cache each numpy comparison or reduction costs microseconds,
        # and most steps ask nobody. A calibrated theta is one of the float32 scores (or the float32 just below one),
        # so comparing in float64 decides as numpy's float32 comparison did (a theta set by hand may decide otherwise
        # only for a score equal to its float32 rounding).
        above_any = [score > fired[0][2] for score in fired[0][1].tolist()]
        for _, scores, theta in fired[1:]:
            above_any = [above or score > theta for above, score in zip(above_any, scores.tolist(), strict=True)]

        def ratios(index: int) -> list[tuple[float, str, float, float]]:
            """Each signal's (ratio to its theta, name, score, theta) at env ``index``."""
            return [(score[index] / max(theta, 1e-12), name, score[index], theta) for name, score, theta in fired]

        waiting = self._waiting_for_human.tolist()
        if not self.dry_run_requests and True in waiting:
            # a fleet's waiting robots tell it how they stand now; the Fleet decides whether to re-rank or withdraw
            for index in (index for index, robot_waits in enumerate(waiting) if robot_waits):
                ratio = max(ratios(index))[0]
                if np.isfinite(ratio):  # progress has no window while the robot waits: it keeps its request as it is
                    env.env_method("update_request", float(ratio), still_needed=above_any[index], indices=[index])
        if True not in above_any:
            return
        for index in (index for index, robot_asks in enumerate(above_any) if robot_asks):
            if self._human_busy[index]:
                continue
            above = [entry for entry in ratios(index) if entry[2] > entry[3]]
            ratio, name, score, theta = max(above)
            reason = f"{name}={score:.4f} > θ={theta:.4f}"
            if self.dry_run_requests:
                env.env_method("note_request", reason, indices=[index])
                continue
            env.env_method("request_help", reason, priority=float(ratio), indices=[index])
            self._human_busy[index] = True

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
            signal.set_theta(self, calibration.threshold_for_request_rate(scores, rate))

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
