"""The package's import graph (read from the source, nothing imported): no circles, and no module imports a layer above.

Layers, bottom up: ``envs`` and ``common`` (shared by every algorithm); the algorithms ``recap``, ``hg_dagger`` and
``sacfd``, which import ``common`` but not each other; ``zoo`` and ``plots``, which may import anything below.
The package's own ``__init__`` (the public names and the old import paths) imports the algorithms: only the top
layer may import it.
"""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "sb3_recap"
LAYERS = {"envs": 0, "common": 0, "recap": 1, "hg_dagger": 1, "sacfd": 1, "zoo": 2, "plots": 2, "datasets": 2}
ALGORITHMS = ("recap", "hg_dagger", "sacfd")


def module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in PACKAGE.rglob("*.py")}


def resolve(name: str, imported: str | None = None) -> str:
    """The module an import statement loads: ``from package import submodule`` loads the submodule."""
    if imported is not None and f"{name}.{imported}" in MODULES:
        return f"{name}.{imported}"
    return name


def imports_of(module: str) -> set[str]:
    """Every sb3_recap module ``module`` imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name.split(".")[0] == "sb3_recap"}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "sb3_recap":
            found |= {resolve(node.module, alias.name) for alias in node.names}
    return found - {module}


GRAPH = {module: imports_of(module) for module in MODULES}


def top_folder(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_the_graph_was_read():
    # a broken reader would find no edges and pass everything below
    assert "sb3_recap.common.episodic" in GRAPH["sb3_recap.recap.recap"]
    assert "sb3_recap.common.episodic" in GRAPH["sb3_recap.hg_dagger.hg_dagger"]


def test_no_circles():
    def visit(module: str, path: list[str]) -> None:
        for imported in GRAPH.get(module, ()):
            if imported in path:
                cycle = path[path.index(imported) :] + [imported]
                pytest.fail(f"import circle: {' -> '.join(cycle)}")
            if imported in GRAPH:
                visit(imported, [*path, imported])

    for module in GRAPH:
        visit(module, [module])


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "sb3_recap"))
def test_imports_only_its_layer_or_below(module):
    own = top_folder(module)
    for imported in GRAPH[module]:
        if imported == "sb3_recap":  # the root imports the algorithms: only the top layer may import it
            assert LAYERS[own] == max(LAYERS.values()), f"{module} imports the package root, which imports everything"
            continue
        other = top_folder(imported)
        if other == own:
            continue
        assert LAYERS[other] <= LAYERS[own], f"{module} imports {imported}, a layer above it"
        assert not (own in ALGORITHMS and other in ALGORITHMS), f"{module} imports {imported}: algorithms share only common"
        assert not (own in ("common", "envs") and other not in ("common", "envs")), f"{module} imports {imported}"
