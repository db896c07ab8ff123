"""RayVecEnv against SubprocVecEnv and DummyVecEnv, measured in one run on this machine: RecapReach-v0 env steps per
second with random actions and with RECAP collecting (its requests included), and the Ray call's overhead per step
as ``envs_per_actor`` grows.

    python -m benchmarks.bench_ray --envs 16 --envs-per-actor 1 2 4 8 16 --output benchmarks/results/bench_ray.jsonl

The host's speed drifts between measurements a minute apart (a shared 2-core machine): ``--rounds R`` measures every
VecEnv R times, interleaved, and reports each round's ratios with their median.

RayVecEnv is measured with both of its transports: a Ray task per actor per step (``ray_tasks_...``, the default)
and a compiled graph per actor (``ray_compiled_...``, ``compiled_graph=True``). SB3's SubprocVecEnv runs one env per process,
so two peers are measured for RayVecEnv's 2 actors x 8 envs: SubprocVecEnv with 16 processes, and the issue's own
peer, 2 processes x 8 envs (:class:`GroupedSubprocVecEnv`, which RECAP collects on as on RayVecEnv). The local Ray
has this machine's CPUs; every actor asks for a fraction of one so that any ``envs_per_actor`` fits. ``--envs``
must be a multiple of 8.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import statistics
import time
from collections import defaultdict
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

import sb3_recap  # noqa: F401  (registers RecapReach-v0)
from sb3_recap.common.ray_vec_env import LOCAL_RAY_SYSTEM_CONFIG, RayVecEnv
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert
from sb3_recap.recap import RECAP
from study.reporting import report


def make(kind: str, n_envs: int, envs_per_actor: int, seed: int = 0) -> VecEnv:
    """RecapReach-v0 robots, each with its own human (an import string: one expert per env, whatever the VecEnv)."""
    vec_env_cls, vec_env_kwargs = {
        "dummy": (DummyVecEnv, {}),
        "subproc": (SubprocVecEnv, {}),
        "ray_tasks": (RayVecEnv, {"envs_per_actor": envs_per_actor, "actor_options": {"num_cpus": 0.01}}),
        "ray_compiled": (
            RayVecEnv,
            {"envs_per_actor": envs_per_actor, "actor_options": {"num_cpus": 0.01}, "compiled_graph": True},
        ),
    }[kind]
    human = dict(expert="sb3_recap.envs:ReachExpert", expert_kwargs={"noise": 1.0}, trigger="requests")
    return make_vec_env(
        "RecapReach-v0",
        n_envs=n_envs,
        seed=seed,
        vec_env_cls=vec_env_cls,
        vec_env_kwargs=vec_env_kwargs,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs=human,
    )


class GroupedEnvs(gym.Env):
    """
    ``n_envs`` of :func:`make`'s envs stepped together as one gym env (a DummyVecEnv inside, which resets them), so
    that SB3's SubprocVecEnv, one env per process, holds several per process. Its observations and actions are
    blocks of shape (n_envs, ...); :class:`GroupedSubprocVecEnv` unpacks them.
    """

    def __init__(self, n_envs: int, seed: int):
        self.envs = make("dummy", n_envs, 1, seed=seed)
        observation, action = self.envs.observation_space, self.envs.action_space
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n_envs, *observation.shape), observation.dtype)
        self.action_space = gym.spaces.Box(np.stack([action.low] * n_envs), np.stack([action.high] * n_envs))

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:
            self.envs.seed(seed)
        return self.envs.reset(), {"reset_infos": self.envs.reset_infos}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        observations, rewards, dones, infos = self.envs.step(actions)
        return observations, 0.0, False, False, {"rewards": rewards, "dones": dones, "infos": infos}

    def call(self, local_indices: list[int], method: str, *args: Any, **kwargs: Any) -> list[Any]:
        """One of the inner DummyVecEnv's methods (``env_method``, ``get_attr``...) on some of its envs."""
        return getattr(self.envs, method)(*args, indices=local_indices, **kwargs)


