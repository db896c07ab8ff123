"""One JSON line per measured run: printed, and appended to a file when one is given."""

import json
from typing import Any


def report(row: dict[str, Any], output: str | None) -> None:
    """Print ``row`` as JSON and append it to ``output`` (if set), so that runs of several invocations collect."""
    print(json.dumps(row), flush=True)
    if output:
        with open(output, "a") as file:
            file.write(json.dumps(row) + "\n")
