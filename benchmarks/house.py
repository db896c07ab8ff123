"""
The house's figures, read from the checkout (nothing trained): the README's length, the docs' size, each algorithm
class's constructor parameters, each module's lines, the package's import graph between its folders, and the
scripts in ``benchmarks/`` and ``study/diagnoses/``. Markdown on stdout, for docs/guide/commands.md.

    python -m benchmarks.house
"""

from __future__ import annotations

import ast
import collections
import inspect
import pathlib

from sb3_recap import RECAP, HGDAgger, SACfD
from sb3_recap.common.episodic import EpisodicAlgorithm

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sb3_recap"


def parameter_count(cls: type) -> int:
    """The constructor's parameters, ``self`` and ``**kwargs`` not counted (SACfD forwards SB3 SAC's through them)."""
    parameters = inspect.signature(cls.__init__).parameters.values()
    return sum(1 for p in parameters if p.name != "self" and p.kind is not inspect.Parameter.VAR_KEYWORD)


def module_lines() -> dict[str, int]:
    return {str(path.relative_to(ROOT)): len(path.read_text().splitlines()) for path in sorted(PACKAGE.rglob("*.py"))}


def folder_of(module: str) -> str:
    """The package's layer a module belongs to: its folder or top-level module (``zoo``, ``plots``), or the root."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "(root)"


def folder_graph() -> dict[str, set[str]]:
    """Which of the package's layers each layer imports (the edges tests/test_import_graph.py checks)."""
    graph: dict[str, set[str]] = collections.defaultdict(set)
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        own = folder_of(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                if name.split(".")[0] == "sb3_recap" and (other := folder_of(name)) != own:
                    graph[own].add(other)
    return graph


def main() -> None:
    readme = (ROOT / "README.md").read_text()
    docs = [path for path in (ROOT / "docs").rglob("*") if path.is_file()]
    print("| figure | now |\n|---|---|")
    print(f"| README | {len(readme.splitlines()):,} lines, {len(readme.split()):,} words |")
    print(f"| docs/ | {len(docs):,} files, {sum(path.stat().st_size for path in docs) / 2**20:.1f} MiB |")
    for cls in (RECAP, HGDAgger, SACfD, EpisodicAlgorithm):
        print(f"| `{cls.__name__}` constructor | {parameter_count(cls)} parameters |")
    lines = module_lines()
    for name in ("sb3_recap/recap/recap.py", "sb3_recap/common/episodic.py"):
        print(f"| {name} | {lines[name]} lines |")
    tools = sorted(path.stem for path in (ROOT / "benchmarks").glob("*.py") if path.stem != "__init__")
    diagnoses = sorted(path.stem for path in (ROOT / "study" / "diagnoses").glob("*.py") if path.stem != "__init__")
    print(f"| benchmarks/ (tools) | {len(tools)} scripts |")
    print(f"| study/diagnoses/ | {len(diagnoses)} scripts |")
    print("\nThe import graph between the package's layers:\n")
    for folder, imported in sorted(folder_graph().items()):
        print(f"- `{folder}` imports {', '.join(f'`{name}`' for name in sorted(imported))}")
    print("\n| module | lines |\n|---|---|")
    for name, count in lines.items():
        print(f"| {name} | {count} |")


if __name__ == "__main__":
    main()
