"""RECAP as one more ``--algo`` of rl-baselines3-zoo: ALGOS, an Optuna sampler, and config checks."""

from __future__ import annotations

import argparse
import inspect
import os
import pathlib
from typing import Any

import numpy as np
import optuna
import rl_zoo3.train
import yaml
from rl_zoo3 import hyperparams_opt, utils
from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_recap.common.argument_groups import group_arguments, group_of
from sb3_recap.common.evaluation import evaluate_success_rate
from sb3_recap.common.ray_vec_env import RayVecEnv, import_ray
from sb3_recap.common.utils import signals_deferred
from sb3_recap.hg_dagger import HGDAgger
from sb3_recap.recap import RECAP
from sb3_recap.sacfd import SACfD

# The algorithms whose zoo configs are checked key by key, and whose -optimize trials are scored by success.
CHECKED_ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"recap": RECAP, "hg_dagger": HGDAgger}
# -optimize for these: each trial trains on this many seeds (--seed, --seed + 1, ...) and scores the mean success
TUNING_SEEDS_PER_TRIAL = 2
# evaluation episodes of a run seeded s are seeded EVALUATION_SEED_OFFSET + s, apart from every training seed
EVALUATION_SEED_OFFSET = 10_000

# Keys the zoo's ExperimentManager consumes itself before constructing the algorithm.
ZOO_KEYS = {
    "n_timesteps",
    "n_envs",
    "normalize",
    "env_wrapper",
    "vec_env_wrapper",
    "callback",
    "frame_stack",
    "monitor_kwargs",
    "env_kwargs",
    "eval_env_kwargs",
    "policy",
    "policy_kwargs",
}


def recap_hyperparameters(algorithm: type[BaseAlgorithm] = RECAP) -> dict[str, inspect.Parameter]:
    """The algorithm's constructor keywords (what a zoo YAML may set), excluding the ones the zoo passes itself."""
    parameters = dict(inspect.signature(algorithm.__init__).parameters)
    for internal in ("self", "env", "_init_setup_model", "tensorboard_log", "verbose", "seed", "device"):
        parameters.pop(internal, None)
    return parameters


def check_recap_config(hyperparams: dict[str, Any], source: str = "config", algorithm: type[BaseAlgorithm] = RECAP) -> None:
    """
    Fail fast, before any env or training: every key must be a keyword of ``algorithm`` (RECAP or HGDAgger), a key
    of one of its groups (``critic_kwargs``, ...: given on its own, it is merged into its group) or a zoo key; every
    key inside a group must be one of that group's; and every value must have its default's type (numbers may be int
    or float; None and "auto" where the default allows them).

    :raises ValueError: one line naming the key and what is allowed.
    """
    allowed = recap_hyperparameters(algorithm)
    groups: dict[str, dict[str, Any]] = getattr(algorithm, "argument_groups", {})
    name = algorithm.__name__
    for key, value in hyperparams.items():
        if key in ZOO_KEYS:
            continue
        group = group_of(groups, key)
        if key not in allowed and group is not None:  # a group's key on its own: merged into its group
            _check_type(f"{source}: {name} {group}", key, value, groups[group][key])
            continue
        if key not in allowed:
            names = sorted(set(allowed) | ZOO_KEYS)
            raise ValueError(f"{source}: unknown {name} hyperparameter {key!r}; allowed: {', '.join(names)}")
        if key in groups and value is not None:
            if not isinstance(value, dict):
                raise ValueError(f"{source}: {name} hyperparameter {key!r} must be a dict of {', '.join(groups[key])}")
            for inner, inner_value in value.items():
                if inner not in groups[key]:
                    raise ValueError(f"{source}: {name}'s {key} has no key {inner!r}; its keys: {', '.join(groups[key])}")
                _check_type(f"{source}: {name} {key}", inner, inner_value, groups[key][inner])
            continue
        _check_type(f"{source}: {name} hyperparameter", key, value, allowed[key].default)


def _check_type(what: str, key: str, value: Any, default: Any) -> None:
    """A value of ``default``'s type, with the exceptions :func:`check_recap_config` names."""
    if default is None or value is None or isinstance(value, str) and value.startswith(("lin_", "sb3_recap")):
        return
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, (int, float)):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if key == "threshold":
            ok = ok or value == "auto"
    elif isinstance(default, str):
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        ok = isinstance(value, str) or (number and (key == "threshold" or default == "auto"))  # "auto" or a number
    else:
        ok = True
    if not ok:
        raise ValueError(
            f"{what} {key!r} must be a {type(default).__name__} like its default {default!r}, got {value!r} "
            f"({type(value).__name__})"
        )


