"""
The episode-collecting algorithm base of RECAP and HG-DAgger (as SB3's OnPolicyAlgorithm is to PPO): the env and the
human wrapper, demonstrations, episode collection with a hook for the acting/asking decision, the learn loop and its
logs, episode-buffer files, save/load, interrupts, and the likelihood fit of an indicator-conditioned policy on
labelled steps.
"""

from __future__ import annotations

import multiprocessing.connection
import pathlib
import time
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update, safe_mean, update_learning_rate
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from sb3_recap.common import chunking
from sb3_recap.common.argument_groups import merge_group
from sb3_recap.common.buffers import SOURCE_DEMONSTRATION, SOURCE_ROLLOUT, STEP_FIELDS, Episode, EpisodeBuffer
from sb3_recap.common.datasets import episodes_from
from sb3_recap.common.effort import human_effort
from sb3_recap.common.files import save_atomically
from sb3_recap.common.persistence import check_saved_model, npz_path
from sb3_recap.common.policies import DISCARDED, INDICATOR_DROPPED, NEGATIVE, POSITIVE, IndicatorConditionedPolicy
from sb3_recap.common.ray_vec_env import record_fleet_faults
from sb3_recap.common.utils import (
    check_bool,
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
from sb3_recap.common.wrappers import InterventionWrapper, expert_action, load_expert

SelfEpisodicAlgorithm = TypeVar("SelfEpisodicAlgorithm", bound="EpisodicAlgorithm")

INTERVENTION_MODES = ("none", "passive", "requests")
FLOAT32_MAX = float(np.finfo(np.float32).max)


class EpisodicAlgorithm(BaseAlgorithm):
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

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "episode_buffer",
            "expert",
            "demonstrations",  # a dataset object need not pickle; once imported its episodes are in the episode file
            "_in_progress",
            "_rng",
            "last_labels",
            "last_values",
            "last_relabelled",
            "_human_busy",
            "_waiting_for_human",
            "_chunk_state",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []

    # -- episode files and saving (SB3's save/load, the episodes beside them as .npz) -----------------------------

    def save_episode_buffer(self, path: str | pathlib.Path) -> pathlib.Path:
        """Save every collected episode as ``.npz`` (no pickle, atomic write)."""
        assert self.episode_buffer is not None
        return self.episode_buffer.save(path)

    def load_episode_buffer(self, path: str | pathlib.Path) -> None:
        """Replace the episode buffer with one saved by :meth:`save_episode_buffer`."""
        buffer = EpisodeBuffer.load(path)
        expected = (int(np.prod(self.observation_space.shape)), int(np.prod(self.action_space.shape)))
        if (buffer.observation_dim, buffer.action_dim) != expected:
            raise ValueError(
                f"{path} holds episodes with observation/action sizes {(buffer.observation_dim, buffer.action_dim)}, "
                f"this model uses {expected}"
            )
        self.episode_buffer = buffer
        self.demonstrations_collected = self.demonstrations_collected or bool(np.any(buffer.sources == SOURCE_DEMONSTRATION))
        self.demonstrations_imported = True  # the file holds every episode the run had, imported ones included

    # SB3's replay-buffer names, so that CheckpointCallback(save_replay_buffer=True) and the zoo's --save-replay-buffer
    # keep the episodes too. Nothing is pickled: a ".pkl" path is written as ".npz".
    @property
    def replay_buffer(self) -> EpisodeBuffer | None:
        """The episode buffer, under SB3's name."""
        return self.episode_buffer

    def save_replay_buffer(self, path: str | pathlib.Path) -> pathlib.Path:
        """The episode buffer as ``.npz`` (SB3's name; a ``.pkl`` suffix becomes ``.npz``)."""
        return self.save_episode_buffer(npz_path(path))

    def load_replay_buffer(self, path: str | pathlib.Path, truncate_last_traj: bool = True) -> None:
        """Load an episode buffer saved by :meth:`save_replay_buffer` (a ``.pkl`` name is read as ``.npz``)."""
        self.load_episode_buffer(npz_path(path))

    def save(
        self,
        path: str | pathlib.Path | Any,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        SB3's save, written atomically: to a temporary file in the same folder, flushed to disk, then renamed, so a
        crash while saving never leaves a truncated zip in place of a good one. File objects are written directly.
        """
        if not isinstance(path, (str, pathlib.Path)):
            super().save(path, exclude, include)
            return
        save_atomically(lambda temporary: super(EpisodicAlgorithm, self).save(temporary, exclude, include), path)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfEpisodicAlgorithm],
        path: str | pathlib.Path | Any,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfEpisodicAlgorithm:
        """
        SB3's load, after checking that the file is there, is a whole zip and holds a model of this algorithm (a clear error
        naming the file otherwise). As with SB3, the zip's data is unpickled: load only files from a trusted source.
        """
        if isinstance(path, (str, pathlib.Path)):
            candidates = [pathlib.Path(path), pathlib.Path(f"{path}.zip")]
            found = next((candidate for candidate in candidates if candidate.is_file()), None)
            if found is None:
                raise FileNotFoundError(f"no saved {cls.__name__} model at {path} (nor {path}.zip)")
            saved = check_saved_model(found, cls, kwargs)
            path = found
        else:
            saved = None
        # The env is set after the model is whole, as set_env does it, so that it gets the human around it as it would
        # from the constructor: SB3's load would only wrap it in a DummyVecEnv.
        model = super().load(path, None, device, custom_objects, print_system_info, force_reset, **kwargs)
        for name, value in cls.added_since_first_save.items():
            if saved is not None and name not in saved and name not in kwargs:
                setattr(model, name, value)  # saved before the argument existed: not the new default
        if env is not None:
            env = model._wrap_env(model._prepare_env(maybe_make_env(env, model.verbose)), model.verbose)
            model.n_envs = env.num_envs  # as SB3's load: a saved model may go on with another number of envs
            model.set_env(env, force_reset=force_reset)
            if model.seed is not None:
                # SB3 would seed the env (and the random streams) with the run's own seed again, so that a continued
                # run replays the layouts it started with; seed + steps so far continues it on fresh ones, still seeded
                model.set_random_seed((model.seed + model.num_timesteps) % 2**32)  # numpy seeds stay below 2**32
        return model

    # -- acting ---------------------------------------------------------------------------------------------------

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        The policy's action conditioned on "positive" (with ``guidance``), as SB3's ``predict``. With
        ``action_chunk`` > 1 the returned ``state`` holds the envs' queued plans: pass it back with ``episode_start``
        (as ``evaluate_policy`` does) to execute whole chunks; without it every call plans afresh.
        """
        if self.action_chunk == 1:
            return self.policy.predict(observation, state, episode_start, deterministic)
        self.policy.set_training_mode(False)
        observation_tensor, vectorized = self.policy.obs_to_tensor(observation)
        n_envs = len(observation_tensor)
        fresh = chunking.empty_chunk_state(n_envs, self.action_chunk, self.policy.action_dim)
        if state is None:
            chunk_state = fresh
        else:
            chunk_state = (np.asarray(state[0]), np.asarray(state[1]))
            if len(state) != 2 or chunk_state[0].shape != fresh[0].shape or chunk_state[1].shape != fresh[1].shape:
                raise ValueError(
                    f"state must be the (plans, weights) pair an earlier predict returned for {n_envs} observation(s), "
                    f"shapes {fresh[0].shape} and {fresh[1].shape}"
                )
        if episode_start is not None:
            chunk_state = chunking.reset_chunk_state(chunk_state, np.asarray(episode_start, dtype=bool).reshape(n_envs))
        actions, chunk_state = self._chunked_actions(observation_tensor, chunk_state, deterministic)
        actions = np.clip(actions, self.action_space.low, self.action_space.high).astype(self.action_space.dtype)
        return (actions if vectorized else actions[0]), chunk_state

    def _chunked_actions(
        self, observations: th.Tensor, state: chunking.ChunkState, deterministic: bool
    ) -> tuple[np.ndarray, chunking.ChunkState]:
        """Ask the actor for new chunks where the plans need one, then take this step's actions from the plans."""
        needed = chunking.needs_new_chunk(state, self.chunk_execution)
        if needed.any():
            with th.no_grad():
                chunks = self.policy.predict_chunk(observations[th.as_tensor(needed)], deterministic).cpu().numpy()
            state = chunking.add_chunks(state, chunks, needed, self.chunk_execution, self.temporal_ensemble_decay)
        return chunking.pop_actions(state)

    # -- collection -----------------------------------------------------------------------------------------------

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

    # -- the policy fit -------------------------------------------------------------------------------------------

    def policy_fit_steps(self, n_usable: int) -> int:
        """
        Minibatch steps of one policy fit on ``n_usable`` labelled steps: ``policy_gradient_steps``, or with
        ``policy_epochs`` that many passes over them (at least one minibatch), so the fit grows with the data. The last
        iteration of :meth:`learn` passes ``final_policy_epochs`` times over them where that is set.
        """
        if self.policy_epochs is None:
            return self.policy_gradient_steps
        return max(1, int(np.ceil(self.policy_epochs * n_usable / self.batch_size)))

    def fit_policy(
        self,
        labels: np.ndarray,
        buffer: EpisodeBuffer | None = None,
        weights: np.ndarray | None = None,
        gradient_steps: int | None = None,
    ) -> float:
        """
        Fit the policy by likelihood on the labelled steps of ``buffer``, each minibatch's indicator dropped
        ``indicator_dropout`` of the time. Works outside :meth:`learn` too (an offline refit on saved episodes).

        :param labels: one label per step of ``buffer`` (``labeling.POSITIVE``, ``NEGATIVE`` or ``DISCARDED``).
        :param buffer: the episodes; default: the episode buffer.
        :param weights: per-step loss weights >= 0 (default: ones); steps of weight 0 are not drawn.
        :param gradient_steps: minibatch steps; default :meth:`policy_fit_steps` of the usable steps.
        :return: the mean loss over the steps (NaN when nothing was fitted).
        """
        buffer = self.episode_buffer if buffer is None else buffer
        if buffer is None:
            raise ValueError("fit_policy needs episodes: pass a buffer or collect some first")
        labels = np.asarray(labels)
        if labels.shape != (buffer.n_steps,):
            raise ValueError(f"labels must have one entry per step of the buffer, ({buffer.n_steps},), got {labels.shape}")
        allowed = (POSITIVE, NEGATIVE, DISCARDED)
        if not np.isin(labels, allowed).all():
            raise ValueError(f"labels must be labeling.POSITIVE, NEGATIVE or DISCARDED ({allowed}), got {np.unique(labels)}")
        weights = np.ones(buffer.n_steps) if weights is None else np.asarray(weights, dtype=np.float64)
        if weights.shape != labels.shape or not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError(f"weights must be finite, >= 0 and of shape {labels.shape}")
        usable = np.flatnonzero((labels != DISCARDED) & (weights > 0))
        steps = self.policy_fit_steps(len(usable)) if gradient_steps is None else gradient_steps
        check_int("gradient_steps", steps, minimum=0)
        if len(usable) == 0 or steps == 0:
            return float("nan")
        observations = th.as_tensor(buffer.observations, device=self.device)
        episode_ends = np.repeat(buffer.episode_starts + buffer.episode_lengths, buffer.episode_lengths)
        tokens = th.as_tensor(labels.astype(np.int64), device=self.device)
        weights_t = th.as_tensor(weights, dtype=th.float32, device=self.device)
        self.policy.set_training_mode(True)
        learning_rate = self.lr_schedule(self._current_progress_remaining)
        update_learning_rate(self.policy.optimizer, learning_rate)
        if getattr(self, "_logger", None) is not None:  # outside learn() there is no logger yet
            self.logger.record("train/learning_rate", learning_rate)
        losses = []
        parameters = list(self.policy.parameters())
        average = [parameter.detach().clone() for parameter in parameters] if self.policy_ema_decay > 0 else None
        for step in range(steps):
            batch_steps = self._rng.choice(usable, size=self.batch_size)
            chunks, valid = chunking.chunk_targets(buffer.actions, batch_steps, episode_ends, self.action_chunk, buffer.paused)
            batch = th.as_tensor(batch_steps, device=self.device)
            indicators = tokens[batch].clone()
            dropped = th.as_tensor(self._rng.random(self.batch_size) < self.indicator_dropout, device=self.device)
            indicators[dropped] = INDICATOR_DROPPED
            chunks_t, valid_t = th.as_tensor(chunks, device=self.device), th.as_tensor(valid, device=self.device)
            loss = (weights_t[batch] * self.policy.imitation_loss(observations[batch], chunks_t, valid_t, indicators)).mean()
            self.policy.optimizer.zero_grad()
            loss.backward()
            self.policy.optimizer.step()
            losses.append(loss.item())
            if average is not None:
                polyak_update(parameters, average, 1.0 - min(self.policy_ema_decay, (1 + step) / (10 + step)))
        if average is not None:
            with th.no_grad():
                for parameter, averaged in zip(parameters, average, strict=True):
                    parameter.copy_(averaged)
        self.policy.set_training_mode(False)
        self._n_updates += steps
        return float(np.mean(losses))

    def relabelled_episodes(self) -> np.ndarray:
        """
        The episodes this iteration labels and fits the policy on: all of them while the buffer holds at most
        ``relabel_steps`` steps; above it the newest iteration's episodes and a uniform random sample of the older
        ones, whole, up to ``relabel_steps`` steps in all.
        """
        buffer = self.episode_buffer
        every = np.arange(buffer.n_episodes)
        if self.relabel_steps is None or buffer.n_steps <= self.relabel_steps:
            return every
        lengths = buffer.episode_lengths
        newest = buffer.iterations == buffer.iterations.max()
        older = self._rng.permutation(every[~newest])
        room = self.relabel_steps - int(lengths[newest].sum())
        return np.sort(np.concatenate([every[newest], older[np.cumsum(lengths[older]) <= room]]))

    def _relabel_set(self) -> tuple[np.ndarray, EpisodeBuffer]:
        """The :meth:`relabelled_episodes` and a buffer of just them (the episode buffer itself when they are all)."""
        relabelled = self.relabelled_episodes()
        buffer = self.episode_buffer
        return relabelled, (buffer if len(relabelled) == buffer.n_episodes else buffer.subset(relabelled))

    def _reset_policy_for_fit(self) -> None:
        """With ``policy_reset``, every iteration's fit starts from fresh weights (pre-training does not)."""
        if self.policy_reset and self.iteration > 0:
            self.policy = self._make_policy()

    def train(self, policy_gradient_steps: int | None = None) -> dict[str, float]:
        """Fit on the episodes collected so far (after each collection, and once on the demonstrations)."""
        raise NotImplementedError

    def _pretrain(self) -> None:
        """The fit on the demonstrations alone, before the first iteration."""
        self.train(self.pretrain_gradient_steps)

    # -- the loop -------------------------------------------------------------------------------------------------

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
            dead_worker = _dead_worker_error(self.env, error, self.episode_buffer)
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


def _dead_worker_error(env: VecEnv, error: Exception, buffer: EpisodeBuffer | None) -> RuntimeError | None:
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
