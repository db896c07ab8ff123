"""Interrupted runs lose nothing, checkpoints keep the episodes, saves are atomic, and runs are deterministic."""

import contextlib
import json
import multiprocessing
import os
import pathlib
import signal
import stat
import subprocess
import sys
import time
import zipfile
from importlib.util import find_spec
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import sb3_recap  # noqa: F401
from sb3_recap import RECAP
from sb3_recap.common.argument_groups import group_arguments
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.collection import dead_worker_error
from sb3_recap.common.utils import sigterm_as_keyboard_interrupt
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert
from sb3_recap.zoo import RecapExperimentManager

ROOT = pathlib.Path(__file__).resolve().parent.parent
SMALL = {
    "n_steps": 200,
    "n_demo_episodes": 2,
    "pretrain_gradient_steps": 5,
    "policy_gradient_steps": 5,
    "policy_epochs": None,
    "final_policy_epochs": None,  # RECAP's 80-epoch last fit would be most of a tiny run's time
    "critic_gradient_steps": 5,
    "batch_size": 32,
}


NEEDS_RAY = pytest.mark.skipif(find_spec("ray") is None, reason="needs the [fleet] extra")


def small_model(seed: int = 0, env=None, **kwargs) -> RECAP:
    env = env or "RecapReach-v0"
    return RECAP(
        "MlpPolicy", env, expert=ReachExpert(noise=1.0, seed=seed), seed=seed, **group_arguments(RECAP, {**SMALL, **kwargs})
    )


def first_observations(buffer: EpisodeBuffer) -> np.ndarray:
    return buffer.observations[buffer.episode_starts]


def monitor_episodes(folder: pathlib.Path) -> int:
    files = list(folder.rglob("*.monitor.csv"))
    return sum(max(len(path.read_text().splitlines()) - 2, 0) for path in files)


@pytest.mark.slow
@pytest.mark.parametrize(
    "stop_signal, vec_env",
    [
        (signal.SIGTERM, "dummy"),
        (signal.SIGINT, "dummy"),
        # the robots in Ray actors (the run starts its own local Ray): the actors end, the files are the same
        pytest.param(signal.SIGTERM, "ray", marks=[NEEDS_RAY, pytest.mark.xdist_group("ray")]),
        pytest.param(signal.SIGINT, "ray", marks=[NEEDS_RAY, pytest.mark.xdist_group("ray")]),
    ],
)
def test_a_killed_zoo_run_leaves_model_and_every_finished_episode(tmp_path, stop_signal, vec_env):
    """Stop a zoo run mid-iteration; the model and episodes on disk load, and learning continues from them."""
    params = [f"{key}:{value}" for key, value in {**SMALL, "policy_gradient_steps": 200, "critic_gradient_steps": 200}.items()]
    command = [sys.executable, str(ROOT / "train.py"), "--algo", "recap", "--env", "RecapReach-v0", "-n", "1000000"]
    command += ["-f", str(tmp_path), "--seed", "0", "--eval-freq", "-1", "--save-replay-buffer", "--vec-env", vec_env]
    command += ["-params", *params]
    # a shell that starts jobs in the background hands them SIGINT ignored, and Python then keeps it ignored:
    # give the run the default disposition, as a terminal's Ctrl-C or a job scheduler would find it
    process = subprocess.Popen(
        command,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 600  # only a bound on waiting: a slow start (a busy machine, Ray's) just waits longer
    while monitor_episodes(tmp_path) < 12 and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.2)
    assert process.poll() is None, process.stdout.read().decode()[-2000:]
    process.send_signal(stop_signal)
    output, _ = process.communicate(timeout=120)
    run = tmp_path / "recap" / "RecapReach-v0_1"
    assert (run / "RecapReach-v0.zip").exists(), output.decode()[-2000:]
    buffer = EpisodeBuffer.load(run / "replay_buffer.npz")
    finished = monitor_episodes(tmp_path)
    # the monitor counts an episode as it ends; the buffer stores it a moment later, so at most one may be missing
    assert finished - 1 <= buffer.n_episodes <= finished
    assert len(np.unique(first_observations(buffer), axis=0)) == buffer.n_episodes  # each episode once

    env = make_vec_env(
        "RecapReach-v0",
        1,
        seed=1,
        wrapper_class=InterventionWrapper,
        wrapper_kwargs={"expert": ReachExpert(noise=1.0), "trigger": "requests"},  # zoo_configs/recap.yml's human
    )
    model = RECAP.load(run / "RecapReach-v0.zip", env=env)
    model.load_replay_buffer(run / "replay_buffer.pkl")  # the name the zoo uses; the file is the .npz
    before = model.num_timesteps
    model.learn(300, reset_num_timesteps=False)
    assert model.num_timesteps > before
    np.testing.assert_array_equal(first_observations(model.episode_buffer)[: buffer.n_episodes], first_observations(buffer))
    assert model.episode_buffer.n_episodes > buffer.n_episodes


