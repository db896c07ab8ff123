"""RECAP speed, measured as ratios in one run on this machine.

1. One batched forward of the value ensemble (5 members) against a single member, at the batch sizes the
   algorithm uses (one robot per step, a few envs, a training minibatch).
2. ``RECAP.learn`` env steps per second against SB3 PPO's ``learn`` on RecapReach-v0 at the same budget.
3. Collection env steps per second with ``intervention="requests"`` (the ensemble's u(s) on every step, theta set
   so high that nobody is called: the cost of asking, not of the expert) against ``intervention="none"``, both on
   the same InterventionWrapper-ed envs, in alternated pairs; the median ratio and its range over the pairs, and the
   share of the collection's time spent asking (timed inside the loop: steadier than the ratio on a drifting host).

4. ``RECAP.learn`` for RECAP+both (failure points + requests) with the searched defaults against the same run with
   the first study's fitting and labelling settings (``FIRST_STUDY_SETTINGS``): what the longer policy fit costs.

    python -m benchmarks.bench_recap [--timesteps 20000] [--learn-only | --micro-only]
    python -m benchmarks.bench_recap --micro-only --env RecapMW-pick-place-v3   # the cost of asking on Meta-World

``--env`` sets the env of the collection comparison (3), with its human (``ReachExpert``, or the Meta-World task's
``MetaWorldExpert``).
"""

import argparse
import platform
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert
from sb3_recap.recap.critics import DEFAULT_CRITIC_NET_ARCH, ValueEnsemble

# The policy-fit and labelling defaults of the first study (2026-12-12), before the search of issue 15.
FIRST_STUDY_SETTINGS = dict(
    learning_rate=3e-4,
    policy_epochs=None,
    policy_gradient_steps=500,
    policy_reset=False,
    pretrain_gradient_steps=2000,
    advantage_n_steps=None,
    positive_fraction=0.3,
    indicator_dropout=0.3,
    policy_ema_decay=0.0,  # the last iterate, plain conditioning and an ordinary last fit: the defaults then
    guidance=1.0,
    final_policy_epochs=None,
)


def human_for(env_id: str):
    """The scripted human of ``env_id``: RecapReach's, or the Meta-World task's."""
    if env_id.startswith("RecapMW-"):
        from sb3_recap.envs import MetaWorldExpert

        return MetaWorldExpert(env_id.removeprefix("RecapMW-"), seed=0)
    return ReachExpert()


def forward_seconds(ensemble: ValueEnsemble, batch_size: int, repeats: int) -> float:
    observations = th.randn(batch_size, ensemble.observation_dim)
    with th.no_grad():
        for _ in range(10):
            ensemble.member_values(observations)
        start = time.perf_counter()
        for _ in range(repeats):
            ensemble.member_values(observations)
    return (time.perf_counter() - start) / repeats


def learn_fps(model, timesteps: int) -> float:
    start = time.perf_counter()
    model.learn(timesteps)
    return model.num_timesteps / (time.perf_counter() - start)


def collection_fps(model: RECAP, n_steps: int) -> tuple[float, float]:
    """
    Env steps per second of collect_rollouts alone (no training), after a warm-up, and the share of that time spent in
    the robot's decision before each step (``_before_env_step``: the request signals and their test).
    """
    model._setup_learn(n_steps, None)
    callback = model._init_callback(None)
    model.collect_rollouts(model.env, callback, 200)
    decision_seconds = 0.0
    decide = model._before_env_step

    def timed_decision(*args, **kwargs) -> None:
        nonlocal decision_seconds
        start = time.perf_counter()
        decide(*args, **kwargs)
        decision_seconds += time.perf_counter() - start

    model._before_env_step = timed_decision
    try:
        start = time.perf_counter()
        model.collect_rollouts(model.env, callback, n_steps)
        seconds = time.perf_counter() - start
    finally:
        del model._before_env_step
    return n_steps / seconds, decision_seconds / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--collection-steps", type=int, default=2000)
    parser.add_argument("--collection-repeats", type=int, default=9, help="alternated pairs of collection runs")
    parser.add_argument("--env", default="RecapReach-v0", help="the env of the collection comparison")
    parser.add_argument("--learn-only", action="store_true", help="only the learn() comparisons (3 and 4)")
    parser.add_argument("--micro-only", action="store_true", help="only the forward and collection comparisons (1 and 3)")
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {th.get_num_threads()} torch threads, torch {th.__version__}")
    if not args.learn_only:
        micro_benchmarks(args)
    if not args.micro_only:
        learn_benchmarks(args)