class GroupedSubprocVecEnv(VecEnv):
    """
    The issue's SubprocVecEnv peer of RayVecEnv: ``n_envs // envs_per_process`` SB3 SubprocVecEnv processes of
    ``envs_per_process`` envs each (:class:`GroupedEnvs`), seen as ``n_envs`` envs, so that an algorithm runs on it
    as on RayVecEnv (``env_method`` and ``get_attr`` reach the env asked, one pipe message per process).
    """

    def __init__(self, n_envs: int, envs_per_process: int):
        self.per = envs_per_process
        seeds = range(0, n_envs, envs_per_process)
        self.processes = SubprocVecEnv([lambda seed=seed: GroupedEnvs(envs_per_process, seed) for seed in seeds])
        block_observation, block_action = self.processes.observation_space, self.processes.action_space
        observation_space = gym.spaces.Box(-np.inf, np.inf, block_observation.shape[1:], block_observation.dtype)
        action_space = gym.spaces.Box(block_action.low[0], block_action.high[0])
        super().__init__(n_envs, observation_space, action_space)

    def _located(self, indices: Any) -> dict[int, list[int]]:
        located: dict[int, list[int]] = {}
        for index in self._get_indices(indices):
            located.setdefault(index // self.per, []).append(index % self.per)
        return located

    def _call(self, indices: Any, method: str, *args: Any, **kwargs: Any) -> list[Any]:
        """The inner DummyVecEnv's ``method(*args, **kwargs)`` in each process holding one of ``indices``, on those
        envs; the answers in ``indices`` order."""
        answers = {
            process: iter(self.processes.env_method("call", local, method, *args, indices=[process], **kwargs)[0])
            for process, local in self._located(indices).items()
        }
        return [next(answers[index // self.per]) for index in self._get_indices(indices)]

    def reset(self) -> np.ndarray:
        # each process's GroupedEnvs seeds its envs from its first env's seed, as DummyVecEnv.seed counts them
        self.processes._seeds = [self._seeds[start] for start in range(0, self.num_envs, self.per)]
        observations = self.processes.reset()
        self.reset_infos = [info for block in self.processes.reset_infos for info in block["reset_infos"]]
        self._reset_seeds()
        return observations.reshape(self.num_envs, *self.observation_space.shape)

    def step_async(self, actions: np.ndarray) -> None:
        self.processes.step_async(np.asarray(actions).reshape(-1, self.per, *self.action_space.shape))

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        observations, _, _, blocks = self.processes.step_wait()
        rewards = np.concatenate([block["rewards"] for block in blocks])
        dones = np.concatenate([block["dones"] for block in blocks])
        infos = [info for block in blocks for info in block["infos"]]
        return observations.reshape(self.num_envs, *self.observation_space.shape), rewards, dones, infos

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        return self._call(indices, "env_method", method_name, *method_args, **method_kwargs)

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return self._call(indices, "get_attr", attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for process, local in self._located(indices).items():
            self.processes.env_method("call", local, "set_attr", attr_name, value, indices=[process])

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> list[bool]:
        return self._call(indices, "env_is_wrapped", wrapper_class)

    def close(self) -> None:
        self.processes.close()


def random_steps_per_second(venv: VecEnv, steps: int) -> float:
    """Env steps per second under random actions."""
    generator = np.random.default_rng(0)
    actions = generator.uniform(-1, 1, size=(steps, venv.num_envs, *venv.action_space.shape)).astype(np.float32)
    venv.reset()
    for action in actions[:20]:  # warm-up: first calls pay the imports and connections
        venv.step(action)
    started = time.perf_counter()
    for action in actions:
        venv.step(action)
    return steps * venv.num_envs / (time.perf_counter() - started)


class Timer(BaseCallback):
    """Wall-clock of the collection alone (the first env step after the demonstrations starts it)."""

    def __init__(self):
        super().__init__()
        self.started, self.steps = None, 0

    def _on_rollout_start(self) -> None:
        self.started, self.steps = time.perf_counter(), 0

    def _on_step(self) -> bool:
        self.steps += self.training_env.num_envs
        return True

    def _on_rollout_end(self) -> None:
        self.seconds = time.perf_counter() - self.started


def recap_collection_steps_per_second(venv: VecEnv, steps: int) -> float:
    """RECAP (requests, failure points) collecting ``steps`` env steps after a tiny pre-training: steps per second."""
    model = RECAP(
        "MlpPolicy",
        venv,
        expert=ReachExpert(noise=1.0),
        intervention="requests",
        labeling="failure_point",
        n_steps=steps,
        n_demo_episodes=venv.num_envs,
        pretrain_gradient_steps=10,
        n_iterations=1,
        seed=0,
    )
    model.train = lambda *args, **kwargs: {}  # the collection is measured, not the fit
    timer = Timer()
    model.learn(10**9, callback=timer)
    return timer.steps / timer.seconds


def recap_learn_seconds(venv: VecEnv, timesteps: int) -> float:
    """Wall-clock of a whole ``RECAP.learn`` (demonstrations, collection and fits) with the defaults, requests and
    failure points: the learner's fits run while the actors wait, so a transport that spins shows here."""
    model = RECAP("MlpPolicy", venv, expert=ReachExpert(noise=1.0), intervention="requests", labeling="failure_point", seed=0)
    started = time.perf_counter()
    model.learn(timesteps)
    return time.perf_counter() - started


def busy_learner() -> None:
    """A training run's load, beside the measurement: an MLP fitted with Adam on one thread, until killed."""
    th.set_num_threads(1)
    network = th.nn.Sequential(th.nn.Linear(64, 256), th.nn.ReLU(), th.nn.Linear(256, 256), th.nn.ReLU(), th.nn.Linear(256, 7))
    optimizer = th.optim.Adam(network.parameters())
    inputs = th.randn(256, 64)
    while True:
        loss = network(inputs).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--envs-per-actor", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    parser.add_argument("--steps", type=int, default=300, help="vectorised steps per random-action measurement")
    parser.add_argument("--recap-steps", type=int, default=4000, help="env steps of RECAP's collection per measurement")
    parser.add_argument("--rounds", type=int, default=1, help="measurements of every VecEnv, interleaved")
    parser.add_argument("--learn-steps", type=int, default=0, help="also time RECAP.learn for this many env steps (2 x 8)")
    parser.add_argument(
        "--worker-niceness", type=int, default=LOCAL_RAY_SYSTEM_CONFIG["worker_niceness"], help="15: Ray's own default"
    )
    parser.add_argument("--busy", type=int, default=0, help="processes fitting an MLP beside the measurement (a shared host)")
    parser.add_argument("--output")
    args = parser.parse_args()
    if args.rounds < 1 or 8 not in args.envs_per_actor or args.envs % 8:
        parser.error("--rounds must be >= 1, --envs-per-actor must include 8 and --envs be a multiple of 8 (the 2 x 8 peers)")
    th.set_num_threads(1)
    import ray

    niceness = {"worker_niceness": args.worker_niceness}
    ray.init(num_cpus=os.cpu_count(), include_dashboard=False, logging_level="ERROR", _system_config=niceness)
    row = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs", "envs": args.envs}
    row["ray_worker_niceness"] = args.worker_niceness
    if args.busy:
        row["busy_processes"] = args.busy
    busy = [multiprocessing.get_context("spawn").Process(target=busy_learner, daemon=True) for _ in range(args.busy)]
    for process in busy:
        process.start()
    grouped = f"subproc_{args.envs // 8}x8"
    transports = ("ray_tasks", "ray_compiled")
    kinds = [("dummy", 1), ("subproc", 1), ("subproc_grouped", 8)]
    kinds += [(transport, per) for transport in transports for per in args.envs_per_actor]
    random, collecting, learning = defaultdict(list), defaultdict(list), defaultdict(list)
    for round_index in range(args.rounds):
        for kind, per in kinds:
            name = {"dummy": "dummy", "subproc": "subproc", "subproc_grouped": grouped}.get(kind, f"{kind}_{per}_per_actor")
            venv = GroupedSubprocVecEnv(args.envs, per) if kind == "subproc_grouped" else make(kind, args.envs, per)
            try:
                random[name].append(random_steps_per_second(venv, args.steps))
                if per == 8 or kind in ("dummy", "subproc"):
                    collecting[name].append(recap_collection_steps_per_second(venv, args.recap_steps))
                if per == 8 and args.learn_steps:
                    learning[name].append(recap_learn_seconds(venv, args.learn_steps))
                    print(f"round {round_index} {name}: RECAP.learn {learning[name][-1]:.1f} s", flush=True)
            finally:
                venv.close()
            recap = collecting[name][-1] if name in collecting else float("nan")
            print(f"round {round_index} {name}: {random[name][-1]:.0f} random steps/s, {recap:.0f} RECAP steps/s", flush=True)
    medians = {name: statistics.median(values) for name, values in random.items()}
    row["rounds"] = args.rounds
    row["random_steps_per_second"] = {name: round(value) for name, value in medians.items()}
    row["recap_collection_steps_per_second"] = {name: round(statistics.median(values)) for name, values in collecting.items()}
    if args.learn_steps:
        row["learn_steps"] = args.learn_steps
        row["recap_learn_seconds"] = {name: round(statistics.median(values), 1) for name, values in learning.items()}
        for transport in transports:  # the peer's seconds over Ray's: above 1, Ray is faster
            ratios = [peer / ray for ray, peer in zip(learning[f"{transport}_8_per_actor"], learning[grouped], strict=True)]
            row[f"{transport}_2x8_vs_{grouped}_learn_speed"] = round(statistics.median(ratios), 3)
    for transport in transports:
        for peer in ("subproc", grouped):
            for label, rates in (("random", random), ("recap", collecting)):
                ratios = [ray / other for ray, other in zip(rates[f"{transport}_8_per_actor"], rates[peer], strict=True)]
                key = f"{transport}_2x8_vs_{peer}_{label}"
                row[key] = round(statistics.median(ratios), 3)  # the median of the rounds' ratios
                if args.rounds > 1:
                    row[f"{key}_rounds"] = [round(ratio, 3) for ratio in ratios]
    # the Ray call's cost, per env step: the time of an env step on Ray minus on DummyVecEnv (same envs, same process work)
    dummy_seconds = 1 / medians["dummy"]
    for transport in transports:
        row[f"{transport}_overhead_us_per_env_step"] = {
            per: round(1e6 * (1 / medians[f"{transport}_{per}_per_actor"] - dummy_seconds), 1) for per in args.envs_per_actor
        }
    for process in busy:
        process.terminate()
    report(row, args.output)


if __name__ == "__main__":
    main()
