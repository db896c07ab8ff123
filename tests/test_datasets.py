"""sb3_recap.datasets: episodes out as Minari datasets and back in as demonstrations (skipped without Minari)."""

import json
import pathlib

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import TINY_RECAP

import sb3_recap  # noqa: F401
from sb3_recap import RECAP, HGDAgger
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.buffers import (
    EPISODE_FIELDS,
    FINAL_OBSERVATIONS,
    HELP_REASONS,
    SOURCE_DEMONSTRATION,
    STEP_FIELDS,
    EpisodeBuffer,
)
from sb3_recap.envs import ReachExpert

minari = pytest.importorskip("minari")
from sb3_recap import datasets  # noqa: E402

# one worker runs the module: its trained fixtures (module scope) are built once, not once a worker
pytestmark = pytest.mark.xdist_group("datasets")

FIELDS = (*STEP_FIELDS, *EPISODE_FIELDS, FINAL_OBSERVATIONS, HELP_REASONS)  # every field a buffer saves


@pytest.fixture(autouse=True)
def minari_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def assert_same_episodes(one: EpisodeBuffer, other: EpisodeBuffer) -> None:
    assert (one.observation_dim, one.action_dim) == (other.observation_dim, other.action_dim)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(one, name), getattr(other, name), err_msg=name)


RUNS = {
    "recap_requests_fpd": (RECAP, dict(intervention="requests", n_critics=2, labeling="failure_point")),
    "recap_passive": (RECAP, dict(intervention="passive")),
    "hg_dagger": (HGDAgger, dict(intervention="passive")),
}


@pytest.fixture(scope="module", params=sorted(RUNS))
def trained(request):
    algorithm, settings = RUNS[request.param]
    tiny = {key: value for key, value in TINY_RECAP.items() if key != "critic_gradient_steps" or algorithm is RECAP}
    model = algorithm(
        "MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(algorithm, {**tiny, **settings})
    )
    return model.learn(800)


def test_an_exported_buffer_imports_identical(trained):
    dataset = datasets.to_minari(trained, "tests/round-trip-v0")
    buffer = trained.episode_buffer
    assert (dataset.total_episodes, dataset.total_steps) == (buffer.n_episodes, buffer.n_steps)
    assert_same_episodes(
        datasets.episodes_from("tests/round-trip-v0", trained.observation_space, trained.action_space), buffer
    )
    run = json.loads(dataset.storage.metadata["sb3_recap"])
    assert run["algorithm"] == type(trained).__name__ and run["seed"] == 0 and run["human"]["class"].endswith("ReachExpert")
    assert dataset.spec.env_spec.id == "RecapReach-v0"


@pytest.mark.slow
def test_the_steps_carry_the_labels_values_and_failure_points_of_the_run():
    model = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(),
        seed=0,
        labeling="failure_point",
        **group_arguments(RECAP, TINY_RECAP),
    )
    model.learn(800)
    dataset = datasets.to_minari(model, "tests/labels-v0")
    episodes = list(dataset.iterate_episodes())
    labels = np.concatenate([episode.infos["label"][1:] for episode in episodes])
    values = np.concatenate([episode.infos["value"][1:] for episode in episodes])
    np.testing.assert_allclose(values, model.critics.values(model.episode_buffer.observations)[0], rtol=1e-6)
    _, expected, _ = model.compute_labels(values.astype(np.float64), model.value_targets())
    np.testing.assert_array_equal(labels, expected)
    failed = [episode for episode in episodes if not episode.infos["is_success"][-1]]
    assert all(episode.infos["failure_point"].sum() == 1 for episode in failed)
    assert not any(episode.infos["failure_point"].any() for episode in episodes if episode.infos["is_success"][-1])
    actors = np.concatenate([episode.infos["actor"][1:] for episode in episodes])
    np.testing.assert_array_equal(actors == 1, model.episode_buffer.interventions)