def sample_policy_fit_params(trial: optuna.Trial) -> dict[str, Any]:
    """The policy-fit part of the search, the same for RECAP and its HG-DAgger peer."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-3, log=True),
        "policy_epochs": trial.suggest_categorical("policy_epochs", [10, 20, 40]),
        "policy_reset": trial.suggest_categorical("policy_reset", [False, True]),
        "pretrain_gradient_steps": trial.suggest_categorical("pretrain_gradient_steps", [500, 2000]),
        "policy_ema_decay": trial.suggest_categorical("policy_ema_decay", [0.0, 0.99, 0.995, 0.999]),
    }


def sample_recap_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna search space for RECAP (rl_zoo3's sampler signature): the policy fit and the labelling."""
    return {
        **sample_policy_fit_params(trial),
        "advantage_n_steps": trial.suggest_categorical("advantage_n_steps", [1, 3, 10, None]),
        "positive_fraction": trial.suggest_float("positive_fraction", 0.2, 0.6),
        "correction_labels": trial.suggest_categorical("correction_labels", ["positive", "advantage"]),
        "indicator_dropout": trial.suggest_float("indicator_dropout", 0.1, 0.4),
    }


def sample_hg_dagger_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna search space for the HG-DAgger peer: the same policy fit as RECAP's, and the minibatch and iteration sizes
    in place of RECAP's labelling (as many dimensions)."""
    return {
        **sample_policy_fit_params(trial),
        "batch_size": trial.suggest_categorical("batch_size", [128, 256, 512]),
        "n_steps": trial.suggest_categorical("n_steps", [1000, 2000, 4000]),
    }


def convert_recap_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """The sampled values as RECAP's keywords (each in its group)."""
    return group_arguments(RECAP, sampled_params)


def convert_hg_dagger_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """The sampled values as HGDAgger's keywords (each in its group)."""
    return group_arguments(HGDAgger, sampled_params)


METAWORLD_PREFIX = "RecapMW-"
# the section a Meta-World env without a section of its own takes, with its task filled in where the expert is named
METAWORLD_TEMPLATE = "RecapMW-<task>"


def config_section(sections: dict[str, Any], env_id: str) -> dict[str, Any] | None:
    """
    The hyperparameters of ``env_id`` in a zoo YAML's ``sections``: its own section, or for a ``RecapMW-<task>`` env
    the ``RecapMW-<task>`` template with every ``task: <task>`` filled in, or rl_zoo3's ``default``; None: none.
    """
    if env_id in sections:
        return sections[env_id]
    if env_id.startswith(METAWORLD_PREFIX) and METAWORLD_TEMPLATE in sections:
        task = env_id[len(METAWORLD_PREFIX) :]

        def fill(value: Any) -> Any:
            if isinstance(value, dict):
                return {key: task if key == "task" and item == "<task>" else fill(item) for key, item in value.items()}
            if isinstance(value, list):
                return [fill(item) for item in value]
            return value

        return fill(sections[METAWORLD_TEMPLATE])
    return sections.get("default")


