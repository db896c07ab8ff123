"""benchmarks/guidance_sweep.py: a saved run evaluated again at other guidance weights, with no training."""

import json

import pytest
from helpers import TINY_RECAP

import sb3_recap  # noqa: F401
from benchmarks import guidance_sweep
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.evaluation import evaluate_outcomes, throughput
from sb3_recap.envs import ReachExpert


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    model = RECAP(
        "MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=4, **group_arguments(RECAP, {**TINY_RECAP, "guidance": 1.5})
    )
    model.learn(TINY_RECAP["n_steps"])
    model.save(run / "model")
    return run, model


def test_each_weight_is_one_row_and_the_saved_weight_reproduces_the_trained_model(saved_run, tmp_path):
    run, model = saved_run
    rows_file = tmp_path / "rows.jsonl"
    arguments = ["--env", "RecapReach-v0", "--guidances", "1", "1.5", "3", "--episodes", "4", "--output", str(rows_file)]
    guidance_sweep.main([str(run), *arguments])
    rows = [json.loads(line) for line in rows_file.read_text().splitlines()]
    assert [row["guidance"] for row in rows] == [1.0, 1.5, 3.0]
    assert all(row["saved_guidance"] == 1.5 and row["seed"] == 4 for row in rows)
    trained = throughput(*evaluate_outcomes(model, "RecapReach-v0", 4, guidance_sweep.EVALUATION_SEED_OFFSET + 4))
    assert rows[1]["success"] == trained["success_rate"]
    assert rows[1]["success_length"] == pytest.approx(trained["mean_success_length"], nan_ok=True)


@pytest.mark.parametrize("weight", ["0.5", "nan"])
def test_a_weight_below_one_is_refused_before_any_model_loads(weight, tmp_path):
    with pytest.raises(ValueError, match="guidance"):
        guidance_sweep.main([str(tmp_path / "absent"), "--env", "RecapReach-v0", "--guidances", weight])
