"""RayVecEnv: SubprocVecEnv's contract on a local Ray (num_cpus=2), the algorithms on it, and its faults survived."""

import os
import pathlib
import signal
import subprocess
import sys
import time

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from helpers import assert_steps_as
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_recap  # noqa: F401  (registers RecapReach-v0)
from sb3_recap.common.fleet import Fleet
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert
from sb3_recap.hg_dagger import HGDAgger
from sb3_recap.recap import RECAP
from sb3_recap.sacfd import SACfD

ray = pytest.importorskip("ray", reason="RayVecEnv needs the [fleet] extra (make install installs it)")
from sb3_recap.common import ray_vec_env  # noqa: E402
from sb3_recap.common.ray_vec_env import RayVecEnv  # noqa: E402

# the actors unpickle this module's env functions and wrappers: by value, since the workers cannot import tests/
cloudpickle.register_pickle_by_value(sys.modules[__name__])

# one pytest-xdist worker runs them all (make test's --dist loadgroup): one local Ray for the module, and no second
# cluster for ray.init to find
pytestmark = pytest.mark.xdist_group("ray")


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    sigterm = signal.getsignal(signal.SIGTERM)
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", _system_config=ray_vec_env.LOCAL_RAY_SYSTEM_CONFIG)
    yield
    ray.shutdown()
    signal.signal(signal.SIGTERM, sigterm)  # ray.init's sys.exit handler would outlive this module's tests


class FailingStep(gym.Wrapper):
    """Fails once, at its ``at``-th step: raises, ends its process, or hangs; a marker file makes it fail only once."""

    def __init__(self, env: gym.Env, how: str, at: int, marker: str):
        super().__init__(env)
        self.how, self.at, self.marker, self.steps = how, at, marker, 0

    def step(self, action):
        self.steps += 1
        if self.steps == self.at and not os.path.exists(self.marker):
            pathlib.Path(self.marker).touch()
            if self.how == "raise":
                raise RuntimeError("the robot's arm is unplugged")
            if self.how == "exit":
                os._exit(1)
            while True:  # "hang": never answers
                pass
        return self.env.step(action)


def reach(max_episode_steps: int = 100, **wrapper_kwargs):
    def make() -> gym.Env:
        env = Monitor(gym.make("RecapReach-v0", max_episode_steps=max_episode_steps), info_keywords=("is_success",))
        return InterventionWrapper(env, **wrapper_kwargs) if wrapper_kwargs else env

    return make


@pytest.mark.parametrize("compiled_graph", [True, False])
def test_steps_resets_and_seeds_as_dummy_vec_env(compiled_graph):
    # 3 envs in actors of 2: one actor holds two envs, the other one; episodes of 15 steps end and reset inside
    fns = [reach(max_episode_steps=15)] * 3
    ray_env, dummy = RayVecEnv(fns, envs_per_actor=2, compiled_graph=compiled_graph), DummyVecEnv(fns)
    try:
        assert ray_env.num_envs == 3 and len(ray_env.actors) == 2
        assert [graph is not None for graph in ray_env._graphs] == [compiled_graph] * 2
        assert ray_env.observation_space == dummy.observation_space and ray_env.action_space == dummy.action_space
        assert ray_env.action_space.low.flags.writeable  # not Ray's read-only buffers
        ray_env.seed(5)
        dummy.seed(5)
        np.testing.assert_array_equal(ray_env.reset(), dummy.reset())
        assert [info["distance"] for info in ray_env.reset_infos] == [info["distance"] for info in dummy.reset_infos]
        assert assert_steps_as(ray_env, dummy, steps=40) >= 6  # the automatic reset was exercised
    finally:
        ray_env.close()
        ray_env.close()  # twice is harmless, as for SubprocVecEnv


class InPlaceActionLambdaInfo(gym.Wrapper):
    """Scales its action in place (a read-only action would raise) and puts a lambda in its info."""

    def step(self, action):
        action *= 1.0
        observation, reward, terminated, truncated, info = self.env.step(action)
        return observation, reward, terminated, truncated, {**info, "offset": lambda x: x + 1}


def test_read_only_actions_and_an_info_the_c_pickler_cannot_carry():
    # the actions travel pickled and the answers through the C pickler; a lambda falls back to cloudpickle
    venv = RayVecEnv([lambda: InPlaceActionLambdaInfo(reach()())] * 2, envs_per_actor=2)
    try:
        venv.reset()
        actions = np.zeros((2, 7), dtype=np.float32)
        actions.flags.writeable = False
        _, _, _, infos = venv.step(actions)
        assert [info["offset"](1) for info in infos] == [2, 2]
    finally:
        venv.close()


