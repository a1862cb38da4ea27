"""The package's layering, read from the source with ``ast`` (nothing is imported).

The layers are those of the diagram in docs/architecture.md ("## Layers"), the one place they are
written: each row names its packages (``bench/``), continuation lines belong to the row above, the
top row is the highest. Checked: every package is on exactly one row; no package imports one on a
higher row (module-level and function-level imports); no cycle among the modules' module-level
imports; no module over 500 lines.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path
from typing import Dict, Iterator, List, Set, Tuple

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fluonerf_ns"
ARCHITECTURE = ROOT / "docs" / "architecture.md"
MAX_MODULE_LINES = 500


def diagram_layers(text: str) -> Dict[str, int]:
    """Package -> row of the architecture's layer diagram (0 the lowest)."""
    section = text.split("## Layers", 1)[1]
    block = section.split("```", 2)[1]
    rows: List[List[str]] = []
    for line in block.splitlines():
        bare = re.sub(r"\([^)]*\)", "", line)  # what a package does, in brackets, may name folders too
        names = re.findall(r"(?<![\w/.-])([a-z_]+)/", bare)
        if not names:
            continue
        label = bare[: bare.index(names[0] + "/")].strip()
        if label or not rows:
            rows.append([])
        rows[-1].extend(names)
    layers: Dict[str, int] = {}
    for height, names in enumerate(reversed(rows)):
        for name in names:
            assert name not in layers, f"{name}/ is on two rows of the layer diagram"
            layers[name] = height
    return layers


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> Dict[str, Path]:
    return {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def _type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def imports(path: Path, name: str) -> Iterator[Tuple[str, bool]]:
    """(imported module, at module level) for every import of the package in the module ``name``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def walk(node: ast.AST, top: bool) -> Iterator[Tuple[str, bool]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                for alias in child.names:
                    yield alias.name, top
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    anchor = package.split(".")
                    anchor = anchor[: len(anchor) - (child.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                for alias in child.names:
                    yield f"{base}.{alias.name}", top  # a module, or an attribute of ``base`` (resolved below)
            elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                yield from walk(child, False)
            elif isinstance(child, ast.If) and _type_checking(child):
                yield from walk(child, False)  # never executed: not part of the import order
            else:
                yield from walk(child, top)

    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    yield from walk(tree, True)


def import_graph() -> Dict[str, Dict[str, bool]]:
    """Module -> {imported module of the package: whether some import of it is at module level}."""
    known = modules()
    graph: Dict[str, Dict[str, bool]] = {}
    for name, path in known.items():
        edges: Dict[str, bool] = {}
        for target, top in imports(path, name):
            if not (target == "fluonerf_ns" or target.startswith("fluonerf_ns.")):
                continue
            while target not in known:  # ``from a.b import c``: c an attribute of a.b
                target = target.rpartition(".")[0]
            if target != name:
                edges[target] = edges.get(target, False) or top
        graph[name] = edges
    return graph


def package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def layer_violations(graph: Dict[str, Dict[str, bool]], layers: Dict[str, int]) -> List[str]:
    found = []
    for module, edges in graph.items():
        for target in edges:
            low, high = package_of(module), package_of(target)
            if low and high and low != high and layers[high] > layers[low]:
                found.append(f"{module} ({low}/, row {layers[low]}) imports {target} ({high}/, row {layers[high]})")
    return found


def cycles(graph: Dict[str, Dict[str, bool]]) -> List[List[str]]:
    """The module-level import cycles (one path each), by depth-first search."""
    found: List[List[str]] = []
    state: Dict[str, int] = {}
    stack: List[str] = []

    def visit(module: str) -> None:
        state[module] = 1
        stack.append(module)
        for target, top in graph[module].items():
            if not top:
                continue
            if state.get(target) == 1:
                found.append(stack[stack.index(target):] + [target])
            elif target not in state:
                visit(target)
        stack.pop()
        state[module] = 2

    for module in graph:
        if module not in state:
            visit(module)
    return found


def test_every_package_is_on_one_row_of_the_layer_diagram():
    layers = diagram_layers(ARCHITECTURE.read_text(encoding="utf-8"))
    packages = {path.parent.name for path in PACKAGE.glob("*/__init__.py")}
    assert packages == set(layers), f"not in the diagram: {sorted(packages - set(layers))}; not packages: {sorted(set(layers) - packages)}"


def test_no_package_imports_one_on_a_higher_row():
    layers = diagram_layers(ARCHITECTURE.read_text(encoding="utf-8"))
    violations = layer_violations(import_graph(), layers)
    assert not violations, "\n".join(violations)


def test_no_module_level_import_cycle():
    found = cycles(import_graph())
    assert not found, "\n".join(" -> ".join(cycle) for cycle in found)


def test_no_module_is_over_500_lines():
    long: Set[str] = {
        f"{name} ({count} lines)" for name, path in modules().items()
        if (count := len(path.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES
    }
    assert not long, sorted(long)


def test_the_checks_see_a_violation():
    """The checks themselves: an upward import, a cycle and a package missing from the diagram are found."""
    layers = {"spectra": 0, "lights": 1}
    graph = {"fluonerf_ns.spectra.grid": {"fluonerf_ns.lights.spec": False}, "fluonerf_ns.lights.spec": {"fluonerf_ns.spectra.grid": True}}
    assert layer_violations(graph, layers) == [
        "fluonerf_ns.spectra.grid (spectra/, row 0) imports fluonerf_ns.lights.spec (lights/, row 1)"
    ]
    assert cycles(graph) == []  # the upward import is in a function: not part of the import order
    graph["fluonerf_ns.spectra.grid"]["fluonerf_ns.lights.spec"] = True
    assert cycles(graph) == [["fluonerf_ns.spectra.grid", "fluonerf_ns.lights.spec", "fluonerf_ns.spectra.grid"]]
    diagram = "## Layers\n\n```\n top      b/ (x, docs/y.md)\n          c/\n bottom   a/\n```\n"
    assert diagram_layers(diagram) == {"a": 0, "b": 1, "c": 1}