def test_behaviour_cloning_from_the_dataset_equals_it_from_the_live_demonstrations():
    settings = {**TINY_RECAP, "seed": 3, "n_iterations": 0}
    live = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), **group_arguments(RECAP, settings)).learn(10_000)
    datasets.to_minari(live.episode_buffer, "tests/demonstrations-v0", env="RecapReach-v0")
    offline = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=None,
        intervention="none",
        demonstrations="tests/demonstrations-v0",
        **group_arguments(RECAP, settings),
    ).learn(10_000)
    assert offline.num_timesteps == 0 and offline.human_steps == 0  # the dataset is not this run's steps
    assert_same_episodes(offline.episode_buffer, live.episode_buffer)
    for one, other in zip(live.policy.parameters(), offline.policy.parameters(), strict=True):
        th.testing.assert_close(one, other, rtol=0, atol=0)


@pytest.mark.slow
@pytest.mark.parametrize("source", ["dataset", "episode_file"])
def test_recap_learns_from_demonstrations_and_its_own_steps_with_no_human(tmp_path, source):
    live = RECAP(
        "MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, {**TINY_RECAP, "n_iterations": 0})
    ).learn(1000)
    if source == "dataset":
        demonstrations = datasets.to_minari(live, "tests/no-human-v0")
    else:
        demonstrations = str(live.save_episode_buffer(tmp_path / "demonstrations"))
    model = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=None,
        intervention="none",
        demonstrations=demonstrations,
        seed=1,
        **group_arguments(RECAP, TINY_RECAP),
    )
    model.learn(400)
    buffer = model.episode_buffer
    imported = live.episode_buffer.n_episodes
    assert (buffer.sources[:imported] == SOURCE_DEMONSTRATION).all() and (buffer.sources[imported:] == 0).all()
    assert buffer.n_steps - live.episode_buffer.n_steps == model.num_timesteps - len(model._in_progress[0]["actions"])
    assert model.human_steps == 0 and not buffer.interventions[live.episode_buffer.n_steps :].any()


@pytest.mark.slow
def test_a_saved_run_exports_from_the_command_line(tmp_path, capsys):
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, TINY_RECAP)).learn(600)
    model.save(tmp_path / "run" / "model")
    model.save_episode_buffer(tmp_path / "run" / "episodes")
    datasets.main(["export", str(tmp_path / "run"), "tests/cli-v0", "--env", "RecapReach-v0"])
    assert f"{model.episode_buffer.n_episodes} episodes" in capsys.readouterr().out
    assert_same_episodes(datasets.episodes_from("tests/cli-v0"), model.episode_buffer)


# -- bad input ---------------------------------------------------------------------------------------------------


def foreign_dataset(dataset_id: str, env_id: str = "Pendulum-v1", with_success: bool = True, success_dtype=bool):
    """A dataset another tool wrote: observations, actions and rewards, and (or not) infos['is_success']."""
    from minari.data_collector import EpisodeBuffer as MinariEpisode

    env = gym.make(env_id)
    rng = np.random.default_rng(0)
    length = 5
    observations = np.stack([env.observation_space.sample() for _ in range(length + 1)])
    success = np.r_[np.zeros(length, dtype=bool), True].astype(success_dtype)
    infos = {"is_success": success} if with_success else {"other": np.zeros(length + 1)}
    episode = MinariEpisode(
        id=0,
        observations=observations,
        actions=np.stack([env.action_space.sample() for _ in range(length)]),
        rewards=rng.normal(size=length),
        terminations=np.r_[np.zeros(length - 1, dtype=bool), True],
        truncations=np.zeros(length, dtype=bool),
        infos=infos,
    )
    return minari.create_dataset_from_buffers(dataset_id, [episode], env=env_id)


def test_a_dataset_of_other_spaces_is_refused_naming_both():
    foreign_dataset("tests/pendulum-v0")
    with pytest.raises(ValueError, match=r"pendulum-v0.*observation space.*the learner's env has"):
        RECAP("MlpPolicy", "RecapReach-v0", expert=None, intervention="none", demonstrations="tests/pendulum-v0").learn(10)


