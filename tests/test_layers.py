"""The architecture as a test: imports point down the layers, and nothing imports in a circle.

Every `import` in the three packages is read with `ast` (including imports inside functions,
which run later but still tie the modules together; not those under `if TYPE_CHECKING:`).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gpn_hil", "robot_emulator", "tracking")

LOWER = {
    "gpn_hil",
    "gpn_hil.compute",
    "gpn_hil.robot",
    "gpn_hil.throw",
    "gpn_hil.motion",
    "gpn_hil.interface",
}
# Which layers each layer may import (besides itself). "gpn_hil" is the package's own small
# root modules: files, shipped, provenance, orphans.
ALLOWED: dict[str, set[str]] = {
    "gpn_hil": set(),
    # Engines run functions they are handed; they know nothing of what they run (their
    # workers watch their parent with the root's gpn_hil.orphans).
    "gpn_hil.compute": {"gpn_hil"},
    "gpn_hil.robot": {"gpn_hil"},
    "gpn_hil.throw": {"gpn_hil", "gpn_hil.robot"},
    "gpn_hil.motion": {"gpn_hil", "gpn_hil.robot", "gpn_hil.throw"},
    "gpn_hil.interface": {"gpn_hil", "gpn_hil.robot", "gpn_hil.throw", "gpn_hil.motion"},
    "robot_emulator": LOWER,
    "tracking": LOWER,
    # Training keeps a generator's throws feasible by the refiner's proxies (its gradients).
    "gpn_hil.learning": LOWER | {"robot_emulator", "gpn_hil.planning"},
    "gpn_hil.planning": LOWER,
    "gpn_hil.drivers": LOWER,
    "gpn_hil.hil": LOWER | {"gpn_hil.learning", "gpn_hil.planning", "gpn_hil.drivers"},
    # The console is an operator client: it uses the hil layer's Operator and ArmCommands.
    "gpn_hil.console": LOWER | {"gpn_hil.hil"},
    # Experiment 1r throws through running stacks (gpn_hil.hil's local stack and operator).
    "gpn_hil.experiments": LOWER
    | {"gpn_hil.learning", "gpn_hil.planning", "gpn_hil.hil", "robot_emulator", "tracking"},
    "gpn_hil.cli": LOWER
    | {
        "gpn_hil.learning",
        "gpn_hil.planning",
        "gpn_hil.drivers",
        "gpn_hil.hil",
        "gpn_hil.console",
        "gpn_hil.experiments",
        "robot_emulator",
        "tracking",
    },
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {
        _module_name(path): path
        for package in PACKAGES
        for path in sorted((ROOT / package).rglob("*.py"))
    }


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imported(tree: ast.AST, modules: dict[str, Path]) -> set[str]:
    """The project modules `tree` imports."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                submodule = f"{node.module}.{alias.name}"
                found.add(submodule if submodule in modules else node.module)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return {name for name in found if name in modules}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = _modules()
    return {
        name: _imported(ast.parse(path.read_text(), str(path)), modules) - {name}
        for name, path in modules.items()
    }


def layer_of(module: str) -> str:
    """The layer a module belongs to: the longest `ALLOWED` key that prefixes it."""
    candidates = [layer for layer in ALLOWED if module == layer or module.startswith(layer + ".")]
    return max(candidates, key=len)


def test_every_module_belongs_to_a_declared_layer(graph: dict[str, set[str]]) -> None:
    stray = [m for m in graph if m.count(".") > 1 and layer_of(m) == "gpn_hil"]
    assert not stray, f"sub-packages not in ALLOWED: {stray}"


def test_imports_point_down_the_layers(graph: dict[str, set[str]]) -> None:
    wrong = sorted(
        f"{module} ({layer_of(module)}) imports {target} ({layer_of(target)})"
        for module, targets in graph.items()
        for target in targets
        if layer_of(target) != layer_of(module)
        and layer_of(target) not in ALLOWED[layer_of(module)]
    )
    assert not wrong, "\n".join(wrong)


def test_nothing_imports_the_cli(graph: dict[str, set[str]]) -> None:
    users = sorted(
        module
        for module, targets in graph.items()
        if layer_of(module) != "gpn_hil.cli" and any(layer_of(t) == "gpn_hil.cli" for t in targets)
    )
    assert not users


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in edges.get(node, ()):
            if target not in index:
                connect(target)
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
                found.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            connect(node)
    return found


def test_no_module_import_cycles(graph: dict[str, set[str]]) -> None:
    assert _cycles(graph) == []


def test_no_layer_import_cycles(graph: dict[str, set[str]]) -> None:
    layers: dict[str, set[str]] = {}
    for module, targets in graph.items():
        layers.setdefault(layer_of(module), set()).update(
            layer_of(t) for t in targets if layer_of(t) != layer_of(module)
        )
    assert _cycles(layers) == []


def test_the_cycle_finder_finds_cycles() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
