"""RecapReach-v0 and ReachExpert (sb3_recap/envs/reach.py)."""

import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_recap  # noqa: F401  (registers RecapReach-v0)
from sb3_recap.envs import ReachExpert, RecapReachEnv
from sb3_recap.envs.reach import OBS_DELTA, OBS_DISTANCE, OBS_EE, OBS_TARGET


def run_episode(env, policy, seed):
    """Roll out one episode; return the list of infos (reset info first) and the final step's flags."""
    obs, info = env.reset(seed=seed)
    infos = [info]
    terminated = truncated = False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        infos.append(info)
    return infos, terminated, truncated


def success_rate(env, policy, n_episodes=100):
    return float(np.mean([run_episode(env, policy, seed)[0][-1]["is_success"] for seed in range(n_episodes)]))


def test_checkers_pass():
    env = gym.make("RecapReach-v0")
    sb3_check_env(env.unwrapped, warn=True)
    gym_check_env(env.unwrapped, skip_render_check=True)


def test_spaces_and_observation_layout():
    env = gym.make("RecapReach-v0")
    assert env.observation_space.shape == (24,)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (7,), np.float32)
    assert env.spec.max_episode_steps == 100
    obs, info = env.reset(seed=3)
    for _ in range(5):
        assert obs.shape == (24,) and np.all(np.isfinite(obs))
        np.testing.assert_allclose(obs[OBS_DELTA], obs[OBS_TARGET] - obs[OBS_EE])
        assert obs[OBS_DISTANCE] == pytest.approx(np.linalg.norm(obs[OBS_DELTA]))
        np.testing.assert_allclose(obs[OBS_EE], env.unwrapped.end_effector)
        obs, _, _, _, info = env.step(env.action_space.sample())
        assert info["distance"] == pytest.approx(obs[OBS_DISTANCE])
        assert set(info) >= {"distance", "is_success", "failure"}


def test_targets_are_reachable_and_not_trivially_close():
    env = RecapReachEnv()
    expert = ReachExpert()
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        assert info["distance"] >= env.min_target_distance
        # reachable: forward kinematics of some joint configuration put it there, so the IK expert gets there
        infos, terminated, _ = run_episode(gym.wrappers.TimeLimit(env, 100), lambda o: expert.predict(o)[0], seed)
        assert infos[-1]["is_success"], f"seed {seed}: expert did not reach {env.target}"


def test_same_seed_same_trajectory_and_different_seeds_differ():
    def trajectory(seed):
        env = gym.make("RecapReach-v0", disturbance_probability=0.2)
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        observations = [obs]
        for _ in range(40):
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            observations.append(obs)
            if terminated or truncated:
                obs, _ = env.reset()
        return np.array(observations)

    np.testing.assert_array_equal(trajectory(7), trajectory(7))
    targets = {tuple(gym.make("RecapReach-v0").reset(seed=seed)[0][OBS_TARGET].round(6)) for seed in range(10)}
    assert len(targets) == 10


def test_expert_succeeds_and_random_policy_does_not():
    env = gym.make("RecapReach-v0")  # default disturbances
    expert = ReachExpert()
    expert_rate = success_rate(env, lambda obs: expert.predict(obs, deterministic=True)[0])
    env.action_space.seed(0)
    random_rate = success_rate(env, lambda obs: env.action_space.sample())
    print(f"success over 100 seeded episodes: expert {expert_rate:.2f}, random {random_rate:.2f}")
    assert expert_rate >= 0.95
    assert random_rate <= 0.10


def test_noisy_expert_degrades_gracefully():
    env = gym.make("RecapReach-v0")
    rates = {}
    for noise in (1.0, 3.0, 6.0):
        expert = ReachExpert(noise=noise, seed=0)
        rates[noise] = success_rate(env, lambda obs, expert=expert: expert.predict(obs)[0], n_episodes=60)
    print(f"noisy expert success by noise: {rates}")
    assert rates[1.0] >= rates[3.0] >= rates[6.0]
    # noise 3 makes useful imperfect demonstrations: it succeeds sometimes and fails sometimes
    assert 0.2 < rates[3.0] < 0.95


