"""The study end to end in --quick mode: runs through the zoo, records, resuming, and the generated report."""

import json
import os
import pathlib
import re
import shutil
import sys

import numpy as np
import pytest

from study import report, spec
from study import run as runner


# every test that reads it is in the xdist group "quick_study": one worker builds it once (a module fixture is built
# once a worker, and make test-slow's two workers built it twice)
@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    folder, docs = tmp_path_factory.mktemp("study"), tmp_path_factory.mktemp("docs")
    runner.main(["--quick", "-f", str(folder), "--docs", str(docs)])
    return folder, docs


def table(markdown: str, first_column: str) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the markdown table whose first header cell is ``first_column``."""
    lines = markdown.splitlines()
    start = next(index for index, line in enumerate(lines) if line.startswith(f"| {first_column} |"))
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip().replace("\\|", "|") for cell in re.split(r"(?<!\\)\|", line)[1:-1]])
    return rows[0], rows[2:]


@pytest.mark.slow
@pytest.mark.xdist_group("quick_study")
def test_every_planned_run_left_a_record(quick_study):
    folder, _ = quick_study
    settings = spec.Settings.quick_settings()
    records = report.load_records(folder)
    planned = {(run.name, run.seed) for run in runner.plan(settings)}
    assert {(record["name"], record["seed"]) for record in records} == planned
    for record in records:
        if record["name"] == "BC":  # n_iterations=0: the demonstrations and their fit, then it stops
            assert 0 < record["env_steps"] < settings.budget
        else:
            assert record["env_steps"] >= settings.budget
        assert record["command"][1].endswith("train.py")  # every run went through the zoo
        assert record["machine"].endswith(" CPUs") and (
            record["commit"] is None or re.fullmatch(r"[0-9a-f]{40}(\+changes)?", record["commit"])
        )
        assert 0.0 <= record["success"] <= 1.0
        if record["algo"] in ("recap", "hg_dagger"):  # the collected episodes and the model, kept for offline refits
            run = next(run for run in runner.plan(settings) if (run.name, run.seed) == (record["name"], record["seed"]))
            assert {"episodes.npz", "model.zip"} <= {path.name for path in (folder / run.folder_name).iterdir()}
        steps = [point[0] for point in record["curve"]]
        assert steps == sorted(steps) and all(point[1] <= point[0] for point in record["curve"])


@pytest.mark.slow
@pytest.mark.xdist_group("quick_study")
def test_main_table_has_the_columns_and_every_method(quick_study):
    _, docs = quick_study
    header, rows = table((docs / "results.md").read_text(), "Method")
    assert tuple(header) == report.MAIN_COLUMNS
    assert [row[0] for row in rows] == list(spec.METHODS)
    assert all(len(row) == len(header) for row in rows)
    for image in ("study_success_vs_env_steps.png", "study_success_vs_human_steps.png", "study_human_effort.png"):
        assert (docs / "images" / image).stat().st_size > 0
        assert f"images/{image}" in (docs / "results.md").read_text()


@pytest.mark.slow
@pytest.mark.xdist_group("quick_study")
def test_every_number_in_the_main_table_comes_from_the_records(quick_study):
    """One seed per method in --quick, so each cell is that run's figure, formatted; recomputed here from JSON."""
    folder, docs = quick_study
    header, rows = table((docs / "results.md").read_text(), "Method")
    by_name = {record["name"]: record for record in report.load_records(folder) if record["group"] == "main"}
    for row in rows:
        record, cells = by_name[row[0]], dict(zip(header, row, strict=True))
        assert cells["Success"] == f"{record['success']:.2f}"
        assert cells["Wall-clock [s]"] == f"{record['training_seconds']:,.0f}"
        assert cells["Reward"] == ("dense (more information)" if row[0] in spec.DENSE_REWARD else "success and time only")
        speed = record["throughput"]
        assert speed["success_rate"] == pytest.approx(record["success"])  # the same final episodes
        assert cells["Successes / 1k steps"] == f"{speed['successes_per_1000_steps']:.1f}"
        length = speed["mean_success_length"]
        assert cells["Success length"] == (f"{length:.1f}" if np.isfinite(length) else "—")
        effort = record["effort"]
        if effort["human_steps"]:
            assert cells["Human steps"] == f"{effort['human_steps']:,}"
            assert cells["Attention steps"] == f"{effort['attention_steps']:,}"
            assert cells["Interventions / episode"] == f"{effort['interventions_per_episode']:.2f}"
        else:
            assert cells["Human steps"] == cells["Attention steps"] == "—"
        precision = record.get("labels", {}).get("negative_precision")
        if precision is not None and np.isfinite(precision):
            assert cells["Label precision"] == f"{precision:.2f}"
        reached = [point[0] for point in record["curve"] if point[3] >= 0.8]
        assert cells["Env steps to 80%"] == (f"{reached[0]:,.0f} (1/1)" if reached else "not reached")


