"""One JSON line per measured run: printed, and appended to a file when one is given; and the scripts' KEY=VALUE options."""

import json
from collections.abc import Callable
from typing import Any

import yaml


def report(row: dict[str, Any], output: str | None) -> None:
    """Print ``row`` as JSON and append it to ``output`` (if set), so that runs of several invocations collect."""
    print(json.dumps(row), flush=True)
    if output:
        with open(output, "a") as file:
            file.write(json.dumps(row) + "\n")


def key_values(items: list[str], option: str, parse: Callable[[str], Any] = yaml.safe_load) -> dict[str, Any]:
    """
    ``KEY=VALUE`` command-line items as a dict, each value through ``parse`` (YAML by default: ``0.02``, ``true``).

    :raises SystemExit: an item without ``=``, or a key given twice, named with its option.
    """
    pairs = {}
    for item in items:
        key, equals, value = item.partition("=")
        if not equals or not key:
            raise SystemExit(f"{option} takes KEY=VALUE, got {item!r}")
        if key in pairs:
            raise SystemExit(f"{option} {key}=... is given twice")
        pairs[key] = parse(value)
    return pairs