def micro_benchmarks(args: argparse.Namespace) -> None:
    """The value ensemble's forward and the cost of asking during collection."""
    print("\nvalue ensemble forward (default critic size), 5 members vs 1 member:")
    five = ValueEnsemble(24, n_critics=5, net_arch=DEFAULT_CRITIC_NET_ARCH)
    one = ValueEnsemble(24, n_critics=1, net_arch=DEFAULT_CRITIC_NET_ARCH)
    for batch_size in (1, 8, 256):
        t5, t1 = forward_seconds(five, batch_size, args.repeats), forward_seconds(one, batch_size, args.repeats)
        print(f"  batch {batch_size:>4}: 5 members {t5 * 1e6:8.1f} us, 1 member {t1 * 1e6:8.1f} us, ratio {t5 / t1:.2f}")

    print(f"\ncollection only (no training) on {args.env}, 5 critics:")
    for n_envs in (1, 8):
        # the same wrapped envs for both, so that the difference is the cost of computing u(s) and asking

        def wrapped_envs(n_envs: int = n_envs):
            return make_vec_env(
                args.env,
                n_envs=n_envs,
                seed=0,
                wrapper_class=InterventionWrapper,
                wrapper_kwargs={"expert": human_for(args.env), "trigger": "requests"},
            )

        none = RECAP("MlpPolicy", wrapped_envs(), intervention="none", seed=0)
        requests = RECAP(
            "MlpPolicy",
            wrapped_envs(),
            intervention="requests",
            expert=human_for(args.env),
            request_kwargs=dict(threshold=1e9),
            seed=0,
        )
        # alternated pairs, the order swapped each time: the host's speed drifts by more than the difference measured
        ratios, speeds, shares = [], [], []
        for repeat in range(args.collection_repeats):
            order = (none, requests) if repeat % 2 == 0 else (requests, none)
            measured = {id(model): collection_fps(model, args.collection_steps) for model in order}
            speeds.append((measured[id(none)][0], measured[id(requests)][0]))
            ratios.append(measured[id(requests)][0] / measured[id(none)][0])
            shares.append(measured[id(requests)][1])
        fps_none, fps_requests = np.median(speeds, axis=0)
        print(
            f"  {n_envs} env(s): none {fps_none:7.0f} steps/s, requests {fps_requests:7.0f} steps/s (medians); ratio median "
            f"{np.median(ratios):.2f}, {min(ratios):.2f}-{max(ratios):.2f} over {len(ratios)} pairs  (target >= 0.9)"
        )
        print(
            f"    asking's share of the collection with requests: median {np.median(shares):.3f}, "
            f"{min(shares):.3f}-{max(shares):.3f}; {np.median(shares) / fps_requests * n_envs * 1e6:.0f} us a vector step"
        )


def learn_benchmarks(args: argparse.Namespace) -> None:
    """RECAP's learn() against SB3 PPO's, and RECAP+both with the searched defaults against the first study's."""
    print(f"\nlearn() on RecapReach-v0, {args.timesteps} env steps, one env, defaults:")
    recap = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(noise=1.0, seed=0), seed=0)
    recap_fps = learn_fps(recap, args.timesteps)
    ppo = PPO("MlpPolicy", gym.make("RecapReach-v0", reward_type="dense"), seed=0)
    ppo_fps = learn_fps(ppo, args.timesteps)
    print(f"  RECAP (20 demos, passive corrections): {recap_fps:7.0f} env steps/s")
    print(f"  SB3 PPO (MlpPolicy defaults, dense reward): {ppo_fps:7.0f} env steps/s")
    print(f"  ratio RECAP / PPO: {recap_fps / ppo_fps:.2f}  (target >= 1)")

    print(f"\nRECAP+both (failure points, requests), {args.timesteps} env steps: searched defaults vs first study's")
    both = dict(labeling="failure_point", intervention="requests", seed=0)
    searched = learn_fps(RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(noise=1.0, seed=0), **both), args.timesteps)
    first = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(noise=1.0, seed=0),
        **group_arguments(RECAP, {**both, **FIRST_STUDY_SETTINGS}),
    )
    first_fps = learn_fps(first, args.timesteps)
    print(
        f"  searched defaults: {args.timesteps / searched:6.1f} s ({searched:5.0f} env steps/s, {searched / ppo_fps:.2f}x PPO)"
    )
    print(
        f"  first study's:     {args.timesteps / first_fps:6.1f} s ({first_fps:5.0f} env steps/s, "
        f"{first_fps / ppo_fps:.2f}x PPO)"
    )
    print(f"  time ratio searched / first: {first_fps / searched:.2f}  (target <= 1.5)")


if __name__ == "__main__":
    main()