def test_keyboard_interrupt_in_learn_keeps_finished_episodes(monkeypatch):
    model = small_model()
    original = model.train
    calls = []

    def interrupted_train(*args, **kwargs):
        calls.append(model.episode_buffer.n_episodes)
        if len(calls) == 2:  # the first call is the pre-training on the demonstrations
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(model, "train", interrupted_train)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        model.learn(5000)
    assert model.episode_buffer.n_episodes == calls[-1] > 0
    assert signal.getsignal(signal.SIGTERM) == before  # learn puts the handler it found back


def test_sigterm_during_learn_raises_keyboard_interrupt():
    model = small_model()

    class SendSigterm(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= 250:
                os.kill(os.getpid(), signal.SIGTERM)
            return True

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        model.learn(5000, callback=SendSigterm())
    assert model.episode_buffer.n_episodes > 0
    assert signal.getsignal(signal.SIGTERM) == before


def ray_style_sigterm_handler(signal_number, _frame):
    raise SystemExit(signal_number)  # what ray.init installs: sys.exit, which skips the zoo's save on Ctrl-C


ray_style_sigterm_handler.__module__ = "ray._private.worker"


def callers_own_sigterm_handler(signal_number, _frame):
    pass


@pytest.mark.parametrize("handler, taken_over", [(ray_style_sigterm_handler, True), (callers_own_sigterm_handler, False)])
def test_sigterm_over_rays_handler_still_interrupts_and_the_handler_comes_back(handler, taken_over):
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        with sigterm_as_keyboard_interrupt():
            if taken_over:
                with pytest.raises(KeyboardInterrupt):
                    os.kill(os.getpid(), signal.SIGTERM)
            else:
                assert signal.getsignal(signal.SIGTERM) is handler  # the caller's own: left alone
        assert signal.getsignal(signal.SIGTERM) is handler
    finally:
        signal.signal(signal.SIGTERM, previous)


class KillWorker(BaseCallback):
    """SIGKILLs env ``index``'s SubprocVecEnv worker once ``at`` env steps have passed and an episode is stored."""

    def __init__(self, index, at):
        super().__init__()
        self.index, self.at, self.killed = index, at, False

    def _on_step(self) -> bool:
        if not self.killed and self.num_timesteps >= self.at and self.model.episode_buffer.n_episodes > 0:
            worker = self.training_env.unwrapped.processes[self.index]
            os.kill(worker.pid, signal.SIGKILL)
            worker.join()
            self.killed = True
        return True


def end_workers(env) -> None:
    """Close a SubprocVecEnv with a dead worker: close() itself fails on the broken pipe, so end the others too."""
    with contextlib.suppress(EOFError, BrokenPipeError, ConnectionResetError):
        env.close()
    for worker in env.processes:
        if worker.is_alive():
            worker.terminate()
        worker.join()


def test_a_dead_subprocvecenv_worker_is_named_and_the_episodes_are_kept(tmp_path):
    # "module:id": each worker imports sb3_recap, which registers the env there
    env = make_vec_env("sb3_recap:RecapReach-v0", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    model = RECAP("MlpPolicy", env, expert=None, seed=0, **group_arguments(RECAP, SMALL))
    try:
        with pytest.raises(RuntimeError) as error:
            model.learn(5000, callback=KillWorker(index=1, at=300))
    finally:
        end_workers(env)
    message = str(error.value)
    n_episodes = model.episode_buffer.n_episodes
    assert n_episodes > 0
    assert f"The SubprocVecEnv worker of env 1 (killed by signal {int(signal.SIGKILL)}) has died" in message, message
    assert f"The {n_episodes} finished episodes are kept in model.episode_buffer" in message
    assert "save them with model.save_episode_buffer(path)" in message
    assert isinstance(error.value.__cause__, (EOFError, BrokenPipeError, ConnectionResetError))
    # as the message says
    assert EpisodeBuffer.load(model.save_episode_buffer(tmp_path / "episodes")).n_episodes == n_episodes


def test_a_pipe_error_with_every_worker_alive_says_which_envs_it_could_be():
    context = multiprocessing.get_context("fork")
    workers = [context.Process(target=time.sleep, args=(60,), daemon=True) for _ in range(3)]
    for worker in workers:
        worker.start()
    try:
        error = dead_worker_error(SimpleNamespace(unwrapped=SimpleNamespace(processes=workers)), EOFError(), None)
    finally:
        for worker in workers:
            worker.terminate()
            worker.join()
    assert "none has exited yet: any of envs 0-2" in str(error) and "The 0 finished episodes" in str(error)


def test_a_pipe_error_of_the_env_itself_passes_through():
    """In a DummyVecEnv an EOFError is the env's own: nothing to say about workers."""

    class BrokenEnv(gym.Wrapper):
        def step(self, action):
            raise EOFError("the env's own end of file")

    model = RECAP("MlpPolicy", BrokenEnv(gym.make("RecapReach-v0")), expert=None, seed=0, **group_arguments(RECAP, SMALL))
    with pytest.raises(EOFError, match="the env's own end of file"):
        model.learn(100)


def test_checkpoints_include_the_episode_buffer(tmp_path):
    model = small_model()
    model.learn(700, callback=CheckpointCallback(save_freq=300, save_path=str(tmp_path), save_replay_buffer=True))
    buffers = sorted(tmp_path.glob("rl_model_replay_buffer_*_steps.npz"))
    models = sorted(tmp_path.glob("rl_model_*_steps.zip"))
    assert len(buffers) == len(models) >= 2
    assert not list(tmp_path.glob("*.pkl"))  # nothing pickled
    latest = EpisodeBuffer.load(max(buffers, key=lambda path: int(path.stem.split("_")[-2])))
    assert 0 < latest.n_episodes <= model.episode_buffer.n_episodes
    np.testing.assert_array_equal(first_observations(latest), first_observations(model.episode_buffer)[: latest.n_episodes])
    RECAP.load(models[-1])


@pytest.mark.parametrize("fail_at", ["write", "fsync"])
def test_failed_model_save_keeps_the_good_file(tmp_path, monkeypatch, fail_at):
    model = small_model()
    path = tmp_path / "model.zip"
    model.save(path)
    good = path.read_bytes()
    if fail_at == "write":  # the disk fills after the first tensors are in the new zip
        original, calls = th.save, []

        def failing_save(*args, **kwargs):
            calls.append(1)
            if len(calls) == 2:
                raise OSError("No space left on device")
            return original(*args, **kwargs)

        monkeypatch.setattr(th, "save", failing_save)
    else:
        monkeypatch.setattr(os, "fsync", lambda _fd: (_ for _ in ()).throw(OSError("I/O error")))
    with th.no_grad():
        next(model.policy.parameters()).add_(1.0)  # a different model: the failed save must not replace the good one
    with pytest.raises(OSError):
        model.save(path)
    assert path.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]  # no temporary left behind
    RECAP.load(path)


def test_save_adds_zip_suffix_like_sb3(tmp_path):
    small_model().save(tmp_path / "model")
    assert (tmp_path / "model.zip").exists()


def test_saved_files_get_the_umasks_permissions(tmp_path):
    """As SB3's own save (open()) would give them, not mkstemp's 0o600."""
    model = small_model()
    model.learn(150)
    previous = os.umask(0o022)
    try:
        model.save(tmp_path / "model.zip")
        model.save_episode_buffer(tmp_path / "episodes.npz")
    finally:
        os.umask(previous)
    assert sorted(os.listdir(tmp_path)) == ["episodes.npz", "model.zip"]
    for name in ("model.zip", "episodes.npz"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name


def run_twice(vec_env: bool):
    results = []
    for _ in range(2):
        th.manual_seed(123)  # anything outside RECAP's seeding must not matter either: RECAP seeds itself
        env = (
            make_vec_env(
                "RecapReach-v0",
                2,
                seed=3,
                wrapper_class=InterventionWrapper,
                wrapper_kwargs={"expert": ReachExpert(noise=1.0, seed=3)},
            )
            if vec_env
            else None
        )
        model = small_model(seed=3, env=env)
        model.learn(900)
        values, _, _ = model.values(model.episode_buffer.observations)
        _, labels, _ = model.compute_labels(values, model.value_targets())
        parameters = th.cat([p.detach().flatten() for p in [*model.policy.parameters(), *model.critics.parameters()]])
        results.append((model.episode_buffer, labels, parameters.numpy()))
    return results


@pytest.mark.slow  # two runs each; the fast set keeps test_conformance's same-seed check
@pytest.mark.parametrize("vec_env", [False, True])
def test_same_seed_same_buffer_labels_and_parameters(vec_env):
    (buffer_a, labels_a, parameters_a), (buffer_b, labels_b, parameters_b) = run_twice(vec_env)
    for name in ("observations", "actions", "rewards", "interventions", "episode_lengths", "successes"):
        np.testing.assert_array_equal(getattr(buffer_a, name), getattr(buffer_b, name), err_msg=name)
    np.testing.assert_array_equal(labels_a, labels_b)
    np.testing.assert_array_equal(parameters_a, parameters_b)


def test_different_seeds_differ():
    a = small_model(seed=0)
    b = small_model(seed=1)
    a.learn(300)
    b.learn(300)
    assert not np.array_equal(a.episode_buffer.observations[:10], b.episode_buffer.observations[:10])


def write_not_a_zip(path: pathlib.Path, model_path: pathlib.Path) -> None:
    path.write_bytes(b"not a zip at all")


def write_truncated(path: pathlib.Path, model_path: pathlib.Path) -> None:
    data = model_path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def write_other_algorithm(path: pathlib.Path, model_path: pathlib.Path) -> None:
    from stable_baselines3 import PPO

    PPO("MlpPolicy", "RecapReach-v0", n_steps=64).save(path)


def write_without_critics(path: pathlib.Path, model_path: pathlib.Path) -> None:
    import zipfile

    with zipfile.ZipFile(model_path) as source, zipfile.ZipFile(path, "w") as target:
        for name in source.namelist():
            if name != "critics.pth":
                target.writestr(name, source.read(name))


@pytest.mark.parametrize(
    ("writer", "message"),
    [
        (write_not_a_zip, "is not a whole saved model"),
        (write_truncated, "is not a whole saved model"),
        (write_other_algorithm, "is not a RECAP model.*stable_baselines3"),
        (write_without_critics, r"is not a RECAP model: it has no \['critics.pth'\]"),
    ],
)
def test_loading_a_bad_model_file_names_it(tmp_path, writer, message):
    good = tmp_path / "good.zip"
    small_model().save(good)
    bad = tmp_path / "bad.zip"
    writer(bad, good)
    with pytest.raises(ValueError, match=message) as error:
        RECAP.load(bad)
    assert str(bad) in str(error.value)


def test_loading_a_missing_model_says_where_it_looked(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no saved RECAP model at .*missing \(nor .*missing.zip\)"):
        RECAP.load(tmp_path / "missing")


def test_seeded_zoo_style_expert_repeats_its_noise():
    """An expert given by import string (as in a zoo config) is seeded by the model's seed."""
    runs = []
    for _ in range(2):
        model = RECAP(
            "MlpPolicy",
            "RecapReach-v0",
            expert="sb3_recap.envs:ReachExpert",
            expert_kwargs={"noise": 1.0},
            seed=5,
            n_iterations=0,
            **group_arguments(RECAP, SMALL),
        )
        model.learn(10_000)  # the demonstrations only
        runs.append(model.episode_buffer.actions)
    np.testing.assert_array_equal(*runs)


@pytest.mark.slow
def test_zoo_save_freq_checkpoints_include_the_episodes(tmp_path):
    params = [f"{key}:{value}" for key, value in SMALL.items()]
    command = [sys.executable, str(ROOT / "train.py"), "--algo", "recap", "--env", "RecapReach-v0", "-n", "700"]
    command += ["-f", str(tmp_path), "--seed", "0", "--eval-freq", "-1", "--save-freq", "300", "--save-replay-buffer"]
    environment = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run([*command, "-params", *params], cwd=ROOT, check=True, capture_output=True, env=environment)
    run = tmp_path / "recap" / "RecapReach-v0_1"
    checkpoints = sorted(run.glob("rl_model_replay_buffer_*_steps.npz"))
    assert len(checkpoints) == len(list(run.glob("rl_model_*_steps.zip"))) >= 2
    final = EpisodeBuffer.load(run / "replay_buffer.npz")
    for path in checkpoints:
        saved = EpisodeBuffer.load(path)
        np.testing.assert_array_equal(first_observations(saved), first_observations(final)[: saved.n_episodes])


# -- hostile inputs, round three (issue 40): saves a Ctrl-C cannot cut, loads that continue, zips that cannot run code --


def zoo_manager(folder: pathlib.Path, save_replay_buffer: bool = True) -> RecapExperimentManager:
    """The zoo's manager with only what ``save_trained_model`` reads (its constructor parses a whole command line)."""
    manager = object.__new__(RecapExperimentManager)
    manager.save_path, manager.params_path, manager.env_name = str(folder), str(folder), "RecapReach-v0"
    manager.save_replay_buffer, manager.normalize = save_replay_buffer, False
    return manager


def interrupt_during(monkeypatch, module, name: str, call: int = 1) -> None:
    """Send this process a real SIGINT from inside the ``call``-th call of ``module.name``, then let the call go on."""
    original, calls = getattr(module, name), []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == call:
            os.kill(os.getpid(), signal.SIGINT)
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, interrupted)


# the stages of the zoo's save: the model's zip (its tensors, its fsync, its rename), then the episode file
SAVE_STAGES = {
    "model tensors": (th, "save", 1),
    "model fsync": (os, "fsync", 1),
    "model rename": (os, "replace", 1),
    "episode arrays": (np, "savez", 1),
    "episode fsync": (os, "fsync", 2),
    "episode rename": (os, "replace", 2),
}


@pytest.fixture(scope="module")
def run_saved_twice(tmp_path_factory) -> pathlib.Path:
    """A small run saved after 300 steps ("first") and after 200 more ("second"): the Ctrl-C tests load it, not train it."""
    folder = tmp_path_factory.mktemp("run")
    model = small_model()
    for name, steps in (("first", 300), ("second", 200)):
        model.learn(steps, reset_num_timesteps=False)
        model.save(folder / f"{name}.zip")
        model.save_episode_buffer(folder / f"{name}.npz")
    return folder


def loaded_run(folder: pathlib.Path, name: str) -> RECAP:
    model = RECAP.load(folder / f"{name}.zip")
    model.load_episode_buffer(folder / f"{name}.npz")
    return model


@pytest.mark.parametrize("stage", SAVE_STAGES)
@pytest.mark.parametrize("saved_before", [False, True])
@pytest.mark.xdist_group("run_saved_twice")  # one worker: the module fixture is built once, not once a worker
def test_ctrl_c_at_each_stage_of_the_zoos_save_leaves_the_model_and_the_episodes(
    tmp_path, monkeypatch, run_saved_twice, stage, saved_before
):
    model = loaded_run(run_saved_twice, "first")
    if saved_before:  # an earlier save of the run is there: the interrupted save still replaces it, whole
        zoo_manager(tmp_path).save_trained_model(model)
        model = loaded_run(run_saved_twice, "second")
    assert model.num_timesteps == (500 if saved_before else 300)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # as a terminal's Ctrl-C finds it (not a shell's SIG_IGN)
    interrupt_during(monkeypatch, *SAVE_STAGES[stage])
    with pytest.raises(KeyboardInterrupt):
        zoo_manager(tmp_path).save_trained_model(model)
    loaded = RECAP.load(tmp_path / "RecapReach-v0.zip")
    assert loaded.num_timesteps == model.num_timesteps  # the save in progress finished
    episodes = EpisodeBuffer.load(tmp_path / "replay_buffer.npz")
    np.testing.assert_array_equal(episodes.observations, model.episode_buffer.observations)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["RecapReach-v0.zip", "replay_buffer.npz"]


def test_ctrl_c_during_a_library_save_finishes_it_then_interrupts(tmp_path, monkeypatch):
    model = small_model()
    model.learn(300)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    interrupt_during(monkeypatch, th, "save")
    with pytest.raises(KeyboardInterrupt):
        model.save(tmp_path / "model.zip")
    assert RECAP.load(tmp_path / "model.zip").num_timesteps == model.num_timesteps


def saved_run(tmp_path: pathlib.Path, seed: int = 3) -> tuple[pathlib.Path, pathlib.Path, RECAP]:
    model = small_model(seed=seed)
    model.learn(500)
    return model.save(tmp_path / "model.zip") or tmp_path / "model.zip", model.save_episode_buffer(tmp_path / "ep.npz"), model


@pytest.mark.slow
@pytest.mark.parametrize("env_kind", ["gymnasium", "id"])
def test_a_loaded_run_continues_with_a_plain_env_and_its_expert(tmp_path, env_kind):
    model_path, episodes_path, saved = saved_run(tmp_path)

    def resume() -> RECAP:
        env = gym.make("RecapReach-v0") if env_kind == "gymnasium" else "RecapReach-v0"
        loaded = RECAP.load(model_path, env=env, expert=ReachExpert(noise=1.0, seed=3))
        loaded.load_episode_buffer(episodes_path)
        loaded.learn(500, reset_num_timesteps=False)
        return loaded

    first, second = resume(), resume()
    assert first.env.env_is_wrapped(InterventionWrapper) == [True]  # the human is back around the env
    new_starts = first_observations(first.episode_buffer)[saved.episode_buffer.n_episodes :]
    assert not any(np.array_equal(start, first_observations(saved.episode_buffer)[0]) for start in new_starts)  # no replay
    assert first.num_timesteps == saved.num_timesteps + 500 and first.human_steps > saved.human_steps
    np.testing.assert_array_equal(
        first_observations(first.episode_buffer)[: saved.episode_buffer.n_episodes], first_observations(saved.episode_buffer)
    )
    for field in ("observations", "actions", "interventions"):  # a seeded continuation is reproducible
        np.testing.assert_array_equal(getattr(first.episode_buffer, field), getattr(second.episode_buffer, field))


def test_a_model_saved_with_two_envs_loads_with_one(tmp_path):
    env = make_vec_env("RecapReach-v0", 2, wrapper_class=InterventionWrapper, wrapper_kwargs={"expert": ReachExpert()})
    small_model(env=env).save(tmp_path / "model.zip")
    loaded = RECAP.load(tmp_path / "model.zip", env=gym.make("RecapReach-v0"), expert=ReachExpert())
    assert loaded.n_envs == 1 and loaded.env.num_envs == 1


def rewrite_zip_data(path: pathlib.Path, edit) -> None:
    """Replace the JSON ``data`` of a saved model by ``edit(data)`` (what a zip from elsewhere could hold)."""
    with zipfile.ZipFile(path) as archive:
        parts = {name: archive.read(name) for name in archive.namelist()}
    parts["data"] = json.dumps(edit(json.loads(parts["data"]))).encode()
    with zipfile.ZipFile(path, "w") as archive:
        for name, content in parts.items():
            archive.writestr(name, content)


def without(data: dict, key: str) -> dict:
    return {name: value for name, value in data.items() if name != key}


def called_on_load(**_kwargs):
    """A function a zip could name as its expert: it must never be called."""
    raise AssertionError("load() called a function the zip named")


@pytest.mark.parametrize("spec", ["os:system", f"{__name__}:called_on_load", "subprocess:Popen", "builtins:print"])
def test_a_zips_expert_spec_never_calls_what_is_not_an_expert_class(tmp_path, spec):
    model = RECAP("MlpPolicy", "RecapReach-v0", expert="sb3_recap.envs:ReachExpert", **group_arguments(RECAP, SMALL))
    model.save(tmp_path / "model.zip")
    rewrite_zip_data(tmp_path / "model.zip", lambda data: {**data, "expert_spec": spec, "expert_kwargs": None})
    with pytest.raises(ValueError, match=r"must name a class with SB3's predict"):
        RECAP.load(tmp_path / "model.zip")


def test_a_zips_expert_spec_imports_no_module(tmp_path, monkeypatch):
    marker = tmp_path / "imported"
    planted = f"open({str(marker)!r}, 'w').close()\n\nclass Expert:\n    def predict(self, obs, deterministic=True):\n"
    (tmp_path / "planted_expert_module.py").write_text(planted + "        return obs, None\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    model = RECAP("MlpPolicy", "RecapReach-v0", expert="sb3_recap.envs:ReachExpert", **group_arguments(RECAP, SMALL))
    model.save(tmp_path / "model.zip")
    rewrite_zip_data(tmp_path / "model.zip", lambda data: {**data, "expert_spec": "planted_expert_module:Expert"})
    with pytest.raises(ValueError, match=r"imports nothing a file names: import planted_expert_module first"):
        RECAP.load(tmp_path / "model.zip")
    assert not marker.exists()
    RECAP.load(tmp_path / "model.zip", expert=ReachExpert())  # the caller's own expert: no import at all
    assert not marker.exists()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda data: list(data), r"its 'data' is a JSON list, expected an object"),
        (lambda data: without(data, "policy_class"), r"lacks \['policy_class'\]"),
        (lambda data: without(data, "observation_space"), r"lacks \['observation_space'\]"),
    ],
)
def test_a_zip_with_malformed_data_is_named(tmp_path, edit, message):
    model = RECAP("MlpPolicy", "RecapReach-v0", expert=None, **group_arguments(RECAP, SMALL))
    model.save(tmp_path / "model.zip")
    rewrite_zip_data(tmp_path / "model.zip", edit)
    with pytest.raises(ValueError, match=rf"model\.zip .*{message}"):
        RECAP.load(tmp_path / "model.zip")


