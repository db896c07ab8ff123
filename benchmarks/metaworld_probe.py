"""
One seeded RECAP (or HG-DAgger) run on a Meta-World task with the default lapsing human, evaluated on 100 seeded
episodes with no human; ``--bc`` stops after the demonstrations and the pre-training (behaviour cloning on them).
The model and its episodes are kept in ``--save DIR`` (offline_refit.py's layout). One JSON line per run on stdout.

    OMP_NUM_THREADS=1 python -m benchmarks.metaworld_probe pick-place-v3 --seed 0 --steps 30000 --intervention none --save D
    OMP_NUM_THREADS=1 python -m benchmarks.metaworld_probe pick-place-v3 --seed 0 --bc --save D
    OMP_NUM_THREADS=1 python -m benchmarks.metaworld_probe pick-place-v3 --seed 0 --human
    OMP_NUM_THREADS=1 python -m benchmarks.metaworld_probe push-v3 --seed 0 --bc --human-param noise=0 lapse_rate=0

``--eval-episodes`` (100, the study's) sets the final evaluation's episodes; a row on another number records it.
``--human-param`` changes the human (``MetaWorldExpert``'s keywords) for a diagnosis, such as a clean one.
``--curve-every N`` scores the policy of the moment every N env steps on ``--curve-episodes`` episodes (the same
seeds each time, none of the final evaluation's) and adds them to the row as ``curve``: the learning curve against
env steps and against human steps. ``--checkpoint-every N`` (with ``--save``) keeps the model of the moment every N
env steps in ``SAVE/checkpoints`` (SB3's ``CheckpointCallback``): the early policies for failure_ceiling.py.
``--replay-requests`` times each episode's first request against a watching human's takeover without the bias of
honouring it (``RequestReplayCallback``: a replay from the request, nothing honoured) into ``request_timing``.

``--fleet ROBOTS HUMANS`` (RECAP with requests) runs ROBOTS envs, each with its own lapsing human seeded by its env's
reset seed, that share HUMANS in a :class:`~sb3_recap.common.fleet.Fleet`; ``--vec-env`` puts them in a DummyVecEnv,
a RayVecEnv or a RayVecEnv with compiled graphs. The row gains the Fleet's statistics (``fleet_*``).

    OMP_NUM_THREADS=1 python -m benchmarks.metaworld_probe pick-place-v3 --seed 0 --intervention requests --fleet 10 1
    OMP_NUM_THREADS=1 python -m benchmarks.metaworld_probe pick-place-v3 --seed 0 --intervention requests --fleet 10 10 \\
        --vec-env ray-compiled
"""

from __future__ import annotations

import argparse
import pathlib
import time

from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_recap import RECAP, HGDAgger
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.callbacks import LearningCurveCallback
from sb3_recap.common.evaluation import evaluate_outcomes, throughput
from sb3_recap.common.fleet import Fleet
from sb3_recap.common.request_replay import RequestReplayCallback, request_first
from sb3_recap.envs.metaworld import MetaWorldExpert
from study.reporting import key_values, report

EVALUATION_SEED_OFFSET = 1_000_000
CURVE_SEED_OFFSET = 2_000_000
STUDY_EVAL_EPISODES = 100


def _ray_vec_env() -> type:
    from sb3_recap.common.ray_vec_env import RayVecEnv  # Ray is the [fleet] extra: imported only when asked for

    return RayVecEnv


# --vec-env: the VecEnv class (imported when used) and its keywords
VEC_ENVS = {
    "dummy": (lambda: DummyVecEnv, None),
    "ray": (_ray_vec_env, None),
    "ray-compiled": (_ray_vec_env, {"compiled_graph": True}),
}