def test_env_method_get_attr_set_attr_and_wrappers_reach_the_envs_asked():
    venv = RayVecEnv([reach(expert=ReachExpert(noise=0.0), trigger="requests")] * 4, envs_per_actor=2)
    try:
        venv.set_attr("marker", "a")
        venv.set_attr("marker", "b", indices=[1, 2])
        assert venv.get_attr("marker") == ["a", "b", "b", "a"]
        assert venv.get_attr("marker", indices=[2, 0]) == ["b", "a"]  # the order asked, across actors
        assert venv.env_is_wrapped(InterventionWrapper) == [True] * 4
        assert venv.env_is_wrapped(gym.wrappers.RecordVideo, indices=[3]) == [False]
        assert venv.has_attr("trigger") and not venv.has_attr("no_such_attribute")
        venv.reset()
        # a request goes to the env named, in whichever actor it lives; only it is paused for the human
        assert venv.env_method("request_help", "test", indices=[3]) == [True]
        _, _, _, infos = venv.step(np.zeros((4, 7), dtype=np.float32))
        assert [bool(info.get("help_requested")) for info in infos] == [False, False, False, True]
        assert [bool(info.get("intervention") or info.get("paused")) for info in infos] == [False, False, False, True]
    finally:
        venv.close()


def test_the_fleet_human_pool_wraps_it_unchanged():
    # one human, three requests in two actors: the queue, the grants and the pauses are those on a DummyVecEnv
    fns = [reach(expert=ReachExpert(noise=0.0), trigger="requests")] * 4
    seen = []
    for venv in (Fleet(RayVecEnv(fns, envs_per_actor=2), n_humans=1), Fleet(DummyVecEnv(fns), n_humans=1)):
        try:
            venv.seed(3)
            venv.reset()
            for robot, priority in ((2, 1.0), (1, 2.0), (3, 0.5)):
                venv.env_method("request_help", "help", priority=priority, indices=[robot])
            modes = []
            for _ in range(12):
                infos = venv.step(np.zeros((4, 7), dtype=np.float32))[3]
                modes.append([(info["waiting_for_human"], info.get("paused"), info.get("intervention")) for info in infos])
            statistics = venv.statistics()
            statistics.pop("success_rate")  # nan: no episode ended
            seen.append((modes, statistics))
        finally:
            venv.close()
    assert seen[0] == seen[1]
    assert seen[0][1]["requests"] == 3 and seen[0][1]["waiting_steps"] > 0  # a queue formed


@pytest.mark.slow
@pytest.mark.parametrize("compiled_graph", [True, False])
@pytest.mark.parametrize("how", ["raise", "exit", "hang"])
def test_a_failed_actor_is_replaced_and_its_episodes_counted_lost(how, compiled_graph, tmp_path, caplog):
    failing = lambda: FailingStep(reach()(), how, at=3, marker=str(tmp_path / "failed"))  # noqa: E731
    timeout = 10.0 if how == "hang" else 60.0
    venv = RayVecEnv([reach()] * 2 + [failing] * 2, envs_per_actor=2, step_timeout=timeout, compiled_graph=compiled_graph)
    try:
        venv.reset()
        actions = np.zeros((4, 7), dtype=np.float32)
        for _ in range(2):
            venv.step(actions)
        with caplog.at_level("WARNING", logger=ray_vec_env.__name__):
            observations, rewards, dones, infos = venv.step(actions)
        assert dones.tolist() == [False, False, True, True]
        assert [bool(info.get("lost_episode")) for info in infos] == [False, False, True, True]
        assert all("terminal_observation" in infos[index] and infos[index]["TimeLimit.truncated"] for index in (2, 3))
        assert venv.statistics() == {"actors": 2, "restarts": 1, "lost_episodes": 2}
        expected = {"raise": "unplugged", "exit": "died", "hang": "did not answer a step within step_timeout=10 s"}[how]
        assert any(expected in record.getMessage() and "envs 2-3" in record.getMessage() for record in caplog.records)
        # the replacement steps on; the healthy actor never noticed
        for _ in range(3):
            _, _, dones, infos = venv.step(actions)
            assert not dones.any() and not any(info.get("lost_episode") for info in infos)
        assert np.all(np.isfinite(observations)) and np.all(rewards[2:] == 0)
        assert [graph is not None for graph in venv._graphs] == [compiled_graph] * 2  # the replacement's own graph
    finally:
        venv.close()


