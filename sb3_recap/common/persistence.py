"""
What a saved model's zip must hold before SB3 unpickles it, read from its JSON part alone, and the episode file's
name beside it: pure functions of the files, used by :meth:`EpisodicAlgorithm.load` and its replay-buffer names.
"""

from __future__ import annotations

import inspect
import json
import pathlib
import warnings
import zipfile
from collections.abc import Iterable
from typing import Any

# constructor arguments a zip does not hold under their own name: objects passed again at load, and SB3's renamed one
UNSAVED_ARGUMENTS = ("self", "policy", "env", "expert", "demonstrations", "device", "_init_setup_model", "stats_window_size")


def saved_arguments(algorithm: type[Any]) -> dict[str, Any]:
    """
    The constructor's settings as a zip holds them, each with its default: its keywords, with each group of
    ``argument_groups`` (``critic_kwargs``, ...) replaced by the group's keys, the attributes a model saves.
    """
    groups: dict[str, dict[str, Any]] = getattr(algorithm, "argument_groups", {})
    parameters = inspect.signature(algorithm.__init__).parameters
    arguments = {key: parameter.default for key, parameter in parameters.items() if key not in groups}
    for keys in groups.values():
        arguments.update(keys)
    return arguments


def check_saved_model(path: pathlib.Path, algorithm: type[Any], given: Iterable[str]) -> set[str]:
    """
    Read the zip's JSON part (no unpickling); say what is wrong if it is not a whole ``algorithm`` model (its parts
    and SB3's keys), and warn, naming the defaults used, for each constructor argument it lacks: those ``given`` to
    load() and those added since models were first saved excepted. Returns the saved keys.
    """
    name = algorithm.__name__
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
            names = set(archive.namelist())
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as error:
        raise ValueError(f"{path} is not a whole saved model (expected a zip written by {name}.save): {error}") from error
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not a saved {name} model: its 'data' is a JSON {type(data).__name__}, expected an object")
    if not set(algorithm.saved_parts) <= names:
        policy_class = data.get("policy_class")
        saved_by = policy_class.get("__module__", "?") if isinstance(policy_class, dict) else "an unknown library"
        raise ValueError(
            f"{path} is not a {name} model: it has no {sorted(set(algorithm.saved_parts) - names)} "
            f"(its policy comes from {saved_by}); load it with its own algorithm"
        )
    missing = [key for key in ("policy_class", "observation_space", "action_space") if key not in data]
    if missing:
        raise ValueError(f"{path} is not a whole saved {name} model: its 'data' lacks {missing}, which SB3's load needs")
    known = {*UNSAVED_ARGUMENTS, *data, *given, *algorithm.added_since_first_save}
    defaulted = {key: default for key, default in saved_arguments(algorithm).items() if key not in known}
    if defaulted:
        # SB3's save(exclude=...) leaves arguments out on purpose, so this is a warning, not an error
        warnings.warn(
            f"{path} does not hold {sorted(defaulted)}: loading it with today's defaults "
            f"{', '.join(f'{key}={value!r}' for key, value in defaulted.items())}. Pass load(path, key=value) to choose",
            stacklevel=3,
        )
    return set(data)


def npz_path(path: str | pathlib.Path) -> pathlib.Path:
    """SB3's replay-buffer name for the episode file: a ``.pkl`` path is written and read as ``.npz`` (no pickle)."""
    path = pathlib.Path(path)
    return path.with_suffix(".npz") if path.suffix == ".pkl" else path