class RecapExperimentManager(ExperimentManager):
    """
    rl_zoo3's ExperimentManager, with ``--save-replay-buffer`` also applying to the ``--save-freq`` checkpoints (for
    RECAP: the episodes, as ``.npz``), and, for RECAP and HG-DAgger, ``-optimize`` trials scored by what the study
    measures: each trial trains ``TUNING_SEEDS_PER_TRIAL`` seeded runs (``--seed``, ``--seed + 1``, ...) and scores
    their mean success on ``--eval-episodes`` seeded episodes with no human; the pruner sees the running mean after
    each seed.
    """

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        gym_id = self.env_name.gym_id
        if gym_id.startswith(METAWORLD_PREFIX) and str(self.config).endswith((".yml", ".yaml")):
            with open(self.config) as file:
                sections = yaml.safe_load(file) or {}
            if gym_id not in sections and METAWORLD_TEMPLATE in sections:
                # rl_zoo3 reads its section by the env id: hand it a file that has one, the template filled in
                import tempfile

                with tempfile.NamedTemporaryFile("w", suffix=".yml", delete=False) as filled:
                    yaml.safe_dump({gym_id: config_section(sections, gym_id)}, filled)
                config, self.config = self.config, filled.name
                try:
                    return super().read_hyperparameters()
                finally:
                    self.config = config
                    os.unlink(filled.name)
        return super().read_hyperparameters()

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]):  # type: ignore[no-untyped-def]
        # a group's key given on its own (-params n_critics:10, or in the YAML) joins its group, over the YAML's value
        processed, *rest = super()._preprocess_hyperparams(hyperparams)
        return (group_arguments(utils.ALGOS[self.algo], processed, flat_wins=True), *rest)

    def _create_sampler(self, sampler_method: str) -> optuna.samplers.BaseSampler:
        # workers sharing a study (one --seed, the tuning seeds) must not propose the same trials: each seeds its own
        first_seed = self.seed
        self.seed = (first_seed + os.getpid()) % 2**31
        try:
            return super()._create_sampler(sampler_method)
        finally:
            self.seed = first_seed

    def objective(self, trial: optuna.Trial) -> float:
        if self.algo not in CHECKED_ALGORITHMS:
            return super().objective(trial)
        sampled = hyperparams_opt.HYPERPARAMS_SAMPLER[self.algo](trial, self.n_actions, self.n_envs, {})
        kwargs = group_arguments(utils.ALGOS[self.algo], {**self._hyperparams, **sampled}, flat_wins=True)
        first_seed, scores = self.seed, []
        try:
            for index in range(TUNING_SEEDS_PER_TRIAL):
                self.seed = first_seed + index  # create_envs seeds the envs with it
                env = self.create_envs(self.n_envs, no_log=True)
                model = utils.ALGOS[self.algo](env=env, seed=self.seed, verbose=0, device=self.device, **kwargs)
                try:
                    model.learn(self.n_timesteps, callback=utils.get_callback_list({"callback": self.specified_callbacks}))
                finally:
                    env.close()
                scores.append(
                    evaluate_success_rate(
                        model,
                        self.env_name.gym_id,
                        self.n_eval_episodes,
                        EVALUATION_SEED_OFFSET + self.seed,
                        **(self.eval_env_kwargs or {}),
                    )
                )
                trial.set_user_attr("success_per_seed", scores)
                trial.report(float(np.mean(scores)), step=index)
                if index + 1 < TUNING_SEEDS_PER_TRIAL and trial.should_prune():
                    raise optuna.exceptions.TrialPruned()
        finally:
            self.seed = first_seed
        return float(np.mean(scores))

    def save_trained_model(self, model: BaseAlgorithm) -> None:
        # the model and its episodes are one save: a Ctrl-C while "Saving to" is printed waits until both are on disk
        with signals_deferred():
            super().save_trained_model(model)

    def create_callbacks(self) -> None:
        super().create_callbacks()
        for callback in self.callbacks:
            if isinstance(callback, CheckpointCallback):
                callback.save_replay_buffer = self.save_replay_buffer


class RayExperimentManager(RecapExperimentManager):
    """``--vec-env ray``: the training envs in Ray actors (:class:`~sb3_recap.common.ray_vec_env.RayVecEnv`, on the
    cluster of ``RAY_ADDRESS`` or a local Ray), a Ray task per actor per step; the evaluation env stays in this
    process."""

    default_vec_env_cls = RayVecEnv  # rl_zoo3's hook: it replaces the --vec-env choice (Ray is imported only when built)
    compiled_graph = False

    def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False):  # type: ignore[no-untyped-def]
        vec_env_class, vec_env_kwargs = self.vec_env_class, self.vec_env_kwargs
        if eval_env:
            self.vec_env_class, self.vec_env_kwargs = DummyVecEnv, {}
        else:
            self.vec_env_kwargs = {**vec_env_kwargs, "compiled_graph": self.compiled_graph}
        try:
            return super().create_envs(n_envs, eval_env, no_log)
        finally:
            self.vec_env_class, self.vec_env_kwargs = vec_env_class, vec_env_kwargs


class CompiledRayExperimentManager(RayExperimentManager):
    """``--vec-env ray-compiled``: as ``--vec-env ray``, the actors stepped through Ray Compiled Graphs
    (``RayVecEnv(compiled_graph=True)``: faster where every actor and the learner have a core of their own)."""

    compiled_graph = True


RAY_MANAGERS = {"ray": RayExperimentManager, "ray-compiled": CompiledRayExperimentManager}


