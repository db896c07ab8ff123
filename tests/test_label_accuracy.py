"""benchmarks/label_accuracy.py: both labellings scored per seed, each run kept with its row and not redone."""

import json

import pytest
from helpers import TINY_RECAP

from benchmarks.label_accuracy import main
from sb3_recap.common.buffers import EpisodeBuffer

TINY = [f"{key}={'null' if value is None else value}" for key, value in TINY_RECAP.items()]


@pytest.mark.slow  # two tiny training runs
def test_each_seed_is_scored_kept_and_resumed(tmp_path):
    rows, saved = tmp_path / "rows.jsonl", tmp_path / "runs"
    command = ["--seeds", "0", "1", "--timesteps", "400", "--save-dir", str(saved), "--output", str(rows)]
    command += [argument for keyword in TINY for argument in ("-p", keyword)]
    main(command)
    scored = [json.loads(line) for line in rows.read_text().splitlines()]
    assert [row["seed"] for row in scored] == [0, 1]
    assert set(scored[0]["scores"]) == {"trajectory@0mm", "trajectory@1mm", "failure_point@0mm", "failure_point@1mm"}
    folders = sorted(path.parent for path in saved.glob("*/record.json"))
    assert [folder.name.split("_")[0] for folder in folders] == ["seed0", "seed1"]
    for folder, row in zip(folders, scored, strict=True):
        assert EpisodeBuffer.load(folder / "episodes.npz").n_episodes == row["episodes"]
        assert (folder / "model.zip").exists()
    (folders[1] / "record.json").unlink()  # seed 1 interrupted: only it runs again
    main(command)
    again = [json.loads(line) for line in rows.read_text().splitlines()]
    assert [row["seed"] for row in again] == [0, 1, 1] and again[2]["scores"] == scored[1]["scores"]
