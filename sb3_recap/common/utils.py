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


def _is_number(value: Any) -> bool:
    # a bool is an int to Python, but True as a rate or a size is a slip, not a number
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def check_number(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
    optional: bool = False,
) -> None:
    """
    The one check of a numeric hyperparameter's type and range: every other ``check_*`` of a number comes here.

    :param name: the argument's name, as the error gives it.
    :param value: what was passed.
    :param low: the smallest allowed value (None: no lower bound).
    :param high: the largest allowed value (None: no upper bound).
    :param low_open: exclude ``low`` itself.
    :param high_open: exclude ``high`` itself.
    :param integer: only integers (Python or numpy) are allowed.
    :param optional: None is allowed too.
    :raises ValueError: naming ``name``, the allowed type and range and what was given, unless ``value`` is a finite
        number (not a bool, not a string) in the range.
    """
    if optional and value is None:
        return
    kind = "an integer" if integer else "a finite number"
    ranges = []
    if low is not None:
        ranges.append(f"{'>' if low_open else '>='} {low}")
    if high is not None:
        ranges.append(f"{'<' if high_open else '<='} {high}")
    allowed = ("None or " if optional else "") + " ".join([kind, " and ".join(ranges)]).strip()
    ok = (isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))) if integer else _is_number(value)
    if ok:
        ok = bool(np.isfinite(value))
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        raise ValueError(f"{name} must be {allowed}, got {type(value).__name__} {value!r}")


def check_int(name: str, value: Any, minimum: int = 1) -> None:
    """
    :raises ValueError: unless ``value`` is an integer (not a bool) >= ``minimum``.
    """
    check_number(name, value, low=minimum, integer=True)


def check_optional_positive(name: str, value: Any) -> None:
    """
    :raises ValueError: unless ``value`` is None or a finite number > 0, a numpy one included (not a bool: True
        would read as 1).
    """
    check_number(name, value, low=0, low_open=True, optional=True)


def check_net_arch(name: str, value: Any) -> None:
    """
    :raises ValueError: unless ``value`` is None or a list (or tuple) of layer sizes, each an integer >= 1: a layer of
        0 units would cut the network off from its input, and ``"64"`` would read as the sizes 6 and 4.
    """
    if value is None:
        return
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"{name} must be a list of hidden layer sizes (integers >= 1), got {type(value).__name__} {value!r}")
    for size in value:
        check_number(f"every layer size of {name}", size, low=1, integer=True)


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


def check_fraction(name: str, value: Any, low_open: bool = True, high_open: bool = True) -> None:
    """
    :raises ValueError: unless ``value`` is a finite number in the interval between 0 and 1 (open or closed ends).
    """
    check_number(name, value, low=0, high=1, low_open=low_open, high_open=high_open)


def check_guidance(value: Any, name: str = "guidance") -> float:
    """
    The classifier-free guidance weight as a float.

    :raises ValueError: unless ``value`` is a finite number >= 1 (1 is plain conditioning).
    """
    check_number(f"{name} (1 is plain conditioning)", value, low=1)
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


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """
    Hold SIGINT and SIGTERM back (main thread) while the block runs; one that arrived is delivered right after, to
    the handler that was there (Ctrl-C then raises KeyboardInterrupt, as ever). Around every atomic save, so that a
    Ctrl-C while a run prints "Saving to" never costs the model or the episodes. Blocks nest: an inner one delivers
    to the outer one's hold.

    Python handlers, not a signal mask: a process-directed signal may be delivered to any thread that does not block
    it (torch's workers), so a mask on the main thread alone does not hold it back, and a mask left set by an
    interrupt at the wrong moment would hold it back for good.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []

    def hold(number: int, _frame: Any) -> None:
        arrived.append(number)

    previous = {number: signal.signal(number, hold) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, signal.SIG_DFL if handler is None else handler)  # None: a handler set outside Python
        for number in dict.fromkeys(arrived):
            signal.raise_signal(number)


def is_wrapped(env: gym.Env, wrapper_class: type[gym.Wrapper]) -> bool:
    """Whether ``wrapper_class`` is anywhere in ``env``'s stack of gymnasium wrappers."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, wrapper_class):
            return True
        env = env.env
    return False
