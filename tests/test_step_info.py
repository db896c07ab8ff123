"""The per-step record (sb3_recap.common.step_info): every info key the human's side writes, or the loop reads, is in it."""

import ast
import pathlib

import gymnasium as gym
import pytest

import sb3_recap  # noqa: F401
from sb3_recap.common.buffers import STEP_FIELDS
from sb3_recap.common.step_info import BUFFER_FIELDS, ENV_KEYS, TASK_EXTRAS, StepInfo
from sb3_recap.common.wrappers import InterventionWrapper
from sb3_recap.envs import ReachExpert

COMMON = pathlib.Path(__file__).resolve().parents[1] / "sb3_recap" / "common"
KNOWN = set(StepInfo.__annotations__) | set(ENV_KEYS) | set(TASK_EXTRAS)


def is_info(node: ast.AST) -> bool:
    """An expression naming a step's info: ``info``, ``infos[i]``, ``reset_infos[i]``, ``self._infos[i]``..."""
    while isinstance(node, ast.Subscript):
        node = node.value
    name = node.id if isinstance(node, ast.Name) else node.attr if isinstance(node, ast.Attribute) else ""
    return "info" in name


def info_keys(path: pathlib.Path) -> dict[str, set[str]]:
    """The constant keys a module writes into (``info.update(k=...)``, ``info["k"] = ...``, ``info = {"k": ...}``) and
    reads from (``info.get("k")``, ``info["k"]``) a step's info."""
    written, read = set(), set()
    tree = ast.parse(path.read_text())
    stores = {id(target) for node in ast.walk(tree) if isinstance(node, ast.Assign) for target in node.targets}
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and is_info(node.func.value):
            if node.func.attr == "update":
                written |= {keyword.arg for keyword in node.keywords if keyword.arg}
            elif node.func.attr == "get" and node.args and isinstance(node.args[0], ast.Constant):
                read.add(node.args[0].value)
        elif isinstance(node, ast.Subscript) and is_info(node.value) and isinstance(node.slice, ast.Constant):
            if isinstance(node.slice.value, str):
                (written if id(node) in stores else read).add(node.slice.value)
        elif isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict) and is_info(node.targets[0]):
            written |= {key.value for key in node.value.keys if isinstance(key, ast.Constant)}
    return {"written": written, "read": read}


WRITERS = {"wrappers.py": "intervention", "fleet.py": "waiting_for_human", "ray_vec_env.py": "lost_episode"}


@pytest.mark.parametrize("module, one_key", sorted(WRITERS.items()))
def test_every_key_a_writer_writes_is_in_the_record(module, one_key):
    keys = info_keys(COMMON / module)
    assert one_key in keys["written"]  # the reader found the writes: an empty set would pass anything
    assert keys["written"] <= KNOWN, sorted(keys["written"] - KNOWN)


@pytest.mark.parametrize("module", ["collection.py", "callbacks.py", "fleet.py", "wrappers.py"])
def test_every_key_the_library_reads_is_in_the_record(module):
    read = info_keys(COMMON / module)["read"]
    assert read, f"no info key read in {module}: the reader is broken"
    assert read <= KNOWN, sorted(read - KNOWN)


def test_the_buffer_fields_are_the_records_and_the_collection_reads_each():
    assert set(BUFFER_FIELDS) | {"observations", "rewards"} == set(STEP_FIELDS)
    assert set(BUFFER_FIELDS.values()) <= KNOWN
    assert set(BUFFER_FIELDS.values()) <= info_keys(COMMON / "collection.py")["read"]


@pytest.mark.parametrize("trigger", ["passive", "requests"])
def test_what_the_wrapper_adds_to_a_real_step_is_in_the_record(trigger):
    raw = gym.make("RecapReach-v0")
    raw.reset(seed=0)
    env_keys = set(raw.step(raw.action_space.sample() * 0)[4])
    env = InterventionWrapper(gym.make("RecapReach-v0"), ReachExpert(), trigger=trigger)
    env.reset(seed=0)
    if trigger == "requests":
        env.request_help("test")
    added = set(env.step(env.action_space.sample() * 0)[4]) - env_keys
    assert {"intervention", "attention", "executed_action"} <= added
    assert added <= set(StepInfo.__annotations__), sorted(added - set(StepInfo.__annotations__))
