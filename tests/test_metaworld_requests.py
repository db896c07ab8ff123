"""benchmarks/metaworld_requests.py: issue 42's targets read off ceiling, timing and fleet rows."""

import json

import pytest
import yaml

from benchmarks.failure_ceiling import SCORES
from benchmarks.metaworld_requests import (
    CEILING_RECORDS,
    COST_RECORD,
    DEFAULT_TRIGGER,
    EPISODE_RECORD,
    FLEET_RECORDS,
    SWEEP_RECORDS,
    ceiling_table,
    ceiling_targets,
    cost_of_asking_target,
    fleet_target,
    metaworld_trigger,
    requests_section,
    sweep_target,
    timing_rows,
    timing_targets,
    trigger_choice,
)


def ceiling_row(task="pick-place-v3", default=0.9, ceiling=0.95, model="model.zip"):
    """A ceiling row whose default trigger (the zoo's) scores ``default``, every other signal 0.6."""
    row = {"run": f"/saved/{task}_seed0", "model": model, "env": f"RecapMW-{task}"}
    for band in ("early", "all"):
        row |= {f"{score}_{band}": 0.6 for score in SCORES}
        row |= {f"ceiling_{band}": ceiling, f"{DEFAULT_TRIGGER}_{band}": default, f"states_{band}": 50}
        row |= {f"failing_states_{band}": 10}
    return row


def status(results, task, band="every step"):
    (found,) = [state for name, state in results if name.startswith(task) and name.endswith(band)]
    return found


@pytest.mark.parametrize(
    ("rows", "expected"),
    [
        ([], "not run"),
        ([ceiling_row(default=0.9, ceiling=0.95)], "met"),  # 0.947×
        ([ceiling_row(default=0.8, ceiling=0.95)], "**not met**"),
        ([ceiling_row(default=0.9), ceiling_row(default=0.7)], "**not met**"),  # every final run must reach it
        ([ceiling_row(default=0.5, model="checkpoints/model_10000_steps.zip")], "not run"),  # an early policy: no target
        ([ceiling_row(default=float("nan"), ceiling=float("nan"))], "not run"),  # every state failed: no AUROC
    ],
)
def test_the_default_trigger_is_held_against_the_ceiling_on_the_final_policies(rows, expected):
    assert status(ceiling_targets(rows), "pick-place-v3").startswith(expected)
    assert status(ceiling_targets(rows), "assembly-v3") == "not run"


def test_a_policy_whose_states_all_fail_gets_no_auroc_in_the_ceiling_table():
    one_class = ceiling_row(default=float("nan"), ceiling=float("nan")) | {f"{score}_all": float("nan") for score in SCORES}
    table = ceiling_table([ceiling_row(default=0.6), one_class])  # every signal at 0.6
    assert "nan" not in table and table.count("— (one class)") == 2 and "0.95 | 0.60 (0.63×)" in table


def timed(both, first, lead, task="pick-place-v3"):
    timing = {"episodes": 300, "both": both, "request_first": first, "median_lead": lead}
    return {"task": task, "seed": 100, "request_timing": timing, "request_timing_online_only": timing}


@pytest.mark.parametrize(
    ("rows", "expected"),
    [
        ([], "not run"),
        ([timed(40, 0.8, 6.0)], "met"),
        ([timed(40, 0.6, 6.0)], "**not met**"),
        ([timed(40, 0.8, 3.0)], "**not met**"),  # first, but too late to matter
        ([timed(40, 0.8, 6.0), timed(160, 0.5, 6.0)], "**not met**"),  # pooled over episodes: 0.56
        ([timed(40, 0.8, 6.0, task="assembly-v3")], "not run"),
    ],
)
def test_the_request_comes_first_pooled_over_the_timed_episodes(rows, expected):
    ((_, found),) = timing_targets(rows)
    assert found.startswith(expected)


def fleet_rows(seeds, one_human, ten_humans):
    rows = []
    for seed in range(seeds):
        for humans, success in ((1, one_human), (10, ten_humans)):
            rows.append({"task": "pick-place-v3", "seed": seed, "fleet": [10, humans], "success": success + 0.001 * seed})
    return rows


@pytest.mark.parametrize(
    ("rows", "expected"),
    [
        ([], "not run"),
        (fleet_rows(3, 0.9, 0.9), "short of seeds"),
        (fleet_rows(20, 0.89, 0.9), "met"),
        (fleet_rows(20, 0.8, 0.9), "**not met**"),
    ],
)
def test_one_human_for_ten_robots_is_held_within_three_points_of_ten_humans(rows, expected):
    ((_, found),) = fleet_target(rows)
    assert found.startswith(expected)


