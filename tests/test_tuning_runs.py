"""benchmarks/tuning_runs.py: the one-line summary of a run, a dry run's noted requests included."""

import pytest

from benchmarks.tuning_runs import summary

RECORD = {
    "name": "RECAP+FPD",
    "seed": 3,
    "success": 0.97,
    "throughput": {"mean_success_length": 13.66},
    "effort": {"attention_steps": 19405, "expert_steps": 2811},
    "takeover_timing": [[50, -1, 20, True], [40, 30, 25, False]],  # the request came 5 steps after the human
}


@pytest.mark.parametrize("dry_run", [False, True])
def test_summary_shows_the_requests_a_run_made_or_noted(dry_run):
    # a dry run noted its request 10 steps before the human, on the episode where it made none
    record = {**RECORD, **({"dry_run_timing": [[50, 10, 20, True], [40, -1, 25, False]]} if dry_run else {})}
    line = summary(record)
    assert line.startswith("RECAP+FPD seed 3: success 0.97, length 13.7, attention 19405, expert steps 2811, ")
    assert line.endswith("noted first 1.00 (median lead +10)" if dry_run else "request first 0.00 (median lead -5)")
