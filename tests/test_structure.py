"""The package's layering, read from its source: which ecd_robot module imports which.

`import_graph` builds the graph once for every rule here; a rule is a function of that graph
(a set of layers that must not form an import cycle, or a layer that must not reach another).
The whole package is layered (the README's Layout section lists the same layers): a module
imports only from its own layer or one below, and there is no import cycle anywhere. The task
world needs no MuJoCo, and the real-arm path never reaches the MuJoCo scene building.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections import deque
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "ecd_robot"

# The learning half: none of its modules may sit on an import cycle.
LEARNING = (
    "ecd_robot.config",
    "ecd_robot.continual",
    "ecd_robot.rl",
    "ecd_robot.distill",
    "ecd_robot.envs",
)
# A lower layer never imports a higher one, directly or through another module.
BELOW = {
    "ecd_robot.rl": ("ecd_robot.config", "ecd_robot.continual"),
    "ecd_robot.distill": ("ecd_robot.config", "ecd_robot.continual"),
    "ecd_robot.envs": ("ecd_robot.continual",),
}

# Every layer of the package, bottom to top; a module belongs to the layer one of whose
# prefixes it starts with (the package's own `__init__` is the base).
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("base", ("ecd_robot.errors", "ecd_robot.outputs", "ecd_robot.option_limits")),
    ("world", ("ecd_robot.world",)),
    ("robot", ("ecd_robot.robot",)),
    ("perception", ("ecd_robot.perception", "ecd_robot.recording")),
    ("drivers", ("ecd_robot.drivers",)),
    ("sim", ("ecd_robot.sim", "ecd_robot.emulator")),
    ("control", ("ecd_robot.control",)),
    ("learning", (*LEARNING, "ecd_robot.policy")),
    ("deploy", ("ecd_robot.deploy",)),
    ("apps", ("ecd_robot.release", "ecd_robot.viewer", "ecd_robot.experiments")),
    ("cli", ("ecd_robot.cli",)),
]


def layer_of(module: str) -> int:
    if module == "ecd_robot":
        return 0
    for rank, (_, prefixes) in enumerate(LAYERS):
        if in_layer(module, prefixes):
            return rank
    raise AssertionError(f"{module} belongs to no layer: add it to LAYERS and the README")


def module_name(root: Path, path: Path) -> str:
    """`root/a/b.py` -> `<root name>.a.b`; a package's `__init__.py` is the package."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imported_names(node: ast.Import | ast.ImportFrom, package: str) -> list[str]:
    """Every dotted name an import statement may refer to (modules or names in modules)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:  # relative: `from . import x` in package p is p.x
        anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
        base = ".".join([*anchor, base] if base else anchor)
    return [base, *(f"{base}.{alias.name}" for alias in node.names)]


def import_graph(root: Path) -> dict[str, set[str]]:
    """Module -> the modules of the package at `root` (a directory with `__init__.py`) it
    imports, for every module under it.

    Imports at module level and inside functions, classes or `if TYPE_CHECKING:` all count (a
    function's import is a dependency all the same, only a later one). `from a.b import c` is
    an edge to `a.b.c` when that is a module, and to `a.b` in any case. Importing `a.b.c` also
    runs the `__init__` of package `a.b`: an edge too, unless that package contains the
    importer (it is then already being imported). Namespace packages (no `__init__.py`) are
    no modules and have no edges.
    """
    root = Path(root)
    files = {module_name(root, p): p for p in sorted(root.rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for name in _imported_names(node, package):
                while name and name not in files:  # a function or class: its module
                    name = name.rpartition(".")[0]
                while name:  # the module, then the packages above it
                    if name in files and name != module and not module.startswith(name + "."):
                        deps.add(name)
                    name = name.rpartition(".")[0]
        graph[module] = deps
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The graph's import cycles: its strongly connected components of more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[set[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm; the graph is ~150 modules deep at most
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(component)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def in_layer(module: str, layers: tuple[str, ...]) -> bool:
    return any(module == layer or module.startswith(layer + ".") for layer in layers)


def import_path(graph: dict[str, set[str]], start: str, targets: tuple[str, ...]) -> list[str]:
    """The shortest import chain from `start` to a module of `targets`; [] if none."""
    came_from: dict[str, str | None] = {start: None}
    queue = deque([start])
    while queue:
        v = queue.popleft()
        if v != start and in_layer(v, targets):
            chain = [v]
            while (prev := came_from[chain[-1]]) is not None:
                chain.append(prev)
            return chain[::-1]
        for w in sorted(graph.get(v, ())):
            if w not in came_from:
                came_from[w] = v
                queue.append(w)
    return []


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph(PACKAGE)


def test_the_learning_half_has_no_import_cycle(graph):
    on_cycles = [sorted(c) for c in import_cycles(graph) if any(in_layer(m, LEARNING) for m in c)]
    assert on_cycles == [], f"import cycles through the learning half: {on_cycles}"


@pytest.mark.parametrize("layer", sorted(BELOW))
def test_lower_layers_never_import_higher_ones(graph, layer):
    chains = []
    for module in sorted(graph):
        if in_layer(module, (layer,)):
            chain = import_path(graph, module, BELOW[layer])
            if chain:
                chains.append(" -> ".join(chain))
    assert chains == [], f"{layer} reaches {', '.join(BELOW[layer])}: {chains}"


def test_every_module_has_a_layer_and_imports_only_downwards(graph):
    name = lambda module: f"{module} ({LAYERS[layer_of(module)][0]})"  # noqa: E731
    upward = [
        f"{name(module)} imports {name(dep)}"
        for module, deps in sorted(graph.items())
        for dep in sorted(deps)
        if layer_of(dep) > layer_of(module)
    ]
    assert upward == [], "\n".join(upward)


def test_there_is_no_import_cycle_anywhere(graph):
    assert [sorted(c) for c in import_cycles(graph)] == []


def test_the_task_world_needs_no_mujoco():
    for path in (PACKAGE / "world").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = _imported_names(node, "ecd_robot.world")
                assert not any(n.split(".")[0] == "mujoco" for n in names), path


def test_the_real_arm_path_never_reaches_the_scene_building(graph):
    assert import_path(graph, "ecd_robot.deploy.hardware", ("ecd_robot.sim",)) == []


def test_the_graph_counts_function_level_and_relative_imports(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from . import leaf\n")
    (pkg / "sub" / "leaf.py").write_text("import os\nfrom pkg.top import VALUE\n")
    (pkg / "top.py").write_text(
        "VALUE = 1\n\ndef later():\n    from pkg.sub.leaf import x\n    import pkg.other\n"
    )
    (pkg / "other.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                  "    from .top import VALUE\n")  # fmt: skip
    graph = import_graph(pkg)
    assert graph == {
        "pkg": set(),
        "pkg.sub": {"pkg.sub.leaf"},
        "pkg.sub.leaf": {"pkg.top"},
        "pkg.top": {"pkg.sub.leaf", "pkg.sub", "pkg.other"},
        "pkg.other": {"pkg.top"},
    }
    assert [sorted(c) for c in import_cycles(graph)] == [
        ["pkg.other", "pkg.sub", "pkg.sub.leaf", "pkg.top"]
    ]
    assert import_path(graph, "pkg.sub.leaf", ("pkg.other",)) == [
        "pkg.sub.leaf", "pkg.top", "pkg.other"
    ]  # fmt: skip


def test_the_real_graph_sees_imports_inside_functions(graph):
    # experiments.sweep_spec imports the registry inside `expand` only (torch is heavy).
    assert "ecd_robot.continual.registry" in graph["ecd_robot.experiments.sweep_spec"]


def test_errors_import_nothing_heavy():
    """Every module imports errors; it must stay cheap (no torch)."""
    code = "import sys, ecd_robot.errors; print(sorted({'torch', 'mujoco'} & set(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=PACKAGE.parent, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
