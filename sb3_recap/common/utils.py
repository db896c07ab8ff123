"""
Small helpers shared by the algorithms, policies and wrappers: argument checks (one clear ValueError naming what was
allowed), SIGTERM turned into Ctrl-C while learning, and a look through an env's wrappers.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator, Sequence
from typing import Any

import gymnasium as gym
import numpy as np


def check_int(name: str, value: Any, minimum: int = 1) -> None:
    """
    :raises ValueError: unless ``value`` is an integer (not a bool) >= ``minimum``.
    """
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_optional_positive(name: str, value: Any) -> None:
    """
    :raises ValueError: unless ``value`` is None or a finite number > 0, a numpy one included (not a bool: True
        would read as 1).
    """
    if value is not None and not (
        isinstance(value, (int, float, np.integer, np.floating))
        and not isinstance(value, (bool, np.bool_))
        and np.isfinite(value)
        and value > 0
    ):
        raise ValueError(f"{name} must be None or a finite number > 0, got {value!r}")


def check_bool(name: str, value: Any) -> None:
    """
    :raises ValueError: unless ``value`` is a bool or a numpy bool: ``bool("False")`` and ``bool(0.1)`` are True, so
        anything else would be read as a flag silently.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be a bool (True/False or a numpy bool), got {type(value).__name__} {value!r}")


def episode_success(info: dict[str, Any]) -> bool:
    """
    An ended episode's ``info["is_success"]``, as SB3 reads it (missing or None: not a success).

    :raises ValueError: if it is given and not a bool (see :func:`check_bool`).
    """
    success = info.get("is_success")
    if success is None:
        return False
    check_bool("info['is_success']", success)
    return bool(success)


def check_episode_successes(infos: Sequence[dict[str, Any]], dones: np.ndarray | None) -> None:
    """
    :raises ValueError: unless ``info["is_success"]`` is a bool wherever an episode ended and the env gives one: where
        SB3's ``_update_info_buffer`` would keep it for ``rollout/success_rate`` (None counts as not given, as there).
    """
    if dones is None:
        return
    for index, info in enumerate(infos):
        if dones[index] and info.get("is_success") is not None:
            check_bool("info['is_success']", info["is_success"])


def check_choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    """
    :raises ValueError: unless ``value`` is one of ``allowed``.
    """
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def check_fraction(name: str, value: float, low_open: bool = True, high_open: bool = True) -> None:
    """
    :raises ValueError: unless ``value`` is finite and lies in the interval between 0 and 1 (open or closed ends).
    """
    low_ok = value > 0 if low_open else value >= 0
    high_ok = value < 1 if high_open else value <= 1
    if not (np.isfinite(value) and low_ok and high_ok):
        interval = ("(" if low_open else "[") + "0, 1" + (")" if high_open else "]")
        raise ValueError(f"{name} must lie in {interval}, got {value!r}")


def check_guidance(value: Any) -> float:
    """
    The classifier-free guidance weight as a float.

    :raises ValueError: unless ``value`` >= 1 (1 is plain conditioning).
    """
    if not (float(value) >= 1.0):
        raise ValueError(f"guidance must be >= 1 (1 is plain conditioning), got {value!r}")
    return float(value)


@contextlib.contextmanager
def sigterm_as_keyboard_interrupt() -> Iterator[None]:
    """
    While learning (main thread), SIGTERM raises KeyboardInterrupt like Ctrl-C, so whatever saves on Ctrl-C (the
    zoo saves the model, and the episodes with --save-replay-buffer) also saves when a job scheduler stops the run.
    The handler that was there comes back afterwards. A handler of the caller's own is left alone, except Ray's:
    ``ray.init`` makes SIGTERM ``sys.exit``, which would skip that save.
    """
    previous = signal.getsignal(signal.SIGTERM)
    replaceable = previous == signal.SIG_DFL or getattr(previous, "__module__", "").startswith("ray.")
    if threading.current_thread() is not threading.main_thread() or not replaceable:
        yield  # someone else handles SIGTERM: leave it to them
        return

    def interrupt(signal_number: int, _frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signal_number}")

    signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def is_wrapped(env: gym.Env, wrapper_class: type[gym.Wrapper]) -> bool:
    """Whether ``wrapper_class`` is anywhere in ``env``'s stack of gymnasium wrappers."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, wrapper_class):
            return True
        env = env.env
    return False
