"""
Does the ensemble's disagreement mean "novel state" once the members differ in more than their initialisation?
Offline, per saved run (``model.zip`` and ``episodes.npz``): a fresh value ensemble is fitted on the run's episodes
less a random ``--held-out-fraction`` of its rollout episodes (the run's own step-count targets), and scored on the
robot's steps of the held-out ones: states the ensemble has not been fitted on, as at collection time. (Holding out
the newest iterations instead leaves no failures to foresee: with the human correcting, the last iterations'
episodes all succeed.) Variants: plain ensembles of 2, 5 and 10 members, a bootstrap of episodes (each member's
fixed Poisson(1) weight per episode, RECAP's ``critic_kwargs=dict(critic_bootstrap=True)``) of 5 and 10, randomized
prior functions, and the bootstrap with priors. For each: the AUROC of the novelty ``u = Var_i V_i(s)`` and of the
risk (failure-bin probability) for the three failure events of ``study/diagnoses/request_signals.py``.

    python -m study.diagnoses.novelty_ensembles logs/study5/main/RECAP_both/seed_0 logs/study5/main/RECAP_both/seed_5
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch as th

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.buffers import SOURCE_ROLLOUT, EpisodeBuffer
from sb3_recap.recap.critics import ValueEnsemble
from sb3_recap.recap.metrics import auroc
from study.diagnoses.request_signals import events

VARIANTS = {
    "plain, 2 members": dict(n_critics=2),
    "plain, 5 members": dict(n_critics=5),
    "plain, 10 members": dict(n_critics=10),
    "bootstrap, 5 members": dict(n_critics=5, bootstrap=True),
    "bootstrap, 10 members": dict(n_critics=10, bootstrap=True),
    "prior 3, 5 members": dict(n_critics=5, prior_scale=3.0),
    "bootstrap + prior 3, 5 members": dict(n_critics=5, bootstrap=True, prior_scale=3.0),
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--held-out-fraction", type=float, default=0.3)
    parser.add_argument("--gradient-steps", type=int, default=3000, help="the run's 10 iterations of 300 each")
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", help="append one JSON line per run and variant here")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS), help="only these")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    for run in args.runs:
        model = RECAP.load(f"{run}/model.zip")
        buffer = EpisodeBuffer.load(f"{run}/episodes.npz")
        targets = model.value_targets(buffer)
        rollouts = np.flatnonzero(buffer.sources == SOURCE_ROLLOUT)
        n_held_out = round(args.held_out_fraction * len(rollouts))
        chosen = np.random.default_rng(args.seed).choice(rollouts, n_held_out, replace=False)
        held_out_episodes = np.isin(np.arange(buffer.n_episodes), chosen)
        held_out_steps = held_out_episodes[buffer.episode_index()]
        test = buffer.subset(np.flatnonzero(held_out_episodes))
        judged_events = events(test, args.horizon)
        for name in args.variants:
            kwargs = VARIANTS[name]
            th.manual_seed(args.seed)
            ensemble = ValueEnsemble(
                buffer.observations.shape[1],
                net_arch=model.critic_net_arch,
                learning_rate=model.critic_learning_rate,
                **kwargs,
            )
            ensemble.fit(
                buffer.observations[~held_out_steps],
                targets[~held_out_steps],
                args.gradient_steps,
                model.batch_size,
                np.random.default_rng(args.seed),
                episodes=buffer.episode_index()[~held_out_steps],
            )
            _, novelty, _, risk = ensemble.values_and_risk(test.observations)
            row = {"run": run, "variant": name}
            for event, (judged, happens) in judged_events.items():
                row[f"novelty | {event}"] = auroc(novelty[judged], happens[judged])
                row[f"risk | {event}"] = auroc(risk[judged], happens[judged])
            print(json.dumps(row), flush=True)
            if args.output:
                with open(args.output, "a") as file:
                    file.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
