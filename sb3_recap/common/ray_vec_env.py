"""Robots past one machine: an SB3 VecEnv whose envs live in Ray actors, restarted when they die."""

from __future__ import annotations

import functools
import logging
import math
import os
import pickle
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_recap.common.utils import check_bool, check_int

logger = logging.getLogger(__name__)

# Ray runs its workers at niceness 15, below the learner, whose spinning read of a compiled graph then starves them on
# a busy host (with one busy process beside them, 914 env steps/s at 15 against 3,844 at 0: benchmarks/bench_ray.py)
LOCAL_RAY_SYSTEM_CONFIG = {"worker_niceness": 0}

INSTALL_HINT = "RayVecEnv needs Ray: pip install 'sb3-recap[fleet]' (or pip install 'ray>=2.40')"


def import_ray() -> Any:
    """Ray, or an ImportError that says how to install it (it is an optional extra)."""
    try:
        import ray
    except ImportError as error:
        raise ImportError(INSTALL_HINT) from error
    return ray


def record_fleet_faults(logger: Any, env: VecEnv | None) -> None:
    """Log ``fleet/lost_episodes`` and ``fleet/actor_restarts`` when ``env`` (or the VecEnv it wraps) is a RayVecEnv."""
    inner = None if env is None else env.unwrapped
    if isinstance(inner, RayVecEnv):
        logger.record("fleet/lost_episodes", inner.lost_episodes)
        logger.record("fleet/actor_restarts", inner.restarts)


class _DeadActorTeardownFilter(logging.Filter):
    """Drops Ray's traceback for a compiled graph that cannot cancel its loop on an actor that died: the actor was
    replaced, and the fault already has its own log line."""

    def filter(self, record: logging.LogRecord) -> bool:
        from ray.exceptions import RayActorError

        error = record.exc_info[1] if record.exc_info else None
        return not (record.getMessage() == "Error cancelling worker task" and isinstance(error, RayActorError))


def _quiet_dead_actor_teardowns() -> None:
    graph_logger = logging.getLogger("ray.dag.compiled_dag_node")
    if not any(isinstance(existing, _DeadActorTeardownFilter) for existing in graph_logger.filters):
        graph_logger.addFilter(_DeadActorTeardownFilter())


def _niceness() -> int:
    """This process's niceness (0 where the OS has none: Windows)."""
    return os.nice(0) if hasattr(os, "nice") else 0


def _dumps(value: Any) -> bytes:
    """``value`` as pickle bytes: the C pickler (1.6x as fast as cloudpickle's on 8 envs' step answers), and cloudpickle
    for what only it can pickle (a lambda in an info, an instance of a class that is pickled by value)."""
    try:
        return pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    except (pickle.PicklingError, AttributeError, TypeError):
        return cloudpickle.dumps(value)


def _pickled_answer(method: Callable) -> Callable:
    """An actor method's answer as pickle bytes, as SubprocVecEnv's pipes carry it: Ray's own deserialisation gives
    read-only numpy arrays (spaces' bounds, observations), which torch and MuJoCo warn on."""

    @functools.wraps(method)
    def answer(*args: Any, **kwargs: Any) -> bytes:
        return _dumps(method(*args, **kwargs))

    return answer


