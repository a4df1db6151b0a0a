"""No code of the project parses a /diagnostics string into a fact (the typed graph API).

Programs learn from nodes in typed data (:data:`hoist_msgs_py.contract.FACT_TOPICS`, the
services); ``/diagnostics`` is for people and monitors. What this test looks for, in every
``.py`` file under ``hoist_*/``, ``tests/`` and ``bench/`` (by syntax tree, not by regex):

- a *key-value read*: the ``.value`` (or ``.key``) of a name that iterates ``<expr>.values``
  (a ``DiagnosticStatus``'s ``KeyValue`` list: an attribute, not the ``dict.values()`` call),
  in a loop or a comprehension;
- *status text*: an expression holding a key-value read; a call of a function that holds one
  or returns status text; a variable (in its function), an attribute or a dict key (anywhere
  in the project, by name) once assigned status text.

It fails on:

1. **program code** (the packages' modules outside their ``test/`` directories, and
   ``bench/``): any key-value read, and any subscription to ``DiagnosticArray`` (a
   ``create_subscription`` call naming it): a program has no business reading the statuses;
2. **any code**: a key-value read in another form than the plain copy of a status's text,
   ``{kv.key: kv.value for kv in status.values}`` (a test may check what a status *shows*:
   that copy, compared with the text expected);
3. **any code**: ``int(...)``, ``float(...)`` or ``bool(...)`` of status text: a number or a
   flag taken from what a status shows is a fact parsed from a string.

The rules are tested on the code they were written against (the runner's ``_on_diag``,
``hoist-lifecycle``'s status watch, the tests that took counters from the rig's status) and on
code they must let through (the recorder's raw subscription, the status writer, a test that
compares shown text).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Set, Tuple

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONVERSIONS = ('int', 'float', 'bool')


def project_files() -> List[Path]:
    """Return every ``.py`` file of the packages, ``tests/`` and ``bench/``."""
    files: List[Path] = []
    for top in sorted(ROOT.glob('hoist_*')) + [ROOT / 'tests', ROOT / 'bench']:
        if top.is_dir():
            files += sorted(p for p in top.rglob('*.py') if '.venv' not in p.parts
                            and 'build' not in p.parts)
    return files


def is_program(path: Path) -> bool:
    """Return whether ``path`` is program code (rule 1): not a test, not a test's helper."""
    rel = path.relative_to(ROOT).parts
    return rel[0] == 'bench' or (rel[0].startswith('hoist_') and 'test' not in rel
                                 and rel[0] != 'tests')


def _name(node: ast.AST) -> str:
    """Return the last name of a Name, Attribute or Call's function ('' for others)."""
    if isinstance(node, ast.Call):
        node = node.func
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return ''


