"""No import cycles in ``interferometer_gym`` and ``baselines``: the import graph, read with ``ast``, is acyclic.
The layers of docs/design.md §2 hold, and no module of either package outgrows :data:`MAX_MODULE_LINES`.

Every import counts, at module level or inside a function (a lazy import back is still a cycle in
the design), except those under ``if TYPE_CHECKING:``, which never run. Relative imports are
resolved; ``from package import name`` points at the submodule ``package.name`` when there is one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("interferometer_gym", "baselines")


def module_files() -> dict[str, Path]:
    """Module name -> file, for every module of :data:`PACKAGES` (``pkg/__init__.py`` is ``pkg``)."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imported_names(tree: ast.AST, module: str, is_package: bool) -> list[str]:
    """Absolute names of everything ``tree`` imports (``X`` and ``X.name`` for ``from X import name``)."""
    names: list[str] = []
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            names.append(target)
            names += [f"{target}.{alias.name}" for alias in node.names]
        stack.extend(ast.iter_child_nodes(node))
    return names


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of :data:`PACKAGES` it imports."""
    files = module_files()
    graph = {}
    for module, path in files.items():
        names = imported_names(ast.parse(path.read_text(), str(path)), module, path.name == "__init__.py")
        graph[module] = {name for name in names if name in files and name != module}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle ``[a, b, ..., a]`` of ``graph``, or None (depth-first search with an explicit path)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for start in sorted(graph):
        if state.get(start):
            continue
        path, iterators = [start], [iter(sorted(graph[start]))]
        state[start] = 1
        while path:
            nxt = next(iterators[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                iterators.pop()
            elif state.get(nxt) == 1:
                return [*path[path.index(nxt):], nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                iterators.append(iter(sorted(graph[nxt])))
    return None


def test_the_packages_have_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_interferometer_gym_never_imports_baselines():
    graph = import_graph()
    offenders = sorted(m for m, targets in graph.items() if m.startswith("interferometer_gym")
                       and any(t.startswith("baselines") for t in targets))
    assert not offenders, f"interferometer_gym modules importing baselines: {offenders}"


def test_the_family_table_is_a_leaf():
    assert import_graph()["interferometer_gym.families"] <= {"interferometer_gym.physics",
                                                             "interferometer_gym.validation"}


def test_the_validators_are_a_leaf():
    assert import_graph()["interferometer_gym.validation"] == set()


def test_the_model_kernels_are_a_leaf():
    """``likelihoods.py`` and ``chip_kernels.py`` both use them (docs/design.md §2)."""
    assert import_graph()["interferometer_gym.model_kernels"] == set()


@pytest.mark.parametrize("graph, cycle", [
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}}, ["a", "b", "c", "a"]),
    ({"a": {"b"}, "b": set(), "c": {"c2"}, "c2": {"c"}}, ["c", "c2", "c"]),
    ({"a": {"b", "c"}, "b": {"c"}, "c": set()}, None),
])
def test_find_cycle_finds_cycles_and_only_cycles(graph, cycle):
    assert find_cycle(graph) == cycle


def test_relative_and_lazy_imports_are_resolved():
    source = "from .b import x\nfrom ..pkg2 import mod\nimport top.level\ndef f():\n    from . import sibling\n"
    names = imported_names(ast.parse(source), "pkg.sub.a", is_package=False)
    assert {"pkg.sub.b", "pkg.sub.b.x", "pkg.pkg2", "pkg.pkg2.mod", "top.level", "pkg.sub.sibling"} <= set(names)
    typed = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .b import x\n"
    assert "pkg.sub.b" not in imported_names(ast.parse(typed), "pkg.sub.a", is_package=False)


def test_the_lab_is_the_packages_top_layer():
    """docs/design.md §2: ``interferometer_gym.lab`` sits below analysis, so nothing else in the package imports it."""
    graph = import_graph()
    lab = {m for m in graph if m == "interferometer_gym.lab" or m.startswith("interferometer_gym.lab.")}
    assert lab >= {"interferometer_gym.lab.session", "interferometer_gym.lab.server", "interferometer_gym.lab.latency"}
    importers = sorted(m for m, targets in graph.items()
                       if m.startswith("interferometer_gym") and m not in lab and targets & lab)
    assert not importers, f"modules above the lab layer importing it: {importers}"


#: The modules of ``interferometer_gym.evaluation`` in import order (docs/design.md §2): each imports only those before
#: it, none the package's ``__init__`` (which re-exports them all).
EVALUATION_LAYERS = ("protocol", "metrics", "resource", "results", "compat", "rollouts", "evaluator", "tracking")


def test_the_evaluation_modules_import_only_those_before_them():
    graph = import_graph()
    package = "interferometer_gym.evaluation"
    modules = [f"{package}.{name}" for name in EVALUATION_LAYERS]
    assert {m for m in graph if m.startswith(package + ".")} == set(modules), "a new evaluation module needs a layer"
    for i, module in enumerate(modules):
        inside = {t for t in graph[module] if t == package or t.startswith(package + ".")}
        assert inside <= set(modules[:i]), f"{module} imports {sorted(inside - set(modules[:i]))}, not before it"


#: The most lines a module of :data:`PACKAGES` may have: a longer one holds more than one concern; split it.
MAX_MODULE_LINES = 650


def test_no_library_module_is_over_the_line_limit():
    lengths = {module: len(path.read_text().splitlines()) for module, path in module_files().items()}
    too_long = {module: n for module, n in sorted(lengths.items()) if n > MAX_MODULE_LINES}
    assert not too_long, f"modules over {MAX_MODULE_LINES} lines (split them by concern): {too_long}"
