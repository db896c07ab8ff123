"""
The algorithms' grouped keyword arguments (``critic_kwargs``, ``labeling_kwargs``, ...), checked by name as SB3 checks
``policy_kwargs``.

An algorithm class declares ``argument_groups``: each group's name and its keys with their defaults. A key is the
name of the attribute it sets on the model, so a saved zip, a study record and a group hold the same names, and a
model saved before the grouping loads unchanged. A new knob is one entry in its group.
"""

from __future__ import annotations

from typing import Any


def merge_group(owner: str, group: str, given: dict[str, Any] | None, defaults: dict[str, Any]) -> dict[str, Any]:
    """
    The group's settings: ``defaults`` with ``given`` over them.

    :param owner: the algorithm's name, for the error.
    :param group: the group's keyword (``"critic_kwargs"``), for the error.
    :param given: what the caller passed (None: nothing).
    :param defaults: the group's keys and their defaults.
    :raises ValueError: a key the group does not have, naming the ones it has.
    """
    if given is None:
        return dict(defaults)
    if not isinstance(given, dict):
        raise ValueError(f"{owner}'s {group} must be a dict, got {given!r} ({type(given).__name__})")
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        names = ", ".join(map(repr, unknown))
        raise ValueError(f"{owner}'s {group} has no key {names}; its keys: {', '.join(sorted(defaults))}")
    return {**defaults, **given}


def group_of(groups: dict[str, dict[str, Any]], key: str) -> str | None:
    """The group that holds ``key`` (None: a keyword of the constructor itself, or unknown)."""
    return next((name for name, keys in groups.items() if key in keys), None)


def group_arguments(algorithm: type, arguments: dict[str, Any], flat_wins: bool = False) -> dict[str, Any]:
    """
    Constructor keywords from a flat mapping (a command line's ``-p key=value``, a study record's settings): each
    key of one of ``algorithm``'s groups moves into that group's dict, beside the keys of a group dict given in
    ``arguments`` itself; the other keys are left as they are (the constructor rejects the unknown ones).

    ``RECAP(policy, env, **group_arguments(RECAP, {"n_critics": 3, "labeling": "failure_point"}))`` is
    ``RECAP(policy, env, labeling="failure_point", critic_kwargs={"n_critics": 3})``.

    :param algorithm: the algorithm class (one without ``argument_groups``, SB3's SAC say, gets ``arguments`` back).
    :param arguments: keyword arguments, flat or partly grouped.
    :param flat_wins: a key given both on its own and in its group takes the value given on its own (a command
        line's override of a config file's group); False: that is an error.
    :raises ValueError: a key given both on its own and in its group, unless ``flat_wins``.
    """
    groups: dict[str, dict[str, Any]] = getattr(algorithm, "argument_groups", {})
    grouped: dict[str, Any] = {}
    moved: dict[str, dict[str, Any]] = {}
    for key, value in arguments.items():
        group = group_of(groups, key)
        if group is None:
            grouped[key] = value
        else:
            moved.setdefault(group, {})[key] = value
    for group, values in moved.items():
        given = dict(grouped.get(group) or {})
        twice = sorted(set(given) & set(values))
        if twice and not flat_wins:
            raise ValueError(f"{', '.join(map(repr, twice))} given twice: on its own and in {group}; give it once")
        grouped[group] = {**given, **values}
    return grouped
