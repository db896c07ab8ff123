"""record_video.py (rl_zoo3's recorder with RECAP registered) and RECAP's tensorboard logging."""

import importlib
import os
import pathlib
import sys

import gymnasium as gym
import numpy as np
import pytest
from test_zoo import FAST_RECAP

import sb3_recap  # noqa: F401  (registers RecapReach-v0)
from sb3_recap import RECAP
from sb3_recap.envs import ReachExpert

ROOT = pathlib.Path(__file__).resolve().parent.parent


def import_script(name: str, monkeypatch: pytest.MonkeyPatch):
    """One of the repo-root scripts (train.py, record_video.py) as a module, wherever pytest was started from."""
    monkeypatch.syspath_prepend(str(ROOT))
    return importlib.import_module(name)


def skip_without_rendering(monkeypatch: pytest.MonkeyPatch) -> None:
    """Skip unless a frame renders off-screen (MUJOCO_GL=egl unless set) and MoviePy can write an mp4."""
    monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", "egl"))
    env = gym.make("RecapReach-v0", render_mode="rgb_array", width=96, height=72)
    env.reset(seed=0)
    try:
        env.render()
    except Exception as error:  # no usable OpenGL on this machine
        pytest.skip(f"no headless OpenGL rendering here: {error}")
    finally:
        env.close()
    # SB3's VecVideoRecorder writes with MoviePy, which runs the ffmpeg binary that imageio-ffmpeg provides
    pytest.importorskip("moviepy", reason="MoviePy (the mp4 writer of VecVideoRecorder) is not installed")
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="imageio-ffmpeg (MoviePy's ffmpeg) is not installed")
    try:
        imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as error:
        pytest.skip(f"no ffmpeg binary for MoviePy: {error}")


def test_record_video_of_a_zoo_trained_recap_run(tmp_path, monkeypatch):
    skip_without_rendering(monkeypatch)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # both scripts hand their arguments to rl_zoo3 through sys.argv
    train = import_script("train", monkeypatch)
    zoo_run = ["--algo", "recap", "--env", "RecapReach-v0", "-f", "logs"]
    train.main([*zoo_run, "-n", "300", "--seed", "1", "-params", *FAST_RECAP.split()])
    run = tmp_path / "logs" / "recap" / "RecapReach-v0_1"
    assert (run / "RecapReach-v0.zip").exists()

    n_steps = 10
    record_video = import_script("record_video", monkeypatch)
    record_video.main([*zoo_run, "-n", str(n_steps), "--env-kwargs", "width:96", "height:72"])
    videos = list((run / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 0, videos
    import imageio.v3 as iio

    frames = iio.imread(videos[0])
    # the reset frame and one a step (MoviePy may drop the last one, rounding the clip's duration), at the size
    # asked for through --env-kwargs, and not blank
    assert n_steps <= len(frames) <= n_steps + 1 and frames.shape[1:] == (72, 96, 3), frames.shape
    assert frames.std() > 0


def test_record_video_accepts_recap_and_looks_for_its_run(tmp_path, monkeypatch):
    """No rendering needed: rl_zoo3's parser takes --algo recap (and none of the train-only flags that
    prepare_zoo_arguments adds reach it), so the failure is the missing run, not the command line."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", list(sys.argv))
    record_video = import_script("record_video", monkeypatch)
    with pytest.raises(AssertionError, match="folder was not found"):
        record_video.main(["--algo", "recap", "--env", "RecapReach-v0", "-f", "logs", "-n", "5"])
    with pytest.raises(SystemExit):  # an algo the zoo does not know is still refused by rl_zoo3's parser
        record_video.main(["--algo", "no_such_algo", "--env", "RecapReach-v0", "-f", "logs"])


def test_tensorboard_log_writes_recap_scalars(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = RECAP(
        "MlpPolicy",
        "RecapReach-v0",
        expert=ReachExpert(noise=0.5, seed=0),
        tensorboard_log=str(tmp_path),
        n_steps=200,
        batch_size=64,
        n_demo_episodes=2,
        pretrain_gradient_steps=10,
        policy_epochs=None,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=0,
        critic_kwargs=dict(critic_gradient_steps=10),
        fit_kwargs=dict(policy_gradient_steps=10),
    )
    model.learn(200)
    events = list(tmp_path.rglob("events.out.tfevents.*"))
    assert len(events) == 1, events
    accumulator = EventAccumulator(str(events[0].parent))
    accumulator.Reload()
    scalars = accumulator.Tags()["scalars"]
    assert any(tag.startswith("train/") for tag in scalars), scalars
    steps = [event.step for event in accumulator.Scalars(scalars[0])]
    assert steps and np.all(np.asarray(steps) > 0), steps
