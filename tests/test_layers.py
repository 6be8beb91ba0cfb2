"""The layers of docs/architecture.md hold: no module imports what its layer must not.

The rules are read from the table in docs/architecture.md ("Packages and who may import
whom"); the import graph from the source, with ``ast``: every ``import`` and ``from ... import``
of every module of the four packages, those inside functions included, relative imports
resolved, and ``importlib.import_module("...")`` with a literal name.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("stars", "sim", "scenarios", "evaluation")
DOC = ROOT / "docs" / "architecture.md"

KNOWN_EXCEPTIONS: dict[tuple[str, str], str] = {
    # (importing module, imported module): why it is tolerated for now. None today; a file
    # owned elsewhere that breaks a rule goes here, with its issue, until it is fixed.
}


@dataclass(frozen=True)
class Layer:
    name: str
    prefixes: tuple[str, ...]
    forbidden: tuple[str, ...]
    """Never imported, anywhere in the module."""
    forbidden_at_top: tuple[str, ...]
    """Not imported at module level (inside a function is allowed: the wiring layer's lazy imports)."""


@dataclass(frozen=True)
class Edge:
    module: str
    imported: str
    line: int
    in_function: bool


def parse_layers(text: str) -> list[Layer]:
    """The layer table: the first Markdown table whose header starts ``| layer | modules |``."""
    lines = text.splitlines()
    start = next(k for k, ln in enumerate(lines) if re.match(r"\|\s*layer\s*\|\s*modules\s*\|", ln))
    head = [c.strip() for c in lines[start].strip().strip("|").split("|")]
    col = {name: k for k, name in enumerate(head)}
    out = []
    for ln in lines[start + 2:]:
        if not ln.startswith("|"):
            break
        cells = [c.strip() for c in ln.strip().strip("|").split("|")]
        names = {c: tuple(re.findall(r"`([\w.]+)`", cells[col[c]]))
                 for c in ("modules", "must not import", "nor at module level")}
        out.append(Layer(cells[col["layer"]], names["modules"], names["must not import"],
                         names["nor at module level"]))
    return out


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(source: str, module: str, is_package: bool = False) -> list[Edge]:
    """Every import of a module's source (see the module docstring)."""
    tree = ast.parse(source)
    package = module if is_package else module.rpartition(".")[0]
    edges: list[Edge] = []

    def visit(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            names = []
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[:len(base) - (child.level - 1)]
                    stem = ".".join(base + ([child.module] if child.module else []))
                else:
                    stem = child.module
                # "from a import b" may import the module a.b: count both
                names = [stem] + [f"{stem}.{a.name}" for a in child.names if a.name != "*"]
            elif (isinstance(child, ast.Call) and isinstance(child.func, ast.Attribute)
                  and child.func.attr == "import_module" and child.args
                  and isinstance(child.args[0], ast.Constant) and isinstance(child.args[0].value, str)):
                names = [child.args[0].value]
            edges.extend(Edge(module, n, child.lineno, in_function) for n in names)
            visit(child, inside)

    visit(tree, False)
    return edges


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def layer_of(module: str, layers: list[Layer]) -> Layer | None:
    best = None
    for layer in layers:
        for p in layer.prefixes:
            if _within(module, p) and (best is None or len(p) > len(best[0])):
                best = (p, layer)
    return None if best is None else best[1]


def violations(edges: list[Edge], layers: list[Layer]) -> list[str]:
    """One line per offending import statement."""
    out, seen = [], set()
    for e in edges:
        layer = layer_of(e.module, layers)
        if layer is None or (e.module, e.imported) in KNOWN_EXCEPTIONS or (e.module, e.line) in seen:
            continue
        if any(_within(e.imported, f) for f in layer.forbidden):
            out.append(f"{e.module}:{e.line} imports {e.imported} ({layer.name} must not)")
        elif not e.in_function and any(_within(e.imported, f) for f in layer.forbidden_at_top):
            out.append(f"{e.module}:{e.line} imports {e.imported} at module level "
                       f"({layer.name} imports it only inside functions)")
        else:
            continue
        seen.add((e.module, e.line))
    return out


@pytest.fixture(scope="module")
def layers():
    return parse_layers(DOC.read_text())


@pytest.fixture(scope="module")
def graph():
    edges = []
    files = [f for pkg in PACKAGES for f in sorted((ROOT / pkg).rglob("*.py"))]
    for f in files:
        edges += imports_of(f.read_text(), module_name(f), is_package=f.name == "__init__.py")
    return files, edges


def test_the_table_states_the_rules_of_the_issue(layers):
    by = {layer.name: layer for layer in layers}
    assert set(by) == {"core", "wiring", "scenarios", "sim", "evaluation"}
    assert {"sim", "scenarios", "evaluation"} <= set(by["core"].forbidden)
    assert "evaluation" in by["sim"].forbidden
    assert {"sim", "evaluation"} <= set(by["scenarios"].forbidden)
    assert by["wiring"].forbidden == () and {"sim", "evaluation"} <= set(by["wiring"].forbidden_at_top)
    assert layer_of("stars.commands.quickstart", layers).name == "wiring"
    assert layer_of("stars.cli", layers).name == "wiring"
    assert layer_of("stars.train", layers).name == "core"
    assert layer_of("stars.clinic", layers).name == "core"  # a prefix is a whole module name


def test_no_module_imports_what_its_layer_must_not(layers, graph):
    files, edges = graph
    assert len(files) > 60 and all(layer_of(e.module, layers) for e in edges)
    assert violations(edges, layers) == []


def test_known_exceptions_are_still_needed(layers, graph):
    _, edges = graph
    present = {(e.module, e.imported) for e in edges}
    assert set(KNOWN_EXCEPTIONS) <= present, "an exception whose import is gone: remove it"


def test_the_scanner_sees_lazy_relative_and_dynamic_imports(layers):
    src = ("import numpy\n"
           "from . import graph\n"
           "def run():\n"
           "    import sim.generate\n"
           "    from evaluation.cli import evaluate\n"
           "    importlib.import_module('scenarios.cli')\n"
           "class A:\n"
           "    def f(self):\n"
           "        from ..sim import env\n")
    edges = imports_of(src, "stars.sub.mod")
    got = {(e.imported, e.in_function) for e in edges}
    assert ("stars.sub", False) in got and ("stars.sub.graph", False) in got
    assert ("sim.generate", True) in got and ("evaluation.cli", True) in got
    assert ("scenarios.cli", True) in got and ("stars.sim.env", True) in got
    bad = violations(edges, layers)
    assert len(bad) == 3 and all("core must not" in b for b in bad)
    # the same lazy imports are allowed in the wiring layer, not at its module level
    assert violations(imports_of(src, "stars.commands.x"), layers) == []
    top = imports_of("from evaluation.cli import evaluate\n", "stars.commands.x")
    assert violations(top, layers) == ["stars.commands.x:1 imports evaluation.cli at module level "
                                       "(wiring imports it only inside functions)"]