@pytest.mark.parametrize("compiled_graph", [True, False])
def test_close_with_a_step_in_flight_ends_every_actor(compiled_graph):
    # Ctrl-C between step_async and step_wait: close abandons the step, tears the graphs down and ends the actors
    venv = RayVecEnv([reach()] * 4, envs_per_actor=2, compiled_graph=compiled_graph)
    venv.reset()
    venv.step_async(np.zeros((4, 7), dtype=np.float32))
    actors = list(venv.actors)
    venv.close()
    for actor in actors:  # ray.kill is asynchronous: a call may still land before the actor ends
        with pytest.raises(ray.exceptions.RayActorError):
            for _ in range(600):
                ray.get(actor.niceness.remote(), timeout=60)
                time.sleep(0.1)
    with pytest.raises(AssertionError, match="step_wait without step_async"):
        venv.step_wait()


def test_past_max_restarts_the_step_raises(tmp_path):
    failing = lambda: FailingStep(reach()(), "raise", at=1, marker=str(tmp_path / "failed"))  # noqa: E731
    venv = RayVecEnv([failing], max_restarts=0)
    try:
        venv.reset()
        with pytest.raises(RuntimeError, match="max_restarts=0"):
            venv.step(np.zeros((1, 7), dtype=np.float32))
    finally:
        venv.close()


class KillAnActor(BaseCallback):
    """Kills actor 0 at the ``at``-th robot step; tallies the episodes that ended and those that were lost."""

    def __init__(self, at: int):
        super().__init__()
        self.at, self.robot_steps, self.finished, self.lost = at, 0, [], 0

    def _on_step(self) -> bool:
        if not self.locals.get("demonstration", False):
            self.robot_steps += 1
            if self.robot_steps == self.at:
                ray.kill(self.training_env.unwrapped.actors[0], no_restart=True)
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if done and info.get("lost_episode"):
                self.lost += 1
            elif done:
                self.finished.append(info["episode"]["l"])
        return True


@pytest.mark.slow
@pytest.mark.parametrize("compiled_graph", [True, False])
def test_recap_survives_a_killed_actor_keeps_every_finished_episode_once_and_saves(compiled_graph, tmp_path):
    expert = ReachExpert(noise=1.0)
    venv = make_vec_env(
        "RecapReach-v0",
        n_envs=4,
        seed=0,
        vec_env_cls=RayVecEnv,
        vec_env_kwargs=dict(envs_per_actor=2, compiled_graph=compiled_graph),
        wrapper_class=InterventionWrapper,
        wrapper_kwargs=dict(expert=expert, trigger="requests"),
        monitor_kwargs=dict(info_keywords=("is_success",)),
    )
    model = RECAP(
        "MlpPolicy",
        venv,
        expert=expert,
        intervention="requests",
        labeling="failure_point",
        n_steps=400,
        n_demo_episodes=4,
        policy_epochs=2,
        pretrain_gradient_steps=20,
        seed=0,
        critic_kwargs=dict(critic_gradient_steps=20),
    )
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    callback = KillAnActor(at=50)
    try:
        model.learn(1600, callback=callback)
        buffer = model.episode_buffer
        assert model.num_timesteps >= 1600 and model.iteration >= 3  # the run went on past the fault
        assert callback.lost == 2 and venv.unwrapped.lost_episodes == 2
        # every episode that ended is stored, exactly once, and no lost one is
        assert sorted(buffer.episode_lengths.tolist()) == sorted(callback.finished)
        starts = buffer.observations[buffer.episode_starts]
        assert len(np.unique(starts, axis=0)) == buffer.n_episodes
        logged = np.genfromtxt(tmp_path / "log" / "progress.csv", delimiter=",", names=True, deletechars="")
        assert logged["fleet/lost_episodes"][-1] == 2 and logged["fleet/actor_restarts"][-1] == 1
        model.save(tmp_path / "model")
        buffer_path = model.save_episode_buffer(tmp_path / "episodes")
        loaded = RECAP.load(tmp_path / "model", env=venv)
        loaded.load_episode_buffer(buffer_path)
        assert loaded.episode_buffer.n_episodes == buffer.n_episodes
        observations = venv.reset()
        np.testing.assert_array_equal(
            loaded.predict(observations, deterministic=True)[0], model.predict(observations, deterministic=True)[0]
        )
    finally:
        venv.close()


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["PPO", "SAC", "SACfD", "HG-DAgger"])
def test_the_other_algorithms_run_on_it_unchanged(algorithm):
    expert = ReachExpert(noise=0.0)
    human = algorithm in ("SACfD", "HG-DAgger")
    wrapper = dict(wrapper_class=InterventionWrapper, wrapper_kwargs=dict(expert=expert, trigger="passive")) if human else {}
    venv = make_vec_env(
        "RecapReach-v0",
        n_envs=2,
        seed=0,
        vec_env_cls=RayVecEnv,
        vec_env_kwargs=dict(envs_per_actor=1),
        monitor_kwargs=dict(info_keywords=("is_success",)),
        **wrapper,
    )
    try:
        model = {
            "PPO": lambda: PPO("MlpPolicy", venv, n_steps=64, batch_size=32, n_epochs=1, seed=0),
            "SAC": lambda: SAC("MlpPolicy", venv, learning_starts=50, batch_size=32, seed=0),
            "SACfD": lambda: SACfD("MlpPolicy", venv, n_demo_episodes=2, learning_starts=0, batch_size=32, seed=0),
            "HG-DAgger": lambda: HGDAgger(
                "MlpPolicy",
                venv,
                expert=expert,
                n_steps=200,
                n_demo_episodes=2,
                seed=0,
                policy_epochs=1,
                pretrain_gradient_steps=10,
            ),
        }[algorithm]()
        model.learn(400)
        assert model.num_timesteps >= 400
        assert model.ep_info_buffer  # the remote Monitors' episodes reached the algorithm
    finally:
        venv.close()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(envs_per_actor=0), "envs_per_actor"),
        (dict(step_timeout=0), "step_timeout"),
        (dict(start_timeout=float("inf")), "start_timeout"),
        (dict(max_restarts=-1), "max_restarts"),
        (dict(compiled_graph="yes"), "compiled_graph must be a bool"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RayVecEnv([reach()], **kwargs)


def test_without_ray_the_error_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ImportError, match=r"pip install 'sb3-recap\[fleet\]'"):
        RayVecEnv([reach()])


