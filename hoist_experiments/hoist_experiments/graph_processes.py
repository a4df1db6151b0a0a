"""The graph runner's processes: environment, start, stop, stacks and the runner's signals.

A node process joins the graph's DDS domain through its environment (:func:`graph_environment`:
``ROS_DOMAIN_ID`` leased for this runner unless the caller set one, localhost discovery, UDP
instead of shared memory). It is started in a process group of its own, at the niceness asked,
and dies with its runner (:func:`start_process`, :func:`child_setup`); it is stopped with
SIGINT, then SIGTERM, then SIGKILL, its stacks logged before the kill (:func:`stop_nodes`).
SIGTERM and SIGHUP of a runner take the path of Ctrl-C (:func:`stop_on_signals`).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

from hoist_msgs_py import dds_transport
from hoist_msgs_py.domains import DomainLeases

__all__ = ['DDS_ENV', 'STOP_TIMEOUT_S', 'STACK_DUMP_TIMEOUT_S', 'PARENT_DEATH_SIGNAL',
           'PR_SET_PDEATHSIG', 'EXIT_ORPHANED', 'STOP_SIGNALS', 'GraphError', 'NodeProcess',
           'Stopped', 'pick_domain_id', 'graph_environment', 'find_executable',
           'process_stacks', 'dump_stacks', 'ros_args', 'start_node', 'start_container',
           'child_setup', 'start_process', 'stop_on_signals', 'interrupted_exit_code',
           'cpu_seconds', 'stop_nodes', 'failure']

#: The environment variables by which a process joins the graph's DDS domain.
DDS_ENV = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', dds_transport.PROFILE_ENV,
           'FASTDDS_BUILTIN_TRANSPORTS')
#: Longest wait for a node to stop after SIGINT, then after SIGTERM, s.
STOP_TIMEOUT_S = 10.0


class GraphError(RuntimeError):
    """A graph run failed: a node died, the graph never connected, or the bag is unusable."""


#: The domain this runner leased for itself (held until the process ends).
_RUNNER_DOMAIN = DomainLeases()


def pick_domain_id() -> int:
    """Return ``ROS_DOMAIN_ID`` from the environment, else one leased for this process.

    The lease comes from the machine-wide allocator (:mod:`hoist_msgs_py.domains`: a file lock
    per id, shared with every checkout's tests and runners) and is held until the process
    ends, so no other graph on this machine gets the id meanwhile.
    """
    text = os.environ.get('ROS_DOMAIN_ID', '').strip()
    if text:
        try:
            value = int(text)
        except ValueError:
            raise GraphError(f'ROS_DOMAIN_ID={text!r} is not an integer') from None
        if not 0 <= value <= 232:
            raise GraphError(f'ROS_DOMAIN_ID={value} is outside 0..232')
        return value
    return _RUNNER_DOMAIN['graph']


def graph_environment(domain_id: Optional[int] = None,
                      base: Optional[Mapping[str, str]] = None) -> Dict[str, str]:
    """Return the environment of the graph's processes.

    ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE`` are kept if ``base`` (default
    ``os.environ``) sets them; otherwise ``domain_id`` (or :func:`pick_domain_id`) and
    ``LOCALHOST``. Then :func:`hoist_msgs_py.dds_transport.configure` replaces Fast DDS's
    shared-memory transport by UDP (``LOCALHOST`` becomes the packaged loopback profile under
    ``SYSTEM_DEFAULT``): a reader killed with SIGKILL can block every writer to it for 1 s on
    shared memory. ``PYTHONUNBUFFERED`` is set so that node logs reach the log files at once.
    """
    env = dict(os.environ if base is None else base)
    if not env.get('ROS_DOMAIN_ID', '').strip():
        env['ROS_DOMAIN_ID'] = str(pick_domain_id() if domain_id is None else domain_id)
    if not env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip():
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    dds_transport.configure(env)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def find_executable(package: str, executable: str, prefer: str = 'venv') -> str:
    """Return the path of a node executable.

    Parameters
    ----------
    package, executable : str
        As ``ros2 run <package> <executable>`` takes them.
    prefer : str
        ``'venv'``: the console script next to ``sys.executable`` first, then the ament index;
        ``'ament'``: only ``<prefix>/lib/<package>/<executable>`` from the ament index (what
        ``ros2 run`` finds after a colcon build).

    Raises
    ------
    GraphError
        If neither place has it.
    """
    if prefer == 'venv':
        candidate = Path(sys.executable).parent / executable
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
        prefix = get_package_prefix(package)
    except (ImportError, LookupError, ValueError) as exc:
        raise GraphError(f'executable {executable!r} of package {package!r}: not next to '
                         f'{sys.executable} and not in the ament index ({exc})') from None
    except PackageNotFoundError as exc:  # pragma: no cover - subclass of LookupError
        raise GraphError(str(exc)) from None
    candidate = Path(prefix) / 'lib' / package / executable
    if not (candidate.is_file() and os.access(candidate, os.X_OK)):
        raise GraphError(f'executable {executable!r}: package {package!r} is in the ament index '
                         f'at {prefix} but {candidate} is missing or not executable')
    return str(candidate)


#: Longest wait for ``py-spy dump`` of a hung process, s.
STACK_DUMP_TIMEOUT_S = 30.0


def process_stacks(pid: int) -> str:
    """Return the Python and native stacks of every thread of process ``pid``.

    ``py-spy dump --native`` (requirements.txt) for the threads that run Python, then, where
    ``gdb`` is installed, its ``thread apply all bt`` for every thread (py-spy shows neither
    the DDS threads nor native frames it cannot unwind). Where a tool is missing, not
    permitted or too slow, the text says so instead. Never raises.
    """
    import shutil

    exe = shutil.which('py-spy', path=str(Path(sys.executable).parent)) or shutil.which('py-spy')
    parts = [_tool_output([exe, 'dump', '--native', '--pid', str(pid)]) if exe
             else 'py-spy not found: no Python stacks']
    gdb = shutil.which('gdb')
    if gdb is not None:
        parts.append('--- gdb: thread apply all bt ---\n' + _tool_output(
            [gdb, '-p', str(pid), '-batch', '-nx', '-ex', 'thread apply all bt']))
    return '\n'.join(parts)


def _tool_output(cmd: List[str]) -> str:
    """Return what ``cmd`` printed, or why it could not run (never raises)."""
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=STACK_DUMP_TIMEOUT_S)
    except (OSError, subprocess.SubprocessError) as exc:
        return f'no stacks from {Path(cmd[0]).name} ({exc})'
    return (run.stdout + run.stderr).strip()


def dump_stacks(proc: 'NodeProcess') -> None:
    """Append the stacks of every thread of ``proc`` (:func:`process_stacks`) to its log."""
    text = process_stacks(proc.popen.pid)
    try:
        with open(proc.log_path, 'a', encoding='utf-8') as fh:
            fh.write(f'\n--- {proc.name} did not stop on SIGINT and SIGTERM; its stacks '
                     f'before SIGKILL ---\n{text}\n')
    except OSError as exc:
        sys.stderr.write(f'{proc.name}: no stack dump ({exc})\n{text}\n')


@dataclass
class NodeProcess:
    """One started node process and where its output goes."""

    name: str
    argv: List[str]
    log_path: Path
    popen: subprocess.Popen
    log_file: Any = None

    def tail(self, n: int = 15) -> str:
        """Return the last ``n`` lines of the node's output."""
        try:
            if self.log_file is not None:
                self.log_file.flush()
            lines = self.log_path.read_text(encoding='utf-8', errors='replace').splitlines()
        except OSError:
            return '(no output)'
        return '\n'.join(lines[-n:]) or '(no output)'


def ros_args(namespace: str, params_file: Path, extra: Sequence[str] = ()) -> List[str]:
    """Return a node's ``--ros-args -r __ns:=... --params-file ...`` (alone or composed)."""
    return ['--ros-args', '-r', f'__ns:={namespace}', '--params-file', str(params_file),
            *extra]


def start_node(name: str, executable_path: str, namespace: str, params_file: Path,
               log_path: Path, env: Mapping[str, str],
               extra_ros_args: Sequence[str] = (), niceness: int = 0,
               flags: Sequence[str] = ()) -> NodeProcess:
    """Start a node process with ``--ros-args -r __ns:=... --params-file ...``.

    ``niceness`` > 0 lowers the process's scheduling priority (``os.nice``); ``flags`` are
    the process's own (``--rt-priority N``: :func:`hoist_msgs_py.node_runtime.process_flags`).
    """
    argv = [executable_path, *flags, *ros_args(namespace, params_file, extra_ros_args)]
    return start_process(name, argv, log_path, env, niceness)


def start_container(name: str, container_path: str,
                    nodes: Sequence[Tuple[str, str, Path]], log_path: Path,
                    env: Mapping[str, str], options: Sequence[str] = (),
                    niceness: int = 0) -> NodeProcess:
    """Start ``hoist_container`` with ``nodes`` (``(node, namespace, params file)``) composed.

    Each node gets the same ``--ros-args`` as :func:`start_node` gives it alone;
    ``options`` are the container's own (``--gc``, ``--cpu-report`` ...).
    """
    argv = [container_path, *options]
    for node, namespace, params_file in nodes:
        argv += ['--node', node, *ros_args(namespace, params_file)]
    return start_process(name, argv, log_path, env, niceness)


#: The signal a node process gets when its runner dies (Linux ``PR_SET_PDEATHSIG``): the
#: node's clean stop, bounded by its teardown deadline (node_runtime.TEARDOWN_TIMEOUT_S).
PARENT_DEATH_SIGNAL = signal.SIGTERM
#: ``prctl`` option that sets the parent-death signal (linux/prctl.h).
PR_SET_PDEATHSIG = 1
#: Exit code of a child whose runner died before it could be told to follow it.
EXIT_ORPHANED = 125


def _load_prctl() -> Any:
    """Return libc's ``prctl`` (ctypes), or None where the platform has none."""
    if not sys.platform.startswith('linux'):
        return None
    try:
        import ctypes
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _load_prctl()


def child_setup(niceness: int = 0) -> Optional[Any]:
    """Return the ``preexec_fn`` of a node process: niceness, and death with its runner.

    The child gets :data:`PARENT_DEATH_SIGNAL` when the runner's process ends, even by
    SIGKILL, and ends itself at once if the runner died before the setting took hold (its
    parent is then no longer the runner). Linux delivers the signal when the *thread* that
    forked the child ends, so it is set only when forking from the main thread (which lives
    as long as the process); elsewhere, and where prctl is missing, only ``niceness`` is set.
    Returns None when there is nothing to do.
    """
    import threading

    parent = os.getpid()
    pdeath = _PRCTL is not None and threading.current_thread() is threading.main_thread()
    if not pdeath and not niceness:
        return None

    def setup() -> None:
        if niceness:
            os.nice(niceness)
        if pdeath:
            _PRCTL(PR_SET_PDEATHSIG, int(PARENT_DEATH_SIGNAL), 0, 0, 0)
            if os.getppid() != parent:          # the runner died before prctl took hold
                os._exit(EXIT_ORPHANED)
    return setup


def start_process(name: str, argv: Sequence[str], log_path: Path, env: Mapping[str, str],
                  niceness: int = 0) -> NodeProcess:
    """Start ``argv`` with its output into ``log_path``, in a process group of its own.

    ``niceness`` > 0 lowers the process's priority; < 0 raises it (``os.nice``; that needs
    CAP_SYS_NICE, the real-time loop's lever on a shared machine: docs/timing.md). The
    process ends with its runner (:func:`child_setup`). Its own process group keeps a
    terminal's Ctrl-C to the runner, which stops the nodes in order (:func:`stop_nodes`).
    """
    argv = list(argv)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log_file = open(log_path, 'w', encoding='utf-8')
    popen = subprocess.Popen(argv, stdout=log_file, stderr=subprocess.STDOUT, env=dict(env),
                             stdin=subprocess.DEVNULL, preexec_fn=child_setup(niceness),
                             process_group=0)
    return NodeProcess(name, argv, log_path, popen, log_file)


#: Signals a runner turns into the clean stop SIGINT takes (:func:`stop_on_signals`).
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class Stopped(KeyboardInterrupt):
    """Raised in the main thread by a SIGTERM or SIGHUP (:func:`stop_on_signals`)."""

    def __init__(self, signum: int) -> None:
        super().__init__(f'stopped by {signal.Signals(signum).name}')
        self.signum = signum


_stop_signal: List[int] = []


def _on_stop_signal(signum: int, frame: Any) -> None:
    if _stop_signal:                # the stop is under way: let it finish in order
        sys.stderr.write(f'{signal.Signals(signum).name}: already stopping\n')
        return
    _stop_signal.append(signum)
    raise Stopped(signum)


def stop_on_signals() -> None:
    """Make SIGTERM and SIGHUP take the path of SIGINT in this process.

    Each raises a KeyboardInterrupt (:class:`Stopped`), so every ``finally`` runs and
    :func:`~hoist_experiments.graph.run_one` stops its nodes in order. The first one raises;
    later ones are ignored while the stop goes on (SIGINT still raises). Call it from the main
    thread of a runner (a console script or a bench).
    """
    for sig in STOP_SIGNALS:
        signal.signal(sig, _on_stop_signal)


def interrupted_exit_code(exc: BaseException) -> int:
    """Return a runner's exit code after ``exc``: 128 + the signal (SIGINT: 130)."""
    return 128 + int(getattr(exc, 'signum', signal.SIGINT))


def cpu_seconds(pid: int) -> float:
    """Return the CPU time (user + system) a live process has used, s (NaN if unknown)."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as fh:
            fields = fh.read().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, ValueError, IndexError):
        return math.nan


def stop_nodes(procs: Iterable[NodeProcess], timeout_s: float = STOP_TIMEOUT_S) -> Dict[str, int]:
    """Stop node processes: SIGINT, then SIGTERM, then SIGKILL; return their exit codes.

    A process still alive ``timeout_s`` after SIGTERM has its stacks written into its log
    (:func:`dump_stacks`) before it is killed: where it hung is the first thing to know.
    """
    procs = [p for p in procs]
    for p in procs:
        if p.popen.poll() is None:
            p.popen.send_signal(signal.SIGINT)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        deadline = time.monotonic() + timeout_s
        for p in procs:
            try:
                p.popen.wait(max(deadline - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                pass
        alive = [p for p in procs if p.popen.poll() is None]
        if not alive:
            break
        for p in alive:
            if sig == signal.SIGKILL:
                dump_stacks(p)
            p.popen.send_signal(sig)
    codes = {}
    for p in procs:
        try:
            codes[p.name] = p.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:  # pragma: no cover - SIGKILL does not fail
            codes[p.name] = -9
        if p.log_file is not None:
            p.log_file.close()
            p.log_file = None
    return codes


def failure(reason: str, culprit: Optional[NodeProcess]) -> GraphError:
    """Return the GraphError of ``reason``, with the last output lines of ``culprit`` if any."""
    text = reason
    if culprit is not None:
        text += f'\n--- last lines of {culprit.name} ({culprit.log_path}) ---\n{culprit.tail()}'
    return GraphError(text)
