"""study/reporting.py: the benchmark scripts' JSON rows and KEY=VALUE options."""

import json

import pytest

from study.reporting import key_values, report


def test_key_values_parse_yaml_values_by_default():
    pairs = key_values(["labeling=failure_point", "target_request_rate=0.02", "act_while_waiting=true", "n=3"], "-p")
    assert pairs == {"labeling": "failure_point", "target_request_rate": 0.02, "act_while_waiting": True, "n": 3}
    assert key_values(["name=a=b"], "-p") == {"name": "a=b"}  # only the first '=' splits
    assert key_values(["seed=7"], "--set", parse=str) == {"seed": "7"}
    assert key_values([], "-p") == {}


@pytest.mark.parametrize(
    "items, message",
    [
        (["labeling"], r"-p takes KEY=VALUE, got 'labeling'"),
        (["=0.02"], r"-p takes KEY=VALUE, got '=0.02'"),
        (["rate=0.02", "rate=0.04"], r"-p rate=\.\.\. is given twice"),
    ],
)
def test_key_values_refuse_what_is_not_one_key_value_each(items, message):
    with pytest.raises(SystemExit, match=message):
        key_values(items, "-p")


def test_report_prints_a_row_and_appends_it(tmp_path, capsys):
    output = tmp_path / "rows.jsonl"
    report({"seed": 0, "success": 0.9}, str(output))
    report({"seed": 1, "success": 0.8}, str(output))
    report({"seed": 2}, None)  # printed only
    assert [json.loads(line) for line in output.read_text().splitlines()] == [
        {"seed": 0, "success": 0.9},
        {"seed": 1, "success": 0.8},
    ]
    assert [json.loads(line) for line in capsys.readouterr().out.splitlines()][-1] == {"seed": 2}
