"""benchmarks/metaworld_table.py: the groups of metaworld_probe.py's rows and their paired differences."""

import pytest

from benchmarks.metaworld_table import group_label, table


def row(seed, success, mode="none", algo="recap", task="push-v3", **params):
    return dict(seed=seed, success=success, mode=mode, algo=algo, task=task, params=params, human_steps=100, wall=1.0)


def test_group_labels_name_the_settings_but_not_what_the_mode_says():
    assert group_label(row(0, 0.5, mode="bc", n_iterations=0, pretrain_gradient_steps=5000)) == (
        "recap bc pretrain_gradient_steps=5000"
    )
    assert group_label({"seed": 0, "mode": "none", "success": 0.1}) == "recap none"
    assert group_label({"seed": 0, "mode": "none", "steps": 60000, "params": {"n_steps": 5000}}) == (
        "recap none n_steps=5000 steps=60000"  # the env-step budget of a run that learns
    )
    assert group_label({"seed": 0, "mode": "bc", "steps": 1276}) == "recap bc"  # BC's steps are its demonstrations


def test_tasks_are_grouped_apart_and_compared_with_their_own_reference():
    rows = [row(s, 0.5) for s in range(3)] + [row(s, 0.9, task="pick-place-v3") for s in range(3)]
    rows += [row(s, 0.6, mode="bc") for s in range(3)] + [row(s, 0.8, mode="bc", task="pick-place-v3") for s in range(3)]
    lines = table(rows, reference="recap bc").splitlines()
    assert next(line for line in lines if line.startswith("| push-v3 | recap none")).endswith(
        "-0.10 [-0.10, -0.10] (3 pairs) |"
    )
    assert next(line for line in lines if line.startswith("| pick-place-v3 | recap none")).endswith(
        "+0.10 [+0.10, +0.10] (3 pairs) |"
    )


def test_a_changed_human_is_a_group_of_its_own():
    changed = row(0, 0.8, mode="bc") | {"human_params": {"noise": 0, "lapse_rate": 0}}
    assert group_label(changed) == "recap bc human:lapse_rate=0 human:noise=0"
    text = table([row(0, 0.5, mode="bc"), changed], reference="recap bc")
    assert "human:lapse_rate=0 human:noise=0" in text and text.count("| recap bc") == 2


def test_a_row_on_fewer_evaluation_episodes_is_a_group_of_its_own():
    few = row(0, 0.8) | {"eval_episodes": 20}
    assert group_label(few) == "recap none eval_episodes=20"
    assert table([row(0, 0.5), few], reference="recap none").count("| recap none") == 2


def test_differences_are_paired_on_the_common_seeds():
    rows = [row(s, 0.5) for s in range(4)] + [row(s, 0.5 + 0.1 * s, min_advantage=0.0) for s in range(3)]
    rows.append(row(0, 0.2))  # a rerun of seed 0 replaces the first
    text = table(rows, reference="recap none")
    line = next(line for line in text.splitlines() if "min_advantage" in line)
    # seeds 0-2: 0.5 - 0.2, 0.6 - 0.5, 0.7 - 0.5
    assert "+0.20 [" in line and "(3 pairs)" in line
    with pytest.raises(SystemExit, match="no group"):
        table(rows, reference="hg_dagger passive")
