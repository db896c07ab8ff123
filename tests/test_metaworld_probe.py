"""benchmarks/metaworld_probe.py and lapse_labels.py end to end on a tiny Meta-World run (slow set; needs Meta-World)."""

import json

import numpy as np
import pytest
import torch

pytest.importorskip("metaworld")
from benchmarks import lapse_labels, metaworld_probe

TINY = ["n_demo_episodes=2", "pretrain_gradient_steps=5", "policy_epochs=null", "policy_gradient_steps=5"]
TINY += ["critic_gradient_steps=5", "n_steps=150", "final_policy_epochs=null"]
FEW = ["--eval-episodes", "20"]  # the study's 100 episodes would make up most of each test's time


@pytest.mark.slow
def test_a_probe_run_reports_what_it_saved_and_its_lapses_are_scored(tmp_path):
    rows, run = tmp_path / "rows.jsonl", tmp_path / "run"
    arguments = ["pick-place-v3", "--seed", "3", "--steps", "400", "--intervention", "passive", "--save", str(run), *FEW]
    metaworld_probe.main([*arguments, "-p", *TINY, "max_human_steps=150", "--output", str(rows)])
    metaworld_probe.main(["pick-place-v3", "--seed", "3", "--human", "--output", str(rows), *FEW])
    trained, human = (json.loads(line) for line in rows.read_text().splitlines())
    assert trained["eval_episodes"] == human["eval_episodes"] == 20
    assert trained["steps"] >= 400 and trained["human_steps"] == 150 and trained["params"]["max_human_steps"] == 150
    assert 0 <= trained["success"] <= 1 and trained["attention_steps"] >= trained["human_steps"]
    assert human["algo"] == "human" and human["success"] > 0.5  # the noisy human on pick-place succeeds mostly
    scored = tmp_path / "labels.jsonl"
    lapse_labels.main([str(run), "--output", str(scored)])
    labelled = [json.loads(line) for line in scored.read_text().splitlines()]
    assert [row["labeling"] for row in labelled] == ["trajectory", "failure_point"]


@pytest.mark.slow
def test_a_changed_human_is_recorded_in_its_row_and_the_clean_human_is_not_worse(tmp_path):
    rows = tmp_path / "rows.jsonl"
    metaworld_probe.main(["pick-place-v3", "--seed", "3", "--human", "--output", str(rows), *FEW])
    clean = ["--human-param", "noise=0", "lapse_rate=0"]
    metaworld_probe.main(["pick-place-v3", "--seed", "3", "--human", *clean, "--output", str(rows), *FEW])
    noisy, clean_human = (json.loads(line) for line in rows.read_text().splitlines())
    assert "human_params" not in noisy and clean_human["human_params"] == {"noise": 0, "lapse_rate": 0}
    assert clean_human["success"] >= noisy["success"]


@pytest.mark.slow
def test_the_learning_curve_and_the_checkpoints_leave_the_run_unchanged(tmp_path):
    """The curve's evaluations and the checkpoints happen between env steps: the run trains exactly as without them."""
    from sb3_recap import RECAP

    arguments = ["pick-place-v3", "--seed", "3", "--steps", "450", *FEW, "--intervention", "none", "-p", *TINY]
    rows, plain, curved = tmp_path / "rows.jsonl", tmp_path / "plain", tmp_path / "curved"
    metaworld_probe.main([*arguments, "--save", str(plain), "--output", str(rows)])
    metaworld_probe.main(
        [*arguments, "--save", str(curved), "--output", str(rows), "--curve-every", "150", "--curve-episodes", "2"]
        + ["--checkpoint-every", "200"]
    )
    assert sorted(path.name for path in (curved / "checkpoints").iterdir()) == ["model_200_steps.zip", "model_400_steps.zip"]
    without, with_curve = (json.loads(line) for line in rows.read_text().splitlines())
    assert "curve" not in without
    assert [point["steps"] for point in with_curve["curve"]] == [150, 300, 450, with_curve["steps"]]
    assert all(0 <= point["success"] <= 1 for point in with_curve["curve"])
    humans = [point["human_steps"] for point in with_curve["curve"]]
    assert humans == sorted(humans) and humans[-1] == with_curve["human_steps"]
    for name in ("success", "success_length", "rollout_success", "human_steps"):
        np.testing.assert_equal(with_curve[name], without[name])  # NaN (no success) equals NaN
    plain_policy, curved_policy = (RECAP.load(folder / "model").policy.state_dict() for folder in (plain, curved))
    assert all(torch.equal(plain_policy[name], curved_policy[name]) for name in plain_policy)


