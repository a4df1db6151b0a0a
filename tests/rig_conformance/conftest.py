"""Fixtures of the rig conformance suite: each scripted session once per rig, and its re-run.

The sessions (sessions.py) and the commander that drives them (commander.py) are plain
modules; here they become module-scoped fixtures, :func:`lockstep_run` and
:func:`realtime_run`, for both rigs of :data:`~.sessions.RIGS`. A session that a host stall
ended (:class:`~.commander.HostStall`: the host probe saw the hypervisor take the silence
before an unexpected watchdog trip) is run once more, at most :data:`MAX_RERUNS` times per
suite run; every re-run, and every session's host-probe figures, are printed in the terminal
summary.
"""

from __future__ import annotations

from typing import Any, Dict, List, Tuple

import pytest

from .commander import HostStall
from .sessions import RIGS, Run, run_lockstep, run_realtime


#: Re-runs after a host stall allowed in one suite run; a further stall fails its session.
MAX_RERUNS = 1
#: (rig, timing, cause) of every session re-run in this suite run (the terminal summary).
RERUNS: List[Tuple[str, str, str]] = []


@pytest.fixture(scope='module', params=RIGS)
def rig(request: Any) -> str:
    return request.param


#: Each session runs once: its Run, or the AssertionError that ended it (re-raised for every
#: check that needs the session, never retried), except that a realtime session a host stall
#: ended (:class:`HostStall`) is run once more, :data:`MAX_RERUNS` times per suite run.
_CACHE: Dict[Tuple[str, str], Any] = {}


def _session(rig: str, timing: str, tmp_path_factory: Any) -> Run:
    key = (rig, timing)
    if key not in _CACHE:
        script = run_lockstep if timing == 'lockstep' else run_realtime
        for attempt in (1, 2):
            try:
                _CACHE[key] = script(rig, tmp_path_factory.mktemp(f'{rig}_{timing}'))
            except HostStall as exc:
                _CACHE[key] = exc
                if attempt == 1 and timing == 'realtime' and len(RERUNS) < MAX_RERUNS:
                    RERUNS.append((rig, timing, str(exc)))
                    continue
                if attempt == 1:
                    _CACHE[key] = HostStall(f'{exc} (not run again: {len(RERUNS)} session(s) '
                                            f'of this suite run were already, of '
                                            f'{MAX_RERUNS} allowed)')
            except AssertionError as exc:
                _CACHE[key] = exc
            break
    if isinstance(_CACHE[key], AssertionError):
        pytest.fail(f'the {timing} session of {rig} failed: {_CACHE[key]}', pytrace=False)
    return _CACHE[key]


@pytest.fixture(scope='module')
def lockstep_run(rig: str, tmp_path_factory: Any) -> Run:
    return _session(rig, 'lockstep', tmp_path_factory)


@pytest.fixture(scope='module')
def realtime_run(rig: str, tmp_path_factory: Any) -> Run:
    return _session(rig, 'realtime', tmp_path_factory)


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """List the sessions re-run after a host stall (none, as a rule)."""
    if not _CACHE:
        return
    tr = terminalreporter
    tr.write_sep('-', f'rig conformance: {len(RERUNS)} session(s) re-run after a host stall '
                      f'(at most {MAX_RERUNS})')
    for rig, timing, cause in RERUNS:
        tr.write_line(f'{timing} session of {rig}: {cause}')
    for (rig, timing), run in sorted(_CACHE.items()):
        if isinstance(run, Run):
            g = sorted(((b - a) * 1e3, st * 1e3) for a, b, st in run.host_records)[::-1]
            tr.write_line(f'{timing} session of {rig}: the host probe saw {len(g)} gaps > 1 ms '
                          f'({len(run.host_gaps)} stolen by the hypervisor), longest (ms, steal '
                          f'ms) {", ".join(f"{x:.1f} ({y:.0f})" for x, y in g[:5]) or "none"} '
                          f'({"; ".join(run.host_policies)})')
