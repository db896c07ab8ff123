"""study/diagnoses/novelty_ensembles.py: fresh ensembles of several kinds fitted without some episodes, scored on them."""

import json

import numpy as np
import pytest
from helpers import robot_episode

from sb3_recap import RECAP
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.recap.critics import ValueEnsemble
from study.diagnoses.novelty_ensembles import VARIANTS, main


def episode(length, success, offset):
    return robot_episode(np.full((length, 24), offset, dtype=np.float32) + np.arange(length)[:, None] / length, success)


@pytest.fixture
def run(tmp_path):
    run = tmp_path / "seed_0"
    run.mkdir()
    RECAP("MlpPolicy", "RecapReach-v0", batch_size=32, seed=0, critic_kwargs=dict(n_critics=2, critic_net_arch=[16])).save(
        run / "model.zip"
    )
    buffer = EpisodeBuffer(observation_dim=24, action_dim=7)
    for index in range(20):
        buffer.add(episode(10 if index % 2 else 30, success=bool(index % 2), offset=index % 2))
    buffer.save(run / "episodes.npz")
    return run


def test_each_chosen_variant_scores_the_held_out_episodes_and_bootstraps_by_episode(run, tmp_path, monkeypatch):
    fitted = []
    fit = ValueEnsemble.fit

    def recording_fit(self, observations, *args, episodes=None, **kwargs):
        fitted.append((self.n_critics, self.bootstrap, len(observations), episodes))
        return fit(self, observations, *args, episodes=episodes, **kwargs)

    monkeypatch.setattr(ValueEnsemble, "fit", recording_fit)
    chosen = ["plain, 2 members", "bootstrap, 10 members"]
    output = tmp_path / "rows.jsonl"
    main([str(run), "--gradient-steps", "20", "--variants", *chosen, "--output", str(output)])
    rows = [json.loads(line) for line in output.read_text().splitlines()]
    assert [row["variant"] for row in rows] == chosen
    for row in rows:
        assert all(0.0 <= row[f"{score} | episode fails from here"] <= 1.0 for score in ("novelty", "risk"))
    assert [(members, bootstrap) for members, bootstrap, _, _ in fitted] == [(2, False), (10, True)]
    # 30% of the 20 rollout episodes held out: the fit sees the other 14, each step with its own episode's id
    buffer = EpisodeBuffer.load(run / "episodes.npz")
    _, _, n_fitted, episodes = fitted[1]
    assert len(np.unique(episodes)) == 14 and n_fitted == len(episodes)
    assert np.array_equal(episodes, np.sort(episodes)) and set(episodes) < set(range(buffer.n_episodes))


def test_unknown_variant_is_refused(run):
    with pytest.raises(SystemExit):
        main([str(run), "--variants", "plain, 7 members"])
    assert "plain, 10 members" in VARIANTS