def test_the_section_shows_the_tables_of_the_rows_it_has(tmp_path):
    assert not any(line.startswith("###") for line in requests_section(tmp_path))
    (tmp_path / CEILING_RECORDS).write_text(json.dumps(ceiling_row()) + "\n")
    fleet = fleet_rows(2, 0.9, 0.9)
    for row in fleet:
        row |= {"vec_env": "dummy", "human_steps": 5000, "wall": 600.0, "fleet_waiting_steps_per_request": 2.0}
        row |= {"fleet_requests": 40, "fleet_human_utilisation": 0.2}
    (tmp_path / FLEET_RECORDS).write_text("".join(json.dumps(row) + "\n" for row in fleet))
    episode = {"run": "R", "env": "RecapMW-pick-place-v3", "episode": 3, "episodes": 30, "failed_episodes": 5}
    episode |= {"drawn_as": "failed, asked, lapsed", "length": 100, "request_steps": [20], "lapse_steps": [24, 25]}
    episode |= {"failure_point": 23, "rollouts": 32, "every": 2}
    (tmp_path / EPISODE_RECORD).write_text(json.dumps(episode) + "\n")
    page = "\n".join(requests_section(tmp_path))
    assert "### Each signal against the ceiling" in page and "### One human for ten robots" in page
    assert "the robot asked at step(s) 20; the human lapsed at step(s) 24, 25" in page
    assert "### The request against" not in page  # no timed rows


def sweep_row(robots, humans, waiting, seed=0, timing=None):
    row = {"env": "RecapMW-pick-place-v3", "backend": "dummy", "seed": seed, "robots": robots, "humans": humans}
    row |= {"robots_per_human": robots / humans, "waiting_steps_per_request": waiting}
    return row | ({"request_timing": timing, "request_timing_online_only": timing} if timing else {})


def test_robots_per_human_are_read_where_the_wait_passes_five_steps():
    ((_, found),) = sweep_target([sweep_row(1, 1, 0.0), sweep_row(2, 1, 2.0), sweep_row(4, 1, 8.0)])
    assert "one human serves **3.0 robots**" in found
    assert sweep_target([]) == [(sweep_target([])[0][0], "not run")]


def test_a_saved_models_timing_counts_only_where_no_request_waits(tmp_path):
    timing = {"episodes": 60, "both": 10, "request_first": 0.8, "median_lead": 6.0}
    rows = [sweep_row(10, humans, 0.0, timing=timing) for humans in (1, 5, 10)]  # 10 and 5 humans: the same episodes
    (tmp_path / SWEEP_RECORDS).write_text("".join(json.dumps(row) + "\n" for row in rows))
    (timed,) = timing_rows(tmp_path)
    assert (timed["task"], timed["policy"], timed["humans"]) == ("pick-place-v3", "final", 10)


def bench_output(ratios):
    """bench_recap.py --micro-only's collection lines, one pair per env count."""
    return "\n".join(
        f"  {envs} env(s): none     249 steps/s, requests     251 steps/s (medians); ratio median {ratio:.2f},"
        f" 0.86-1.23 over 9 pairs  (target >= 0.9)\n"
        "    asking's share of the collection with requests: median 0.051, 0.045-0.056; 204 us a vector step"
        for envs, ratio in ratios
    )


@pytest.mark.parametrize(
    ("ratios", "status"),
    [(None, "not run"), ([(1, 1.08), (8, 1.00)], "met at the medians"), ([(1, 1.08), (8, 0.93)], "**not met**")],
)
def test_the_cost_of_asking_is_read_off_the_bench_output(tmp_path, ratios, status):
    if ratios is not None:
        (tmp_path / COST_RECORD).write_text("# the command\n" + bench_output(ratios))
    [(target, said)] = cost_of_asking_target(tmp_path)
    assert "0.95×" in target and said.startswith(status)


@pytest.mark.parametrize(
    ("rows", "expected"),
    [
        ([], "not run"),
        ([ceiling_row(default=0.9) | {"seed": 0}], "not run"),  # a study seed does not choose
        ([ceiling_row(default=0.9) | {"seed": 100}], f"{DEFAULT_TRIGGER}, the zoo's Meta-World default"),
        ([ceiling_row(default=0.4) | {"seed": 100}], "**"),  # every other signal's 0.6 beats the default's 0.4
        # an early policy does not choose, and neither does one whose kept states all fail
        ([ceiling_row(default=0.9, model="checkpoints/model_10000_steps.zip") | {"seed": 100}], "not run"),
        ([ceiling_row(default=0.9, ceiling=float("nan")) | {"seed": 101}], "not run"),
    ],
)
def test_the_tuning_seeds_final_policies_choose_the_trigger(rows, expected):
    [(_, said)] = trigger_choice(rows)
    assert said.startswith(expected)
    assert ("not the zoo's Meta-World default" in said) is (expected == "**")


@pytest.mark.parametrize(("section", "trigger"), [({"request_kwargs": {"request_on": "either"}}, "either"), ({}, "novelty")])
def test_the_default_trigger_is_the_zoos_for_metaworld(tmp_path, section, trigger):
    config = tmp_path / "recap.yml"
    config.write_text(yaml.safe_dump({"RecapMW-<task>": {"n_timesteps": 1, **section}}))
    assert metaworld_trigger(config) == trigger  # a section that names none asks on RECAP's own default
