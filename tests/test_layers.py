"""The package's layers, read from the source tree's import statements (every ``import``,
at module level or inside a function, since a lazy import is still a dependency):

* ``control/`` builds controllers from the vehicle's model and the shared interfaces only:
  it imports nothing of the simulated world (``plant``, ``sensors``, ``faults``), the loop
  (``sim``), the scenarios or the face;
* ``sim/`` drives any controller through the interfaces and imports nothing of ``control/``;
* no two modules import each other, directly or through others.
"""
from __future__ import annotations

import ast
from pathlib import Path

import quadmpc

ROOT = Path(quadmpc.__file__).parent

CONTROL_MAY_IMPORT = ("quadmpc.control", "quadmpc.interfaces", "quadmpc.vehicle", "quadmpc.so3", "quadmpc._nbvec",
                      "quadmpc.references", "quadmpc.extras")
"""What a controller is built from: itself, the shared interfaces, the vehicle's model, rotations,
the compiled vector helpers, the references it is asked to track and the error that names an
extra it needs (quadmpc.extras imports nothing)."""


def _module_name(path):
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root=ROOT):
    """{module: set of quadmpc modules it imports}; ``from .pkg import name`` counts as an
    import of ``pkg.name`` where that is a module, else of ``pkg``."""
    files = {_module_name(f): f for f in root.rglob("*.py")}
    graph = {}
    for name, f in files.items():
        package = name.split(".") if f.name == "__init__.py" else name.split(".")[:-1]
        found = set()
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[:len(package) - node.level + 1] + ([node.module] if node.module else [])
                    target = ".".join(base)
                else:
                    target = node.module or ""
                subs = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in files]
                found.update(subs or [target])
        graph[name] = {m for m in found if m in files and m != name}
    return graph


def _under(module, prefixes):
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def cycles(graph):
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_import_graph_sees_every_module_and_resolves_relative_imports():
    g = import_graph()
    assert "quadmpc.control.guard" in g and "quadmpc.sim.loop" in g
    assert "quadmpc.interfaces" in g["quadmpc.control.guard"]          # from ..interfaces import ...
    assert "quadmpc.sim.log" in g["quadmpc.sim.loop"]                   # from . import log
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_controllers_import_nothing_of_the_world_the_loop_or_the_face():
    g = import_graph()
    breaks = {m: sorted(d for d in deps if not _under(d, CONTROL_MAY_IMPORT))
              for m, deps in g.items() if _under(m, ("quadmpc.control",))}
    assert {m: d for m, d in breaks.items() if d} == {}


def test_the_loop_imports_no_controller():
    g = import_graph()
    breaks = {m: sorted(d for d in deps if _under(d, ("quadmpc.control",)))
              for m, deps in g.items() if _under(m, ("quadmpc.sim",))}
    assert {m: d for m, d in breaks.items() if d} == {}


def test_no_two_modules_import_each_other():
    assert cycles(import_graph()) == []
