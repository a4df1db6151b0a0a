"""Comments and docstrings of package code say what and why, not what happened.

Measured figures, dates, issue numbers as history and stories of a run belong in docs/ and in
commit bodies (docs/architecture.md, Comments and docstrings). This test finds the obvious
patterns in the comments and docstrings of the packages' code.
"""

import ast
import io
import pathlib
import re
import tokenize
from typing import List, Tuple

import pytest

from layers import PACKAGES

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: What history looks like in a comment or docstring.
HISTORY = re.compile('|'.join([
    r'\b20\d\d-[01]\d-[0-3]\d\b',                                   # a date
    r'\bissues?\s+#?\d+',                                            # "issue 11"
    r'\bCI\s+(rehearsal|run)s?\b',                                   # "in a CI rehearsal"
    r'\bmedian\b[^.;\n]{0,40}?\d+(\.\d+)?\s*(us|µs|ms)\b',           # "median 556 us"
    r'\(max\.?\s+\d+(\.\d+)?\s*(us|µs|ms|s)\)',                      # "(max 794 us)"
    r'\bat\s+(a\s+)?load(\s+average)?(\s+of)?\s+\d',                 # "at load 8.8"
    r'\bload\s+(average\s+)?\d+(\.\d+)?(-\d+(\.\d+)?)?\s+(from|on)\b',  # "load 5 from others"
    r'\d+(\.\d+)?\s*steps/s\b',                                      # a measured speed
    r'\b\d+(\.\d+)?(-\d+(\.\d+)?)?x\s+real\s+time\b',                   # "about 30x real time"
    r'\b(seen|found|hung|died)\s+(on|in)\s+(a|the)\s+(loaded|CI|quiet|test)\b',  # a story
    r'\b\d+\s+of\s+\d+\s+(runs|kills|teardowns|tries)\b',                # a count of a run
]), re.IGNORECASE)


def comments_and_docstrings(source: str) -> List[Tuple[int, str]]:
    """Return ``(line number, text)`` of every comment and docstring line of ``source``."""
    lines = source.splitlines()
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if (body and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)):
                first, last = body[0].lineno, body[0].end_lineno
                found += [(no, lines[no - 1]) for no in range(first, last + 1)]
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            found.append((tok.start[0], tok.string))
    return sorted(set(found))


def history_in(source: str) -> List[Tuple[int, str]]:
    """Return the comment and docstring lines of ``source`` that carry history."""
    return [(no, text.strip()) for no, text in comments_and_docstrings(source)
            if HISTORY.search(text)]


def package_files() -> List[pathlib.Path]:
    """Return the package code: ``<pkg>/<pkg>/**/*.py`` of every package."""
    return sorted(f for pkg in PACKAGES for f in (ROOT / pkg / pkg).rglob('*.py'))


#: One phrase per pattern of :data:`HISTORY`, each history.
STORIES = [
    'seen on 2026-12-18', 'a fix for issue 11', 'hung there in a CI rehearsal',
    'median 556 us over the run', 'a 1 s chunk (max 794 us)', 'at load 8.8',
    'load 5.6-6.2 from other jobs', '1855 steps/s', 'at about 30x real time',
    'died in a loaded test run', '3 of 25 runs',
]
#: What and why, with numbers and words that are no history.
WHAT_AND_WHY = [
    "5 s: a loaded machine's hiccup must not abort a lock-step run",
    'the median of the samples (docs/timing.md, Lock-step)', '``max_ms``, the longest, ms',
    'the load pressure P_L, Pa', '95 % Wilson interval', 'a hung teardown exits 1',
    'rises to 0.1 ms', 'the issue the node reports',
]


@pytest.mark.parametrize('story', STORIES)
def test_history_in_finds_each_pattern(story):
    source = f'"""Module.\n\nA story: {story}.\n"""\nX = 1  # {story}\n'
    assert [no for no, _ in history_in(source)] == [3, 5], story


@pytest.mark.parametrize('text', WHAT_AND_WHY)
def test_history_in_leaves_what_and_why_alone(text):
    assert history_in(f'"""{text}."""\nX = 1  # {text}\n') == [], text


def test_history_in_reads_only_comments_and_docstrings():
    source = '''X = 'issue 11, 2026-12-18, median 5 us'   # a plain string is no docstring


def f():
    """Hung there in a CI rehearsal."""
    return X  # the median of the samples, a what
'''
    assert [no for no, _ in history_in(source)] == [5]


def test_no_history_in_package_comments():
    found = []
    for path in package_files():
        rel = path.relative_to(ROOT).as_posix()
        found += [f'{rel}:{no}: {text}' for no, text in history_in(path.read_text())]
    assert not found, ('history in comments or docstrings (move it to docs/, point there):\n'
                       + '\n'.join(found))