def _kv_loops(tree: ast.AST) -> Iterable[Tuple[ast.AST, str, List[ast.AST]]]:
    """Yield (node, target name, scope) of each loop over ``<expr>.values`` (an attribute)."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.ListComp, ast.SetComp, ast.GeneratorExp, ast.DictComp)):
            scope = [node.key, node.value] if isinstance(node, ast.DictComp) else [node.elt]
            for gen in node.generators:
                if isinstance(gen.iter, ast.Attribute) and gen.iter.attr == 'values' \
                        and isinstance(gen.target, ast.Name):
                    yield node, gen.target.id, scope + list(gen.ifs)
        elif isinstance(node, ast.For) and isinstance(node.iter, ast.Attribute) \
                and node.iter.attr == 'values' and isinstance(node.target, ast.Name):
            yield node, node.target.id, list(node.body)


def _reads(scope: List[ast.AST], name: str) -> bool:
    return any(isinstance(n, ast.Attribute) and n.attr in ('value', 'key')
               and isinstance(n.value, ast.Name) and n.value.id == name
               for s in scope for n in ast.walk(s))


def kv_reads(tree: ast.AST) -> List[ast.AST]:
    """Return the key-value reads of ``tree`` (the loop or comprehension nodes)."""
    return [node for node, target, scope in _kv_loops(tree) if _reads(scope, target)]


def is_plain_copy(node: ast.AST) -> bool:
    """Return whether ``node`` is ``{kv.key: kv.value for kv in <expr>.values}`` exactly."""
    if not isinstance(node, ast.DictComp) or len(node.generators) != 1:
        return False
    gen = node.generators[0]
    t = gen.target
    return (isinstance(t, ast.Name) and not gen.ifs
            and isinstance(node.key, ast.Attribute) and node.key.attr == 'key'
            and isinstance(node.key.value, ast.Name) and node.key.value.id == t.id
            and isinstance(node.value, ast.Attribute) and node.value.attr == 'value'
            and isinstance(node.value.value, ast.Name) and node.value.value.id == t.id)


def _subscribes_to_diagnostics(tree: ast.AST) -> List[ast.AST]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and _name(n.func) == 'create_subscription'
            and any(_name(a) == 'DiagnosticArray' for a in n.args[:1])]


@dataclass
class Taint:
    """What holds status text, project-wide: functions, attributes and dict keys by name."""

    functions: Set[str] = field(default_factory=set)
    attributes: Set[str] = field(default_factory=set)
    keys: Set[str] = field(default_factory=set)


def _functions(tree: ast.AST) -> List[ast.AST]:
    return [tree] + [n for n in ast.walk(tree)
                     if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))]


def _own_nodes(scope: ast.AST) -> List[ast.AST]:
    """Return the nodes of ``scope`` outside its nested functions."""
    out: List[ast.AST] = []
    stack = list(ast.iter_child_nodes(scope))
    while stack:
        n = stack.pop()
        out.append(n)
        if not isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            stack.extend(ast.iter_child_nodes(n))
    return out


def _walk_text(expr: ast.AST) -> Iterable[ast.AST]:
    """Walk ``expr``, not into ``int()``, ``float()``, ``bool()`` (rule 3's: they give numbers)."""
    stack = [expr]
    while stack:
        n = stack.pop()
        yield n
        if not (isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
                and n.func.id in CONVERSIONS):
            stack.extend(ast.iter_child_nodes(n))


def _is_text(expr: ast.AST, taint: Taint, local: Set[str], reads: Set[int]) -> bool:
    for n in _walk_text(expr):
        if id(n) in reads:
            return True
        if isinstance(n, ast.Call) and _name(n.func) in taint.functions:
            return True
        if isinstance(n, ast.Name) and n.id in local:
            return True
        if isinstance(n, ast.Attribute) and n.attr in taint.attributes:
            return True
        if isinstance(n, ast.Subscript) and isinstance(n.slice, ast.Constant) \
                and n.slice.value in taint.keys:
            return True
    return False


def _targets(node: ast.AST) -> List[ast.AST]:
    if isinstance(node, ast.Assign):
        return list(node.targets)
    if isinstance(node, (ast.AnnAssign, ast.AugAssign, ast.NamedExpr)):
        return [node.target]
    if isinstance(node, (ast.For, ast.comprehension)):
        return [node.target]
    return []


def _value(node: ast.AST) -> Optional[ast.AST]:
    return node.iter if isinstance(node, (ast.For, ast.comprehension)) else node.value


def _spread(trees: Dict[Path, ast.AST]) -> Tuple[Taint, Dict[int, Set[str]]]:
    """Return the project's taint and each scope's tainted local names, to a fixed point."""
    taint = Taint()
    local: Dict[int, Set[str]] = {}
    reads = {id(n) for tree in trees.values() for n in kv_reads(tree)}
    scopes = []                         # (scope, function name, returns, assignments)
    for tree in trees.values():
        for scope in _functions(tree):
            own = _own_nodes(scope)
            name = scope.name if isinstance(scope, (ast.FunctionDef,
                                                    ast.AsyncFunctionDef)) else ''
            if name and any(id(n) in reads for n in own):
                taint.functions.add(name)
            returns = [n.value for n in own if isinstance(n, ast.Return) and n.value]
            assigns = [(_targets(n), _value(n)) for n in own
                       if _targets(n) and _value(n) is not None]
            scopes.append((scope, name, returns, assigns))
            local[id(scope)] = set()
    changed = True
    while changed:
        changed = False
        for scope, name, returns, assigns in scopes:
            mine = local[id(scope)]
            if name and name not in taint.functions \
                    and any(_is_text(r, taint, mine, reads) for r in returns):
                taint.functions.add(name)
                changed = True
            for targets, value in assigns:
                if not _is_text(value, taint, mine, reads):
                    continue
                for t in targets:
                    for leaf in ast.walk(t):
                        if isinstance(leaf, ast.Name) and isinstance(leaf.ctx, ast.Store) \
                                and leaf.id not in mine:
                            mine.add(leaf.id)
                            changed = True
                    if isinstance(t, ast.Attribute) and t.attr not in taint.attributes:
                        taint.attributes.add(t.attr)
                        changed = True
                    if isinstance(t, ast.Subscript) and isinstance(t.slice, ast.Constant) \
                            and isinstance(t.slice.value, str) \
                            and t.slice.value not in taint.keys:
                        taint.keys.add(t.slice.value)
                        changed = True
    return taint, local


def violations(sources: Dict[str, str], program: Iterable[str] = ()) -> List[str]:
    """Return the violations of the rules in ``sources`` (name to text).

    ``program`` names the sources that are program code (rule 1).
    """
    trees = {Path(name): ast.parse(text, filename=name) for name, text in sources.items()}
    taint, local = _spread(trees)
    program = {Path(p) for p in program}
    out: List[str] = []
    for path, tree in trees.items():
        reads = kv_reads(tree)
        read_ids = {id(n) for n in reads}
        if path in program:
            out += [f"{path}:{n.lineno}: a program reads a status's key-values"
                    for n in reads]
            out += [f'{path}:{n.lineno}: a program subscribes to /diagnostics'
                    for n in _subscribes_to_diagnostics(tree)]
        out += [f"{path}:{n.lineno}: a status's key-values read other than as their shown "
                'text ({kv.key: kv.value for kv in status.values})'
                for n in reads if not is_plain_copy(n)]
        for scope in _functions(tree):
            mine = local.get(id(scope), set())
            for n in _own_nodes(scope):
                if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) \
                        and n.func.id in CONVERSIONS \
                        and any(_is_text(a, taint, mine, read_ids) for a in n.args):
                    out.append(f"{path}:{n.lineno}: {n.func.id}() of a status's text: a "
                               'fact parsed from /diagnostics')
    return sorted(set(out))