def test_a_dataset_of_another_env_with_the_same_spaces_is_refused():
    gym.register("RecapReachTwin-v0", entry_point="sb3_recap.envs.reach:RecapReachEnv", max_episode_steps=100)
    try:
        model = RECAP(
            "MlpPolicy",
            "RecapReachTwin-v0",
            expert=ReachExpert(),
            seed=0,
            **group_arguments(RECAP, {**TINY_RECAP, "n_iterations": 0}),
        )
        datasets.to_minari(model.learn(1000), "tests/twin-v0")
    finally:
        del gym.registry["RecapReachTwin-v0"]
    with pytest.raises(ValueError, match="recorded on RecapReachTwin-v0, the learner's env is RecapReach-v0"):
        RECAP("MlpPolicy", "RecapReach-v0", expert=None, intervention="none", demonstrations="tests/twin-v0").learn(10)


def test_a_dataset_without_success_information_says_what_recap_needs():
    foreign_dataset("tests/no-success-v0", with_success=False)
    with pytest.raises(ValueError, match=r"no infos\['is_success'\].*steps-to-success"):
        datasets.episodes_from("tests/no-success-v0")


def test_a_dataset_of_foreign_episodes_imports_as_the_humans_demonstrations():
    foreign_dataset("tests/foreign-v0")
    buffer = datasets.episodes_from("tests/foreign-v0")
    assert buffer.interventions.all() and buffer.successes.all() and (buffer.sources == SOURCE_DEMONSTRATION).all()


def test_a_corrupt_dataset_file_is_named(minari_folder):
    foreign_dataset("tests/corrupt-v0")
    data = next((minari_folder / "tests" / "corrupt-v0" / "data").glob("main_data.*"))
    data.write_bytes(b"not a dataset" * 10)
    with pytest.raises(ValueError, match="tests/corrupt-v0.*cannot be read"):
        datasets.episodes_from("tests/corrupt-v0")


def test_episodes_saved_without_their_final_observations_cannot_be_exported():
    model = RECAP(
        "MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, {**TINY_RECAP, "n_iterations": 0})
    ).learn(1000)
    buffer = model.episode_buffer.subset(np.arange(model.episode_buffer.n_episodes))
    buffer._final_observations[0] = np.full(buffer.observation_dim, np.nan, dtype=np.float32)
    buffer._cache.clear()
    with pytest.raises(ValueError, match="1 of .* episodes lack the observation after their last action"):
        datasets.to_minari(buffer, "tests/old-v0", env="RecapReach-v0")


def test_sacfd_puts_the_dataset_into_its_human_buffer():
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_recap import SACfD
    from sb3_recap.common.wrappers import InterventionWrapper

    live = RECAP(
        "MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, {**TINY_RECAP, "n_iterations": 0})
    ).learn(1000)
    datasets.to_minari(live, "tests/sacfd-v0")
    env = make_vec_env("RecapReach-v0", wrapper_class=InterventionWrapper, wrapper_kwargs=dict(expert=ReachExpert()))
    model = SACfD("MlpPolicy", env, n_demo_episodes=0, demonstrations="tests/sacfd-v0", learning_starts=50, seed=0)
    model.learn(60)
    human = model.replay_buffer.demonstrations
    imported = live.episode_buffer.n_steps  # first; the passive human's corrections of the 60 steps follow them
    assert human.size() >= imported and model.num_timesteps == 60
    np.testing.assert_allclose(human.observations[:imported, 0], live.episode_buffer.observations, rtol=1e-6)
    last = live.episode_buffer.episode_lengths[0] - 1
    np.testing.assert_allclose(human.next_observations[last, 0], live.episode_buffer.final_observations[0], rtol=1e-6)


