"""The one toolkit of the system tests: an isolated environment, node processes, waiting.

``tests/conftest.py`` wraps these in fixtures (``ros_env``, ``procs``); benches and tests with
their own domains (module-scoped fixtures) use them directly.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

__all__ = ['REPO', 'VENV_BIN', 'FAKE_GRAPH', 'isolated_env', 'Procs', 'SpinThread', 'wait_for',
           'published_by']

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
#: A stand-in for the whole graph (every contract topic at 1 kHz): tests/fake_graph.py.
FAKE_GRAPH = Path(__file__).resolve().parent / 'fake_graph.py'


def isolated_env(domain_id: int, base: Optional[Dict[str, str]] = None) -> Dict[str, str]:
    """Return ``base`` (default: this process's environment) isolated on ``domain_id``.

    ``domain_id`` is leased by the caller from :func:`hoist_msgs_py.domains.allocate_domain`
    (the ``domain_id`` fixture); discovery stays on localhost.
    """
    env = dict(os.environ if base is None else base)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    return env


class Procs:
    """Processes a test started, each logging to a file; all stopped (SIGINT, then SIGKILL)
    by :meth:`stop_all`, and each dies with the test process (a parent-death signal)."""

    def __init__(self, env: Dict[str, str], log_dir: Path) -> None:
        self.env = env
        self.log_dir = Path(log_dir)
        self.procs: List[subprocess.Popen] = []
        self.logs: Dict[int, Path] = {}

    def run(self, argv: Sequence[Any], name: str, cwd: Optional[Path] = None) -> subprocess.Popen:
        """Start ``argv`` (any program) with its output into ``<log_dir>/<name>-<n>.log``."""
        from hoist_experiments.graph_processes import child_setup

        log = self.log_dir / f'{name}-{len(self.procs)}.log'
        with open(log, 'w') as fh:
            p = subprocess.Popen([str(a) for a in argv], stdout=fh, stderr=subprocess.STDOUT,
                                 env=self.env, cwd=None if cwd is None else str(cwd),
                                 preexec_fn=child_setup())
        p.log = log
        self.procs.append(p)
        self.logs[p.pid] = log
        return p

    def start(self, exe: str, *ros_args: str, name: Optional[str] = None,
              args: Sequence[str] = ()) -> subprocess.Popen:
        """Start ``exe ARGS --ros-args ROS_ARGS`` (of the venv unless a path)."""
        path = VENV_BIN / exe if not os.path.isabs(exe) else Path(exe)
        argv = [path, *args] + (['--ros-args', *ros_args] if ros_args else [])
        return self.run(argv, name or path.name)

    def recorder(self, output: Any, *params: str, name: str = 'recorder') -> subprocess.Popen:
        """Start the recorder writing ``output`` (``params``: more ``name:=value``)."""
        args: List[str] = ['-p', f'output:={output}']
        for p in params:
            args += ['-p', p]
        return self.run([VENV_BIN / 'recorder', '--ros-args', *args], name, cwd=self.log_dir)

    def fake_graph(self, samples: int, wait: int = 1,
                   name: str = 'fake_graph') -> subprocess.Popen:
        """Start the fake graph publishing ``samples`` samples once ``wait`` readers match."""
        return self.run([sys.executable, FAKE_GRAPH, '--samples', samples,
                         '--wait-subscribers', wait], name, cwd=self.log_dir)

    def output(self, p: subprocess.Popen) -> str:
        """Return what ``p`` printed so far."""
        return self.logs[p.pid].read_text(errors='replace')

    def stop(self, p: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        """Send ``sig`` to ``p`` (if it runs) and return its exit status."""
        if p.poll() is None:
            p.send_signal(sig)
        return p.wait(timeout)

    def stop_all(self) -> None:
        """SIGINT to every process still running, SIGKILL to those not gone within 10 s."""
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)

    close = stop_all


class SpinThread:
    """Spin ``executor`` in a background thread (niceness ``nice``) until :meth:`stop`.

    The one spin thread of the tests' in-process nodes: an exception ends the thread (and is
    raised again by :meth:`stop`), except the one of a context shut down under it.
    """

    def __init__(self, executor: Any, nice: int = 0) -> None:
        self.executor = executor
        self.nice = nice
        self._stop = threading.Event()
        self._error: Optional[BaseException] = None
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:                                   # this thread only (Linux: a thread is a task)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)
        except OSError:
            pass
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.01)
            except Exception as exc:  # noqa: BLE001 - context shut down under us
                if not self._stop.is_set():
                    self._error = exc
                return

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop spinning and join; raise what ended the thread early, if anything did."""
        self._stop.set()
        self.thread.join(timeout_s)
        if self._error is not None:
            raise self._error


def wait_for(cond: Callable[[], Any], timeout_s: float, what: str) -> None:
    """Poll ``cond`` every 10 ms; raise AssertionError naming ``what`` on timeout."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.01)
    raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')


def published_by(log_text: str, wall_ns: int) -> int:
    """Return an upper bound of the samples the fake graph had published at ``wall_ns``.

    The fake graph prints its count every 50 samples; the first count printed at or after
    ``wall_ns`` bounds what was out before that instant (conservative for recovery ratios).
    """
    counts = []
    for line in log_text.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] in ('published', 'done') and int(parts[2]) >= wall_ns:
            counts.append(int(parts[1]))
    if not counts:
        raise AssertionError('the fake graph printed no count after the instant asked for')
    return min(counts)