def test_no_code_of_the_project_parses_diagnostics():
    files = project_files()
    assert len(files) > 100, 'the project files were not found'
    sources = {str(p.relative_to(ROOT)): p.read_text(encoding='utf-8') for p in files}
    found = violations(sources, [str(p.relative_to(ROOT)) for p in files if is_program(p)])
    assert not found, ('facts parsed from /diagnostics (programs read the typed graph API, '
                       'contract.FACT_TOPICS; see docs/architecture.md):\n' + '\n'.join(found))


# ------------------------------------------------------------- the rules on known code
#: What the graph runner did before the typed API (hoist_experiments/graph.py).
OLD_RUNNER = """
class _Watcher:
    def _on_diag(self, msg):
        for st in msg.status:
            if st.name == contract.RECORDER_STATUS.name:
                self.recorder_status = {kv.key: kv.value for kv in st.values}
            if st.name == contract.RIG_STATUS.name:
                self.rig_status = {kv.key: kv.value for kv in st.values}

    def __enter__(self):
        self.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                                      self._on_diag, 10)

    def unmatched_by_recorder(self, topics):
        st = self.recorder_status
        return [t for t in topics if int(st.get(f'publishers {t}', '0') or 0) < 1]


def run_one(watch, facts):
    k = int(watch.rig_status.get('sample_index', '0') or 0)
    status = dict(watch.rig_status)
    facts['rig_status'] = status
    steps = int(float(status.get('sample_index', '0') or 0))
"""
#: What a bench did with the runner's copy (bench/realtime.py).
OLD_BENCH = """
def report(facts):
    st = facts['rig_status']
    return float(st.get('latency_p99_ms', 'nan'))
"""
#: What hoist-lifecycle did (hoist_msgs_py/lifecycle_cli.py).
OLD_LIFECYCLE = """
class _StatusWatch:
    def __init__(self, node):
        node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name, self._on_diag,
                                 qos_profile(contract.DIAGNOSTICS.qos))
"""
#: What tests did (tests/conftest.py, test_graph_rig.py, test_controller_node_process.py,
#: rig_conformance).
OLD_TESTS = """
class Probe:
    def rig_values(self):
        for arr in reversed(self.diag):
            for st in arr.status:
                return {kv.key: kv.value for kv in st.values} | {'message': st.message}


def status_values(status):
    return {kv.key: kv.value for kv in status.values}


def test_clamp(probe):
    assert int(probe.rig_values()['clamped']) == 40


def test_skipped(run):
    skipped = max([int(float(status_values(st).get('skipped_samples', '0')))
                   for _, st in run] or [0])
    v = status_values(run.final)
    assert int(v['clamped']) == 3


def controller_ready(diagnostics):
    return any(s.name == 'controller: control' and any(
        kv.key == 'ready' and kv.value == 'True' for kv in s.values)
        for d in diagnostics for s in d.status)
"""
#: Code the rules must let through.
ALLOWED = """
def write(values):
    st.values = [KeyValue(key=str(k), value=_format(v)) for k, v in values.items()]


class Recorder:
    def __init__(self):
        self.create_subscription(message_class(topic.msg_type), name, cb, qos, raw=True)
        self.create_subscription(JointState, 'rig/statistics', cb, qos)
"""
#: Test code the rules must let through.
ALLOWED_IN_TESTS = """
def status_text(status):
    return {kv.key: kv.value for kv in status.values}


def test_shown(final, series):
    v = status_text(final)
    assert v['fault_kind'] == 'watchdog' and v['clamped'] == '40'
    n = int(series.values[:, 3].sum())
    return float(statistics['latency_p99_s']) + sum(int(x) for x in counts.values())
"""


