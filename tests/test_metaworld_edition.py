"""benchmarks/metaworld_edition.py: the sixth edition's page, its targets read off the rows, and that it is current."""

import json

import pytest

from benchmarks.metaworld_edition import (
    BC,
    BC_LONG,
    BOTH,
    FROM_BC,
    H3_METHODS,
    HG_DAGGER,
    HG_DAGGER_70,
    METHODS,
    OLD_BOTH,
    PAGE,
    PASSIVE_TWIN,
    README,
    README_END,
    README_START,
    RESULTS,
    STUDY_SEEDS,
    Paired,
    ahead_of_hg_dagger,
    budget_figure,
    demonstrations_spend_the_budget,
    h3_curve,
    h3_target,
    headline,
    interval_target,
    load_runs,
    render,
    runs_by_seed,
    success_target,
    targets,
    update_readme,
)


def rows(n, success=0.96, human_steps=5000, **extra):
    return {seed: dict(seed=seed, success=success, human_steps=human_steps, **extra) for seed in range(n)}


def test_the_committed_page_and_readme_block_are_current():
    """The page and the README's block are the rows' rendering: a new row without a rerun of the edition fails here."""
    assert PAGE.read_text() == render(RESULTS)
    readme = README.read_text()
    assert readme.count(README_START) == readme.count(README_END) == 1
    assert headline(RESULTS) in readme


def test_the_readme_block_is_replaced_between_its_markers(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"before\n{README_START}\nold\n{README_END}\nafter\n")
    update_readme(readme, f"{README_START}\nnew\n{README_END}")
    assert readme.read_text() == f"before\n{README_START}\nnew\n{README_END}\nafter\n"
    readme.write_text("no block")
    with pytest.raises(ValueError, match="metaworld:start"):
        update_readme(readme, "x")


@pytest.mark.parametrize(
    ("runs", "status"),
    [
        ({}, "not run"),
        (rows(STUDY_SEEDS), "met"),
        (rows(STUDY_SEEDS - 1), "short of seeds"),
        (rows(STUDY_SEEDS, success=0.94), "**not met**"),  # below the target, whatever the seeds
        (rows(3, success=0.5), "**not met**"),
        (rows(STUDY_SEEDS) | {0: dict(seed=0, success=1.0, human_steps=5001)}, "**not met**"),  # over the budget
        (rows(STUDY_SEEDS, eval_episodes=20), "**not met**"),  # not the study's 100 evaluation episodes
    ],
)
def test_the_success_target_needs_the_seeds_the_budget_and_the_success(runs, status):
    assert success_target("pick-place-v3", runs).startswith(status)


@pytest.mark.parametrize(
    ("result", "status"),
    [
        (Paired(0, float("nan"), float("nan"), float("nan")), "not run"),
        (Paired(STUDY_SEEDS, 0.05, 0.01, 0.09), "met"),
        (Paired(STUDY_SEEDS, 0.02, -0.001, 0.05), "**not met**"),  # an interval that reaches 0 is not above it
        (Paired(STUDY_SEEDS - 2, 0.05, 0.01, 0.09), "short of seeds"),
    ],
)
def test_an_interval_target_is_met_only_above_zero_on_the_study_seeds(result, status):
    assert interval_target(result).startswith(status)


def write(folder, name, lines):
    (folder / name).write_text("".join(json.dumps(line) + "\n" for line in lines))


def test_the_page_reads_each_method_from_its_own_rows(tmp_path):
    """A method's rows are those of its task and group; a rerun of a seed replaces it; the rest reads "not run"."""
    both = next(method for method in METHODS if method.task == "pick-place-v3" and method.name == BOTH)
    bc = next(method for method in METHODS if method.task == "pick-place-v3" and method.name == BC)
    params = {
        "advantage_n_steps": None,
        "min_advantage": 0.0,
        "pretrain_gradient_steps": 5000,
        "policy_epochs": 80,
        "final_policy_epochs": 240,
        "max_human_steps": 5000,
        "n_demo_episodes": 70,
        "labeling": "failure_point",
    }
    mine = [
        dict(task="pick-place-v3", seed=seed, algo="recap", mode="requests", params=params, steps=30000, success=0.9)
        for seed in range(3)
    ]
    mine.append(mine[0] | {"success": 0.3})  # the rerun of seed 0
    mine.append(mine[1] | {"task": "push-v3"})  # another task's
    bc_rows = [
        dict(task="pick-place-v3", seed=seed, algo="recap", mode="bc", success=0.5, human_steps=5000, steps=5000)
        | {"params": {"max_human_steps": 5000, "n_demo_episodes": 500, "pretrain_gradient_steps": 5000, "n_iterations": 0}}
        for seed in range(3)
    ]
    for row in mine + bc_rows:
        row.setdefault("human_steps", 5000)
    write(tmp_path, both.records, mine + bc_rows)
    assert {seed: row["success"] for seed, row in runs_by_seed(both, tmp_path).items()} == {0: 0.3, 1: 0.9, 2: 0.9}
    assert sorted(runs_by_seed(bc, tmp_path)) == [0, 1, 2]
    page = render(tmp_path)
    assert f"| pick-place-v3 | {BOTH} − {BC} | +0.20 [" in page  # (0.3 + 0.9 + 0.9) / 3 - 0.5
    assert f"| {FROM_BC} | not run |" in page
    assert "short of seeds" not in page.split(f"pick-place-v3: {BOTH} ≥")[1].split("\n")[0]  # 0.70 < 0.95: not met