def register(vec_env: str = "dummy") -> None:
    """
    Make ``recap``, ``hg_dagger`` (the imitation peer) and ``sacfd`` (SAC with demonstrations and corrections)
    algorithms of rl_zoo3's train, exp_manager and enjoy (they share ``rl_zoo3.utils.ALGOS``); ``sacfd`` is tuned
    with SAC's sampler.
    """
    utils.ALGOS["recap"] = RECAP
    utils.ALGOS["sacfd"] = SACfD
    utils.ALGOS["hg_dagger"] = HGDAgger
    # what rl_zoo3.train.train() builds
    rl_zoo3.train.ExperimentManager = RAY_MANAGERS.get(vec_env, RecapExperimentManager)
    hyperparams_opt.HYPERPARAMS_SAMPLER["recap"] = sample_recap_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["recap"] = convert_recap_params
    hyperparams_opt.HYPERPARAMS_SAMPLER["hg_dagger"] = sample_hg_dagger_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["hg_dagger"] = convert_hg_dagger_params
    hyperparams_opt.HYPERPARAMS_SAMPLER["sacfd"] = hyperparams_opt.HYPERPARAMS_SAMPLER["sac"]
    hyperparams_opt.HYPERPARAMS_CONVERTER["sacfd"] = hyperparams_opt.HYPERPARAMS_CONVERTER["sac"]


def _flag_value(arguments: list[str], names: tuple[str, ...], default: str | None = None) -> str | None:
    for index, argument in enumerate(arguments):
        if argument in names and index + 1 < len(arguments):
            return arguments[index + 1]
    return default


def _command_line_hyperparams(arguments: list[str]) -> dict[str, Any]:
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("-params", "--hyperparams", type=str, nargs="+", action=utils.StoreDict, default={})
    known, _ = parser.parse_known_args(arguments)
    return known.hyperparams


def prepare_zoo_arguments(arguments: list[str], config_folder: str | pathlib.Path | None = None) -> list[str]:
    """
    Register RECAP, add ``--gym-packages sb3_recap`` and the default ``-conf <config_folder>/<algo>.yml``, take
    ``--vec-env ray`` or ``ray-compiled`` (the robots in Ray actors, :class:`RayExperimentManager`), and check the
    env id and (for RECAP) the config's keys and types before rl_zoo3 builds anything. A bad config exits with one
    line naming what is wrong.

    :param arguments: rl_zoo3 command-line arguments.
    :param config_folder: where the default configs are (``train.py`` passes the ``zoo_configs`` beside it); None:
        no default, the config comes from ``-conf`` or rl_zoo3's own hyperparameter files.
    :return: the arguments to hand to ``rl_zoo3.train.train``.
    """
    import gymnasium as gym

    import sb3_recap  # noqa: F401  (registers RecapReach-v0)

    arguments = list(arguments)
    vec_env = _flag_value(arguments, ("--vec-env",), "dummy")
    if vec_env in RAY_MANAGERS:  # not one of rl_zoo3's choices: its manager gets the Ray VecEnv, its parser "dummy"
        try:
            import_ray()
        except ImportError as error:
            raise SystemExit(f"train.py: error: --vec-env {vec_env}: {error}") from None
        arguments[arguments.index("--vec-env") + 1] = "dummy"
    register(vec_env)
    algo = _flag_value(arguments, ("--algo",), "ppo")
    env_id = _flag_value(arguments, ("--env",), "CartPole-v1")
    if "--gym-packages" not in arguments:
        arguments += ["--gym-packages", "sb3_recap"]
    config = _flag_value(arguments, ("-conf", "--conf-file"))
    default = None if config_folder is None else pathlib.Path(config_folder) / f"{algo}.yml"
    if config is None and default is not None and default.exists():
        config = str(default)
        arguments += ["-conf", config]
    try:
        if env_id not in gym.registry:
            raise ValueError(
                f"env {env_id!r} is not registered; sb3_recap registers RecapReach-v0 and RecapMW-<task> for every "
                "Meta-World v3 task"
            )
        if algo in CHECKED_ALGORITHMS and config is not None:
            with open(config) as file:
                sections = yaml.safe_load(file) or {}
            section = config_section(sections, env_id)
            if section is None:
                raise ValueError(f"{config} has no section for {env_id!r}; it has {sorted(sections)}")
            hyperparams = {**section, **_command_line_hyperparams(arguments)}
            check_recap_config(hyperparams, source=f"{config} [{env_id}]", algorithm=CHECKED_ALGORITHMS[algo])
    except (ValueError, OSError) as error:
        raise SystemExit(f"train.py: error: {error}") from None
    return arguments
