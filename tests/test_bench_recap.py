"""benchmarks/bench_recap.py: the collection comparison gets each env's own human."""

import pytest

from benchmarks.bench_recap import human_for
from sb3_recap.envs import ReachExpert


def test_recapreach_gets_its_expert():
    assert isinstance(human_for("RecapReach-v0"), ReachExpert)


def test_a_metaworld_task_gets_its_lapsing_human():
    pytest.importorskip("metaworld")
    human = human_for("RecapMW-push-v3")
    assert human.task == "push-v3" and human.lapse_rate > 0