@pytest.mark.slow
def test_the_zoo_takes_demonstrations_from_the_yaml(tmp_path, minari_folder):
    import subprocess
    import sys

    root = pathlib.Path(__file__).resolve().parents[1]

    live = RECAP(
        "MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, {**TINY_RECAP, "n_iterations": 0})
    ).learn(1000)
    datasets.to_minari(live, "tests/zoo-v0")
    config = tmp_path / "from_dataset.yml"
    config.write_text(
        "RecapReach-v0:\n  n_timesteps: 300\n  policy: MlpPolicy\n  intervention: none\n  demonstrations: tests/zoo-v0\n"
        "  n_steps: 300\n  pretrain_gradient_steps: 5\n  policy_gradient_steps: 5\n  policy_epochs: null\n"
        "  critic_gradient_steps: 5\n  final_policy_epochs: null\n"
    )
    command = [sys.executable, str(root / "train.py"), "--algo", "recap", "--env", "RecapReach-v0", "-conf", str(config)]
    command += ["-f", str(tmp_path / "logs"), "--seed", "1", "--save-replay-buffer"]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=3600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    folder = tmp_path / "logs" / "recap" / "RecapReach-v0_1"
    saved = EpisodeBuffer.load(folder / "replay_buffer.npz")
    assert (saved.sources[: live.episode_buffer.n_episodes] == SOURCE_DEMONSTRATION).all()
    np.testing.assert_array_equal(saved.observations[: live.episode_buffer.n_steps], live.episode_buffer.observations)


@pytest.mark.slow
def test_from_the_same_state_the_dataset_run_and_the_live_run_are_the_same_run():
    settings = {**TINY_RECAP, "seed": 5, "n_iterations": 0, "intervention": "none"}
    live = RECAP("MlpPolicy", "RecapReach-v0", expert=ReachExpert(), **group_arguments(RECAP, settings)).learn(10_000)
    datasets.to_minari(live.episode_buffer, "tests/same-run-v0", env="RecapReach-v0")
    offline = RECAP(
        "MlpPolicy", "RecapReach-v0", expert=None, demonstrations="tests/same-run-v0", **group_arguments(RECAP, settings)
    ).learn(10_000)
    for model in (live, offline):  # recording the demonstrations live moved the env's stream: start both from one state
        model.n_iterations = None
        model.set_random_seed(7)  # the env and the process-wide torch and numpy streams (both models share them)
        model._last_obs = model.env.reset()
        model.learn(600, reset_num_timesteps=False)
    assert_same_episodes(offline.episode_buffer, live.episode_buffer)
    for one, other in zip(live.policy.parameters(), offline.policy.parameters(), strict=True):
        th.testing.assert_close(one, other, rtol=0, atol=0)


def test_hg_dagger_takes_the_dataset_beside_its_human():
    live = RECAP(
        "MlpPolicy", "RecapReach-v0", expert=ReachExpert(), seed=0, **group_arguments(RECAP, {**TINY_RECAP, "n_iterations": 0})
    ).learn(1000)
    datasets.to_minari(live, "tests/hg-dagger-v0")
    tiny = {key: value for key, value in TINY_RECAP.items() if key != "critic_gradient_steps"}
    model = HGDAgger(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(),
        demonstrations="tests/hg-dagger-v0",
        seed=0,
        **group_arguments(HGDAgger, tiny),
    )
    model.learn(400)
    buffer, imported = model.episode_buffer, live.episode_buffer.n_episodes
    np.testing.assert_array_equal(buffer.observations[: live.episode_buffer.n_steps], live.episode_buffer.observations)
    assert (buffer.sources[imported : imported + TINY_RECAP["n_demo_episodes"]] == SOURCE_DEMONSTRATION).all()  # its own
    assert model.human_steps > 0 and model.num_timesteps >= 400  # the live human's steps count, the dataset's do not


def test_success_flags_that_are_not_bool_are_refused():
    foreign_dataset("tests/float-success-v0", success_dtype=np.float64)
    with pytest.raises(ValueError, match=r"infos\['is_success'\] is float64, expected bool"):
        datasets.episodes_from("tests/float-success-v0")
