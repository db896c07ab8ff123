"""
A short GIF of a saved RECAP model acting alone and deterministically on seeded episodes of RecapReach-v0 or a
Meta-World task (``--env RecapMW-pick-place-v3``), for the README.

Episode ``i`` is seeded ``--seed + i``; each episode's last frame is held a moment so that its outcome shows. Frames
are rendered off-screen (``MUJOCO_GL=egl`` unless set) at ``--width`` x ``--height``.

    python -m benchmarks.make_gif logs/study3/main/RECAP_both/seed_0/model.zip -o docs/images/recap_reach.gif
    python -m benchmarks.make_gif logs/metaworld/pick-place-v3_both_seed5/model.zip --env RecapMW-pick-place-v3 \
        -o docs/images/recap_pick_place.gif --frame-skip 2
"""

from __future__ import annotations

import argparse
import os
import pathlib

import numpy as np


def record_episodes(
    model_path: str, n_episodes: int, seed: int, width: int, height: int, frame_skip: int, env_id: str = "RecapReach-v0"
) -> tuple[list[np.ndarray], list[str], int]:
    """
    Play ``n_episodes`` episodes of the model and keep every ``frame_skip``-th rendered frame.

    :param model_path: a saved RECAP model (``model.zip``).
    :param n_episodes: episodes to play.
    :param seed: the first episode's seed.
    :param width: frame width in pixels.
    :param height: frame height in pixels.
    :param frame_skip: keep one frame in this many (and each episode's first and last).
    :param env_id: the registered env (a Meta-World one renders at its own size, shrunk to about ``width``).
    :return: the frames, one outcome (``"success"``, ``"failure: <reason>"`` or ``"time-out"``) per episode, and the
        env's frames per second.
    """
    import gymnasium as gym

    import sb3_recap  # noqa: F401  (registers RecapReach-v0 and RecapMW-<task>)
    from sb3_recap import RECAP

    model = RECAP.load(model_path, device="cpu")
    meta_world = env_id.startswith("RecapMW-")
    sizes = {} if meta_world else {"width": width, "height": height}  # Meta-World's renderer has its own size
    env = gym.make(env_id, render_mode="rgb_array", **sizes)
    render_fps = int(env.metadata["render_fps"])
    # hold each episode's last frame for half a second of the GIF: where the episode ended is what the viewer looks for
    hold = max(1, round(0.5 * render_fps / frame_skip))
    frames, outcomes = [], []
    for episode in range(n_episodes):
        observation, _ = env.reset(seed=seed + episode)
        episode_frames = [env.render()]
        done, step = False, 0
        while not done:
            action, _ = model.predict(observation, deterministic=True)
            observation, _, terminated, truncated, info = env.step(action)
            done, step = terminated or truncated, step + 1
            if done or step % frame_skip == 0:
                episode_frames.append(env.render())
        if meta_world:
            # Meta-World's "corner" camera is defined rolled by 180 degrees (its up axis points down): turn it back
            shrink = max(1, episode_frames[0].shape[1] // width)
            episode_frames = [frame[::-shrink, ::-shrink] for frame in episode_frames]
        reason = info.get("failure")
        outcomes.append("success" if info["is_success"] else f"failure: {reason}" if reason else "time-out")
        frames += episode_frames + [episode_frames[-1]] * hold
    env.close()
    return frames, outcomes, render_fps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="a saved RECAP model (model.zip)")
    parser.add_argument("-o", "--output", default="recap_reach.gif", help="the GIF to write")
    parser.add_argument("--env", default="RecapReach-v0", help="RecapReach-v0 or RecapMW-<task>")
    parser.add_argument("--episodes", type=int, default=3)
    # the study's evaluation episodes are seeded from 10,000: these are episodes the model was never trained on
    parser.add_argument("--seed", type=int, default=10_000, help="the first episode's seed")
    parser.add_argument("--width", type=int, default=240)
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--frame-skip", type=int, default=1, help="keep one rendered frame in this many")
    args = parser.parse_args()
    # Headless machines have no display for MuJoCo's default GLFW context; EGL renders off-screen.
    os.environ.setdefault("MUJOCO_GL", "egl")
    import imageio.v3 as iio

    frames, outcomes, fps = record_episodes(
        args.model, args.episodes, args.seed, args.width, args.height, args.frame_skip, args.env
    )
    output = pathlib.Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    # real time: each kept frame stands for frame_skip env steps; loop=0 repeats forever
    iio.imwrite(output, np.stack(frames), extension=".gif", duration=1000 * args.frame_skip / fps, loop=0)
    size = output.stat().st_size
    print(f"{output}: {len(frames)} frames, {size / 1e6:.2f} MB; episodes (seeds {args.seed}...): {', '.join(outcomes)}")


if __name__ == "__main__":
    main()