def test_recap_is_held_against_hg_daggers_best_setting():
    """Of the HG-DAgger settings run on a task, the one with the higher mean success is the peer."""
    runs = {(task, name): {} for task in ("pick-place-v3",) for name in (BOTH, HG_DAGGER, HG_DAGGER_70)}
    runs[("pick-place-v3", BOTH)] = rows(4, success=0.9)
    runs[("pick-place-v3", HG_DAGGER)] = rows(4, success=0.4)
    assert ahead_of_hg_dagger("pick-place-v3", runs)[0] == HG_DAGGER
    runs[("pick-place-v3", HG_DAGGER_70)] = rows(2, success=0.85)
    peer, result = ahead_of_hg_dagger("pick-place-v3", runs)
    assert peer == HG_DAGGER_70 and result.pairs == 2 and result.mean == pytest.approx(0.05)


def test_the_robot_learns_only_against_bcs_best_setting(tmp_path):
    """RECAP from the demonstrations is held against the BC fit with the higher mean success, not the shorter one."""
    runs = load_runs(tmp_path)
    runs[("push-v3", FROM_BC)] = rows(STUDY_SEEDS, success=0.8)
    runs[("push-v3", BC)] = rows(STUDY_SEEDS, success=0.6)
    (name,) = (name for name, _ in targets(runs, tmp_path) if name.startswith("push-v3: the robot learns"))
    assert dict(targets(runs, tmp_path))[name].startswith(f"against {BC}, met")
    runs[("push-v3", BC_LONG)] = rows(3, success=0.9)
    assert dict(targets(runs, tmp_path))[name].startswith(f"against {BC_LONG}, short of seeds: -0.10")


@pytest.mark.parametrize(
    ("task", "curve", "noted"),
    [
        ("push-v3", [(5000, 5000)], True),
        ("push-v3", [(5000, 3500), (10000, 5000)], False),  # robot steps came before the budget ran out
        ("assembly-v3", [(5000, 5000), (10000, 10000), (15000, 10000)], True),  # a 10,000-step budget
        ("assembly-v3", [(5000, 5000), (10000, 8000), (15000, 10000)], False),
    ],
)
def test_a_task_whose_demonstrations_spend_the_budget_is_noted(tmp_path, task, curve, noted):
    runs = load_runs(tmp_path)
    runs[(task, BOTH)] = rows(3, curve=[{"steps": steps, "human_steps": human} for steps, human in curve])
    notes = demonstrations_spend_the_budget(runs)
    assert bool(notes) is noted and all(task in note for note in notes)


@pytest.mark.parametrize(
    ("asking", "twin", "status"),
    [
        ({}, rows(STUDY_SEEDS, attention_steps=10000), "not run"),
        (rows(STUDY_SEEDS, attention_steps=5000), rows(STUDY_SEEDS, attention_steps=10000), "**not met** at this budget"),
        # a budget small against the twin's watching: the paired share and success decide
        (rows(STUDY_SEEDS, human_steps=500, attention_steps=600), rows(STUDY_SEEDS, attention_steps=10000), "met"),
        (rows(3, human_steps=500, attention_steps=600), rows(3, attention_steps=10000), "short of seeds"),
        (
            rows(STUDY_SEEDS, success=0.9, human_steps=500, attention_steps=600),
            rows(STUDY_SEEDS, attention_steps=10000),
            "**not met**",  # 6 points lower
        ),
        (rows(STUDY_SEEDS, human_steps=500, attention_steps=2000), rows(STUDY_SEEDS, attention_steps=10000), "**not met**"),
    ],
)
def test_h3_needs_a_tenth_of_the_twins_attention_at_two_points_of_success(asking, twin, status):
    runs = {("pick-place-v3", OLD_BOTH): asking, ("pick-place-v3", PASSIVE_TWIN): twin}
    assert h3_target(runs)[1].startswith(status)


def test_the_budget_figure_is_drawn_from_the_rows(tmp_path):
    budget_figure(RESULTS, tmp_path / "budgets.png")
    assert (tmp_path / "budgets.png").stat().st_size > 10_000
    budget_figure(tmp_path, tmp_path / "empty.png")  # no rows at all: an empty figure, not an error
    assert (tmp_path / "empty.png").exists()


@pytest.mark.parametrize(
    ("default_success", "low_rate_success", "reading"),
    [
        (0.96, 0.955, "The least attention within 2 points of the twin's success (the paired mean): 0.05×"),
        (0.96, 0.90, "The least attention within 2 points of the twin's success (the paired mean): 0.50×"),
        (0.90, 0.90, "No threshold run keeps the success within 2 points"),
    ],
)
def test_the_h3_curve_pairs_each_threshold_with_the_twin(default_success, low_rate_success, reading):
    twin = rows(3, success=0.96, attention_steps=10000)
    runs = {
        ("pick-place-v3", PASSIVE_TWIN): twin,
        ("pick-place-v3", OLD_BOTH): rows(3, success=default_success, attention_steps=5000),
        ("pick-place-v3", H3_METHODS[0].name): rows(3, success=low_rate_success, human_steps=400, attention_steps=500),
    }
    text = "\n".join(h3_curve(runs))
    assert reading in text
    assert "| 0.05 | not run |" in text  # the threshold not run is shown as such, not dropped


def test_the_h3_curve_without_the_twins_attention_pairs_nothing():
    runs = {("pick-place-v3", OLD_BOTH): rows(3, attention_steps=5000), ("pick-place-v3", PASSIVE_TWIN): rows(3)}
    text = "\n".join(h3_curve(runs))
    assert "The twin's rows count no attention yet" in text and "no common seeds" in text