class RobotGroup:
    """
    The envs of one Ray actor, stepped as SB3's SubprocVecEnv worker steps its env: ``done = terminated or
    truncated``, ``info["TimeLimit.truncated"]``, ``info["terminal_observation"]`` and the automatic reset.

    :param pickled_env_fns: ``cloudpickle.dumps`` of one function per env that builds it (the human's
        ``InterventionWrapper`` included). Pickled by hand, as SubprocVecEnv does: Ray's own deserialisation gives
        read-only numpy arrays, which MuJoCo (an expert's Jacobian buffers) refuses to write into; the answers
        travel pickled the same way.
    """

    def __init__(self, pickled_env_fns: bytes):
        from stable_baselines3.common.vec_env.patch_gym import _patch_env

        self.envs = [_patch_env(env_fn()) for env_fn in cloudpickle.loads(pickled_env_fns)]

    @_pickled_answer
    def spaces(self) -> tuple[gym.Space, gym.Space, str | None]:
        return self.envs[0].observation_space, self.envs[0].action_space, self.envs[0].render_mode

    @_pickled_answer
    def step(self, pickled_actions: bytes) -> list[tuple[Any, float, bool, dict, dict]]:
        """One step of every env; the actions come pickled (:meth:`RayVecEnv.step_async` says why)."""
        results = []
        # a copy: a read-only array in the driver would unpickle read-only
        for env, action in zip(self.envs, np.array(pickle.loads(pickled_actions)), strict=True):
            observation, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            reset_info: dict[str, Any] = {}
            if done:
                info["terminal_observation"] = observation
                observation, reset_info = env.reset()
            results.append((observation, reward, done, info, reset_info))
        return results

    @_pickled_answer
    def reset(self, seeds: list[int | None], options: list[dict]) -> list[tuple[Any, dict]]:
        return [
            env.reset(seed=seed, **({"options": option} if option else {}))
            for env, seed, option in zip(self.envs, seeds, options, strict=True)
        ]

    @_pickled_answer
    def env_method(self, local_indices: list[int], name: str, args: tuple, kwargs: dict) -> list[Any]:
        return [self.envs[local].get_wrapper_attr(name)(*args, **kwargs) for local in local_indices]

    @_pickled_answer
    def get_attr(self, local_indices: list[int], name: str) -> list[Any]:
        return [self.envs[local].get_wrapper_attr(name) for local in local_indices]

    def niceness(self) -> int:
        return _niceness()

    def has_attr(self, name: str) -> bool:
        try:
            for env in self.envs:
                env.get_wrapper_attr(name)
        except AttributeError:
            return False
        return True

    def set_attr(self, local_indices: list[int], name: str, value: Any) -> None:
        for local in local_indices:
            setattr(self.envs[local], name, value)

    @_pickled_answer
    def env_is_wrapped(self, local_indices: list[int], wrapper_class: type[gym.Wrapper]) -> list[bool]:
        from stable_baselines3.common.env_util import is_wrapped

        return [is_wrapped(self.envs[local], wrapper_class) for local in local_indices]

    @_pickled_answer
    def render(self) -> list[Any]:
        return [env.render() for env in self.envs]

    def close(self) -> None:
        for env in self.envs:
            env.close()


