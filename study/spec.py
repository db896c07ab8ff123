"""
What the study measures: its rows (methods), the paired comparisons of the report, the ablations, and the settings
every run shares. Read by the runner (:mod:`study.run`) and the report (:mod:`study.report`).
"""

from __future__ import annotations

import dataclasses
import pathlib
import re
from typing import Any

# the repository's root: train.py, zoo_configs/ and the docs that name committed records are relative to it
ROOT = pathlib.Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class Method:
    """A row of the study: a zoo algorithm, its config and hyperparameter overrides (``-params``)."""

    algo: str
    config: str
    overrides: tuple[tuple[str, Any], ...] = ()
    minutes: float = 2.5  # rough cost at the full budget, to start the longest runs first


METHODS = {
    "RECAP": Method("recap", "recap_original.yml"),
    # the passive human acts; the requests RECAP+both's trigger would make are only noted (the same training, step for
    # step), for the request timing on episodes the requests do not change
    "RECAP+FPD": Method("recap", "recap_fpd.yml", (("dry_run_requests", True),)),
    "RECAP+AIR": Method("recap", "recap_air.yml"),
    "RECAP+both": Method("recap", "recap.yml"),
    "RECAP+both (flow)": Method("recap", "recap_flow.yml", minutes=3),
    "HG-DAgger": Method("hg_dagger", "hg_dagger.yml", minutes=1.5),
    "BC": Method("recap", "recap_original.yml", (("n_iterations", 0),), minutes=0.3),  # demonstrations and their fit
    # the same information as RECAP: its step-count reward
    "SACfD (step-count reward)": Method("sacfd", "sacfd_step_count.yml", minutes=11),
    "SACfD with requests (step-count reward)": Method("sacfd", "sacfd_requests.yml", minutes=11),
    "SAC (step-count reward)": Method("sac", "sac_step_count.yml", minutes=11),
    # more information than RECAP: the dense distance reward (DENSE_REWARD)
    "SACfD": Method("sacfd", "sacfd.yml", minutes=11),
    "PPO": Method("ppo", "ppo.yml", minutes=1),
    "SAC": Method("sac", "sac.yml", minutes=11),
    # a milder human: ReachExpert noise 0.3 instead of 1.0
    "RECAP+both, expert noise 0.3": Method("recap", "recap_mild_expert.yml"),
    "HG-DAgger, expert noise 0.3": Method("hg_dagger", "hg_dagger_mild_expert.yml", minutes=1.5),
    "SACfD, expert noise 0.3": Method("sacfd", "sacfd_mild_expert.yml", minutes=11),
}
# rows whose reward tells distance to the target (more information than RECAP's success and time)
DENSE_REWARD = ("SACfD", "PPO", "SAC", "SACfD, expert noise 0.3")
# paired comparisons of the report (same seeds, same evaluation episodes): (method, its simplest peer on the same data)
COMPARISONS = (
    ("RECAP+both", "HG-DAgger"),
    ("RECAP", "HG-DAgger"),
    ("RECAP+both", "RECAP"),
    ("RECAP+FPD", "RECAP"),
    ("RECAP+AIR", "RECAP"),
    ("RECAP+both", "RECAP+AIR"),  # failure points, with requests
    ("RECAP+both, expert noise 0.3", "HG-DAgger, expert noise 0.3"),
    ("RECAP+both", "SACfD (step-count reward)"),
    ("SACfD with requests (step-count reward)", "SACfD (step-count reward)"),
    # the human it learnt from, on the same evaluation episodes (results.EXPERT_PEER + the noise)
    ("RECAP+both", "ReachExpert, noise 1"),
    ("RECAP", "ReachExpert, noise 1"),
    ("HG-DAgger", "ReachExpert, noise 1"),
    ("RECAP+both, expert noise 0.3", "ReachExpert, noise 0.3"),
)
# the scripted human's own speed on the same evaluation episodes, for the throughput comparison
REFERENCE_EXPERT_NOISES = (0.0, 0.3, 1.0)