@pytest.mark.slow
@pytest.mark.xdist_group("quick_study")
def test_report_follows_the_records(quick_study, tmp_path):
    """Change a record and regenerate: the table changes with it (nothing in the report is fixed text)."""
    folder, _ = quick_study
    copy = tmp_path / "study"
    for path in folder.glob("main/*/seed_*/record.json"):
        target = copy / path.relative_to(folder)
        target.parent.mkdir(parents=True, exist_ok=True)
        record = json.loads(path.read_text())
        record["success"] = 0.123 if record["name"] == "PPO" else record["success"]
        target.write_text(json.dumps(record))
    output = report.write_report(copy, tmp_path / "docs")
    header, rows = table(output.read_text(), "Method")
    success = header.index("Success")
    assert {row[0]: row[success] for row in rows}["PPO"] == "0.12"


@pytest.mark.slow
@pytest.mark.xdist_group("quick_study")
def test_paired_comparisons_and_the_experts_own_speed_are_reported(quick_study):
    folder, docs = quick_study
    text = (docs / "results.md").read_text()
    header, rows = table(text, "Method | Peer")
    pairs = {(row[0], row[1], row[3]): row for row in rows}
    by_name = {record["name"]: record for record in report.load_records(folder) if record["group"] == "main"}
    recap, peer = by_name["RECAP+both"], by_name["HG-DAgger"]
    row = pairs[("RECAP+both", "HG-DAgger", "Success")]
    assert row[2] == "1" and row[6] == f"{recap['success'] - peer['success']:+.2f} (one seed)"
    _, experts = table(text, "Expert noise")
    assert [row[0] for row in experts] == ["0", "0.3", "1"]
    assert {record["seed"] for record in by_name.values()} == {0}
    clean = recap["expert_throughput"]["0"]
    assert experts[0][2] == f"{clean['success_rate']:.2f}"


@pytest.mark.slow
@pytest.mark.xdist_group("quick_study")
def test_finished_runs_are_not_redone_and_interrupted_ones_are(quick_study):
    folder, _ = quick_study
    settings = spec.Settings.quick_settings()
    bc = spec.Run("BC", spec.METHODS["BC"], 0, "main")
    record = folder / bc.folder_name / "record.json"
    before = record.stat().st_mtime_ns
    assert runner.execute(bc, folder, settings)[1] == "done before"
    assert record.stat().st_mtime_ns == before
    # an interrupted run: its folder without a record (and a stale half-written file) is wiped and run again
    record.unlink()
    (folder / bc.folder_name / "record.json.tmp").write_text("{")
    _, outcome = runner.execute(bc, folder, settings)
    assert outcome != "done before"
    assert json.loads(record.read_text())["name"] == "BC"
    assert not (folder / bc.folder_name / "record.json.tmp").exists()


def test_a_tools_runs_resume_from_their_records(tmp_path):
    """resumable_runs: each row kept as record.json; a run with one is not redone, an interrupted one is wiped."""
    calls = []

    def work(name):
        calls.append(name)
        (tmp_path / name).mkdir(exist_ok=True)  # the tool's own files (a model, episodes) go beside the record
        (tmp_path / name / "model.zip").write_text(name)
        return {"name": name, "success": 0.5}

    results = list(runner.resumable_runs(["a", "b"], work, tmp_path))
    assert results == [("a", {"name": "a", "success": 0.5}), ("b", {"name": "b", "success": 0.5})]
    record = json.loads((tmp_path / "a" / "record.json").read_text())
    assert record["success"] == 0.5 and "wall_seconds" in record and "machine" in record
    (tmp_path / "b" / "record.json").unlink()
    (tmp_path / "b" / "stale.tmp").write_text("")  # an interrupted run's leftovers
    assert list(runner.resumable_runs(["a", "b"], work, tmp_path)) == [("a", None), ("b", {"name": "b", "success": 0.5})]
    assert calls == ["a", "b", "b"] and not (tmp_path / "b" / "stale.tmp").exists()
    assert [row for _, row in runner.resumable_runs(["a"], work, None)] == [{"name": "a", "success": 0.5}]


def test_a_tools_new_rows_are_reported_and_its_finished_runs_named(tmp_path, capsys):
    output, folder = tmp_path / "rows.jsonl", tmp_path / "runs"
    runner.report_resumable_runs(["a"], lambda name: {"name": name}, folder, str(output))
    runner.report_resumable_runs(["a", "b"], lambda name: {"name": name}, folder, str(output))
    assert [json.loads(line)["name"] for line in output.read_text().splitlines()] == ["a", "b"]  # a only once
    assert f"a: done before ({folder / 'a' / 'record.json'})" in capsys.readouterr().out