def flagged(found: List[str], text: str) -> List[str]:
    """Return the source lines ``found`` names (stripped)."""
    src = text.splitlines()
    return [src[int(f.split(':')[1]) - 1].strip() for f in found]


@pytest.mark.parametrize('name,text,program,rules,lines', [
    ('graph.py', OLD_RUNNER, True, ['reads a status', 'subscribes to /diagnostics', 'int()',
                                    'float()'],
     ['self.rig_status = {kv.key', 'self.recorder_status = {kv.key',
      'self.node.create_subscription(DiagnosticArray',
      "return [t for t in topics if int(st.get(f'publishers",
      'k = int(watch.rig_status.get(', 'steps = int(float(status.get(']),
    ('realtime.py', OLD_RUNNER + OLD_BENCH, True, ['float() of'],
     ["return float(st.get('latency_p99_ms'"]),
    ('lifecycle_cli.py', OLD_LIFECYCLE, True, ['subscribes to /diagnostics'],
     ['node.create_subscription(DiagnosticArray']),
    ('conftest.py', OLD_TESTS, False, ['int() of', 'float() of', 'other than as their shown'],
     ["assert int(probe.rig_values()['clamped'])", 'skipped = max([int(float(status_values(',
      "assert int(v['clamped'])", "return any(s.name == 'controller: control' and any("]),
])
def test_the_rules_catch_the_code_they_were_written_against(name, text, program, rules,
                                                            lines):
    found = violations({name: text}, [name] if program else [])
    for words in rules:
        assert any(words in f for f in found), (words, found)
    shown = flagged(found, text)
    for line in lines:
        assert any(s.startswith(line) for s in shown), (line, shown)


def test_the_rules_let_through_what_is_not_parsing():
    assert violations({'ok.py': ALLOWED}, ['ok.py']) == []
    assert violations({'ok.py': ALLOWED, 'ok_test.py': ALLOWED_IN_TESTS}, ['ok.py']) == []
    # the same shown text read by a program is rule 1's
    assert violations({'ok.py': ALLOWED_IN_TESTS}, ['ok.py']) != []
