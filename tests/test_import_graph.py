"""Imports flow one way: kernels -> solvers / optim -> robust -> entry points -> front ends.

Parses every module of the package with ``ast`` (nothing is imported), builds the graph of
imports between gavision modules (top level and inside functions) and fails on

* an import of a module from a higher layer (a back edge against ``LAYERS``),
* an import cycle (also between modules of one layer),
* an import of a gavision module inside a function (lazy imports hide cycles; only
  optional third-party dependencies such as torch, scipy, cv2, pycolmap may be imported
  lazily).

``KNOWN`` lists the exceptions that remain in modules owned by other contributors, each
with the reason; the integrator removes an entry once that module is fixed (the test also
fails when an exception is listed but no longer occurs, so the list cannot go stale).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "gavision"

# layer of each module (prefix match, longest first); lower layers never import higher ones
LAYERS: dict[str, int] = {
    # 0: plumbing, no geometry
    "gavision._version": 0,
    "gavision.errors": 0,
    "gavision.status": 0,
    "gavision._backend": 0,
    "gavision._native": 0,
    # 1: kernels (reference formulas, dispatch, tuning)
    "gavision.kernels": 1,
    # 2: value types and checks built on the kernels
    "gavision.algebra": 2,
    "gavision.rotor": 2,
    "gavision.losses": 2,
    "gavision.validation": 2,
    "gavision.metrics": 2,
    "gavision.interpolate": 2,
    "gavision.integrate": 2,
    "gavision.camera": 2,
    "gavision.results": 2,
    # 3: solvers and optimisers (no validation, no RANSAC)
    "gavision.solvers": 3,
    "gavision.optim": 3,
    # 4: robust estimation
    "gavision.robust": 4,
    # 5: entry points
    "gavision.registration": 5,
    "gavision.absolute_pose": 5,
    "gavision.two_view": 5,
    "gavision.pose": 2,
    "gavision.ga_reference": 2,
    "gavision.primitives": 2,
    "gavision.motor": 2,
    "gavision.motor_estimation": 5,
    "gavision.pnpl": 5,
    "gavision.generalized": 5,
    "gavision.generalized_relative": 5,
    # 6: front ends
    "gavision.cli": 6,
    "gavision.cv": 6,
    "gavision.colmap": 6,
    "gavision.cv_two_view": 6,
    "gavision.colmap_two_view": 6,
    "gavision.batching": 6,
    "gavision.synth": 6,
    "gavision._extras": 6,
    "gavision.dask": 6,
    "gavision.io": 6,
    "gavision.autograd": 6,
    "gavision": 6,  # the package __init__ (lazy public names)
}

# (kind, importer, imported): exceptions in modules this restructure does not own
KNOWN: set[tuple[str, str, str]] = set()


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _resolve(mod: str, is_pkg: bool, node: ast.ImportFrom | ast.Import, known: set[str]) -> list[str]:
    """Names of the gavision modules an import statement loads."""
    out = []
    if isinstance(node, ast.Import):
        for a in node.names:
            if a.name == "gavision" or a.name.startswith("gavision."):
                out.append(a.name)
        return out
    if node.level:
        base = mod.split(".") if is_pkg else mod.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if not (target == "gavision" or target.startswith("gavision.")):
        return out
    subs = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in known]
    return subs if subs else [target]


def _layer(mod: str) -> int:
    best = None
    for prefix, layer in LAYERS.items():
        if mod == prefix or mod.startswith(prefix + "."):
            if best is None or len(prefix) > len(best[0]):
                best = (prefix, layer)
    assert best is not None, f"{mod}: add it to LAYERS in tests/test_import_graph.py"
    return best[1]


def _graph():
    mods = _modules()
    known = set(mods)
    edges: dict[str, set[str]] = {m: set() for m in mods}
    lazy: set[tuple[str, str]] = set()
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        is_pkg = path.name == "__init__.py"

        def visit(node: ast.AST, in_func: bool) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    for target in _resolve(mod, is_pkg, child, known):
                        if target == mod:
                            continue
                        edges[mod].add(target)
                        if in_func:
                            lazy.add((mod, target))
                f = in_func or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                visit(child, f)

        visit(tree, False)
    return mods, edges, lazy


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in edges:
                continue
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

    for v in sorted(edges):
        if v not in index:
            strong(v)
    return out


def _package_edge(a: str, b: str) -> bool:
    # a package's __init__ re-exporting its own submodules (and a submodule reached
    # through its package) is not a layering question
    return b.startswith(a + ".") or a.startswith(b + ".")


def _violations() -> set[tuple[str, str, str]]:
    mods, edges, lazy = _graph()
    found: set[tuple[str, str, str]] = set()
    for a, targets in edges.items():
        for b in targets:
            if b not in mods or _package_edge(a, b):
                continue
            if _layer(b) > _layer(a):
                found.add(("back", a, b))
    for a, b in lazy:
        found.add(("lazy", a, b))
    pruned = {a: {b for b in t if not _package_edge(a, b) and b in mods} for a, t in edges.items()}
    for comp in _cycles(pruned):
        found.add(("cycle", comp[0], comp[1]) if len(comp) == 2 else ("cycle", *comp[:2]))
    return found


def test_every_module_has_a_layer():
    for mod in _modules():
        _layer(mod)


def test_no_back_edges_cycles_or_lazy_imports():
    found = _violations()
    new = sorted(found - KNOWN)
    assert not new, "import-graph violations (fix them, do not list them):\n" + "\n".join(
        f"  {k}: {a} -> {b}" for k, a, b in new
    )


def test_known_exceptions_still_exist():
    # an exception that was fixed must leave KNOWN, so the list stays honest
    stale = sorted(KNOWN - _violations())
    assert not stale, "remove these fixed entries from KNOWN: " + ", ".join(map(str, stale))


@pytest.mark.parametrize("mod", ["gavision.robust.core", "gavision.robust.estimators",
                                 "gavision.registration", "gavision.absolute_pose",
                                 "gavision.optim.lm_pose", "gavision.kernels.dispatch"])
def test_graph_sees_the_restructured_modules(mod):
    # guard against a parser that silently finds nothing
    _, edges, _ = _graph()
    assert edges[mod], mod