def scored(agent, env_id: str, args: argparse.Namespace) -> dict[str, float]:
    """The agent on ``--eval-episodes`` seeded episodes with no human, under the rows' names (success, success_length,
    successes_per_1000_steps); a row scored on other than the study's 100 episodes says on how many."""
    figures = throughput(*evaluate_outcomes(agent, env_id, args.eval_episodes, EVALUATION_SEED_OFFSET + args.seed))
    row = {
        "success": figures["success_rate"],
        "success_length": figures["mean_success_length"],
        "successes_per_1000_steps": figures["successes_per_1000_steps"],
    }
    return row if args.eval_episodes == STUDY_EVAL_EPISODES else {**row, "eval_episodes": args.eval_episodes}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("task")
    # sac: SB3's SAC on Meta-World's dense reward, no human (more information than the step-count reward);
    # sacfd: SAC with the human's demonstrations and corrections on the step-count reward (the same information)
    parser.add_argument("--algo", default="recap", choices=("recap", "hg_dagger", "sac", "sacfd"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--intervention", default="none", choices=("none", "passive", "requests"))
    parser.add_argument("--bc", action="store_true", help="the demonstrations and the pre-training alone")
    parser.add_argument("--human", action="store_true", help="evaluate the human itself (no learning)")
    parser.add_argument("--save", help="keep model.zip and episodes.npz in this folder")
    parser.add_argument("-p", "--param", nargs="*", default=[], help="RECAP keywords, KEY=VALUE")
    parser.add_argument("--human-param", nargs="*", default=[], help="MetaWorldExpert keywords, KEY=VALUE")
    parser.add_argument("--curve-every", type=int, help="add a learning curve: a point every this many env steps")
    parser.add_argument("--curve-episodes", type=int, default=20, help="evaluation episodes a curve point")
    parser.add_argument("--replay-requests", action="store_true", help="time the requests by replays (RECAP, requests)")
    parser.add_argument("--checkpoint-every", type=int, help="with --save: keep the model every this many env steps")
    parser.add_argument("--eval-episodes", type=int, default=STUDY_EVAL_EPISODES, help="final evaluation episodes")
    parser.add_argument("--fleet", type=int, nargs=2, metavar=("ROBOTS", "HUMANS"), help="robots sharing humans (requests)")
    parser.add_argument("--vec-env", default="dummy", choices=tuple(VEC_ENVS), help="where a --fleet's robots run")
    parser.add_argument("--output", help="append the row to this .jsonl file")
    args = parser.parse_args(argv)
    for option in ("curve_every", "checkpoint_every"):
        if getattr(args, option) is not None and getattr(args, option) <= 0:
            parser.error(f"--{option.replace('_', '-')} must be a positive number of env steps, got {getattr(args, option)}")
    if args.replay_requests and (args.algo != "recap" or args.intervention != "requests"):
        parser.error("--replay-requests times RECAP's requests: --algo recap --intervention requests")
    if args.checkpoint_every is not None and not args.save:
        parser.error("--checkpoint-every keeps the checkpoints in the --save folder: give --save DIR")
    if args.fleet is not None:
        if args.algo != "recap" or args.intervention != "requests":
            parser.error("--fleet shares the humans among robots that ask for them: --algo recap --intervention requests")
        if min(args.fleet) < 1:
            parser.error(f"--fleet needs at least one robot and one human, got {args.fleet[0]} and {args.fleet[1]}")
    elif args.vec_env != "dummy":
        parser.error(f"--vec-env {args.vec_env} is where a --fleet's robots run: give --fleet ROBOTS HUMANS")
    for option in ("curve_episodes", "eval_episodes"):
        if getattr(args, option) <= 0:
            parser.error(f"--{option.replace('_', '-')} must be a positive number of episodes, got {getattr(args, option)}")
    kwargs = key_values(args.param, "-p")
    human_kwargs = key_values(args.human_param, "--human-param")
    # rows with the default human carry no "human_params" key, as before this option existed
    human_row = {"human_params": human_kwargs} if human_kwargs else {}
    env_id = f"RecapMW-{args.task}"
    if args.human:
        human = MetaWorldExpert(args.task, seed=args.seed, **human_kwargs)
        figures = scored(human, env_id, args)
        row = {"task": args.task, "seed": args.seed, "algo": "human", "mode": "human", **human_row, **figures}
        report(row, args.output)
        return
    if args.algo == "sac":
        sac_row(args, kwargs)
        return
    if args.algo == "sacfd":
        sacfd_row(args, kwargs, human_kwargs)
        return
    if args.bc:
        kwargs["n_iterations"] = 0
    started = time.perf_counter()
    algorithm = {"recap": RECAP, "hg_dagger": HGDAgger}[args.algo]
    fleet = None if args.fleet is None else make_fleet(args, human_kwargs)
    model = algorithm(
        "MlpPolicy",
        env_id if fleet is None else fleet,
        expert=MetaWorldExpert(args.task, seed=args.seed, **human_kwargs),
        intervention=args.intervention,
        seed=args.seed,
        **group_arguments(algorithm, kwargs),
    )
    curve = None
    if args.curve_every is not None:
        curve = LearningCurveCallback(args.curve_every, args.curve_episodes, CURVE_SEED_OFFSET + args.seed, env_id)
    callbacks: list[BaseCallback] = [] if curve is None else [curve]
    replays = RequestReplayCallback() if args.replay_requests else None
    if replays is not None:
        callbacks.append(replays)
    if args.checkpoint_every is not None:
        callbacks.append(CheckpointCallback(args.checkpoint_every, str(pathlib.Path(args.save) / "checkpoints"), "model"))
    model.learn(args.steps, callback=CallbackList(callbacks) if callbacks else None)
    if curve is not None:
        curve.evaluate()  # the deployed policy, its last fit included
    wall = time.perf_counter() - started  # curve points included
    if args.save:
        folder = pathlib.Path(args.save)
        folder.mkdir(parents=True, exist_ok=True)
        model.save(folder / "model")
        model.save_episode_buffer(folder / "episodes")
    figures = scored(model, env_id, args)
    buffer = model.episode_buffer
    robot = buffer.sources == 0
    row = {
        "task": args.task,
        "seed": args.seed,
        "algo": args.algo,
        "mode": "bc" if args.bc else args.intervention,
        "params": kwargs,
        **human_row,
        "steps": int(model.num_timesteps),
        **figures,
        "wall": wall,
        "rollout_success": float(buffer.successes[robot].mean()) if robot.any() else None,
        "human_steps": int(model.human_steps),
        "attention_steps": int(buffer.attention.sum()),  # steps a human watched or acted (passive: every step)
    }
    if fleet is not None:
        row |= {"fleet": args.fleet, "vec_env": args.vec_env}
        row |= {f"fleet_{key}": value for key, value in fleet.statistics().items()}
        fleet.close()
    if replays is not None:
        row["request_timing"] = request_first(replays.timing)
        row["request_timing_online_only"] = request_first(replays.timing, online_only=True)
    if curve is not None:
        names = ("steps", "human_steps", "attention_steps", "success")
        row["curve"] = [dict(zip(names, point[:4], strict=True)) for point in curve.curve]
    report(row, args.output)


def make_fleet(args: argparse.Namespace, human_kwargs: dict) -> Fleet:
    """``--fleet``'s robots on ``--vec-env``, each with its own human (seeded by its env's reset seed), in a Fleet."""
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_recap.common.wrappers import InterventionWrapper

    robots, humans = args.fleet
    backend, options = VEC_ENVS[args.vec_env]
    from benchmarks.ray_fleet import human_of

    env_id = f"RecapMW-{args.task}"
    # an import string: each wrapper builds its own human, so a lapse in progress belongs to one robot
    human = human_of(env_id)
    venv = make_vec_env(
        env_id,
        n_envs=robots,
        seed=args.seed,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={**human, "expert_kwargs": {**human["expert_kwargs"], **human_kwargs}},
        vec_env_cls=backend(),
        vec_env_kwargs=options,
    )
    return Fleet(venv, humans)


def sac_row(args: argparse.Namespace, kwargs: dict) -> None:
    """SB3's SAC with its defaults (``-p`` overrides them) on the dense reward, scored as the other rows are."""
    from stable_baselines3 import SAC

    from sb3_recap.envs import make_metaworld

    started = time.perf_counter()
    model = SAC("MlpPolicy", make_metaworld(args.task, seed=args.seed, reward_type="dense"), seed=args.seed, **kwargs)
    model.learn(args.steps)
    wall = time.perf_counter() - started
    if args.save:
        model.save(pathlib.Path(args.save) / "model")
    env_id = f"RecapMW-{args.task}"
    figures = scored(model, env_id, args)
    row = {"task": args.task, "seed": args.seed, "algo": "sac", "mode": "dense", "params": kwargs}
    row |= {"steps": int(model.num_timesteps), **figures, "wall": wall, "human_steps": 0, "attention_steps": 0}
    report(row, args.output)


def sacfd_row(args: argparse.Namespace, kwargs: dict, human_kwargs: dict) -> None:
    """SACfD (SAC's defaults, ``-p`` overrides them, ``max_human_steps`` among them) on the step-count reward, the
    human in its env as ``--intervention`` says (passive or requests), scored as the other rows are."""
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_recap import SACfD
    from sb3_recap.common.wrappers import InterventionWrapper

    if args.intervention == "none":
        raise SystemExit("--algo sacfd needs its human: --intervention passive or requests")
    env_id = f"RecapMW-{args.task}"
    human = MetaWorldExpert(args.task, seed=args.seed, **human_kwargs)
    started = time.perf_counter()
    env = make_vec_env(
        env_id,
        seed=args.seed,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={"expert": human, "trigger": args.intervention},
    )
    model = SACfD("MlpPolicy", env, intervention=args.intervention, seed=args.seed, **kwargs)
    model.learn(args.steps)
    wall = time.perf_counter() - started
    if args.save:
        model.save(pathlib.Path(args.save) / "model")
    figures = scored(model, env_id, args)
    effort = model.human_effort
    row = {"task": args.task, "seed": args.seed, "algo": "sacfd", "mode": args.intervention, "params": kwargs}
    row |= {"human_params": human_kwargs} if human_kwargs else {}
    row |= {
        "steps": int(model.num_timesteps),
        **figures,
        "wall": wall,
        "rollout_success": effort["robot_success_rate"],
    }
    row |= {"human_steps": int(effort["human_steps"]), "attention_steps": int(effort["human_attention_steps"])}
    report(row, args.output)


if __name__ == "__main__":
    main()
