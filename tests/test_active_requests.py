"""benchmarks/active_requests.py --save: the model and episodes kept are those of the run its row reports, and a
second invocation redoes nothing."""

import json

import numpy as np
import pytest

from benchmarks.active_requests import main
from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.recap.metrics import human_effort

FAST = [  # tests/test_recap.py's FAST, as -p keywords
    f"{key}={value}"
    for key, value in dict(
        n_steps=200,
        batch_size=64,
        policy_gradient_steps=20,
        policy_epochs="null",
        final_policy_epochs="null",
        policy_reset="false",
        critic_gradient_steps=20,
        pretrain_gradient_steps=20,
        n_demo_episodes=2,
        n_critics=2,
        critic_net_arch="[32, 32]",
        policy_kwargs="{net_arch: [32, 32]}",
        target_request_rate=0.1,
    ).items()
]


@pytest.mark.slow  # a whole (tiny) benchmark run; make test stays under its 10 minutes
def test_a_saved_fleet_run_is_the_run_reported(tmp_path):
    rows, saved = tmp_path / "rows.jsonl", tmp_path / "runs"
    command = ["--seeds", "3", "--timesteps", "600", "--interventions", "requests", "--eval-episodes", "1"]
    command += [argument for keyword in FAST for argument in ("-p", keyword)]
    command += ["--fleet", "2", "1", "-w", "act_while_waiting=true", "--output", str(rows), "--save", str(saved)]
    main(command)
    (row,) = [json.loads(line) for line in rows.read_text().splitlines()]
    folder = saved / "seed_3_requests"
    buffer = EpisodeBuffer.load(folder / "episodes.npz")
    model = RECAP.load(folder / "model.zip")
    assert model.num_timesteps == row["env_steps"]
    assert model.seed == 3
    effort = human_effort(buffer)
    assert effort["expert_steps"] == row["expert_steps"] > 0  # the buffer after learning, with the human's steps in it
    assert effort["attention_steps"] == row["attention_steps"]
    assert np.isclose(float(np.mean(buffer.successes[buffer.iterations > 0])), row["rollout_success"])
    # the same command again: the run has its record, so nothing is redone or reported twice
    record = json.loads((folder / "record.json").read_text())
    assert record["success"] == row["success"] and record["wall_seconds"] > 0
    before = (folder / "model.zip").stat().st_mtime_ns
    main(command)
    assert len(rows.read_text().splitlines()) == 1 and (folder / "model.zip").stat().st_mtime_ns == before
