"""benchmarks/ray_fleet.py: its refusals, and a tiny Meta-World sweep from a saved requests run (slow; Meta-World)."""

import json

import pytest

from benchmarks import ray_fleet


@pytest.mark.parametrize("argv", [["--env", "RecapMW-pick-place-v3"], ["--env", "CartPole-v1", "--model", "M"]])
def test_another_env_needs_a_meta_world_task_and_a_model_trained_on_it(argv):
    with pytest.raises(SystemExit):
        ray_fleet.main(argv)


@pytest.mark.parametrize(
    ("env_id", "expert"),
    [("RecapReach-v0", "sb3_recap.envs:ReachExpert"), ("RecapMW-push-v3", "sb3_recap.envs:MetaWorldExpert")],
)
def test_each_robot_gets_the_human_of_its_env(env_id, expert):
    human = ray_fleet.human_of(env_id)
    assert human["expert"] == expert and human["trigger"] == "requests"
    assert human["expert_kwargs"].get("task", "push-v3") == "push-v3"


@pytest.mark.slow
def test_a_meta_world_sweep_from_a_saved_run_measures_the_wait_per_request(tmp_path):
    pytest.importorskip("metaworld")
    from benchmarks import metaworld_probe
    from tests.test_metaworld_probe import TINY

    run = tmp_path / "run"
    arguments = ["pick-place-v3", "--seed", "3", "--steps", "450", "--eval-episodes", "1", "--intervention", "requests"]
    # a human budget the run spends: the sweep must still be answered (ray_fleet lifts it)
    metaworld_probe.main([*arguments, "--save", str(run), "-p", *TINY, "target_request_rate=0.2", "max_human_steps=150"])
    rows, markdown = tmp_path / "rows.jsonl", tmp_path / "fleet.md"
    ray_fleet.main(
        ["--env", "RecapMW-pick-place-v3", "--model", str(run / "model.zip"), "--robots", "3", "--humans", "1", "3"]
        + ["--backend", "dummy", "--sweep", "1", "2", "--steps-per-robot", "150", "--output", str(rows)]
        + ["--markdown", str(markdown), "--plot", str(tmp_path / "fleet.png")]
    )
    measured = [json.loads(line) for line in rows.read_text().splitlines()]
    assert {(row["robots"], row["humans"]) for row in measured} == {(3, 1), (3, 3), (1, 1), (2, 1)}
    assert all(row["env"] == "RecapMW-pick-place-v3" and row["requests"] > 0 for row in measured)
    assert all(row["waiting_steps"] == 0 for row in measured if row["robots"] == row["humans"])
    assert "RecapMW-pick-place-v3; RECAP" in markdown.read_text()
    # the replays time the requests and leave the collection as it was
    timed_rows = tmp_path / "timed.jsonl"
    ray_fleet.main(
        ["--env", "RecapMW-pick-place-v3", "--model", str(run / "model.zip"), "--robots", "3", "--humans", "1", "3"]
        + ["--backend", "dummy", "--sweep", "1", "2", "--steps-per-robot", "150", "--output", str(timed_rows)]
        + ["--markdown", str(markdown), "--plot", str(tmp_path / "fleet.png"), "--replay-requests"]
    )
    timed = [json.loads(line) for line in timed_rows.read_text().splitlines()]
    assert all(row["request_timing"]["episodes"] > 0 for row in timed)
    untimed_keys = {"request_timing", "request_timing_online_only", "seconds", "collect_seconds", "build_seconds"}
    for plain, replayed in zip(measured, timed, strict=True):
        assert {key: value for key, value in replayed.items() if key not in untimed_keys} == {
            key: value for key, value in plain.items() if key not in untimed_keys
        }
