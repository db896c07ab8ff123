"""
The episode-collecting algorithm base of RECAP and HG-DAgger (as SB3's OnPolicyAlgorithm is to PPO): its arguments,
the env and the human wrapper, and the learn loop with its logs and interrupts. Its parts live beside it: the
collection (:mod:`~sb3_recap.common.collection`), the policy fit (:mod:`~sb3_recap.common.policy_fit`), chunked
acting (:mod:`~sb3_recap.common.chunking`) and saving (:mod:`~sb3_recap.common.persistence`).
"""

from __future__ import annotations

import time
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import VecEnv

from sb3_recap.common import chunking
from sb3_recap.common.argument_groups import merge_group
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.chunking import ChunkedActing
from sb3_recap.common.collection import EpisodeCollection, dead_worker_error
from sb3_recap.common.persistence import EpisodeFiles
from sb3_recap.common.policies import IndicatorConditionedPolicy
from sb3_recap.common.policy_fit import PolicyFit
from sb3_recap.common.utils import (
    check_choice,
    check_episode_successes,
    check_fraction,
    check_int,
    check_net_arch,
    check_number,
    check_optional_positive,
    is_wrapped,
    sigterm_as_keyboard_interrupt,
)
from sb3_recap.common.wrappers import InterventionWrapper, load_expert

SelfEpisodicAlgorithm = TypeVar("SelfEpisodicAlgorithm", bound="EpisodicAlgorithm")

INTERVENTION_MODES = ("none", "passive", "requests")


