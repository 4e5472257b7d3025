"""The package's shape: imports point down the layer order, never up, and never in a circle.

The layer order is written once, here (``LAYERS``), and drawn in docs/architecture.md. Every import
of every module counts, also those inside functions (an import placed in a function to hide a cycle
is still an arrow). A module may import modules of its own layer or of lower layers; within one
layer the imports must not form a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "src" / "crazympc"

#: Lowest first. A module belongs to the layer of the longest prefix that names it.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("crazympc.errors", "crazympc.records"),
    ("crazympc.params", "crazympc.integrators"),
    ("crazympc.dynamics",),
    ("crazympc.setpoint",),
    ("crazympc.firmware", "crazympc.ocp", "crazympc.references"),
    ("crazympc.transcription",),
    ("crazympc.solvers",),
    ("crazympc.controller", "crazympc.estimation", "crazympc.flight_options"),
    ("crazympc.baselines",),
    ("crazympc.sim",),
    ("crazympc.virtual_cf",),
    ("crazympc.config",),
    ("crazympc.runner", "crazympc.results", "crazympc.baselines.run"),
    ("crazympc.crazyflie", "crazympc.mcu"),
    ("crazympc.experiments",),
    ("crazympc.cli", "crazympc.__main__"),
)


def module_name(path: Path, root: Path = PACKAGE) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str, layers=LAYERS) -> int | None:
    best, best_len = None, -1
    for index, prefixes in enumerate(layers):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    return best


def imports_of(path: Path, module: str, known: set[str]) -> set[str]:
    """The package modules ``module`` imports anywhere in its source (functions included)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            names = [target] + [f"{target}.{alias.name}" for alias in node.names]
        for name in names:
            # the deepest package module the name refers to
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != module:
                found.add(name)
    return found


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    paths = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    known = set(paths)
    graph = {}
    for mod, path in paths.items():
        deps = imports_of(path, mod, known)
        # importing a submodule imports its package's __init__ too; a package's own face is exempt
        graph[mod] = {d for d in deps if not mod.startswith(d + ".")}
    return graph


def upward_imports(graph: dict[str, set[str]], layers=LAYERS) -> list[str]:
    bad = []
    for mod, deps in sorted(graph.items()):
        mine = layer_of(mod, layers)
        for dep in sorted(deps):
            theirs = layer_of(dep, layers)
            if mine is not None and theirs is not None and theirs > mine:
                bad.append(f"{mod} (layer {mine}) imports {dep} (layer {theirs})")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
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


def test_every_module_has_a_layer():
    missing = [m for m in import_graph() if layer_of(m) is None and m != "crazympc"]
    assert missing == [], f"modules without a layer in LAYERS: {missing}"


def test_no_module_imports_a_higher_layer():
    bad = upward_imports(import_graph())
    assert bad == [], "upward imports:\n" + "\n".join(bad)


def test_no_import_cycles():
    found = cycles(import_graph())
    assert found == [], f"import cycles: {found}"


def _write(root: Path, files: dict[str, str]) -> Path:
    pkg = root / "crazympc"
    for rel, text in files.items():
        path = pkg / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return pkg


def test_the_checks_catch_an_upward_import_inside_a_function_and_a_cycle(tmp_path):
    pkg = _write(
        tmp_path,
        {
            "__init__.py": "",
            "dynamics.py": "def f():\n    from crazympc.cli import main\n",
            "cli.py": "from crazympc import dynamics\n",
            "sim/__init__.py": "",
            "sim/plant.py": "from .onboard import tick\n",
            "sim/onboard.py": "def g():\n    from crazympc.sim.plant import Plant\n",
        },
    )
    graph = import_graph(pkg)
    assert graph["crazympc.dynamics"] == {"crazympc.cli"}
    assert graph["crazympc.sim.plant"] == {"crazympc.sim.onboard"}
    assert upward_imports(graph) == ["crazympc.dynamics (layer 2) imports crazympc.cli (layer 15)"]
    assert sorted(cycles(graph)) == [
        ["crazympc.cli", "crazympc.dynamics"],
        ["crazympc.sim.onboard", "crazympc.sim.plant"],
    ]


@pytest.mark.parametrize("limit", [600])
def test_no_module_is_longer_than_the_limit(limit):
    long = {
        str(p.relative_to(PACKAGE)): n
        for p in PACKAGE.rglob("*")
        if p.suffix in {".py", ".c", ".h"} and (n := len(p.read_text(encoding="utf-8").splitlines())) > limit
    }
    assert long == {}, f"modules over {limit} lines: {long}"


def test_no_function_is_longer_than_80_lines():
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > 80:
                    long.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name} ({n} lines)")
    assert long == [], "functions over 80 lines:\n" + "\n".join(long)
