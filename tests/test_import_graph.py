"""No import circle and no import against the layers, counting imports inside functions too.

Every module of the four packages is parsed (not imported); each ``import`` and ``from ...
import`` statement, at any depth, is an edge to the project module it names (``from pkg import
name`` is an edge to ``pkg.name`` when that is a module, else to ``pkg``). A lazy import inside
a function is counted: it hides a circle from the interpreter, not from the reader.
"""

import ast
from pathlib import Path
from typing import Dict, List, Set

from layers import LAYERS, PACKAGES, RANK

ROOT = Path(__file__).resolve().parents[1]


def project_modules() -> Dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        base = ROOT / pkg
        for path in sorted((base / pkg).rglob('*.py')):
            parts = list(path.relative_to(base).with_suffix('').parts)
            if parts[-1] == '__init__':
                parts = parts[:-1]
            mods['.'.join(parts)] = path
    return mods


def imports_of(name: str, path: Path, mods: Dict[str, Path]) -> Set[str]:
    tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
    is_pkg = path.name == '__init__.py'
    out: Set[str] = set()

    def add(target: str) -> None:
        while target and target not in mods:
            target = target.rpartition('.')[0]
        if target and target != name:
            out.add(target)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split('.') if is_pkg else name.split('.')[:-1]
                base = base[:len(base) - node.level + 1]
                module = '.'.join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ''
            for alias in node.names:
                full = f'{module}.{alias.name}'
                add(full if full in mods else module)
    return out


def find_cycles(graph: Dict[str, Set[str]]) -> List[List[str]]:
    """Return one cycle per strongly connected component of more than one module (Tarjan)."""
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    on_stack: Set[str] = set()
    comps: List[List[str]] = []

    def visit(v: str) -> None:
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
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return comps


def test_the_walker_sees_a_lazy_circle():
    graph = {'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'a'}}
    assert find_cycles(graph) == [['a', 'b', 'c']]
    mods = project_modules()
    assert 'hoist_control.controllers' in mods and 'hoist_msgs_py' in mods
    # controllers -> gains is seen (and gains -> controllers would close a circle)
    assert 'hoist_control.gains' in imports_of('hoist_control.controllers',
                                               mods['hoist_control.controllers'], mods)


def test_no_import_circle_in_the_project():
    mods = project_modules()
    graph = {name: imports_of(name, path, mods) for name, path in mods.items()}
    cycles = find_cycles(graph)
    assert not cycles, 'import circles: ' + '; '.join(' <-> '.join(c) for c in cycles)


def against_the_layers(graph: Dict[str, Set[str]]) -> List[str]:
    """Return the edges from a package to one of its own layer or above (``a -> b``)."""
    bad = []
    for a, targets in sorted(graph.items()):
        pa = a.partition('.')[0]
        for b in sorted(targets):
            pb = b.partition('.')[0]
            if pa != pb and RANK[pb] >= RANK[pa]:
                bad.append(f'{a} -> {b}')
    return bad


def test_the_layer_check_sees_an_arrow_upward_and_between_peers():
    assert [p for _, pkgs in LAYERS for p in pkgs] == list(PACKAGES)
    graph = {'hoist_msgs_py.container': {'hoist_bags.bag_writer', 'hoist_msgs_py.contract'},
             'hoist_plant.rig': {'hoist_observers.tdo'},
             'hoist_experiments.graph': {'hoist_bags.bag_reader', 'hoist_msgs_py.contract'}}
    assert against_the_layers(graph) == ['hoist_msgs_py.container -> hoist_bags.bag_writer',
                                         'hoist_plant.rig -> hoist_observers.tdo']


def test_no_import_against_the_layers():
    mods = project_modules()
    graph = {name: imports_of(name, path, mods) for name, path in mods.items()}
    bad = against_the_layers(graph)
    assert not bad, 'imports against the layers (tests/layers.py): ' + '; '.join(bad)