@pytest.mark.parametrize(
    "argv",
    [
        ["--curve-every", "0"],
        ["--curve-every", "-5"],
        ["--curve-episodes", "0"],
        ["--eval-episodes", "0"],
        ["--checkpoint-every", "0", "--save", "D"],
        ["--checkpoint-every", "200"],  # no --save folder to keep them in
        ["--replay-requests"],  # RECAP with requests only
        ["--replay-requests", "--intervention", "requests", "--algo", "hg_dagger"],
        ["--fleet", "10", "1"],  # a fleet's robots ask for their humans: requests only
        ["--fleet", "10", "1", "--intervention", "requests", "--algo", "hg_dagger"],
        ["--fleet", "10", "0", "--intervention", "requests"],
        ["--vec-env", "ray"],  # where a fleet's robots run: no fleet
    ],
)
def test_a_bad_curve_or_evaluation_option_is_refused(argv):
    with pytest.raises(SystemExit):
        metaworld_probe.main(["pick-place-v3", *argv])


@pytest.mark.slow
def test_a_sacfd_row_spends_exactly_its_human_budget(tmp_path):
    rows = tmp_path / "rows.jsonl"
    tiny_sac = ["n_demo_episodes=1", "learning_starts=50", "batch_size=32", "buffer_size=1000", "max_human_steps=150"]
    arguments = ["pick-place-v3", "--seed", "3", "--algo", "sacfd", "--steps", "400", "--intervention", "passive", *FEW]
    metaworld_probe.main([*arguments, "-p", *tiny_sac, "--output", str(rows)])
    (row,) = (json.loads(line) for line in rows.read_text().splitlines())
    assert (row["algo"], row["mode"], row["steps"], row["human_steps"]) == ("sacfd", "passive", 400, 150)
    assert row["attention_steps"] >= row["human_steps"] and 0 <= row["success"] <= 1
    with pytest.raises(SystemExit, match="needs its human"):
        metaworld_probe.main(["pick-place-v3", "--algo", "sacfd", "--intervention", "none"])


@pytest.mark.slow
def test_requests_are_timed_by_their_replays(tmp_path):
    rows = tmp_path / "rows.jsonl"
    # two evaluation episodes: the replays, not the score, are under test
    arguments = ["pick-place-v3", "--seed", "3", "--steps", "450", "--eval-episodes", "2", "--intervention", "requests"]
    arguments.append("--replay-requests")
    metaworld_probe.main([*arguments, "-p", *TINY, "target_request_rate=0.2", "--output", str(rows)])
    row = json.loads(rows.read_text())
    timing, biased = row["request_timing"], row["request_timing_online_only"]
    assert timing["episodes"] == biased["episodes"] > 0 and timing["both"] >= biased["both"]


@pytest.mark.slow
def test_a_fleet_runs_the_same_on_ray_as_in_one_process_and_ten_humans_never_keep_a_robot_waiting(tmp_path):
    pytest.importorskip("ray", reason="RayVecEnv needs the [fleet] extra (make install installs it)")
    rows = tmp_path / "rows.jsonl"
    arguments = ["pick-place-v3", "--seed", "3", "--steps", "600", "--eval-episodes", "2", "--intervention", "requests"]
    tiny = ["-p", *TINY, "target_request_rate=0.2", "--output", str(rows)]
    for robots_humans, vec_env in (("3 1", "dummy"), ("3 1", "ray-compiled"), ("3 3", "dummy")):
        metaworld_probe.main([*arguments, "--fleet", *robots_humans.split(), "--vec-env", vec_env, *tiny])
    one_process, on_ray, three_humans = (json.loads(line) for line in rows.read_text().splitlines())
    assert (one_process["fleet"], on_ray["vec_env"], three_humans["fleet"]) == ([3, 1], "ray-compiled", [3, 3])
    assert one_process["fleet_requests"] > 0 and one_process["fleet_waiting_steps"] > 0
    assert three_humans["fleet_waiting_steps"] == 0
    for name in one_process.keys() - {"wall", "vec_env"}:
        np.testing.assert_equal(on_ray[name], one_process[name], err_msg=name)