@pytest.mark.parametrize("key, default", [("guidance", "1.5"), ("positive_fraction", "0.4"), ("labeling", "'trajectory'")])
def test_a_zip_without_an_argument_warns_with_the_default_it_loads(tmp_path, key, default):
    RECAP("MlpPolicy", "RecapReach-v0", expert=None, **group_arguments(RECAP, SMALL)).save(tmp_path / "model.zip")
    rewrite_zip_data(tmp_path / "model.zip", lambda data: without(data, key))
    with pytest.warns(
        UserWarning, match=rf"model\.zip does not hold \['{key}'\]: loading it with today's defaults {key}={default}"
    ):
        RECAP.load(tmp_path / "model.zip")


def test_a_zip_without_a_key_loads_when_the_caller_gives_it(tmp_path):
    RECAP("MlpPolicy", "RecapReach-v0", expert=None, **group_arguments(RECAP, {**SMALL, "guidance": 2.0})).save(
        tmp_path / "model.zip"
    )
    rewrite_zip_data(tmp_path / "model.zip", lambda data: without(data, "guidance"))
    assert RECAP.load(tmp_path / "model.zip", guidance=2.0).guidance == 2.0


@pytest.mark.parametrize("fail_at", ["write", "fsync"])
def test_a_failed_sacfd_save_keeps_the_good_file(tmp_path, monkeypatch, fail_at):
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_recap import SACfD
    from sb3_recap.common.wrappers import InterventionWrapper

    env = make_vec_env("RecapReach-v0", wrapper_class=InterventionWrapper, wrapper_kwargs=dict(expert=ReachExpert()))
    model = SACfD("MlpPolicy", env, n_demo_episodes=0, seed=0)
    path = tmp_path / "sacfd.zip"
    model.save(tmp_path / "sacfd")  # SB3's suffix, as RECAP's save adds it
    good = path.read_bytes()
    if fail_at == "write":
        monkeypatch.setattr(th, "save", lambda *args, **kwargs: (_ for _ in ()).throw(OSError("No space left on device")))
    else:
        monkeypatch.setattr(os, "fsync", lambda _fd: (_ for _ in ()).throw(OSError("I/O error")))
    with pytest.raises(OSError):
        model.save(path)
    assert path.read_bytes() == good and sorted(p.name for p in tmp_path.iterdir()) == ["sacfd.zip"]
    SACfD.load(path, env=env)
