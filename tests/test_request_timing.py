"""study/diagnoses/request_timeline.py's counterfactual timing and study/diagnoses/request_timing_table.py's table."""

import json

import numpy as np
import pytest

from study.diagnoses.request_timeline import anticipation_auroc, first_and_lead, steps_without_new_best
from study.diagnoses.request_timing_table import group_line, rows_of


def episode(scores, passive_step=None):
    passive = np.zeros(len(scores), dtype=bool)
    if passive_step is not None:
        passive[passive_step] = True
    return {"novelty": np.asarray(scores, dtype=float), "passive": passive}


def test_first_and_lead_counts_every_episode_and_leads_from_the_humans_acting_step():
    episodes = [
        episode([0, 0, 1, 0, 0, 0, 0], passive_step=5),  # asks at 2; the human would act from 6: first, lead +4
        episode([0, 0, 0, 0, 0, 0, 1], passive_step=1),  # asks at 6, human from 2: lead -4
        episode([0, 1, 0], passive_step=None),  # a false alarm: no human
        episode([0, 0, 0], passive_step=0),  # the human only
        episode([0, 0, 0]),  # neither
    ]
    timing = first_and_lead(episodes, "novelty", 0.5)
    assert timing == {
        "episodes": 5,
        "with_request": 3 / 5,
        "human_episodes": 3,
        "both": 2,
        "request_first": 0.5,
        "median_lead": 0.0,  # the median of +4 and -4
        "first_of_human_episodes": 1 / 3,
        "asked_without_human": 1 / 2,
    }
    # asking on the human's own acting step is not first (lead 0), as the online callback counts it
    assert first_and_lead([episode([0, 0, 1], passive_step=1)], "novelty", 0.5)["request_first"] == 0.0
    nothing = first_and_lead([episode([0, 0])], "novelty", 0.5)
    assert np.isnan(nothing["request_first"]) and np.isnan(nothing["first_of_human_episodes"])


def row(run, first, lead, online_first, online_lead, request_on="progress"):
    timing = {"episodes": 100, "with_request": 0.2, "human_episodes": 5, "both": 4}
    timing |= {"request_first": first, "median_lead": lead, "first_of_human_episodes": first, "asked_without_human": 0.1}
    return {
        "run": run,
        "request_on": request_on,
        "timing": {request_on: timing},
        "online": {"request_first": online_first, "median_lead": online_lead},
    }


def test_the_table_pairs_each_run_with_its_online_figure(tmp_path):
    rows = [row("a", 1.0, 10.0, 0.2, -4.0), row("b", 0.8, 6.0, 0.4, 0.0)]
    line = group_line("progress_0.04", rows)
    cells = [cell.strip() for cell in line.strip("|").split("|")]
    assert cells[:4] == ["progress_0.04", "progress", "2", "0.20"]
    assert cells[8:11] == ["0.90", "0.30", "+0.60 [+0.40, +0.80] (2 runs)"]  # the runs differ by +0.8 and +0.4
    assert cells[11:13] == ["+8.0", "-2.0"]
    path = tmp_path / "rows.jsonl"
    path.write_text("\n".join(json.dumps(r) for r in [*rows, rows[0]]))
    with pytest.raises(SystemExit, match="has a run twice"):
        rows_of(path)
    with pytest.raises(SystemExit, match="must ask on one signal"):
        group_line("mixed", [rows[0], row("c", 1.0, 1.0, 0.0, 0.0, request_on="novelty")])


def test_steps_without_new_best_counts_the_window_steps_that_set_no_new_best():
    # predicted steps-to-success T = -V * 100: 10, 9, 8, then a stall at 8 with an upward jitter, then 7
    values = -np.array([10, 9, 8, 8, 12, 8, 7]) / 100
    lost = steps_without_new_best(values, max_episode_steps=100, window=2)
    np.testing.assert_array_equal(lost[:2], [np.nan, np.nan])
    np.testing.assert_allclose(lost[2:], [0, 1, 2, 2, 1])  # the jitter to 12 loses no more than standing still


def test_anticipation_auroc_scores_before_the_humans_acting_step_only():
    human = episode([0, 0, 0, 5, 9], passive_step=2)  # only the scores up to step 2 count: 0
    other = episode([0, 1, 0, 0, 0])  # its whole episode counts: 1
    assert anticipation_auroc([human, other], "novelty") == 0.0  # the other episode scores higher
    early = episode([0, 2, 0, 0, 0], passive_step=2)
    assert anticipation_auroc([early, other], "novelty") == 1.0
    assert np.isnan(anticipation_auroc([other], "novelty"))  # one class only
    # a signal with no score yet (NaN before a full window) counts as never asking
    assert anticipation_auroc([episode([np.nan, np.nan, 1.0], passive_step=0), other], "novelty") == 0.0
