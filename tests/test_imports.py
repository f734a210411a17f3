"""The package's import graph: no module imports itself through others, and hostsched never imports clsdf.

Read from the source with ``ast``, every import counted wherever it sits (a function-level import is a circle
put off to run time, not broken), except those under ``if TYPE_CHECKING:``, which never run. Issue 15 broke
the two circles of its time (render, accel and perbox; scene, animation and codegen) by moving
``scene_bounds`` to accel and the rotation convention to clsdf/transform.py.
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.conftest import REPO

PACKAGES = ("clsdf", "hostsched", "kernels")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _type_checking_only(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def _imports(source: str, name: str, is_package: bool, modules: set[str]) -> set[str]:
    """The package modules that module ``name`` (its ``source``) imports at any level."""
    pkg = name if is_package else name.rpartition(".")[0]
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _type_checking_only(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            for a in node.names:
                out.add(a.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            for a in node.names:  # ``from . import accel`` names a module
                out.add(f"{mod}.{a.name}")
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(source, name))
    resolved = set()
    for m in out:
        while m and m not in modules:  # ``from clsdf.x import f``: the module is clsdf.x
            m = m.rpartition(".")[0]
        if m and m != name:
            resolved.add(m)
    return resolved


def _graph() -> dict[str, set[str]]:
    files = [p for pkg in PACKAGES for p in sorted((REPO / pkg).rglob("*.py"))]
    modules = {_module_name(p) for p in files}
    # a package's __init__ is imported by every submodule import: leave packages out unless named directly
    return {
        _module_name(p): _imports(p.read_text(), _module_name(p), p.name == "__init__.py", modules)
        for p in files
    }


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def _package_free(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Edges to a package's own ``__init__`` dropped (``from .x import y`` inside a package is not a circle)."""
    return {m: {d for d in deps if not (m.startswith(d + ".") and d in graph)} for m, deps in graph.items()}


def test_no_import_circles():
    cycles = _cycles(_package_free(_graph()))
    assert not cycles, "import circles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_hostsched_never_imports_clsdf():
    bad = {m: sorted(d for d in deps if d.split(".")[0] == "clsdf") for m, deps in _graph().items()}
    assert not {m: d for m, d in bad.items() if m.startswith("hostsched") and d}


def test_the_finder_sees_a_circle_and_a_lazy_import():
    """The checker itself: a function-level import closes a circle; a TYPE_CHECKING one does not."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    mods = {"clsdf", "clsdf.scene", "clsdf.render", "clsdf.accel", "clsdf.transform"}
    src = (
        "from typing import TYPE_CHECKING\nfrom . import transform\nif TYPE_CHECKING:\n    import clsdf.scene\n"
        "def f():\n    from .render import Renderer\n    from clsdf import accel\n"
    )
    assert _imports(src, "clsdf.perbox", False, mods) == {
        "clsdf",
        "clsdf.transform",
        "clsdf.render",
        "clsdf.accel",
    }
