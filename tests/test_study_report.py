"""The study report's pure parts: cells, steps-to-success, tables."""

import math

import numpy as np
import pytest

from study import report

CURVE = [[2000, 900, 900, 0.40, 1.0], [4000, 1300, 1300, 0.85, 2.0], [6000, 1500, 1500, 0.95, 3.0]]


@pytest.mark.parametrize(
    ("threshold", "column", "expected"),
    [(0.8, 0, 4000.0), (0.9, 0, 6000.0), (0.8, 1, 1300.0), (0.3, 0, 2000.0), (0.99, 0, math.inf), (0.95, 1, 1500.0)],
)
def test_steps_to_success(threshold, column, expected):
    assert report.steps_to_success(CURVE, threshold, column) == expected


@pytest.mark.parametrize(
    ("column", "values", "expected"),
    [
        ("Success", [0.5, 0.7, 0.9], "0.70 ± 0.16"),
        ("Success", [0.25], "0.25"),
        ("Success", [None, None], "—"),
        ("Label precision", [0.5, float("nan")], "0.50"),  # a seed without failed episodes has no precision
        ("Human steps", [1000, 3000], "2,000 ± 1,000"),
        ("|K − K*|", [3.0, 5.0], "4.0 ± 1.0"),
        ("Env steps to 80%", [4000.0, math.inf, 6000.0], "5,000 (2/3)"),
        ("Env steps to 80%", [math.inf, math.inf], "not reached"),
        ("Human steps to 90%", [None, None], "—"),
    ],
)
def test_format_cell(column, values, expected):
    assert report.format_cell(column, values) == expected


def test_format_cell_std_is_over_seeds_with_ddof_0():
    values = [0.1, 0.4, 0.6, 0.9]
    assert report.format_cell("Success", values) == f"{np.mean(values):.2f} ± {np.std(values, ddof=0):.2f}"


def test_markdown_table_escapes_pipes():
    text = report.markdown_table(("a", "|K − K*|"), [["x", "1"]])
    header, separator, row = text.splitlines()
    assert header == "| a | \\|K − K*\\| |"
    assert separator == "|---|---|"
    assert row == "| x | 1 |"


def record(name, seed, success, human_steps=0, guidance=None, group="main"):
    effort = {
        "human_steps": human_steps,
        "attention_steps": human_steps,
        "interventions_per_episode": 0.5,
        "demonstration_steps": 0,
        "expert_steps": human_steps,
    }
    return {
        "name": name,
        "seed": seed,
        "group": group,
        "success": success,
        "training_seconds": 10.0,
        "curve": [[2000, human_steps, human_steps, success, 1.0]],
        "effort": effort,
        "guidance_success": guidance or {},
    }


def test_table_rows_aggregate_per_name_in_order():
    groups = report.group_records(
        [record("B", 1, 0.5), record("A", 0, 0.2, 100), record("B", 0, 0.9), record("C", 0, 1.0, group="ablation")],
        "main",
    )
    assert [r["seed"] for r in groups["B"]] == [0, 1] and "C" not in groups
    rows = report.table_rows(groups, report.MAIN_COLUMNS, ["A", "B", "missing"])
    assert [row[0] for row in rows] == ["A", "B"]
    cells = dict(zip(report.MAIN_COLUMNS, rows[1], strict=True))
    assert cells["Seeds"] == "2" and cells["Success"] == "0.70 ± 0.20"
    assert cells["Human steps"] == "—" and cells["Human steps to 80%"] == "—"  # no human in B's runs
    assert cells["Env steps to 80%"] == "2,000 (1/2)"
    assert dict(zip(report.MAIN_COLUMNS, rows[0], strict=True))["Human steps"] == "100"


def test_guidance_rows():
    runs = [
        record("RECAP+both", 0, 0.5, guidance={"1.5": 0.6, "2.5": 0.2}),
        record("RECAP+both", 1, 0.7, guidance={"1.5": 0.8}),
    ]
    rows = report.guidance_rows(runs)
    assert rows == [["1 (as run)", "2", "0.60 ± 0.10"], ["1.5", "2", "0.70 ± 0.10"], ["2.5", "1", "0.20"]]
    runs = [{**run, "deployed_guidance": 1.5} for run in runs]
    assert report.guidance_rows(runs)[0] == ["1.5 (as run)", "2", "0.60 ± 0.10"]


def test_paired_difference_interval():
    mean, low, high = report.paired_difference([0.1, 0.2, 0.3, 0.4, 0.5])
    assert mean == pytest.approx(0.3) and 0.1 <= low < 0.3 < high <= 0.5
    assert report.paired_difference([0.2, 0.2]) == (0.2, 0.2, 0.2)
    mean, low, high = report.paired_difference([0.4])
    assert mean == 0.4 and math.isnan(low) and math.isnan(high)
    # an interval that straddles zero: undecided
    _, low, high = report.paired_difference([-0.2, 0.3, -0.1, 0.25, 0.05])
    assert low < 0 < high


def timed_record(name, seed, success, length, per_1k):
    timed = record(name, seed, success)
    timed["throughput"] = {"success_rate": success, "mean_success_length": length, "successes_per_1000_steps": per_1k}
    return timed


