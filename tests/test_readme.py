"""
The README's and the user guide's commands work as written. Every command they name must exist (fast); the zoo
commands of their ``bash`` blocks, and rl_zoo3's plot scripts after them, are run in order in a fresh folder with
tiny budgets (slow set). The guide pages are the README's sections that moved into the documentation.
"""

import importlib.util
import os
import pathlib
import re
import shlex
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
# the front door and the pages its measured sections moved to, in the README's old order
DOCUMENTS = [
    "README.md",
    *(f"docs/guide/{page}.md" for page in ("commands", "zoo", "recap", "failure_points", "requests", "fleet", "sacfd")),
    *(f"docs/guide/{page}.md" for page in ("hg_dagger", "reach", "metaworld", "datasets")),
    "docs/saving.md",
    "docs/speed.md",
    "docs/study_summary.md",
]
README = "\n".join((ROOT / document).read_text() for document in DOCUMENTS)
# the bash block's lines, comments dropped, and every `python ...` quoted in the text
BLOCK = [
    line.split("  #")[0].strip() for block in re.findall(r"```bash\n(.*?)```", README, re.S) for line in block.splitlines()
]
INLINE = re.findall(r"`(python [^`]+)`", README)
COMMANDS = [command for command in BLOCK + INLINE if command]
# a tiny budget per algorithm, put before the README's own -params (so that its values win where they overlap)
TINY = {
    "recap": "n_steps:200 n_demo_episodes:1 pretrain_gradient_steps:5 policy_gradient_steps:5 policy_epochs:None "
    "final_policy_epochs:None critic_gradient_steps:5",
    "ppo": "n_steps:128 batch_size:32 n_epochs:1",
    "sacfd": "n_demo_episodes:1 learning_starts:50 batch_size:32",
}
TINY_STEPS = {"train.py": ("-n", "400"), "enjoy.py": ("-n", "30"), "evaluate.py": ("-n", "3"), "record_video.py": ("-n", "10")}


def test_the_readme_has_commands():
    assert sum(command.startswith("python train.py") for command in COMMANDS) >= 5 and INLINE


@pytest.mark.parametrize("command", sorted(set(COMMANDS)))
def test_every_command_names_something_that_exists(command):
    words = shlex.split(command)
    if words[0] == "make":
        assert re.search(rf"^{re.escape(words[1])}:", (ROOT / "Makefile").read_text(), re.M), f"no make target {words[1]}"
        return
    assert words[0] == "python", command
    if words[1] == "-m":
        sys.path.insert(0, str(ROOT))
        try:
            assert importlib.util.find_spec(words[2]) is not None, f"no module {words[2]}"
        finally:
            sys.path.remove(str(ROOT))
    else:
        assert (ROOT / words[1]).is_file(), f"no script {words[1]}"
    for flag, value in zip(words, words[1:], strict=False):
        if flag in ("-conf", "--conf-file"):
            assert (ROOT / value).is_file(), f"no config {value}"


def tiny(command: str) -> list[str]:
    """The command with its budget made tiny and its scripts found in the checkout."""
    words = shlex.split(command)
    script = words[1]
    if script in TINY_STEPS:
        flag, value = TINY_STEPS[script]
        if flag in words:
            words[words.index(flag) + 1] = value
        else:
            words += [flag, value]
        words[1] = str(ROOT / script)
    for index, word in enumerate(words):
        if word.startswith("zoo_configs/"):
            words[index] = str(ROOT / word)
    if script == "train.py":
        algo = words[words.index("--algo") + 1]
        extra = TINY[algo].split()
        if "-params" in words:
            at = words.index("-params") + 1
            words[at:at] = extra
        else:
            words += ["-params", *extra]
    return [sys.executable, *words[1:]]


def can_render(environment: dict[str, str]) -> bool:
    """Whether MuJoCo renders off-screen with ``environment`` (MUJOCO_GL), as record_video.py needs."""
    probe = "import gymnasium, sb3_recap; e = gymnasium.make('RecapReach-v0', render_mode='rgb_array'); e.reset(); e.render()"
    return subprocess.run([sys.executable, "-c", probe], env=environment, capture_output=True).returncode == 0


@pytest.mark.slow
def test_the_zoo_commands_run_as_written(tmp_path):
    zoo = [c for c in BLOCK if c.split()[:2] != ["make", "test"] and c.startswith("python ")]
    plots = [c for c in INLINE if c.startswith("python -m rl_zoo3.plots")]
    assert zoo and plots
    environment = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    for command in [*zoo, *plots]:
        if "record_video.py" in command and (importlib.util.find_spec("moviepy") is None or not can_render(environment)):
            continue  # no mp4 writer or no GL here (tests/test_record_video.py says which when it skips)
        result = subprocess.run(tiny(command), cwd=tmp_path, capture_output=True, text=True, env=environment)
        assert result.returncode == 0, f"{command}\n{result.stdout[-2000:]}\n{result.stderr[-3000:]}"
