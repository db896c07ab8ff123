"""Record an mp4 of a zoo run, RECAP included: ``python record_video.py --algo recap --env RecapReach-v0 -f logs``.

Every flag of ``rl_zoo3.record_video`` works (``-n`` steps, ``-o`` output folder, ``--exp-id``, ``--seed``,
``--load-best``, ``--env-kwargs``...); the video goes to ``<run folder>/videos/`` unless ``-o`` says otherwise.
rl_zoo3 makes the env with ``render_mode="rgb_array"`` and records it with SB3's ``VecVideoRecorder`` (MoviePy).
"""

import importlib
import os
import runpy
import sys

from sb3_recap.zoo import prepare_zoo_arguments


def _drop_flag(arguments: list[str], flag: str) -> tuple[list[str], list[str]]:
    """
    The arguments without ``flag`` and the values after it (up to the next ``-`` argument).

    :param arguments: command-line arguments.
    :param flag: the flag to remove.
    :return: ``(remaining arguments, the removed values)``.
    """
    if flag not in arguments:
        return arguments, []
    start = arguments.index(flag)
    end = start + 1
    while end < len(arguments) and not arguments[end].startswith("-"):
        end += 1
    return arguments[:start] + arguments[end:], arguments[start + 1 : end]


def main(argv: list[str] | None = None) -> None:
    """
    :param argv: rl_zoo3 ``record_video`` arguments (default: ``sys.argv[1:]``).
    """
    # Headless machines have no display for MuJoCo's default GLFW context; EGL renders off-screen.
    os.environ.setdefault("MUJOCO_GL", "egl")
    arguments = prepare_zoo_arguments(sys.argv[1:] if argv is None else argv)
    # record_video knows neither a config file (the run's saved config.yml is used) nor --gym-packages:
    # import the packages here, as the zoo's train and enjoy would, so that their envs are registered.
    arguments, _ = _drop_flag(arguments, "-conf")
    arguments, packages = _drop_flag(arguments, "--gym-packages")
    for package in packages:
        importlib.import_module(package)
    # The recorder renders each frame itself; rl_zoo3's extra render() per step (for a window, which rgb_array has
    # none of) would only double the rendering time.
    if "--no-render" not in arguments:
        arguments.append("--no-render")
    # rl_zoo3.record_video is a script (all under `if __name__ == "__main__"`); its --algo choices are read from
    # rl_zoo3.utils.ALGOS when it runs, after prepare_zoo_arguments has added recap there.
    sys.argv = [sys.argv[0], *arguments]
    runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=False)


if __name__ == "__main__":
    main()
