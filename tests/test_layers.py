"""The floor plan of docs/DESIGN.md is the import graph: every ``import`` in the package (at
module level or inside a function) points to its own floor or one below, and no two modules
import each other, directly or round a loop."""

from __future__ import annotations

import ast
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent

#: The floors, lowest first (docs/DESIGN.md, "Layout").
FLOORS = ("fdigym", "fdigym.envs", "fdigym.baselines", "fdigym.agents", "fdigym.benchmarks")

#: ``python -m fdigym`` runs the command line of the top floor: the one upward import.
ENTRY_POINT = ("fdigym.__main__", "fdigym.benchmarks.cli")


def package_modules() -> dict[str, Path]:
    """Every module of the installed package, by dotted name, from pyproject's package-dir."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    modules = {}
    for package, folder in config["package-dir"].items():
        for path in sorted((ROOT / folder).glob("*.py")):
            name = package if path.stem == "__init__" else f"{package}.{path.stem}"
            modules[name] = path
    return modules


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package's modules that module ``name`` imports anywhere in its source."""
    found = set()
    package = name if path.stem == "__init__" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{parent}.{base}" if base else parent
            # ``from package import module`` depends on the module; ``from module import
            # name`` on the module.
            names = [f"{base}.{alias.name}" for alias in node.names]
            targets = [n for n in names if n in modules] or [base]
        else:
            continue
        found |= {t for t in targets if t in modules}
    found.discard(name)
    return found


def floor(name: str) -> int:
    """The floor of module ``name``: the deepest package of :data:`FLOORS` holding it."""
    return max(k for k, f in enumerate(FLOORS) if name == f or name.startswith(f + "."))


def import_graph() -> dict[str, set[str]]:
    modules = package_modules()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_scan_sees_every_kind_of_import(tmp_path):
    sources = {
        "a": "def f():\n    from . import b\n",
        "b": "import fdigym.a\nfrom fdigym.a import f\n",
        "c": "from fdigym import a, b\n",
    }
    modules = {f"fdigym.{k}": tmp_path / f"{k}.py" for k in sources}
    for k, text in sources.items():
        modules[f"fdigym.{k}"].write_text(text)
    assert imports_of("fdigym.a", modules["fdigym.a"], modules) == {"fdigym.b"}
    assert imports_of("fdigym.b", modules["fdigym.b"], modules) == {"fdigym.a"}
    assert imports_of("fdigym.c", modules["fdigym.c"], modules) == {"fdigym.a", "fdigym.b"}
    graph = {"x": {"y"}, "y": {"z"}, "z": {"x"}, "w": {"x"}}
    assert cycles(graph) == [["x", "y", "z"]]
    assert floor("fdigym.agents.pretrained") == FLOORS.index("fdigym.agents")
    assert floor("fdigym.checks") == 0


def test_no_floor_imports_a_higher_one():
    graph = import_graph()
    assert len(graph) > 60  # the scan found the package
    upward = sorted(
        f"{name} -> {target}"
        for name, targets in graph.items()
        for target in targets
        if floor(target) > floor(name) and (name, target) != ENTRY_POINT
    )
    assert upward == []


def test_no_modules_import_each_other():
    assert cycles(import_graph()) == []