# One change each to RECAP+both (recap.yml), or to HG-DAgger where the name says so; the main-study runs are the baselines.
ABLATIONS = {
    "n_critics=2": Method("recap", "recap.yml", (("n_critics", 2),)),
    "n_critics=10": Method("recap", "recap.yml", (("n_critics", 10),)),
    "positive_fraction=0.1": Method("recap", "recap.yml", (("positive_fraction", 0.1),)),
    "positive_fraction=0.5": Method("recap", "recap.yml", (("positive_fraction", 0.5),)),
    "value_training_data=success": Method("recap", "recap.yml", (("value_training_data", "success"),)),
    "failure_margin=soft": Method("recap", "recap.yml", (("failure_margin", "soft"),)),
    "action_chunk=4, temporal ensemble": Method(
        "recap", "recap.yml", (("action_chunk", 4), ("chunk_execution", "temporal_ensemble")), minutes=3
    ),
    # leads from the offline refits of the second edition (not searched; the defaults stay the searched ones)
    "correction_labels=advantage": Method("recap", "recap.yml", (("correction_labels", "advantage"),)),
    "expert noise 0.3, demonstration_labels=positive": Method(
        "recap", "recap_mild_expert.yml", (("demonstration_labels", "positive"),)
    ),
    # the policy fit as the moving average of its weights (benchmarks/results/policy_ema_tuning.md; undecided online)
    "policy_ema_decay=0.99": Method("recap", "recap.yml", (("policy_ema_decay", 0.99),)),
    # requests when the value says the robot stopped gaining (window 8, threshold 4: chosen offline on tuning seeds)
    "request_on=progress": Method("recap", "recap.yml", (("request_on", "progress"),)),
    # a 4x longer last fit (80 epochs: about the offline refits' 6,500 minibatches at 20k steps), and the same 4x for
    # the peer's 40 epochs, so that both get the same procedure (benchmarks/results/deployment_guidance.md)
    "final_policy_epochs=80": Method("recap", "recap.yml", (("final_policy_epochs", 80.0),)),
    "HG-DAgger, final_policy_epochs=160": Method("hg_dagger", "hg_dagger.yml", (("final_policy_epochs", 160.0),), minutes=1.5),
}
# Guidance acts at inference only: every RECAP run's trained model (ablations and tuning runs included) is evaluated
# again with these beta, no retraining; the report's guidance table shows these methods.
GUIDANCE_VALUES = (1.0, 1.25, 1.5, 2.0, 2.5)
GUIDANCE_METHODS = ("RECAP+both", "RECAP+both (flow)")
QUICK_ABLATIONS = ("n_critics=2", "failure_margin=soft")

# --quick: every algorithm's iteration made tiny, so the whole pipeline runs in a couple of minutes.
QUICK_OVERRIDES = {
    "recap": {
        "n_steps": 200,
        "n_demo_episodes": 2,
        "pretrain_gradient_steps": 10,
        "policy_gradient_steps": 10,
        "policy_epochs": None,
        "final_policy_epochs": None,  # RECAP's 80-epoch last fit would be most of a quick run's time
        "critic_gradient_steps": 10,
        "batch_size": 64,
    },
    "sacfd": {"n_demo_episodes": 2, "batch_size": 32},
    "sac": {"learning_starts": 100, "batch_size": 32},
    "ppo": {"n_steps": 128, "batch_size": 32, "n_epochs": 2},
}


@dataclasses.dataclass(frozen=True)
class Settings:
    """What every run of one study shares."""

    budget: int = 20_000
    seeds: tuple[int, ...] = (0, 1, 2)
    ablation_seeds: tuple[int, ...] = (0,)
    eval_freq: int = 2000
    n_eval_episodes: int = 50
    n_final_episodes: int = 100
    ablations: tuple[str, ...] = tuple(ABLATIONS)
    quick: bool = False

    @classmethod
    def quick_settings(cls) -> Settings:
        return cls(
            400, (0,), (0,), eval_freq=200, n_eval_episodes=3, n_final_episodes=5, ablations=QUICK_ABLATIONS, quick=True
        )


@dataclasses.dataclass(frozen=True)
class Run:
    """One seed of one method (or ablation)."""

    name: str
    method: Method
    seed: int
    group: str  # "main" or "ablation"

    @property
    def folder_name(self) -> str:
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", self.name.replace("=", "-")).strip("_")
        return f"{self.group}/{name}/seed_{self.seed}"