@pytest.mark.slow
@pytest.mark.parametrize("who_starts_ray", ["RayVecEnv", "ray.init"])
def test_compiled_graphs_get_actors_at_the_learners_niceness_or_a_warning(who_starts_ray):
    # RayVecEnv starts a local Ray with its workers at niceness 0; Ray's own default (15) starves them, and says so
    script = (
        "import warnings, numpy as np, ray, sb3_recap\n"
        "from sb3_recap.common.ray_vec_env import RayVecEnv\n"
        f"if {who_starts_ray == 'ray.init'}: ray.init(num_cpus=1, include_dashboard=False)\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    venv = RayVecEnv([lambda: __import__('gymnasium').make('RecapReach-v0')], compiled_graph=True)\n"
        "venv.reset(); venv.step(np.zeros((1, 7), dtype=np.float32))\n"
        "print('niceness', ray.get(venv.actors[0].niceness.remote()))\n"
        "print('warned', [str(warning.message) for warning in caught if 'niceness' in str(warning.message)])\n"
        "venv.close()\n"
    )
    environment = {key: value for key, value in os.environ.items() if key not in ("RAY_ADDRESS", "RAY_worker_niceness")}
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=environment, timeout=3600)
    assert result.returncode == 0, result.stderr[-3000:]
    if who_starts_ray == "RayVecEnv":
        assert "niceness 0" in result.stdout and "warned []" in result.stdout
    else:
        assert "niceness 15" in result.stdout and "RAY_worker_niceness=0" in result.stdout


@pytest.mark.parametrize("how", ["address", "RAY_ADDRESS"])
def test_it_joins_an_existing_cluster(how):
    # another driver process joins this test's local Ray, by the address argument or by the environment variable
    address = ray.get_runtime_context().gcs_address
    script = (
        "import numpy as np, ray, sb3_recap\n"
        "from sb3_recap.common.ray_vec_env import RayVecEnv\n"
        "from stable_baselines3.common.env_util import make_vec_env\n"
        f"kwargs = {{'address': {address!r}}} if {how == 'address'} else {{}}\n"
        "venv = make_vec_env('RecapReach-v0', n_envs=2, vec_env_cls=RayVecEnv, vec_env_kwargs=kwargs)\n"
        "venv.reset(); venv.step(np.zeros((2, 7), dtype=np.float32))\n"
        "print('joined', ray.get_runtime_context().gcs_address)\n"
        "venv.close()\n"
    )
    environment = {key: value for key, value in os.environ.items() if key != "RAY_ADDRESS"}
    if how == "RAY_ADDRESS":
        environment["RAY_ADDRESS"] = address
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=environment, timeout=3600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"joined {address}" in result.stdout
