"""rl-zoo runs through train.py (sb3_recap/zoo.py): RECAP variants, SB3 baselines, Optuna, reloading, bad configs."""

import pathlib
import subprocess
import sys

import optuna
import pytest
import yaml

from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.envs.metaworld import horizon
from sb3_recap.zoo import (
    CHECKED_ALGORITHMS,
    check_recap_config,
    config_section,
    prepare_zoo_arguments,
    sample_hg_dagger_params,
    sample_recap_params,
)

ROOT = pathlib.Path(__file__).resolve().parent.parent
FAST_RECAP = (
    "n_steps:300 n_demo_episodes:2 pretrain_gradient_steps:10 critic_gradient_steps:10 policy_gradient_steps:10 "
    "policy_epochs:None final_policy_epochs:None"
)


def run_train(tmp_path, *arguments, check=True):
    command = [sys.executable, str(ROOT / "train.py"), "--env", "RecapReach-v0", "-f", str(tmp_path / "logs"), *arguments]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=3600, env=None)
    if check:
        assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


@pytest.mark.slow
@pytest.mark.parametrize("config", ["recap.yml", "recap_original.yml", "recap_fpd.yml", "recap_air.yml", "recap_flow.yml"])
def test_recap_variants_train_and_reload(tmp_path, config):
    run_train(
        tmp_path,
        "--algo",
        "recap",
        "-conf",
        str(ROOT / "zoo_configs" / config),
        "-n",
        "700",
        "--seed",
        "1",
        "-params",
        *FAST_RECAP.split(),
    )
    folder = tmp_path / "logs" / "recap" / "RecapReach-v0_1"
    model = RECAP.load(folder / "RecapReach-v0.zip")
    variant = yaml.safe_load((ROOT / "zoo_configs" / config).read_text())["RecapReach-v0"]
    assert model.labeling == variant["labeling"] and model.intervention == variant["intervention"]
    assert type(model.policy) is RECAP.policy_aliases[variant["policy"]]
    assert model.num_timesteps >= 700
    assert model.n_steps == 300 and model.expert_spec == "sb3_recap.envs:ReachExpert"  # -params override the file
    if config == "recap.yml":  # the zoo's enjoy and our evaluation entry point find the run
        enjoy = [sys.executable, str(ROOT / "enjoy.py"), "--algo", "recap", "--env", "RecapReach-v0", "-f", "logs"]
        result = subprocess.run(
            [*enjoy, "--no-render", "-n", "30"], cwd=tmp_path, capture_output=True, text=True, timeout=3600
        )
        assert result.returncode == 0 and "RecapReach-v0_1" in result.stdout, result.stderr[-2000:]
        evaluate = [sys.executable, str(ROOT / "evaluate.py"), "-f", "logs", "-n", "3"]
        result = subprocess.run(evaluate, cwd=tmp_path, capture_output=True, text=True, timeout=3600)
        assert result.returncode == 0 and "evaluation: success rate" in result.stdout, result.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_sb3_baselines_from_zoo_configs(tmp_path, algo):
    result = run_train(
        tmp_path, "--algo", algo, "-n", "300", "-params", "learning_starts:100" if algo == "sac" else "n_steps:64"
    )
    assert f"zoo_configs/{algo}.yml" in result.stdout
    assert (tmp_path / "logs" / algo / "RecapReach-v0_1" / "RecapReach-v0.zip").exists()
    # success is logged for the baselines too
    monitor = next((tmp_path / "logs" / algo / "RecapReach-v0_1").glob("*.monitor.csv"))
    assert "is_success" in monitor.read_text().splitlines()[1]
    # evaluated with its frozen VecNormalize statistics where it has them (ppo.yml normalises)
    has_statistics = (tmp_path / "logs" / algo / "RecapReach-v0_1" / "RecapReach-v0" / "vecnormalize.pkl").exists()
    assert has_statistics == (algo == "ppo")
    evaluate = [sys.executable, str(ROOT / "evaluate.py"), "-f", "logs", "--algo", algo, "-n", "2"]
    result = subprocess.run(evaluate, cwd=tmp_path, capture_output=True, text=True, timeout=3600)
    assert result.returncode == 0 and "evaluation: success rate" in result.stdout, result.stderr[-2000:]