def test_a_failing_run_is_reported(tmp_path):
    broken = spec.Method("recap", "recap.yml", (("n_critics", 0),))
    run = spec.Run("broken", broken, 0, "main")
    with pytest.raises(RuntimeError, match="broken seed 0 failed"):
        runner.execute(run, tmp_path, spec.Settings.quick_settings())
    assert (tmp_path / run.folder_name / "train.log").exists()


@pytest.mark.parametrize(
    "argv", [["--jobs", "0"], ["--methods", "TRPO"], ["--budget", "0"], ["--eval-freq", "-5"], ["--repetitions", "0"]]
)
def test_bad_arguments(argv):
    with pytest.raises(SystemExit):
        runner.main(argv)


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray at a time (make test-slow runs in several workers)
def test_the_quick_study_as_ray_tasks_on_a_local_ray_and_resumed(tmp_path, capsys):
    """--ray local: every run a Ray task (still train.py, the same record); a second invocation redoes only what
    lacks a record. Two methods suffice: each run takes the same path through Ray, and the whole quick plan runs
    locally in ``test_every_planned_run_left_a_record``."""
    pytest.importorskip("ray", reason="--ray needs the [fleet] extra (make install installs it)")
    folder = tmp_path / "study"
    methods = ["BC", "RECAP"]
    argv = ["--quick", "--ray", "local", "--methods", *methods, "--no-ablations", "-f", str(folder)]
    argv += ["--docs", str(tmp_path / "docs")]
    runner.main(argv)
    planned = runner.plan(spec.Settings.quick_settings(), methods=methods, ablations=False)
    assert len(planned) == len(methods)
    assert f"study: {len(planned)} of {len(planned)} runs to do" in capsys.readouterr().out
    records = {run: folder / run.folder_name / "record.json" for run in planned}
    for run, path in records.items():
        record = json.loads(path.read_text())
        assert (record["name"], record["seed"]) == (run.name, run.seed)
        assert record["command"][1].endswith("train.py")
        assert record["niceness"] == os.nice(0)  # a local Ray's tasks at the study's priority, not Ray's 15
    assert json.loads((folder / "study_runs.jsonl").read_text())["ray"] == "local"
    bc = next(run for run in planned if run.name == "BC")
    records.pop(bc).unlink()  # an interrupted run: only it is submitted again
    before = {run: path.stat().st_mtime_ns for run, path in records.items()}
    runner.main(argv)
    assert f"study: 1 of {len(planned)} runs to do" in capsys.readouterr().out
    assert json.loads((folder / bc.folder_name / "record.json").read_text())["name"] == "BC"
    assert {run: path.stat().st_mtime_ns for run, path in records.items()} == before


def test_ray_without_ray_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(SystemExit, match=re.escape("pip install 'sb3-recap[fleet]'")):
        runner.main(["--quick", "--ray", "local", "-f", str(tmp_path / "study"), "--docs", str(tmp_path / "docs")])
    assert not list((tmp_path / "study").iterdir())  # no run started


def test_report_only_takes_the_resamples_it_is_given(tmp_path):
    """--report-only rewrites the report from finished runs; --repetitions sets its bootstraps' resamples."""
    records = pathlib.Path(__file__).resolve().parents[1] / "docs" / "study_records" / "main"
    for row in ("RECAP_both", "HG-DAgger"):
        shutil.copytree(records / row, tmp_path / "study" / "main" / row)
    folder, docs = str(tmp_path / "study"), str(tmp_path / "docs")
    runner.main(["--report-only", "-f", folder, "--docs", docs, "--no-readme", "--repetitions", "50"])
    text = (tmp_path / "docs" / "results.md").read_text()
    assert "(50 resamples, seed" in text and "(2,000 resamples" not in text


def test_report_needs_runs(tmp_path):
    with pytest.raises(ValueError, match="no finished run"):
        report.write_report(tmp_path, tmp_path / "docs")


def test_run_command_is_a_zoo_command():
    settings = spec.Settings()
    run = spec.Run("RECAP+FPD", spec.METHODS["RECAP+FPD"], 2, "main")
    command = runner.run_command(run, pathlib.Path("/tmp/x"), settings)
    assert command[command.index("-conf") + 1].endswith("zoo_configs/recap_fpd.yml")
    assert command[command.index("-n") + 1] == "20000" and command[command.index("--seed") + 1] == "2"
    assert any(argument.startswith("callback:") for argument in command)


@pytest.mark.parametrize(
    "content, expected",
    [
        (None, False),  # never started, or wiped
        ('{"success": 0.4, "env_steps": 4000}', False),  # train.py stopped by a signal: its callback's record only
        ('{"success": 0.4', False),  # cut off mid-write
        ('{"success": 0.9, "env_steps": 20000, "wall_seconds": 150.0}', True),  # the runner's own field: it finished
    ],
)
def test_a_run_counts_as_finished_only_with_the_runners_record(tmp_path, content, expected):
    if content is not None:
        (tmp_path / "record.json").write_text(content)
    assert runner.finished(tmp_path) is expected
