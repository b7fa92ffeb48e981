"""No import cycles inside lift_dl: the module graph (every ``import``/``from`` in a module,
those inside functions included, found with :mod:`ast`) must be acyclic."""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "lift_dl"


def module_name(path: Path, root: Path = PACKAGE) -> str:
    parts = [root.name, *path.relative_to(root).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, modules: set[str], root: Path = PACKAGE) -> set[str]:
    """The package's modules that ``path`` imports: ``from .x import y`` gives ``.x.y`` if that is
    a module, else ``.x``; and the packages above them (their ``__init__`` runs first), except
    the top package and the packages that hold ``path``."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:     # import a.b.c of a module a.b
                target = target.rpartition(".")[0]
            # importing a.b.c runs the packages a.b and a first (those above ``name`` already run)
            while target and target != root.name:
                if target != name and not name.startswith(target + "."):
                    found.add(target)
                target = target.rpartition(".")[0]
    return found


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """``{module: modules of the package it imports}``."""
    files = sorted(root.rglob("*.py"))
    modules = {module_name(p, root) for p in files}
    return {module_name(p, root): imports(p, modules, root) for p in files}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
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
            visit(v)
    return out


def test_finder_sees_a_cycle_inside_a_function(tmp_path):
    pkg = tmp_path / "lift_dl"
    (pkg / "a").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "__init__.py").write_text("from .x import f\n")
    (pkg / "a" / "x.py").write_text("def f():\n    from ..b import g\n")
    (pkg / "b.py").write_text("from lift_dl.a import x\nimport numpy\n")
    (pkg / "c.py").write_text("from . import b\n")
    graph = import_graph(pkg)
    assert graph["lift_dl.a.x"] == {"lift_dl.b"} and graph["lift_dl.c"] == {"lift_dl.b"}
    assert graph["lift_dl.b"] == {"lift_dl.a", "lift_dl.a.x"}    # the package a runs first
    assert cycles(graph) == [["lift_dl.a", "lift_dl.a.x", "lift_dl.b"]]


#: Cycles left on purpose (each through one import inside a function, outside issue 15); any
#: other cycle, or one of these grown by a module, fails. Remove an entry once it is broken.
KNOWN = [
    # LiftGeometry.from_dict builds a calibrated capture camera (configs/camera/capture.yaml)
    ["lift_dl.geometry", "lift_dl.io", "lift_dl.io.capture", "lift_dl.io.cube"],
    # LiftOperator._check uses recon._checks.as_float_tensor
    ["lift_dl.operator", "lift_dl.recon", "lift_dl.recon.backprojection", "lift_dl.recon.calibration",
     "lift_dl.recon.iterative"],
]


def test_lift_dl_has_no_new_import_cycles():
    graph = import_graph()
    assert len(graph) > 50 and "lift_dl.cli" in graph
    assert {"lift_dl.data.sources", "lift_dl.data.monitor"} <= set(graph)
    new = [c for c in cycles(graph) if c not in KNOWN]
    assert not new, "import cycles in lift_dl: " + "; ".join(" -> ".join(c) for c in new)