def test_disturbances_turn_good_trajectories_bad():
    """A weak policy (a slow expert that loses its way after a push) shows the pattern FPD is for."""
    env = gym.make("RecapReach-v0")
    expert = ReachExpert(gain=0.3, seed=0)
    rng = np.random.default_rng(0)
    failures = falls_then_rises = 0
    for seed in range(150):
        obs, info = env.reset(seed=seed)
        distances, lost, done = [info["distance"]], False, False
        while not done:
            action = rng.uniform(-1, 1, 7).astype(np.float32) if lost else expert.predict(obs)[0]
            obs, _, terminated, truncated, info = env.step(action)
            distances.append(info["distance"])
            lost = lost or info["disturbed"]
            done = terminated or truncated
        if info["is_success"]:
            continue
        failures += 1
        distances = np.array(distances)
        closest = int(np.argmin(distances))
        if distances[0] - distances[closest] > 0.05 and distances[-1] - distances[closest] > 0.05:
            falls_then_rises += 1
    share = falls_then_rises / failures
    print(f"weak policy: {failures} failures in 150 episodes, {falls_then_rises} ({share:.0%}) fall then rise")
    assert failures >= 20
    assert share >= 0.3


@pytest.mark.parametrize("reward_type", ["recap", "dense"])
def test_rewards_and_table_failure(reward_type):
    env = gym.make("RecapReach-v0", reward_type=reward_type, C_fail=50.0, disturbance_probability=0.0)
    env.reset(seed=0)
    # shoulder and elbow pitched fully forward: the arm folds onto the table
    dive = np.array([0, 1, 0, 1, 0, 1, 0], dtype=np.float32)
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(dive)
        if terminated or truncated:
            break
        expected = -1.0 if reward_type == "recap" else -info["distance"]
        assert reward == pytest.approx(expected)
    assert terminated and not truncated and not info["is_success"]
    assert info["failure"] in ("table_collision", "workspace")
    if reward_type == "recap":
        assert reward == -50.0
    else:
        assert reward == pytest.approx(-info["distance"] - 10.0)


@pytest.mark.parametrize("reward_type", ["recap", "dense"])
def test_success_reward(reward_type):
    env = gym.make("RecapReach-v0", reward_type=reward_type)
    expert = ReachExpert()
    obs, _ = env.reset(seed=1)
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(expert.predict(obs)[0])
    assert terminated and not truncated and info["is_success"] and info["distance"] < 0.08
    assert reward == (0.0 if reward_type == "recap" else pytest.approx(-info["distance"] + 10.0))


def test_time_limit_truncates():
    env = gym.make("RecapReach-v0", disturbance_probability=0.0)
    env.reset(seed=0)
    steps = [env.step(np.zeros(7, dtype=np.float32)) for _ in range(100)]
    assert not any(terminated for _, _, terminated, _, _ in steps)
    assert [truncated for _, _, _, truncated, _ in steps] == [False] * 99 + [True]
    last_info = steps[-1][4]
    assert not last_info["is_success"] and last_info["failure"] is None


@pytest.mark.parametrize(
    "action, message",
    [
        (np.zeros(6, dtype=np.float32), "shape"),
        (np.zeros((1, 7), dtype=np.float32), "shape"),
        (np.array([0, 0, np.nan, 0, 0, 0, 0], dtype=np.float32), "non-finite"),
        (np.array([0, 0, np.inf, 0, 0, 0, 0], dtype=np.float32), "non-finite"),
    ],
)
def test_bad_actions_raise(action, message):
    env = RecapReachEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"no_such_option": 1}, TypeError, "no_such_option.*allowed"),
        ({"C_fail": -1.0}, ValueError, "C_fail"),
        ({"disturbance_probability": 1.5}, ValueError, r"disturbance_probability.*\[0, 1\]"),
        ({"disturbance_probability": -0.1}, ValueError, "disturbance_probability"),
        ({"reward_type": "sparse"}, ValueError, "reward_type"),
        ({"action_scale": 0.0}, ValueError, "action_scale"),
        ({"frame_skip": 0}, ValueError, "frame_skip"),
        ({"render_mode": "human"}, ValueError, "render_mode"),
    ],
)
def test_bad_env_kwargs_raise(kwargs, error, message):
    with pytest.raises(error, match=message):
        # the class itself: gym.make would wrap an unsupported "human" render mode instead of passing it on
        RecapReachEnv(**kwargs)
    if "render_mode" not in kwargs:
        with pytest.raises(error, match=message):
            gym.make("RecapReach-v0", **kwargs)


