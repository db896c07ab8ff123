"""benchmarks/fleet_table.py: the fleet rows grouped by their settings, each against a reference on the same seeds."""

import json

import pytest

from benchmarks.fleet_table import DEFAULT_MAX_TAKEOVER, FIXED_QUEUE, groups, main


def row(seed, humans, success, fleet_params=None, **wrapper):
    return {
        "seed": seed,
        "fleet": [10, humans],
        "params": {"labeling": "failure_point"},
        "wrapper_params": wrapper,
        **({"fleet_params": fleet_params} if fleet_params is not None else {}),
        "success": success,
        "attention_steps": 100,
        "fleet_waiting_steps_per_request": 1.0,
        "fleet_human_utilisation": 0.5,
        "fleet_successes_per_1k_steps": 10.0,
    }


@pytest.fixture
def rows(tmp_path):
    rows = [row(seed, 10, 0.9) for seed in (0, 1, 2)]
    rows += [row(seed, 1, 0.8, act_while_waiting=True) for seed in (0, 1, 2)]
    rows += [row(seed, 1, 0.85, act_while_waiting=True, max_takeover_steps=10) for seed in (0, 1, 2)]
    withdrawing = {"update_priorities": True, "allow_withdrawal": True}
    rows += [row(seed, 1, 0.95, withdrawing, act_while_waiting=True) for seed in (0, 1, 2)]
    rows += [row(seed, 1, 0.75, {"update_priorities": False}, act_while_waiting=True) for seed in (3, 4)]  # fixed, too
    weighted = [row(seed, 1, 0.97, act_while_waiting=True) for seed in (0, 1, 2)]
    for entry in weighted:
        entry["params"] = {**entry["params"], "human_weight": 3.0}
    rows += weighted
    path = tmp_path / "rows.jsonl"
    path.write_text("".join(json.dumps(entry) + "\n" for entry in rows))
    return rows, path


def test_the_longest_takeover_and_the_queue_make_their_own_groups(rows):
    grouped = groups(rows[0])
    assert set(grouped) == {
        (10, 0.02, False, "novelty", DEFAULT_MAX_TAKEOVER, FIXED_QUEUE, 1.0),
        (1, 0.02, True, "novelty", DEFAULT_MAX_TAKEOVER, FIXED_QUEUE, 1.0),
        (1, 0.02, True, "novelty", 10, FIXED_QUEUE, 1.0),
        (1, 0.02, True, "novelty", DEFAULT_MAX_TAKEOVER, "re-ranked, withdrawn", 1.0),
        (1, 0.02, True, "novelty", DEFAULT_MAX_TAKEOVER, FIXED_QUEUE, 3.0),
    }
    # a Fleet keyword left at its default is the default queue: its rows join the ones without the keyword
    assert sorted(grouped[(1, 0.02, True, "novelty", DEFAULT_MAX_TAKEOVER, FIXED_QUEUE, 1.0)]) == [0, 1, 2, 3, 4]


@pytest.mark.parametrize(
    "arguments, expected",
    [
        (
            [],
            {
                f"1 | 0.02 | novelty | acts | {DEFAULT_MAX_TAKEOVER} | fixed": "-0.10",
                "1 | 0.02 | novelty | acts | 10": "-0.05",
                "re-ranked, withdrawn": "+0.05",
                "| fixed | 3 |": "+0.07",
            },
        ),
        (
            ["--reference-humans", "1", "--reference-acts"],
            {"10 | 0.02 | novelty | holds": "+0.10", "acts | 10": "+0.05", "re-ranked, withdrawn": "+0.15"},
        ),
        (
            ["--reference-humans", "1", "--reference-acts", "--reference-queue", "re-ranked, withdrawn"],
            {"10 | 0.02 | novelty | holds": "-0.05", f"acts | {DEFAULT_MAX_TAKEOVER} | fixed": "-0.15"},
        ),
    ],
)
def test_each_group_is_paired_with_the_reference_it_is_given(rows, capsys, arguments, expected):
    main([str(rows[1]), *arguments])
    lines = capsys.readouterr().out.splitlines()[2:]
    assert len(lines) == 5
    for start, difference in expected.items():
        line = next(line for line in lines if start in line)
        assert f"| {difference} [" in line, line
    assert sum("| — |" in line for line in lines) == 1  # the reference itself


def test_a_missing_reference_is_named(rows):
    with pytest.raises(SystemExit, match=f"no rows of 2 humans .* takeovers of at most {DEFAULT_MAX_TAKEOVER} steps"):
        main([str(rows[1]), "--reference-humans", "2"])


def test_only_the_seeds_asked_for_are_tabled(rows, capsys):
    main([str(rows[1]), "--seeds", "0", "1"])
    lines = capsys.readouterr().out.splitlines()[2:]
    assert lines and all("| 0, 1 |" in line for line in lines)
