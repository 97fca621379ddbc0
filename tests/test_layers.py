"""The package's import graph: no cycles, and layers that import only downwards.

The layers, lowest first, are the map of docs/architecture.md ("Dependencies between the
parts"). A module may import its own layer or any lower one; the one import that runs upwards is
named in ``UPWARD_ALLOWED`` with its reason, and the test fails on any other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "qpctrl"

#: module-name prefixes by layer, lowest first; the longest matching prefix wins
LAYERS: tuple[tuple[str, ...], ...] = (
    # the errors and the compiled kernels (Numba; they import no other part)
    ("qpctrl.errors", "qpctrl._paths", "qpctrl._validate", "qpctrl.qp.kernel", "qpctrl.qp.rows_kernel",
     "qpctrl._geometry", "qpctrl._kinematics", "qpctrl._selfmotion_kernel"),
    ("qpctrl.description", "qpctrl.spec", "qpctrl.params"),
    ("qpctrl.robot", "qpctrl.cooperative", "qpctrl.collision", "qpctrl.closed_form"),
    ("qpctrl.qp",),
    ("qpctrl.controller", "qpctrl.selfmotion", "qpctrl.safety"),
    ("qpctrl.io", "qpctrl.sim", "qpctrl.viz"),
    ("qpctrl.teleop",),
    ("qpctrl.authoring",),
    ("qpctrl.cli", "qpctrl.__main__", "qpctrl"),
)

#: (importer, imported): why this one import runs upwards
UPWARD_ALLOWED = {
    ("qpctrl.io.taskfile", "qpctrl.teleop.faults"):
        "the one task-file reader validates [[faults]] with the fault module's own parser",
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def import_graph() -> dict[str, set[str]]:
    """module -> the qpctrl modules it imports (anywhere in the file, lazy imports included)."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                # ``from pkg import sub`` imports the module pkg.sub (the package itself is
                # already initialised: a module's parent packages always are)
                subs = [f"{module}.{a.name}" for a in node.names if f"{module}.{a.name}" in mods]
                targets = subs if len(subs) == len(node.names) else [module, *subs]
            else:
                continue
            graph[name].update(t for t in targets if t in mods and t != name)
    return graph


def layer_of(module: str) -> int:
    best, layer = -1, -1
    for k, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best:
                best, layer = len(p), k
    return layer


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph()


def test_every_module_has_a_layer(graph):
    assert [m for m in graph if layer_of(m) < 0] == []


def test_the_package_has_no_import_cycle(graph):
    assert cycles(graph) == []


def test_imports_run_downwards_but_the_named_one(graph):
    upward = {(a, b) for a, targets in graph.items() for b in targets
              if layer_of(b) > layer_of(a) and not (a.startswith("qpctrl.") and b == "qpctrl")}
    assert upward - set(UPWARD_ALLOWED) == set()
    assert len(upward) <= 1


def test_the_checker_finds_a_cycle_and_an_upward_import():
    """The checks can fail: a made-up graph with a cycle and an upward edge."""
    g = {"qpctrl.robot": {"qpctrl.teleop.session"}, "qpctrl.teleop.session": {"qpctrl.robot"}}
    assert cycles(g) == [["qpctrl.robot", "qpctrl.teleop.session"]]
    assert layer_of("qpctrl.teleop.session") > layer_of("qpctrl.robot")
