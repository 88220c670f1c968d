"""The import contract: the package's layers, lowest first, and no import cycles.

Every ``import`` of every module (at the top or inside a function) is read from its source;
a module may import only modules of its own layer or of a lower one, the imports between
modules form no cycle, and the reweighting engine imports no estimator. The checker is tried
on a small package with a violation of each kind, so that it can fail.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "magalign"

# Lowest first: a module may import its own layer and those before it (docs/architecture.md).
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "core",
        (
            "magalign._version",
            "magalign.errors",
            "magalign.units",
            "magalign._validation",
            "magalign._linalg",
            "magalign._atomic",
            "magalign.models",
            "magalign.rotation",
        ),
    ),
    ("reductions", ("magalign.reductions",)),
    ("calibration", ("magalign.calibration",)),
    (
        "estimators",
        (
            "magalign.estimators",
            "magalign.resample",
            "magalign.gradient",
            "magalign.simulation",
            "magalign.geomagnetic",
            "magalign.attitude",
            "magalign.imu_simulation",
        ),
    ),
    ("autopilots", ("magalign.autopilots",)),
    ("io", ("magalign.io",)),
    (
        "presentation",
        (
            "magalign.report",
            "magalign.figures",
            "magalign.progress",
            "magalign.demo",
            "magalign.html",
            "magalign.online",
        ),
    ),
    ("cli", ("magalign.cli", "magalign.__main__")),
)
# Modules that may import nothing of a layer above their own, whatever their folder.
FORBIDDEN = {"magalign.estimators.robust": ("magalign.estimators.",)}


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(root: Path) -> dict[str, Path]:
    return {module_name(root, path): path for path in sorted(root.rglob("*.py"))}


def imports(path: Path, name: str, known: set[str], package: str) -> Iterator[tuple[str, int]]:
    """The package's modules that ``path`` imports, with the line of each import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_package = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == package:
                    yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # a relative import, resolved against the importing module
                parts = name.split(".")
                keep = len(parts) - node.level + (1 if is_package else 0)
                base = ".".join(parts[:keep] + ([base] if base else []))
            if base.split(".")[0] != package:
                continue
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                yield (submodule if submodule in known else base), node.lineno


def layer_of(name: str, layers: tuple[tuple[str, tuple[str, ...]], ...]) -> int | None:
    for index, (_, prefixes) in enumerate(layers):
        if any(name == prefix or name.startswith(prefix + ".") for prefix in prefixes):
            return index
    return None


def check(
    root: Path,
    layers: tuple[tuple[str, tuple[str, ...]], ...],
    forbidden: dict[str, tuple[str, ...]],
) -> list[str]:
    """Every violation of the contract in the package at ``root``, one line each."""
    package = root.name
    found = modules(root)
    known = set(found)
    problems = []
    graph: dict[str, set[str]] = {name: set() for name in found}
    for name, path in found.items():
        own = layer_of(name, layers)
        if own is None and name != package:
            problems.append(f"{name} is in no layer")
        for target, line in imports(path, name, known, package):
            where = f"{path.relative_to(root.parent)}:{line}"
            if target == package and name != package:
                problems.append(f"{where}: {name} imports the package itself ({package})")
                continue
            if target == name:
                continue
            graph[name].add(target)
            theirs = layer_of(target, layers)
            if own is not None and theirs is not None and theirs > own:
                problems.append(
                    f"{where}: {name} ({layers[own][0]}) imports {target} ({layers[theirs][0]})"
                )
            for prefix in forbidden.get(name, ()):
                if target.startswith(prefix):
                    problems.append(f"{where}: {name} must not import {target}")
    problems += [f"import cycle: {' -> '.join(cycle)}" for cycle in cycles(graph)]
    return problems


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each as a cycle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(graph.get(node, ())):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return components


def test_the_package_keeps_its_import_contract():
    assert check(PACKAGE, LAYERS, FORBIDDEN) == []


def test_every_layer_names_modules_that_exist():
    names = set(modules(PACKAGE))
    for _, prefixes in LAYERS:
        for prefix in prefixes:
            assert any(name == prefix or name.startswith(prefix + ".") for name in names), prefix


def write(root: Path, files: dict[str, str]) -> Path:
    for relative, text in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


TOY_LAYERS = (("low", ("toy.low",)), ("high", ("toy.high",)))


@pytest.mark.parametrize(
    ("files", "expected"),
    [
        # A lower layer importing a higher one, at the top of a module or inside a function.
        ({"low/a.py": "from toy.high import b\n"}, r"toy.low.a \(low\) imports toy.high.b"),
        ({"low/a.py": "def f():\n    import toy.high.b\n"}, r"imports toy.high.b \(high\)"),
        # A cycle within one layer.
        (
            {"high/b.py": "from toy.high import c\n", "high/c.py": "from toy.high.b import x\n"},
            r"import cycle: toy.high.b -> toy.high.c",
        ),
        # A relative import that climbs.
        ({"low/a.py": "from ..high import b\n"}, r"toy.low.a \(low\) imports toy.high.b"),
        # The package's own __init__, imported from inside.
        ({"high/b.py": "import toy\n"}, r"imports the package itself"),
        # A module no layer holds.
        ({"elsewhere.py": ""}, r"toy.elsewhere is in no layer"),
        # A module barred from importing its neighbours.
        ({"high/b.py": "from toy.high import c\n"}, r"toy.high.b must not import toy.high.c"),
    ],
)
def test_the_contract_catches_each_kind_of_violation(tmp_path, files, expected):
    toy = {
        "__init__.py": "",
        "low/__init__.py": "",
        "high/__init__.py": "",
        "high/b.py": "",
        "high/c.py": "",
        **files,
    }
    root = write(tmp_path / "toy", toy)
    problems = check(root, TOY_LAYERS, {"toy.high.b": ("toy.high.c",)})
    assert any(re.search(expected, problem) for problem in problems), problems


def test_a_clean_toy_package_passes(tmp_path):
    root = write(
        tmp_path / "toy",
        {
            "__init__.py": "from toy.high import b\n",
            "low/__init__.py": "",
            "low/a.py": "import numpy\n",
            "high/__init__.py": "",
            "high/b.py": "from toy.low import a\nfrom toy.low.a import thing\n",
        },
    )
    assert check(root, TOY_LAYERS, {}) == []