class RayVecEnv(VecEnv):
    """
    A VecEnv whose envs live in Ray actors, ``envs_per_actor`` each (the last may hold fewer), on this machine or a
    cluster: the drop-in for SubprocVecEnv once the robots outgrow one machine. A step is one call per actor, all
    in flight together. ``env_method``, ``get_attr``, ``set_attr``, ``env_is_wrapped``, ``seed``, ``reset``,
    ``render`` and ``close`` behave as SubprocVecEnv's, so :class:`~sb3_recap.common.fleet.Fleet` and every algorithm
    run on it unchanged.

    Faults: an actor that dies (killed, its node lost, or its env raising) or does not answer a step within
    ``step_timeout`` seconds is replaced by a fresh one built from the same env functions, and its envs are reset.
    Each of its envs ends that step with ``done=True`` and ``info["lost_episode"] = True`` (and
    ``TimeLimit.truncated``, so SB3's off-policy algorithms bootstrap instead of learning a failure): the episode in
    flight is dropped by RECAP and HG-DAgger, never stored, and counted in :attr:`lost_episodes` (logged as
    ``fleet/lost_episodes``). An episode that ended is never lost. Past ``max_restarts`` replacements in all, the
    step raises.

    Each actor unpickles its own copy of the env functions, as each SubprocVecEnv process does: an expert object
    passed in ``wrapper_kwargs`` is then one expert per actor, shared by its envs, so its noise (and the numbers)
    depend on the grouping. An import string (``expert="sb3_recap.envs:ReachExpert"``) gives every env its own.

    :param env_fns: one function per env, as for SubprocVecEnv (``make_vec_env(..., vec_env_cls=RayVecEnv)``).
    :param envs_per_actor: envs in each actor, >= 1: more envs share one call's cost.
    :param address: the Ray cluster to join (``"auto"``, ``"ray://head:10001"``...); None: ``RAY_ADDRESS`` if set,
        else a local Ray started here, its workers at niceness 0 (Ray's default, 15, puts the robots below the
        learner). Ignored when Ray is already initialised.
    :param actor_options: Ray options of each actor (``num_cpus``, ``resources``...); by default one CPU each. A
        fleet with more actors than the cluster has CPUs needs ``{"num_cpus": <fraction>}``.
    :param step_timeout: seconds an actor may take for one step before it is replaced (and for any other call
        before the VecEnv stops with an error).
    :param start_timeout: seconds an actor may take to start (a new worker process imports torch, MuJoCo...).
    :param max_restarts: most actor replacements over this VecEnv's life before the run stops with an error.
    :param compiled_graph: step through one Ray Compiled Graph per actor: the actions and answers travel through
        channels Ray sets up once (shared memory on one node), not a task per step. On an otherwise idle 2-core Xeon,
        2 actors x 8 envs made 0.86-1.18x the env steps per second of SB3's SubprocVecEnv with 2 processes x 8 envs,
        against 0.53-0.70x with tasks (``benchmarks/bench_ray.py``). Its readers spin while they wait (an idle actor
        shows 100% CPU, yielding), so the actors must not run below the learner's niceness: a local Ray started
        here runs them at 0; at Ray's default, 15, one busy process beside the run starves them (a warning says
        so). A whole ``RECAP.learn`` there was no faster than with tasks: the idle actors spin through the fits. For
        actors with a core each. False (the default): a Ray task per actor per step, about 1 ms a call, no spinning.
        Every other call (``reset``, ``env_method``...) is a task either way.
    """

    def __init__(
        self,
        env_fns: list[Callable[[], gym.Env]],
        envs_per_actor: int = 8,
        address: str | None = None,
        actor_options: dict[str, Any] | None = None,
        step_timeout: float = 60.0,
        start_timeout: float = 600.0,
        max_restarts: int = 100,
        compiled_graph: bool = False,
    ):
        check_int("envs_per_actor", envs_per_actor)
        check_int("max_restarts", max_restarts, minimum=0)
        check_bool("compiled_graph", compiled_graph)
        if not len(env_fns):
            raise ValueError("RayVecEnv needs at least one env function")
        for name, seconds in (("step_timeout", step_timeout), ("start_timeout", start_timeout)):
            if isinstance(seconds, bool) or not (isinstance(seconds, (int, float)) and seconds > 0 and math.isfinite(seconds)):
                raise ValueError(f"{name} must be a number of seconds > 0, got {seconds!r}")
        ray = import_ray()
        if not ray.is_initialized():
            local = address is None and not os.environ.get("RAY_ADDRESS")
            start = {"_system_config": LOCAL_RAY_SYSTEM_CONFIG} if local else {}
            ray.init(address=address, include_dashboard=False, logging_level=logging.WARNING, **start)
        self._ray = ray
        self._actor_class = ray.remote(RobotGroup).options(**{"num_cpus": 1, **(actor_options or {})})
        self.envs_per_actor = int(envs_per_actor)
        self.step_timeout = float(step_timeout)
        self.start_timeout = float(start_timeout)
        self.max_restarts = int(max_restarts)
        self.compiled_graph = bool(compiled_graph)
        if compiled_graph:
            _quiet_dead_actor_teardowns()
        starts = range(0, len(env_fns), self.envs_per_actor)
        self._groups = [list(range(start, min(start + self.envs_per_actor, len(env_fns)))) for start in starts]
        self._pickled_env_fns = [cloudpickle.dumps(list(env_fns[group[0] : group[-1] + 1])) for group in self._groups]
        self.actors = [self._actor_class.remote(pickled) for pickled in self._pickled_env_fns]
        self.lost_episodes = 0
        self.restarts = 0
        self.closed = False
        self._pending: list[Any] | None = None
        self._last_observations: list[Any] | None = None
        self._graphs: list[Any] = [None] * len(self.actors)
        observation_space, action_space, self.render_mode = self._call(0, "spaces", timeout=self.start_timeout)
        super().__init__(len(env_fns), observation_space, action_space)
        try:
            niceness = self._ray.get([actor.niceness.remote() for actor in self.actors], timeout=self.start_timeout)
        except self._ray.exceptions.RayActorError as error:
            raise RuntimeError(f"a RayVecEnv actor failed to start: {error}") from error
        if self.compiled_graph and max(niceness) > _niceness():
            warnings.warn(
                f"RayVecEnv(compiled_graph=True): the actors run at niceness {max(niceness)}, below this process's "
                f"{_niceness()}, so this process's spinning reads starve them (Ray's default worker niceness is 15). Start "
                "Ray with RAY_worker_niceness=0 (ray start, or the environment of ray.init), or use compiled_graph=False",
                stacklevel=2,
            )
        for actor in range(len(self.actors)):
            self._compile(actor)

    # -- where each env lives --------------------------------------------------------------------------------------

    def _locate(self, indices: VecEnvIndices) -> dict[int, list[int]]:
        """Actor -> the local indices of the wanted envs in it."""
        located: dict[int, list[int]] = {}
        for index in self._get_indices(indices):
            located.setdefault(index // self.envs_per_actor, []).append(index % self.envs_per_actor)
        return located

    def _describe(self, actor: int) -> str:
        group = self._groups[actor]
        return f"{group[0]}-{group[-1]}" if len(group) > 1 else str(group[0])

    def _get(self, ref: Any, timeout: float | None = None) -> Any:
        return cloudpickle.loads(self._ray.get(ref, timeout=timeout))

    def _call(self, actor: int, method: str, *args: Any, timeout: float | None = None) -> Any:
        """One method of one actor, waited for (a dead actor's error names it)."""
        try:
            return self._get(getattr(self.actors[actor], method).remote(*args), timeout=timeout or self.step_timeout)
        except self._ray.exceptions.RayActorError as error:
            envs = self._describe(actor)
            raise RuntimeError(f"RayVecEnv actor {actor} (envs {envs}) died during {method}: {error}") from error

    def _call_each(self, indices: VecEnvIndices, method: str, *args: Any) -> list[Any]:
        """``method(local indices, *args)`` on every actor holding one of ``indices``; the answers in ``indices`` order."""
        located = self._locate(indices)
        refs = {actor: getattr(self.actors[actor], method).remote(local, *args) for actor, local in located.items()}
        try:
            answers = {actor: iter(self._get(ref, timeout=self.step_timeout)) for actor, ref in refs.items()}
        except self._ray.exceptions.RayActorError as error:
            raise RuntimeError(f"a RayVecEnv actor died during {method}: {error}") from error
        return [next(answers[index // self.envs_per_actor]) for index in self._get_indices(indices)]

    # -- stepping and faults ---------------------------------------------------------------------------------------

    def _compile(self, actor: int) -> None:
        """The compiled graph that steps ``actor``'s envs (none when ``compiled_graph=False``)."""
        if self.compiled_graph:
            from ray.dag import InputNode

            with InputNode() as pickled_actions:
                step = self.actors[actor].step.bind(pickled_actions)
            self._graphs[actor] = step.experimental_compile()

    def _tear_down(self, actor: int) -> None:
        graph, self._graphs[actor] = self._graphs[actor], None
        if graph is not None:
            try:
                graph.teardown()
            except Exception as error:  # a dead actor's graph may fail to tear down: it is gone either way
                logger.debug("RayVecEnv actor %d: its compiled graph's teardown failed: %s", actor, error)

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        self._pending = []
        for actor, group in enumerate(self._groups):
            # pickled here: Ray serialises a bytes argument faster than an array (about 150 us a call less on a
            # 2-core Xeon, where a task's round trip is about 1.1 ms)
            pickled = _dumps(actions[group[0] : group[-1] + 1])
            try:
                graph = self._graphs[actor]
                self._pending.append(graph.execute(pickled) if graph is not None else self.actors[actor].step.remote(pickled))
            except self._ray.exceptions.RayError as error:  # a dead actor's channel refuses the actions
                self._pending.append(error)

    def step_wait(self) -> VecEnvStepReturn:
        assert self._pending is not None, "step_wait without step_async"
        pending, self._pending = self._pending, None
        deadline = time.perf_counter() + self.step_timeout
        results: list[tuple[Any, float, bool, dict, dict]] = []
        for actor, answer in enumerate(pending):
            try:
                if isinstance(answer, Exception):
                    raise answer
                results += self._get(answer, timeout=max(deadline - time.perf_counter(), 1e-3))
            except self._ray.exceptions.RayError as error:  # a timeout, a dead actor or a failed env: a fresh actor
                results += self._replace(actor, self._failure(error))
        observations, rewards, dones, infos, self.reset_infos = zip(*results, strict=True)
        self._last_observations = list(observations)
        return np.stack(observations), np.stack(rewards), np.stack(dones), list(infos)  # type: ignore[return-value]

    def _failure(self, error: Exception) -> str:
        """What went wrong with an actor's step, for the log line."""
        if isinstance(error, TimeoutError):
            return f"did not answer a step within step_timeout={self.step_timeout:g} s"
        if isinstance(error, self._ray.exceptions.RayActorError):
            return f"died ({type(error).__name__})"
        if isinstance(error, self._ray.exceptions.RayTaskError):
            return f"failed: its env raised {type(error.cause).__name__}: {error.cause}"
        return f"failed ({type(error).__name__}: {error})"

    def _replace(self, actor: int, failure: str) -> list[tuple[Any, float, bool, dict, dict]]:
        """A fresh actor for a failed one; its envs' episodes in flight end as lost."""
        envs = self._describe(actor)
        if self.restarts >= self.max_restarts:
            raise RuntimeError(
                f"RayVecEnv actor {actor} (envs {envs}) {failure}, and max_restarts={self.max_restarts} actors have "
                "been replaced already: stopping"
            )
        group = self._groups[actor]
        lost = len(group)
        logger.warning("RayVecEnv actor %d (envs %s) %s: replaced; %d episodes in flight lost", actor, envs, failure, lost)
        self._ray.kill(self.actors[actor], no_restart=True)
        self._tear_down(actor)  # after the kill: a graph whose actor still hangs in a step waits for it
        started = time.perf_counter()
        self.actors[actor] = self._actor_class.remote(self._pickled_env_fns[actor])
        self.restarts += 1
        self.lost_episodes += len(group)
        fresh = self._call(actor, "reset", [None] * len(group), [{}] * len(group), timeout=self.start_timeout)
        self._compile(actor)
        logger.info("RayVecEnv actor %d back after %.1f s", actor, time.perf_counter() - started)
        results = []
        for index, (observation, reset_info) in zip(group, fresh, strict=True):
            last = observation if self._last_observations is None else self._last_observations[index]
            info = {"lost_episode": True, "TimeLimit.truncated": True, "terminal_observation": last}
            results.append((observation, 0.0, True, info, reset_info))
        return results

    def reset(self) -> VecEnvObs:
        groups = zip(self.actors, self._groups, strict=True)
        refs = [
            actor.reset.remote([self._seeds[index] for index in group], [self._options[index] for index in group])
            for actor, group in groups
        ]
        results = [answer for ref in refs for answer in self._get(ref, timeout=self.step_timeout)]
        observations, self.reset_infos = zip(*results, strict=True)
        self._last_observations = list(observations)
        self._reset_seeds()
        self._reset_options()
        return np.stack(observations)

    # -- SubprocVecEnv's other methods -----------------------------------------------------------------------------

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any) -> list:
        return self._call_each(indices, "env_method", method_name, method_args, method_kwargs)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._call_each(indices, "get_attr", attr_name)

    def has_attr(self, attr_name: str) -> bool:
        return all(self._ray.get([actor.has_attr.remote(attr_name) for actor in self.actors], timeout=self.step_timeout))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        located = self._locate(indices)
        refs = [self.actors[actor].set_attr.remote(local, attr_name, value) for actor, local in located.items()]
        self._ray.get(refs, timeout=self.step_timeout)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._call_each(indices, "env_is_wrapped", wrapper_class)

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        refs = [actor.render.remote() for actor in self.actors]
        return [image for ref in refs for image in self._get(ref, timeout=self.step_timeout)]

    def close(self) -> None:
        """Close every env and end the actors (a step in flight, e.g. at Ctrl-C, is abandoned)."""
        if self.closed:
            return
        self.closed = True
        self._pending = None
        for actor in range(len(self.actors)):
            self._tear_down(actor)
        closing = [actor.close.remote() for actor in self.actors]
        self._ray.wait(closing, num_returns=len(closing), timeout=min(self.step_timeout, 10.0))
        for actor in self.actors:
            self._ray.kill(actor, no_restart=True)

    def statistics(self) -> dict[str, int]:
        """Actors, actor replacements and the episodes they lost."""
        return {"actors": len(self.actors), "restarts": self.restarts, "lost_episodes": self.lost_episodes}