def test_a_simulation_state_carries_the_episode_into_another_env():
    source = RecapReachEnv(disturbance_probability=0.0)
    other = RecapReachEnv(disturbance_probability=0.0)
    source.reset(seed=0)
    other.reset(seed=1)  # another arm pose and target until the state arrives
    generator = np.random.default_rng(0)
    for _ in range(5):
        source.step(generator.uniform(-1, 1, 7).astype(np.float32))
    state = source.get_simulation_state()
    state_before = state.copy()
    other.set_simulation_state(state)
    np.testing.assert_array_equal(other.target, source.target)
    np.testing.assert_array_equal(other._get_obs(), source._get_obs())
    for _ in range(20):
        action = generator.uniform(-1, 1, 7).astype(np.float32)
        np.testing.assert_array_equal(other.step(action)[0], source.step(action)[0])
    np.testing.assert_array_equal(state, state_before)  # a copy: stepping the env does not write into it


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda state: state[:-1], r"shape \(\d+,\) from get_simulation_state\(\), got shape"),
        (lambda state: state * np.nan, "non-finite"),
    ],
)
def test_bad_simulation_states_raise(change, message):
    env = RecapReachEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.set_simulation_state(change(env.get_simulation_state()))


def test_setting_the_target_moves_it_in_the_observation_and_the_scene():
    env = RecapReachEnv()
    env.reset(seed=0)
    env.target = env.end_effector.copy()
    assert env._get_obs()[OBS_DISTANCE] == 0.0
    np.testing.assert_array_equal(env.data.mocap_pos[0], env.target)  # what a render and a copied state show
    _, _, terminated, _, info = env.step(np.zeros(7, dtype=np.float32))
    assert terminated and info["is_success"]  # the hand is there: the first step succeeds
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.target = np.zeros(2)


def test_expert_batched_matches_single_and_checks_shape():
    env = RecapReachEnv()
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(8)])
    expert = ReachExpert()
    batched, state = expert.predict(observations, deterministic=True)
    assert state is None and batched.shape == (8, 7) and batched.dtype == np.float32
    single = np.stack([expert.predict(obs)[0] for obs in observations])
    np.testing.assert_allclose(batched, single, atol=1e-6)
    assert np.all(np.abs(batched) <= 1.0)
    for bad in (observations[:, :23], observations[None], np.full(24, np.nan)):
        with pytest.raises(ValueError):
            expert.predict(bad)


def test_expert_noise_is_seeded():
    env = RecapReachEnv()
    obs, _ = env.reset(seed=0)
    first = ReachExpert(noise=1.0, seed=5).predict(obs)[0]
    assert np.array_equal(first, ReachExpert(noise=1.0, seed=5).predict(obs)[0])
    assert not np.array_equal(first, ReachExpert(noise=0.0).predict(obs)[0])


def test_rgb_array_render():
    os.environ.setdefault("MUJOCO_GL", "egl")
    env = gym.make("RecapReach-v0", render_mode="rgb_array", width=96, height=72)
    env.reset(seed=0)
    try:
        frame = env.render()
    except Exception as error:  # no usable OpenGL on this machine
        pytest.skip(f"no headless OpenGL here: {error}")
    assert frame.shape == (72, 96, 3) and frame.dtype == np.uint8
    assert frame.std() > 0  # not a blank image
    env.close()