@pytest.mark.slow
def test_optimize_scores_trials_by_mean_success_over_tuning_seeds(tmp_path):
    algo, n_trials, searched = "recap", 2, "positive_fraction"
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    fast = FAST_RECAP.split()[1:]
    result = run_train(
        tmp_path,
        "--algo",
        algo,
        "--seed",
        "7",
        "-optimize",
        "--n-trials",
        str(n_trials),
        "--n-jobs",
        "1",
        "-n",
        "400",
        "--n-evaluations",
        "1",
        "--eval-episodes",
        "2",
        "--storage",
        storage,
        "--study-name",
        "recap-test",
        "-params",
        *fast,
    )
    study = optuna.load_study(study_name="recap-test", storage=storage)
    assert len(study.trials) == n_trials and searched in study.trials[0].params, result.stdout[-2000:]
    for trial in study.trials:  # each trial: two seeded runs (7, 8), scored by their mean success on 2 episodes
        per_seed = trial.user_attrs["success_per_seed"]
        assert len(per_seed) == 2 and all(score in (0.0, 0.5, 1.0) for score in per_seed)
        assert trial.value == pytest.approx(sum(per_seed) / 2)


@pytest.mark.parametrize("sampler", [sample_recap_params, sample_hg_dagger_params])
def test_samplers_give_keywords_the_algorithms_accept(sampler):
    """The HG-DAgger search shares RECAP's objective (tested above); here both samplers' values build a model."""
    from sb3_recap.hg_dagger import HGDAgger

    algorithm = RECAP if sampler is sample_recap_params else HGDAgger
    trial = optuna.trial.FixedTrial(
        {
            "learning_rate": 3e-4,
            "policy_epochs": 20,
            "policy_reset": True,
            "pretrain_gradient_steps": 500,
            "policy_ema_decay": 0.995,
            "advantage_n_steps": None,
            "positive_fraction": 0.4,
            "correction_labels": "advantage",
            "indicator_dropout": 0.2,
            "batch_size": 128,
            "n_steps": 1000,
        }
    )
    params = sampler(trial, 7, 1, {})
    assert {"learning_rate", "policy_epochs", "policy_reset", "pretrain_gradient_steps", "policy_ema_decay"} <= set(params)
    check_recap_config(params, algorithm=algorithm)
    model = algorithm("MlpPolicy", "RecapReach-v0", expert="sb3_recap.envs:ReachExpert", **group_arguments(algorithm, params))
    assert all(getattr(model, key) == value for key, value in params.items())


@pytest.mark.slow  # a zoo run end to end
def test_hg_dagger_trains_from_its_config_and_reloads(tmp_path):
    from sb3_recap.hg_dagger import HGDAgger

    result = run_train(
        tmp_path, "--algo", "hg_dagger", "-n", "600", "--seed", "1", "-params", "n_steps:300", "n_demo_episodes:2"
    )
    assert "zoo_configs/hg_dagger.yml" in result.stdout
    model = HGDAgger.load(tmp_path / "logs" / "hg_dagger" / "RecapReach-v0_1" / "RecapReach-v0.zip")
    assert model.intervention == "passive" and model.expert_spec == "sb3_recap.envs:ReachExpert"
    assert model.num_timesteps >= 600 and model.n_steps == 300


@pytest.mark.parametrize(
    "params, message",
    [
        (["no_such_key:1"], "unknown RECAP hyperparameter 'no_such_key'; allowed:"),
        (["positive_fraction:'a lot'"], "'positive_fraction' must be a float"),
        (["labeling:3"], "'labeling' must be a str"),
        (["labeling:'trajectory'"], "unknown HGDAgger hyperparameter 'labeling'"),
        (["failure_cost:True"], "'failure_cost' must be"),
    ],
)
def test_bad_configs_fail_in_one_line_before_training(tmp_path, params, message):
    algo = "hg_dagger" if "HGDAgger" in message else "recap"
    result = run_train(tmp_path, "--algo", algo, "-n", "300", "-params", *params, check=False)
    assert result.returncode != 0
    last_line = result.stderr.strip().splitlines()[-1]
    assert message in last_line and last_line.startswith("train.py: error:")
    assert not (tmp_path / "logs").exists()  # nothing was built


def test_unknown_env_and_missing_section():
    with pytest.raises(SystemExit, match="not registered"):
        prepare_zoo_arguments(["--algo", "recap", "--env", "NoSuchEnv-v9"], ROOT / "zoo_configs")
    with pytest.raises(SystemExit, match="no section for 'Pendulum-v1'"):
        prepare_zoo_arguments(["--algo", "recap", "--env", "Pendulum-v1"], ROOT / "zoo_configs")


def test_check_recap_config_accepts_the_shipped_configs():
    from sb3_recap.hg_dagger import HGDAgger

    configs = sorted((ROOT / "zoo_configs").glob("recap*.yml"))
    assert len(configs) >= 5  # the glob found the variants
    for config in configs:
        check_recap_config(yaml.safe_load(config.read_text())["RecapReach-v0"], source=config.name)
    hg_dagger = yaml.safe_load((ROOT / "zoo_configs" / "hg_dagger.yml").read_text())["RecapReach-v0"]
    check_recap_config(hg_dagger, source="hg_dagger.yml", algorithm=HGDAgger)
    with pytest.raises(ValueError, match="unknown HGDAgger hyperparameter 'positive_fraction'"):
        check_recap_config({**hg_dagger, "positive_fraction": 0.3}, algorithm=HGDAgger)