def test_comparison_rows_pair_by_seed():
    groups = {
        "A": [
            timed_record("A", 0, 0.9, 20.0, 40.0),
            timed_record("A", 1, 0.8, 22.0, 30.0),
            timed_record("A", 7, 0.1, 90.0, 1.0),
        ],
        "B": [timed_record("B", 0, 0.7, 25.0, 25.0), timed_record("B", 1, 0.9, 24.0, 28.0)],
    }
    rows = {row[3]: row for row in report.comparison_rows(groups, (("A", "B"), ("A", "missing")))}
    assert set(rows) == {"Success", "Success length", "Successes / 1k steps"}
    success = rows["Success"]
    assert success[2] == "2" and success[4] == "0.85" and success[5] == "0.80"  # seed 7 has no pair
    assert success[6].startswith("+0.05 [") and success[7] == "1/2"
    assert rows["Success length"][7] == "2/2"  # shorter is ahead
    assert rows["Successes / 1k steps"][7] == "2/2"


def test_comparison_against_the_scripted_human_on_the_same_episodes():
    records = [timed_record("A", 0, 0.9, 20.0, 40.0), timed_record("A", 1, 0.8, 22.0, 30.0)]
    for record, length in zip(records, (25.0, 21.0), strict=True):
        record["expert_throughput"] = {
            "1": {"success_rate": 1.0, "mean_success_length": length, "successes_per_1000_steps": 40.0}
        }
    rows = {row[3]: row for row in report.comparison_rows({"A": records}, (("A", report.EXPERT_PEER + "1"),))}
    assert rows["Success length"][5] == "23.0" and rows["Success length"][6].startswith("-2.0 [")
    assert rows["Success length"][7] == "1/2" and rows["Success"][7] == "0/2"
    assert report.comparison_rows({"A": records}, (("A", report.EXPERT_PEER + "0.3"),)) == []  # not measured


def test_compute_rows_follow_the_records():
    groups = {
        "PPO": [{**record("PPO", 0, 0.9), "training_seconds": 20.0, "wall_seconds": 30.0}],
        "RECAP": [
            {**record("RECAP", seed, 0.9), "training_seconds": seconds, "wall_seconds": seconds + 10}
            for seed, seconds in ((0, 50.0), (1, 70.0))
        ],
    }
    rows, total = report.compute_rows(groups)
    assert rows == [["PPO", "1", "20", "1.0", "0.5"], ["RECAP", "2", "60", "3.0", "2.3"]]
    assert total == 30.0 + 60.0 + 80.0
    rows, _ = report.compute_rows({"RECAP": groups["RECAP"]})
    assert rows[0][3] == "—"  # no PPO run: no ratio


def test_provenance_rows_count_machines_and_commits_per_method():
    commit = "0123456789abcdef0123456789abcdef01234567"
    groups = {
        "RECAP": [
            {**record("RECAP", 1, 0.9), "machine": "Xeon, 2 CPUs", "commit": commit},
            {**record("RECAP", 0, 0.9), "machine": "Xeon, 2 CPUs", "commit": commit + "+changes"},
            record("RECAP", 2, 0.9),  # an older record: neither field
            {**record("RECAP", 3, 0.9), "machine": "AMD EPYC, 2 CPUs", "commit": None},
        ],
        "PPO": [{**record("PPO", 0, 0.9), "machine": "EPYC, 2 CPUs", "commit": commit}],
    }
    rows = report.provenance_rows(groups)
    assert rows == [
        [
            "RECAP",
            "0, 1, 2, 3",
            "AMD EPYC, 2 CPUs (1); Xeon, 2 CPUs (2); not recorded (1)",
            "0123456 (1); 0123456+changes (1); not recorded (2)",
        ],
        ["PPO", "0", "EPYC, 2 CPUs (1)", "0123456 (1)"],
    ]


@pytest.mark.parametrize(
    "timing, expected",
    [
        # per episode (length, request step, passive step, success): -1 where it did not happen
        ([[20, 3, 10, 1], [30, 12, 10, 0], [25, 4, 9, 1]], (2 / 3, 5.0)),  # leads +7, -2, +5
        ([[40, -1, 10, 0], [15, 5, -1, 1]], (np.nan, np.nan)),  # never both in one episode
        ([[30, 10, 10, 1]], (0.0, 0.0)),  # the same step is not first
        ([], (np.nan, np.nan)),
    ],
)
def test_request_first_and_lead(timing, expected):
    np.testing.assert_allclose(report.request_first_and_lead({"takeover_timing": timing}), expected)


def test_timing_rows_give_a_dry_run_its_own_row():
    """Requests made and requests only noted (a dry run) are reported apart, each with the study's rule."""
    requests = {"takeover_timing": [[20, 3, 10, 1], [30, -1, 10, 0]]}
    passive = {"takeover_timing": [[20, -1, 10, 1], [30, -1, 10, 0]], "dry_run_timing": [[20, 4, 10, 1], [30, 12, 10, 0]]}
    rows = report.timing_rows({"RECAP+both": [requests], "RECAP+FPD": [passive], "HG-DAgger": [{"takeover_timing": []}]})
    assert rows == [
        ["RECAP+both", "2", "0.50", "1.00", "0.50", "1.00", "+7", "0.50"],
        ["RECAP+FPD, dry run", "2", "1.00", "1.00", "1.00", "0.50", "+2", "0.00"],  # leads +6 and -2
    ]