class EpisodicAlgorithm(EpisodeCollection, PolicyFit, ChunkedActing, EpisodeFiles, BaseAlgorithm):
    """
    The base of algorithms that learn from whole stored episodes, with a (scripted) human who demonstrates and
    corrects: RECAP and HG-DAgger. Each iteration collects ``n_steps`` env steps with the policy (the human may take
    over, see ``intervention``), then :meth:`train` fits on the episodes so far. Subclasses implement :meth:`train`
    and may decide per step whether the robot asks for help (:meth:`_before_env_step`).

    :param policy: a policy name of ``policy_aliases`` or an :class:`IndicatorConditionedPolicy` class.
    :param env: env id, gymnasium env or VecEnv (Box observations and actions).
    :param learning_rate: policy learning rate (or schedule).
    :param n_steps: env steps collected per iteration, summed over envs.
    :param batch_size: minibatch size of the fits.
    :param policy_epochs: passes over the labelled steps per iteration instead of a fixed step count, so the fit
        grows with the data: ``ceil(policy_epochs * labelled steps / batch_size)`` minibatches; None: a fixed count
        (``fit_kwargs["policy_gradient_steps"]``).
    :param pretrain_gradient_steps: minibatch steps of the fit on the demonstrations before the first iteration.
    :param max_episode_steps: the episode time limit (RECAP's normaliser of returns); None takes the env's.
    :param intervention: ``"none"``, ``"passive"`` (a human watching every step takes over by its own judgement) or
        ``"requests"`` (the robot pauses and asks, see the subclass); needs an expert.
    :param expert: the (scripted) human: anything with SB3's ``predict``, an import string
        ``"package.module:Class"``, or None (no demonstrations, no corrections).
    :param expert_kwargs: keyword arguments for an expert given as an import string.
    :param n_demo_episodes: demonstrations collected with the expert before the first iteration; the policy is
        pre-trained on them, all positive.
    :param n_iterations: iterations after which ``learn`` stops though budget is left (counted as ``iteration`` is,
        over the model's life); 0: the demonstrations and pre-training alone; None: until the budget is spent.
    :param intervention_kwargs: keyword arguments of the ``InterventionWrapper`` put around an env made here.
    :param stats_window_size: episodes averaged in the rollout logs.
    :param tensorboard_log: tensorboard log folder.
    :param policy_kwargs: policy keyword arguments (``net_arch``, ``activation_fn``, ...).
    :param verbose: 0, 1 (info) or 2 (debug).
    :param seed: random seed.
    :param device: torch device.
    :param max_human_steps: the human's budget for the run, in steps it controls (demonstrations included): past it
        the human no longer comes (no demonstrations, no corrections, requests unanswered) and the robot learns from
        its own steps alone. A demonstration the budget cuts short is dropped. None: no limit.
    :param demonstrations: episodes to learn from beside (or, with ``expert=None``, instead of) the expert's.
    :param fit_kwargs: the policy fit (defaults: the subclass's ``argument_groups``):

        - ``policy_gradient_steps``: policy minibatch steps per iteration (when ``policy_epochs`` is None).
        - ``final_policy_epochs``: ``policy_epochs`` of the last iteration's fit in :meth:`learn`, the policy that
          ``learn`` returns (the earlier fits' policies only collect episodes); None: the same as every iteration.
        - ``policy_reset``: fit each iteration's policy from freshly initialised weights (and optimizer) instead of
          continuing the last iteration's fit; the pre-trained policy collects the first iteration only.
        - ``relabel_steps``: most stored steps labelled (and fitted on) per iteration, so an iteration costs the same
          however large the buffer grows: above it, the newest iteration's episodes and a uniform random sample of
          the older ones, whole episodes, up to this many steps. None: every stored step every iteration.
        - ``policy_ema_decay``: decay in [0, 1) of an exponential moving average of the policy's weights over each
          fit (warmed up as ``min(decay, (1 + t) / (10 + t))`` at minibatch t); the average is the fitted policy,
          so the policy does not depend on where the last minibatches happened to leave it. 0: the last iterate.
    :param acting_kwargs: how the actor's output becomes actions:

        - ``action_chunk``: H, the future actions the actor predicts per observation (pi0-style action chunks).
          Each stored step's chunk is its action and the H - 1 executed after it in its episode (padded, and not
          learned, past the end or a pause); the step's label applies to the chunk.
        - ``chunk_execution``: ``"open_loop"``: a chunk's H actions are executed before the actor is asked again;
          ``"temporal_ensemble"``: the actor is asked every step and the action executed is the weighted mean of
          the plans for that step (ACT's temporal ensembling). A new episode or a human takeover starts a new plan.
          ``predict`` carries the plans in SB3's ``state`` (pass it back, as for recurrent policies).
        - ``temporal_ensemble_decay``: m of ACT's weights ``exp(-m i)``, i = 0 the oldest plan; >= 0.
    """

    policy: IndicatorConditionedPolicy
    # The indicator's knobs belong to RECAP, which sets them. An imitation peer keeps these: every step is positive,
    # so there is no unconditional model to learn (no dropout) and nothing to guide towards.
    indicator_dropout: float = 0.0  # the share of minibatch steps trained with the indicator dropped
    guidance: float = 1.0  # the beta of predict, the deployed policy
    collection_guidance: float | None = None  # the beta while learn collects; None: guidance
    collection_noise_scale: float = 1.0  # the actor's sampling noise while learn collects, times this
    # the grouped keywords, each key with its default (sb3_recap.common.argument_groups): a key is the attribute it
    # sets, a subclass adds keys and groups of its own and may change a default; a new knob is one entry here
    argument_groups: ClassVar[dict[str, dict[str, Any]]] = {
        "fit_kwargs": {
            "policy_gradient_steps": 500,
            "final_policy_epochs": None,
            "policy_reset": True,
            "relabel_steps": 50_000,
            "policy_ema_decay": 0.0,
        },
        "acting_kwargs": {"action_chunk": 1, "chunk_execution": "open_loop", "temporal_ensemble_decay": 0.01},
    }
    # the parts a saved zip of this algorithm holds, checked before unpickling anything
    saved_parts: ClassVar[tuple[str, ...]] = ("policy.pth",)
    # arguments added after models were first saved, and the value that keeps an older zip behaving as it was saved
    added_since_first_save: ClassVar[dict[str, Any]] = {
        "collection_guidance": None,
        "collection_noise_scale": 1.0,
        "demonstrations_imported": False,
        "policy_ema_decay": 0.0,  # the averaged fit came in off
        "final_policy_epochs": None,
        "max_human_steps": None,
        "human_steps": 0,
    }

    def __init__(
        self,
        policy: str | type[IndicatorConditionedPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule,
        n_steps: int,
        batch_size: int,
        policy_epochs: float | None,
        pretrain_gradient_steps: int,
        max_episode_steps: int | None,
        intervention: str,
        expert: Any,
        expert_kwargs: dict[str, Any] | None,
        n_demo_episodes: int,
        n_iterations: int | None,
        intervention_kwargs: dict[str, Any] | None,
        stats_window_size: int,
        tensorboard_log: str | None,
        policy_kwargs: dict[str, Any] | None,
        verbose: int,
        seed: int | None,
        device: th.device | str,
        max_human_steps: int | None = None,
        demonstrations: Any = None,
        fit_kwargs: dict[str, Any] | None = None,
        acting_kwargs: dict[str, Any] | None = None,
    ):
        fit = self._argument_group("fit_kwargs", fit_kwargs)
        acting = self._argument_group("acting_kwargs", acting_kwargs)
        policy_gradient_steps, final_policy_epochs = fit["policy_gradient_steps"], fit["final_policy_epochs"]
        policy_reset, relabel_steps, policy_ema_decay = fit["policy_reset"], fit["relabel_steps"], fit["policy_ema_decay"]
        action_chunk, chunk_execution = acting["action_chunk"], acting["chunk_execution"]
        temporal_ensemble_decay = acting["temporal_ensemble_decay"]
        check_int("n_steps", n_steps)
        if max_human_steps is not None:
            check_int("max_human_steps", max_human_steps, minimum=0)
        check_int("batch_size", batch_size)
        check_int("policy_gradient_steps", policy_gradient_steps, minimum=0)
        check_optional_positive("policy_epochs", policy_epochs)
        check_optional_positive("final_policy_epochs", final_policy_epochs)
        check_int("pretrain_gradient_steps", pretrain_gradient_steps, minimum=0)
        if relabel_steps is not None:
            check_int("relabel_steps", relabel_steps)
        check_int("n_demo_episodes", n_demo_episodes, minimum=0)
        if n_iterations is not None:
            check_int("n_iterations", n_iterations, minimum=0)
        check_fraction("policy_ema_decay", policy_ema_decay, low_open=False)
        if not callable(learning_rate):
            check_number("learning_rate", learning_rate, low=0, low_open=True)
        check_net_arch("policy_kwargs['net_arch']", (policy_kwargs or {}).get("net_arch"))
        check_int("action_chunk", action_chunk)
        check_choice("chunk_execution", chunk_execution, chunking.CHUNK_EXECUTIONS)
        check_number("temporal_ensemble_decay", temporal_ensemble_decay, low=0)
        for name in ("guidance", "action_chunk"):
            if name in (policy_kwargs or {}):
                raise ValueError(
                    f"set {name} in {type(self).__name__}'s acting_kwargs, not in policy_kwargs (it is passed to the policy)"
                )
        check_choice("intervention", intervention, INTERVENTION_MODES)
        if max_episode_steps is not None:
            check_int("max_episode_steps", max_episode_steps)
        if not isinstance(policy_reset, (bool, np.bool_)):
            raise ValueError(f"policy_reset must be True or False, got {policy_reset!r}")

        self.expert = load_expert(expert, expert_kwargs)
        # An import string can be saved with the model and rebuilt at load; an object is passed again to load().
        self.expert_spec = expert if isinstance(expert, str) else None
        self.expert_kwargs = expert_kwargs
        self.intervention = intervention
        self.intervention_kwargs = intervention_kwargs or {}
        if env is not None:
            env = self._prepare_env(maybe_make_env(env, verbose))

        super().__init__(
            policy,
            env,
            learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
        )
        self.n_steps = n_steps
        self.batch_size = batch_size
        self.policy_gradient_steps = policy_gradient_steps
        self.policy_epochs = policy_epochs
        self.final_policy_epochs = final_policy_epochs
        self.policy_reset = bool(policy_reset)
        self.relabel_steps = relabel_steps
        self.pretrain_gradient_steps = pretrain_gradient_steps
        self.policy_ema_decay = float(policy_ema_decay)
        self.action_chunk = action_chunk
        self.chunk_execution = chunk_execution
        self.temporal_ensemble_decay = float(temporal_ensemble_decay)
        self._chunk_state: chunking.ChunkState | None = None
        self.max_episode_steps = max_episode_steps
        self.n_demo_episodes = n_demo_episodes
        self.n_iterations = n_iterations
        self.max_human_steps = max_human_steps
        self.human_steps = 0  # steps the human controlled in this run, demonstrations included (dropped ones too)
        self.iteration = 0
        self.demonstrations_collected = False
        self.demonstrations = demonstrations
        self.demonstrations_imported = False
        self.episode_buffer: EpisodeBuffer | None = None
        self._in_progress: list[dict[str, Any]] = []
        self._human_busy = np.zeros(0, dtype=bool)
        self._waiting_for_human = np.zeros(0, dtype=bool)  # in a Fleet's queue, no human granted yet
        # the last train()'s labels and values, for inspection: of the steps of episode_buffer.subset(last_relabelled)
        self.last_labels: np.ndarray | None = None
        self.last_values: np.ndarray | None = None
        self.last_relabelled: np.ndarray | None = None

    # -- set-up ---------------------------------------------------------------------------------------------------

    def _argument_group(self, group: str, given: dict[str, Any] | None) -> dict[str, Any]:
        """``given`` over the defaults of this class's group ``group``, its keys checked by name."""
        return merge_group(type(self).__name__, group, given, type(self).argument_groups[group])

    def _check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        if not isinstance(action_space, spaces.Box):
            raise ValueError(f"{type(self).__name__} supports Box action spaces only, got {action_space}")
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(
                f"{type(self).__name__}'s policies support flat Box observation spaces only, got {observation_space}"
            )

    def _prepare_env(self, env: GymEnv) -> GymEnv:
        """Check the spaces and, for a gymnasium env that needs one, put the InterventionWrapper around it."""
        self._check_spaces(env.observation_space, env.action_space)
        if self.expert is None or self.intervention == "none":
            return env
        if isinstance(env, VecEnv):
            if not all(env.env_is_wrapped(InterventionWrapper)):
                raise ValueError(
                    f"intervention={self.intervention!r} needs every env wrapped in "
                    "sb3_recap.common.wrappers.InterventionWrapper; "
                    f"pass an env id or a gymnasium env and {type(self).__name__} wraps it, or build the VecEnv with "
                    "make_vec_env(..., wrapper_class=InterventionWrapper, wrapper_kwargs=dict(expert=..., trigger=...))"
                )
            triggers = set(env.get_attr("trigger"))
            if triggers != {self.intervention}:
                raise ValueError(
                    f"intervention={self.intervention!r} but the envs' InterventionWrapper trigger is {sorted(triggers)}; "
                    "they must match"
                )
            return env
        if isinstance(env, gym.Env) and not is_wrapped(env, InterventionWrapper):
            env = InterventionWrapper(env, self.expert, trigger=self.intervention, **self.intervention_kwargs)
        return env

    def set_random_seed(self, seed: int | None = None) -> None:
        """SB3's seeding (python, numpy, torch, action space, env), and the expert's noise where it has ``seed()``."""
        super().set_random_seed(seed)
        self._seed_expert(seed)

    def _seed_expert(self, seed: int | None) -> None:
        # the demonstrations and corrections are part of the run: the same seed must give the same ones
        expert = getattr(self, "expert", None)
        if seed is not None and callable(getattr(expert, "seed", None)):
            expert.seed(seed)

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self._rng = np.random.default_rng(self.seed)
        if self.expert is None and self.expert_spec is not None:
            # only load() comes here (the constructor built it): the spec is the file's, not the caller's
            self.expert = load_expert(self.expert_spec, self.expert_kwargs, from_saved_model=True)
            self._seed_expert(self.seed)
        self.policy = self._make_policy()
        self.episode_buffer = EpisodeBuffer(int(np.prod(self.observation_space.shape)), int(np.prod(self.action_space.shape)))
        if self.env is not None:
            self._resolve_max_episode_steps()

    def _make_policy(self) -> IndicatorConditionedPolicy:
        return self.policy_class(
            self.observation_space,
            self.action_space,
            self.lr_schedule,
            guidance=self.guidance,
            action_chunk=self.action_chunk,
            **self.policy_kwargs,
        ).to(self.device)

    def _resolve_max_episode_steps(self) -> None:
        if self.max_episode_steps is not None:
            return
        specs = self.env.get_attr("spec")
        limit = getattr(specs[0], "max_episode_steps", None) if specs else None
        if limit is None:
            try:  # no spec (an env built by hand): a TimeLimit in its wrapper stack says it as well
                limit = self.env.get_attr("_max_episode_steps", indices=[0])[0]
            except AttributeError:
                limit = None
        if limit is None:
            raise ValueError(
                f"{type(self).__name__} needs the episode time limit, and this env has none (no spec and no "
                "gymnasium TimeLimit wrapper): pass max_episode_steps=..., or wrap the env in TimeLimit"
            )
        self.max_episode_steps = int(limit)

    def set_env(self, env: GymEnv | str, force_reset: bool = True) -> None:
        """SB3's ``set_env``; an env id is made, and a gymnasium env gets the human around it as in the constructor."""
        env = self._prepare_env(maybe_make_env(env, self.verbose))
        super().set_env(env, force_reset=force_reset)
        self._in_progress = []

    @property
    def uses_expert(self) -> bool:
        return self.expert is not None

    @property
    def corrections_enabled(self) -> bool:
        return self.expert is not None and self.intervention != "none"

    def train(self, policy_gradient_steps: int | None = None) -> dict[str, float]:
        """Fit on the episodes collected so far (after each collection, and once on the demonstrations)."""
        raise NotImplementedError

    def _pretrain(self) -> None:
        """The fit on the demonstrations alone, before the first iteration."""
        self.train(self.pretrain_gradient_steps)

    # -- the loop -------------------------------------------------------------------------------------------------

    def dump_logs(self) -> None:
        """Write the iteration's figures, SB3-style."""
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, 1e-9)
        self.logger.record("time/iterations", self.iteration, exclude="tensorboard")
        if self.ep_info_buffer:
            self.logger.record("rollout/ep_rew_mean", safe_mean([info["r"] for info in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([info["l"] for info in self.ep_info_buffer]))
        if self.ep_success_buffer:
            self.logger.record("rollout/success_rate", safe_mean(self.ep_success_buffer))
        self.logger.record("time/fps", int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed))
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        check_episode_successes(infos, dones)  # SB3 keeps them for rollout/success_rate: a string fails only at the log dump
        super()._update_info_buffer(infos, dones)

    def learn(
        self: SelfEpisodicAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "run",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfEpisodicAlgorithm:
        """
        Run iterations until ``total_timesteps`` env steps (human steps and demonstrations included): the
        demonstrations and the last iteration stop there (rounded up to a step of every env).

        Ctrl-C (and SIGTERM, turned into KeyboardInterrupt while learning) stops it with every finished episode in
        :attr:`episode_buffer`; an episode is never half-stored. Save it with :meth:`save_episode_buffer`, or let
        ``CheckpointCallback(save_replay_buffer=True)`` / the zoo's ``--save-replay-buffer`` do it, then continue with
        ``load`` + ``load_episode_buffer`` + ``learn(reset_num_timesteps=False)``.

        :param total_timesteps: env-step budget.
        :param callback: SB3 callback(s), called every env step.
        :param log_interval: iterations between log dumps.
        :param tb_log_name: tensorboard run name.
        :param reset_num_timesteps: restart the step counter (and the envs); False continues.
        :param progress_bar: show a tqdm/rich progress bar.
        :raises RuntimeError: when a SubprocVecEnv worker dies, naming its env; the finished episodes stay in
            :attr:`episode_buffer`.
        """
        if not isinstance(total_timesteps, (int, np.integer)) or total_timesteps < 0:
            raise ValueError(f"total_timesteps must be an integer >= 0, got {total_timesteps!r}")
        if self.env is None:
            raise ValueError(f"{type(self).__name__}.learn needs an env: pass one to the constructor, load() or set_env()")
        try:
            self._prepare_env(self.env)  # a VecEnv set since construction is checked again (wrapper, trigger)
            if reset_num_timesteps:
                self._in_progress = []
            with sigterm_as_keyboard_interrupt():
                return self._learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
        except (EOFError, BrokenPipeError, ConnectionResetError) as error:
            # what SB3's SubprocVecEnv raises when a worker has died: say which, and that the episodes are safe
            dead_worker = dead_worker_error(self.env, error, self.episode_buffer)
            if dead_worker is None:
                raise
            raise dead_worker from error

    def _learn(
        self: SelfEpisodicAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback,
        log_interval: int,
        tb_log_name: str,
        reset_num_timesteps: bool,
        progress_bar: bool,
    ) -> SelfEpisodicAlgorithm:
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        if self.verbose >= 1 and self.iteration == 0:
            print(self._describe_setup())

        imported_now = self.demonstrations is not None and not self.demonstrations_imported
        if imported_now:
            self._import_demonstrations()
        wants_demonstrations = (
            self.uses_expert and self.n_demo_episodes > 0 and not self.demonstrations_collected and not self.human_budget_spent
        )
        if imported_now and not (wants_demonstrations and self.num_timesteps < total_timesteps):
            self._pretrain()  # on the imported episodes alone: no live demonstrations are coming
            self.logger.record("recap/demonstration_steps", int(self.episode_buffer.n_steps))
            self.dump_logs()
        if wants_demonstrations and self.num_timesteps < total_timesteps:
            if not self._collect_demonstrations(callback, total_timesteps - self.num_timesteps):
                callback.on_training_end()
                return self
            self.demonstrations_collected = True
            # Episodes the demonstrations left running on other envs are dropped rather than finished by the robot.
            self._last_obs = self.env.reset()
            self._in_progress = []
            if self.episode_buffer.n_steps > 0:  # the budget can end before the first demonstration does
                self._pretrain()
            self.logger.record("recap/demonstration_steps", int(self.episode_buffer.n_steps))
            self.dump_logs()

        while self.num_timesteps < total_timesteps and (self.n_iterations is None or self.iteration < self.n_iterations):
            self.iteration += 1
            # the last iteration collects what is left of the budget, not a whole n_steps
            if not self.collect_rollouts(self.env, callback, min(self.n_steps, total_timesteps - self.num_timesteps)):
                break
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            self._log_collection()
            if self.episode_buffer.n_steps > 0:
                last = self.num_timesteps >= total_timesteps or self.iteration == self.n_iterations
                every_fit_epochs = self.policy_epochs
                if last and self.final_policy_epochs is not None:
                    self.policy_epochs = self.final_policy_epochs
                try:
                    self.train()
                finally:
                    self.policy_epochs = every_fit_epochs
            if log_interval > 0 and self.iteration % log_interval == 0:
                self.dump_logs()
        callback.on_training_end()
        return self

    def _describe_setup(self) -> str:
        if not self.uses_expert:
            return f"{type(self).__name__}: no expert: no demonstrations, no corrections"
        corrections = "no corrections" if self.intervention == "none" else f"{self.intervention} human corrections"
        return (
            f"{type(self).__name__}: expert {type(self.expert).__name__}, {self.n_demo_episodes} demonstrations, {corrections}"
        )