@pytest.mark.parametrize("vec_env, compiled_graph", [("ray", False), ("ray-compiled", True)])
def test_vec_env_ray_gives_rl_zoo3_the_ray_manager_and_its_parser_a_choice_it_knows(vec_env, compiled_graph):
    import rl_zoo3.train

    from sb3_recap.zoo import RayExperimentManager, RecapExperimentManager, register

    pytest.importorskip("ray", reason="needs the [fleet] extra")
    try:
        arguments = prepare_zoo_arguments(
            ["--algo", "recap", "--env", "RecapReach-v0", "--vec-env", vec_env], ROOT / "zoo_configs"
        )
        assert arguments[arguments.index("--vec-env") + 1] == "dummy"
        assert issubclass(rl_zoo3.train.ExperimentManager, RayExperimentManager)
        assert rl_zoo3.train.ExperimentManager.compiled_graph is compiled_graph
        prepare_zoo_arguments(["--algo", "recap", "--env", "RecapReach-v0"], ROOT / "zoo_configs")
        assert rl_zoo3.train.ExperimentManager is RecapExperimentManager
    finally:
        register()


def test_vec_env_ray_without_ray_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(SystemExit, match=r"--vec-env ray: RayVecEnv needs Ray: pip install 'sb3-recap\[fleet\]'"):
        prepare_zoo_arguments(["--algo", "recap", "--env", "RecapReach-v0", "--vec-env", "ray"], ROOT / "zoo_configs")


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray at a time (make test-slow runs in several workers)
@pytest.mark.parametrize("vec_env", ["ray", "ray-compiled"])
def test_recap_trains_from_the_zoo_on_ray_and_reloads(vec_env, tmp_path):
    pytest.importorskip("ray", reason="needs the [fleet] extra")
    run_train(
        tmp_path,
        "--algo",
        "recap",
        "-n",
        "1200",
        "--seed",
        "1",
        "--vec-env",
        vec_env,
        "-params",
        *FAST_RECAP.split(),
        "n_envs:4",
    )
    run = tmp_path / "logs" / "recap" / "RecapReach-v0_1"
    model = RECAP.load(run / "RecapReach-v0.zip")
    assert model.num_timesteps >= 1200 and model.n_envs == 4
    assert len(list(run.glob("*.monitor.csv"))) == 4  # the remote robots' Monitors wrote here (one machine)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["recap", "hg_dagger"])
def test_a_metaworld_task_trains_from_the_template_section(tmp_path, algo):
    pytest.importorskip("metaworld")
    fast = FAST_RECAP if algo == "recap" else FAST_RECAP.replace(" critic_gradient_steps:10", "")
    # rl_zoo3 takes the last --env: the Meta-World id replaces run_train's RecapReach-v0
    run_train(tmp_path, "--algo", algo, "--env", "RecapMW-push-v3", "-n", "400", "--seed", "2", "-params", *fast.split())
    folder = tmp_path / "logs" / algo / "RecapMW-push-v3_1"
    model = CHECKED_ALGORITHMS[algo].load(folder / "RecapMW-push-v3.zip")
    assert model.expert_kwargs == {"task": "push-v3"} and model.expert_spec == "sb3_recap.envs:MetaWorldExpert"
    assert model.max_episode_steps == horizon("push-v3") and model.num_timesteps >= 400
    if algo == "recap":  # the trigger Meta-World's tuning seeds chose (zoo_configs/recap.yml)
        assert model.request_on == "risk"


def test_the_metaworld_template_fills_in_the_task():
    sections = yaml.safe_load((ROOT / "zoo_configs" / "recap.yml").read_text())
    section = config_section(sections, "RecapMW-door-open-v3")
    assert section["expert_kwargs"] == {"task": "door-open-v3"}
    assert section["env_wrapper"][0]["sb3_recap.common.wrappers.InterventionWrapper"]["expert_kwargs"] == {
        "task": "door-open-v3"
    }
    assert config_section(sections, "RecapReach-v0") is sections["RecapReach-v0"]
    assert config_section({}, "RecapMW-door-open-v3") is None


@pytest.mark.parametrize("hyperparams", [{"failure_cost": 450}, {"failure_cost": "auto"}, {"progress_threshold": 5.0}])
def test_a_number_is_accepted_where_the_default_is_auto(hyperparams):
    check_recap_config(hyperparams)
