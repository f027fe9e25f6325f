"""The package's modules import one way: no circle among jaxmocap's own imports.

The graph is read from the source with ``ast`` (nothing is imported): an edge for every
``import`` and ``from ... import`` of a jaxmocap module, absolute or relative, wherever it
stands (a function-level import that runs back up a floor is a circle too, only a deferred
one). ``from pkg import name`` is an edge to ``pkg.name`` where that is a module, else to
``pkg`` (its ``__init__``). Importing a submodule also runs its parents' ``__init__``; those
implicit edges are left out (every package's ``__init__`` imports its own submodules).
"""

from __future__ import annotations

import ast
import warnings
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "jaxmocap"


def module_files(root: Path = PACKAGE) -> dict[str, Path]:
    """``{dotted module name: file}`` of every module of the package (packages by ``__init__``)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """``{module: modules of the package it imports}`` (see the module docstring)."""
    files = module_files(root)
    top = root.name
    graph: dict[str, set[str]] = {name: set() for name in files}
    for name, path in files.items():
        is_pkg = path.name == "__init__.py"
        package = name if is_pkg else name.rpartition(".")[0]
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                for a in node.names:
                    sub = f"{mod}.{a.name}"
                    targets.append(sub if sub in files else mod)
            for t in targets:
                if t != top and not t.startswith(top + "."):
                    continue
                # "import a.b.c" of a name that is not a module file: its deepest module
                while t not in files and "." in t:
                    t = t.rpartition(".")[0]
                if t in files:
                    graph[name].add(t)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles: strongly connected components with more than one module, or a
    module importing itself (Tarjan's algorithm, iterative), each sorted, in sorted order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1 or v in graph[v]:
                        out.append(sorted(comp))
    return sorted(out)


def test_the_graph_sees_relative_and_deferred_imports():
    g = import_graph()
    # relative, module level
    assert "jaxmocap.orientation._common" in g["jaxmocap.orientation._madgwick"]
    # "from . import x" and "from .. import x" of modules, and of names in an __init__
    assert "jaxmocap._rotations" in g["jaxmocap.rotations"]
    assert "jaxmocap.rotations" in g["jaxmocap"]
    assert "jaxmocap.orientation" in g["jaxmocap.pipeline"]


def test_cycles_finds_a_circle_and_a_self_import():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"d"}, "e": {"a"}}
    assert cycles(g) == [["a", "b", "c"], ["d"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


# Circles known and not yet undone would be listed here (reported as a warning), so that a new
# one fails the test; none remain.
KNOWN_CIRCLES: list[list[str]] = []


def test_no_import_circles():
    found = cycles(import_graph())
    new = [c for c in found if c not in KNOWN_CIRCLES]
    assert not new, "import circles in jaxmocap: " + "; ".join(" <-> ".join(c) for c in new)
    known = [c for c in found if c in KNOWN_CIRCLES]
    if known:
        warnings.warn(
            "known import circles remain: " + "; ".join(" <-> ".join(c) for c in known),
            stacklevel=1,
        )


def test_orientation_and_displacement_import_one_way():
    found = cycles(import_graph())
    ours = ("jaxmocap.orientation", "jaxmocap.displacement")
    touched = [c for c in found if any(m == p or m.startswith(p + ".") for m in c for p in ours)]
    assert not touched, touched
