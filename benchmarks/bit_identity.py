"""
A short seeded run's fingerprint: every parameter of the policy and the critics, and every stored episode's actions,
for RECAP (both actors; with requests and passive) and HG-DAgger. Written to ``--output`` (.npz); ``--compare OTHER`` checks
two fingerprints are bit-identical (the check that a refactoring changed no number).

    python -m benchmarks.bit_identity --output before.npz     # on the old code
    python -m benchmarks.bit_identity --output after.npz --compare before.npz
"""

from __future__ import annotations

import argparse

import numpy as np
import torch as th

import sb3_recap  # noqa: F401
from sb3_recap import RECAP, HGDAgger
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.envs import ReachExpert

SHORT = dict(
    n_steps=300,
    n_demo_episodes=2,
    batch_size=64,
    policy_gradient_steps=20,
    policy_epochs=None,
    pretrain_gradient_steps=20,
)
CRITICS = dict(critic_gradient_steps=20, n_critics=3)


def fingerprint() -> dict[str, np.ndarray]:
    """Parameters and episode actions of a few short seeded runs, by name."""
    th.set_num_threads(1)
    runs = {
        "recap_gaussian": (RECAP, "MlpPolicy", dict(labeling="failure_point", intervention="requests", **CRITICS)),
        "recap_flow": (RECAP, "FlowMlpPolicy", dict(labeling="failure_point", intervention="requests", **CRITICS)),
        "recap_passive": (RECAP, "MlpPolicy", dict(labeling="trajectory", intervention="passive", **CRITICS)),
        "hg_dagger": (HGDAgger, "MlpPolicy", dict(intervention="passive")),
        # the same, with torch's generator reseeded after construction: what is left once the random numbers a
        # model draws when it is built (0.1's HG-DAgger built an unused critic) are taken out of the comparison
        "hg_dagger_reseeded": (HGDAgger, "MlpPolicy", dict(intervention="passive")),
    }
    arrays = {}
    for name, (algorithm, policy, kwargs) in runs.items():
        expert = ReachExpert(noise=1.0, seed=0)
        model = algorithm(policy, "RecapReach-v0", expert=expert, seed=0, **group_arguments(algorithm, {**SHORT, **kwargs}))
        if name.endswith("_reseeded"):
            th.manual_seed(0)
        model.learn(1200)
        for key, value in model.policy.state_dict().items():
            arrays[f"{name}/policy/{key}"] = value.cpu().numpy()
        for key, value in (model.critics.state_dict() if hasattr(model, "critics") else {}).items():
            arrays[f"{name}/critics/{key}"] = value.cpu().numpy()
        arrays[f"{name}/actions"] = model.episode_buffer.actions
        arrays[f"{name}/interventions"] = model.episode_buffer.interventions
    return arrays


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", required=True)
    parser.add_argument("--compare")
    args = parser.parse_args()
    arrays = fingerprint()
    np.savez(args.output, **arrays)
    print(f"wrote {len(arrays)} arrays to {args.output}")
    if args.compare:
        with np.load(args.compare, allow_pickle=False) as other:
            names = set(other.files) | set(arrays)
            differ = sorted(
                n for n in names if n not in other.files or n not in arrays or not np.array_equal(other[n], arrays[n])
            )
        print("bit-identical" if not differ else f"{len(differ)} of {len(names)} arrays differ: {differ[:10]}")
        raise SystemExit(1 if differ else 0)


if __name__ == "__main__":
    main()
