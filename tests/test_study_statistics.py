"""The study's rliable estimates (study/statistics.py) and the report's table of them."""

import pathlib
import re
import shutil

import numpy as np
import pytest
from rliable import library, metrics

from study import report, statistics

RECORDS = pathlib.Path(__file__).resolve().parents[1] / "docs" / "study_records"

# one pytest-xdist worker for the module, so that the report (the module fixture) is written once; with fewer
# resamples than the study's, which the report's cells are recomputed with below
pytestmark = pytest.mark.xdist_group("study_statistics")
REPETITIONS = 200


def runs(*successes, attention=None):
    return [
        {"success": value, "throughput": {"successes_per_1000_steps": 50 * value}, "effort": {"attention_steps": attention}}
        for value in successes
    ]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """The report of four of the committed study's rows, written once (the bootstraps are the slow part)."""
    folder, docs = tmp_path_factory.mktemp("records"), tmp_path_factory.mktemp("docs")
    for row in ("RECAP_both", "HG-DAgger", "RECAP", "RECAP_AIR"):
        shutil.copytree(RECORDS / "main" / row, folder / "main" / row)
    (docs / "README.md").write_text(f"# x\n\n{report.README_START}\n{report.README_END}\n")
    report.write_report(folder, docs, readme=docs / "README.md", repetitions=REPETITIONS)
    return docs


def table_row(text: str, section: str, name: str) -> list[str]:
    row = next(line for line in text[text.index(section) :].splitlines() if line.startswith(f"| {name} | "))
    return [cell.strip() for cell in row.strip("|").split("|")]


def test_the_readme_headline_shows_the_iqm_and_its_interval(written):
    headline = table_row((written / "README.md").read_text(), report.README_START, "RECAP+both")
    intervals = table_row((written / "results.md").read_text(), "## Interval estimates (rliable)", "RECAP+both")
    assert headline[report.HEADLINE_COLUMNS.index("Success IQM [95% CI]")] == intervals[2]
    assert re.fullmatch(r"0\.\d{3} \[0\.\d{3}, [01]\.\d{3}\]", intervals[2])


def test_one_iqm_cell_recomputed_with_rliable_matches_the_table(written):
    text = (written / "results.md").read_text()
    section = text[text.index("## Interval estimates (rliable)") :]
    row = next(line for line in section.splitlines() if line.startswith("| RECAP+both | "))
    cells = [cell.strip() for cell in row.strip("|").split("|")]
    rows = [r for r in report.load_records(RECORDS) if r["name"] == "RECAP+both" and r["group"] == "main"]
    successes = [r["success"] for r in sorted(rows, key=lambda r: r["seed"])]  # the report's order: the same resamples
    assert cells[1] == str(len(successes)) and len(successes) >= 2
    np.random.seed(statistics.SEED)  # rliable 1.2 resamples with numpy's global generator
    points, intervals = library.get_interval_estimates(
        {"x": np.asarray(successes).reshape(-1, 1)},
        lambda scores: np.array([metrics.aggregate_iqm(scores)]),
        reps=REPETITIONS,
    )
    expected = f"{points['x'][0]:.3f} [{intervals['x'][0, 0]:.3f}, {intervals['x'][1, 0]:.3f}]"
    assert cells[2] == expected


@pytest.mark.parametrize(
    "method, peer, expected",
    [((0.9, 0.95, 0.92), (0.1, 0.2, 0.15), 1.0), ((0.1, 0.2, 0.15), (0.9, 0.95, 0.92), 0.0), ((0.5, 0.5), (0.5, 0.5), 0.5)],
)
def test_probability_of_improvement_of_clear_cases(method, peer, expected):
    point, low, high = statistics.probability_of_improvement(runs(*method), runs(*peer), "success", repetitions=500)
    assert point == pytest.approx(expected) and low <= point <= high


def test_attention_is_a_cost_fewer_is_better():
    frugal, watchful = runs(0.9, 0.9, attention=2000), runs(0.9, 0.9, attention=20000)
    assert statistics.probability_of_improvement(frugal, watchful, "attention_steps", False, repetitions=200)[0] == 1.0
    assert statistics.probability_of_improvement(frugal, watchful, "attention_steps", True, repetitions=200)[0] == 0.0


def test_fewer_than_two_runs_give_no_estimate():
    assert statistics.probability_of_improvement(runs(0.9), runs(0.1, 0.2), "success") is None
    assert statistics.interval_estimates({"one seed": runs(0.9)}, "success") == {}


def test_iqm_drops_the_outer_quarters():
    estimate = statistics.interval_estimates({"m": runs(0.0, 0.5, 0.5, 1.0)}, "success", repetitions=200)["m"]
    assert estimate["iqm"] == pytest.approx(0.5) and estimate["mean"] == pytest.approx(0.5)
    skewed = statistics.interval_estimates({"m": runs(0.0, 0.9, 0.9, 0.9)}, "success", repetitions=200)["m"]
    assert skewed["iqm"] == pytest.approx(0.9) and skewed["mean"] == pytest.approx(0.675)


def test_estimates_do_not_depend_on_numpys_global_state():
    rows = {"m": runs(0.90, 0.81, 0.97, 0.88, 1.00, 0.96, 0.92, 0.92, 0.91, 0.96)}
    first = statistics.interval_estimates(rows, "success", repetitions=500)
    np.random.seed(12345)
    before = np.random.get_state()[1].copy()
    second = statistics.interval_estimates(rows, "success", repetitions=500)
    assert first == second
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # and the caller's generator is left as it was


def test_an_unknown_figure_is_an_error():
    with pytest.raises(ValueError, match="unknown figure 'speed'"):
        statistics.figure({}, "speed")


def test_the_report_has_the_claims_and_the_profile(written):
    text = (written / "results.md").read_text()
    assert "## Interval estimates (rliable)" in text and "| RECAP+both vs HG-DAgger | success" in text
    assert f"({REPETITIONS:,} resamples, seed {statistics.SEED}" in text  # the resamples it was given, not the default
    assert re.search(r"images/study_performance_profile\.png", text)
    assert (written / "images" / "study_performance_profile.png").stat().st_size > 0


def test_the_report_names_the_folder_of_its_records(written):
    header = (written / "results.md").read_text().split("## Main table")[0]
    named = re.search(r"The records are in `([^`]+)/`", header).group(1)
    assert f"--report-only -f {named} --docs" in header
    # the fixture's folder, which holds these four rows only, not the committed study's
    rows = {path.name for path in (pathlib.Path(named) / "main").iterdir()}
    assert rows == {"RECAP_both", "HG-DAgger", "RECAP", "RECAP_AIR"}
