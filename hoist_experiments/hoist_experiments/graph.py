"""Run the node graph, one controller at a time (``--mode graph``), in one of two layouts.

For each controller :func:`run_graph` starts the nodes ``recorder``, ``tdo``, ``cdo``,
``controller`` and ``rig`` (``rig_sim``, or ``rig_driver`` against a target), each with
``--ros-args -r __ns:=<namespace> --params-file <generated yaml>`` (``use_sim_time`` for all but
the rig): **composed** (the default) all of them in one ``hoist_container`` process on one
executor (the recorder optionally in its own process), or as **processes**, one per node as
``ros2 launch`` would start them (:func:`process_units`). It waits until the graph is
connected, releases the rig (``rig/start``) once the recorder matched every recorded topic,
lets the rig run the profile (the rig exits when it ends, parameter ``exit_at_end``; composed,
the whole process with it), stops the other processes with SIGINT (SIGTERM, then SIGKILL
after a timeout) and reads the bag ``OUT/bags/<controller>/`` into a
:class:`~hoist_bags.run_record.RunRecord`. Both layouts give the same bag messages in
lock-step (docs/architecture.md, "Two layouts").

How the nodes get their parameters: the scenario is written to ``OUT/graph/scenario.yaml``
and handed to the rig (``scenario``), and to the recorder as the bag's ``hoist.scenario``
custom data (JSON), so that ``hoist-analyze`` of the bag knows the whole scenario; the design
model the observers and the controller need is ``scenario.design``, passed to them as
``design.<key>`` parameters, with ``dt_s`` (the names ``hoist_observers.design_params``
declares). Every generated params file is kept in
``OUT/graph/<controller>/`` and every process's output in ``OUT/logs/<controller>/<process>.log``
(``container.log`` composed).

Discovery: the processes get ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
unless the caller's environment sets them, and UDP instead of Fast DDS's shared-memory
transport (:mod:`hoist_msgs_py.dds_transport`; see :func:`graph_environment`).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import yaml

from hoist_msgs_py import contract, dds_transport
from hoist_msgs_py.contract import SCENARIO_METADATA_KEY, SCENARIO_NAME_METADATA_KEY
from hoist_msgs_py.domains import DomainLeases

#: The environment variables by which a process joins the graph's DDS domain.
DDS_ENV = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', dds_transport.PROFILE_ENV,
           'FASTDDS_BUILTIN_TRANSPORTS')
#: Wall-clock watchdog of the rig in a lock-step experiment, s. The rig's default (20 ms) is
#: for a real rig; a lock-stepped simulation on a loaded machine must not abort a run for a
#: scheduler hiccup, and the sim time does not advance while it waits. See docs/timing.md.
LOCKSTEP_WATCHDOG_S = 5.0
#: Controller's wait for an observer estimate in a lock-step experiment, s (< the watchdog).
LOCKSTEP_ESTIMATE_TIMEOUT_S = 2.0
#: After a node died mid-run, wait the rig's watchdog time plus this for the rig to report its
#: fault and exit, s.
DEATH_GRACE_S = 5.0
#: Real time: samples run lock-step before the 1 kHz tick starts, so that every node has run
#: (and JIT-loaded) its core once; the profile's idle start covers them. See docs/timing.md.
REALTIME_WARMUP_SAMPLES = 100
#: Longest wait for the graph to connect (includes the nodes' start-up and JIT warm-up), s.
CONNECT_TIMEOUT_S = 90.0
#: Longest wait for a node to stop after SIGINT, then after SIGTERM, s.
STOP_TIMEOUT_S = 10.0
#: The nodes of a graph run: (node name, package, executable).
NODES: Tuple[Tuple[str, str, str], ...] = (
    ('recorder', 'hoist_bags', 'recorder'),
    ('tdo', 'hoist_observers', 'tdo'),
    ('cdo', 'hoist_observers', 'cdo'),
    ('controller', 'hoist_control', 'controller'),
    ('rig', 'hoist_plant', 'rig_sim'),
)
#: How the graph's nodes share processes: all but the recorder in one ``hoist_container``
#: (composed, the default) or each node its own process (processes). See docs/architecture.md.
LAYOUTS = ('composed', 'processes')
#: Where the recorder runs in the composed layout: ``'container'`` (on the graph's executor,
#: the default) or ``'process'`` (its own). docs/timing.md has the measurements behind the
#: default: in its own process the recorder costs the container about as much (the UDP sends
#: of six publishers to another process) as its own callbacks cost in the container.
RECORDER_PLACES = ('container', 'process')
#: The nodes on the loop's path (measurement to command): in the processes layout of a
#: real-time run each of their processes gets the run's ``--rt-priority`` (the recorder not).
LOOP_NODES = ('tdo', 'cdo', 'controller', 'rig')
#: The rig executables a graph can run (node 'rig' both).
RIGS = ('rig_sim', 'rig_driver')
#: Name of the composed process (its log is ``OUT/logs/<controller>/container.log``).
CONTAINER = 'container'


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


def write_params_file(path: Path, node_fqn: str, params: Mapping[str, Any]) -> Path:
    """Write a ``--params-file`` YAML for one node (``{node_fqn: {ros__parameters: ...}}``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'w', encoding='utf-8') as fh:
        yaml.safe_dump({node_fqn: {'ros__parameters': dict(params)}}, fh, sort_keys=True)
    return path


def design_parameters(scenario: Any) -> Dict[str, Any]:
    """Return the ``design.<key>`` and ``dt_s`` parameters of the observers and controller."""
    out: Dict[str, Any] = {f'design.{k}': float(v) for k, v in scenario.design.items()}
    out['dt_s'] = float(scenario.dt_s)
    return out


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
    :func:`run_one` stops its nodes in order. The first one raises; later ones are ignored
    while the stop goes on (SIGINT still raises). Call it from the main thread of a runner
    (a console script or a bench).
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


@dataclass
class _Watcher:
    """The runner's own rclpy node: graph introspection and the nodes' typed facts.

    It reads ``RIG_STATISTICS`` (:attr:`rig_statistics`, channel name to number), ``RIG_ERROR``
    (:attr:`rig_error`) and ``RECORDER_MATCHED`` (:attr:`recorder_matched`, resolved topic to
    matched publishers); all three are latched, so it has their newest values whenever it
    joins. It does not read ``/diagnostics``: that is for people and monitors.
    """

    domain_id: int
    namespace: str
    context: Any = None
    node: Any = None
    executor: Any = None
    rig_statistics: Dict[str, float] = field(default_factory=dict)
    rig_error: str = ''
    recorder_matched: Optional[Dict[str, int]] = None

    def __enter__(self) -> '_Watcher':
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from hoist_msgs_py.ros_qos import qos_profile

        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node('graph_runner', namespace=self.namespace,
                                      context=self.context, start_parameter_services=False)
        for topic, msg_type, callback in (
                (contract.RIG_STATISTICS, JointState, self._on_statistics),
                (contract.RIG_ERROR, String, self._on_error),
                (contract.RECORDER_MATCHED, JointState, self._on_matched)):
            self.node.create_subscription(msg_type, topic.name, callback,
                                          qos_profile(topic.qos))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        return self

    def __exit__(self, *exc: Any) -> None:
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def _on_statistics(self, msg: Any) -> None:
        from hoist_msgs_py.records import RecordError, by_name
        try:
            self.rig_statistics = by_name(contract.RIG_STATISTICS, msg)
        except RecordError as exc:          # another rig's contract: say so, keep the last
            self.node.get_logger().warning(f'ignored a rig/statistics record: {exc}')

    def _on_error(self, msg: Any) -> None:
        self.rig_error = str(msg.data)

    def _on_matched(self, msg: Any) -> None:
        self.recorder_matched = {str(n): int(c) for n, c in zip(msg.name, msg.position)
                                 if math.isfinite(c)}

    def rig_fact(self, name: str, default: float = math.nan) -> float:
        """Return the newest ``RIG_STATISTICS`` value ``name`` (``default`` if none or NaN)."""
        value = self.rig_statistics.get(name, math.nan)
        return value if math.isfinite(value) else default

    def spin(self, seconds: float) -> None:
        """Process callbacks for about ``seconds``."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                break
            self.executor.spin_once(timeout_sec=left)

    def unmatched_by_recorder(self, topics: Sequence[str]) -> List[str]:
        """Return which of ``topics`` (resolved) the recorder reports no publisher on yet."""
        matched = self.recorder_matched or {}
        return [t for t in topics if matched.get(t, 0) < 1]

    def call_trigger(self, service: str, timeout_s: float) -> Tuple[bool, str]:
        """Call a std_srvs/Trigger service of the graph; (False, why) if it did not answer."""
        from std_srvs.srv import Trigger
        client = self.node.create_client(Trigger, service)
        try:
            t_end = time.monotonic() + timeout_s
            while not client.service_is_ready():
                if time.monotonic() > t_end:
                    return False, f'service {service} not available within {timeout_s:g} s'
                self.spin(0.05)
            future = client.call_async(Trigger.Request())
            while not future.done():
                if time.monotonic() > t_end:
                    return False, f'service {service} did not answer within {timeout_s:g} s'
                self.executor.spin_once(timeout_sec=0.05)
            res = future.result()
            return bool(res.success), str(res.message)
        finally:
            self.node.destroy_client(client)

    def missing_links(self, expected: Sequence[Tuple[str, str, str]]) -> List[str]:
        """Return what of ``expected`` (kind, topic, node) the graph does not show yet."""
        missing = []
        for kind, topic, node in expected:
            if kind == 'pub':
                infos = self.node.get_publishers_info_by_topic(topic)
            else:
                infos = self.node.get_subscriptions_info_by_topic(topic)
            if not any(i.node_name == node for i in infos):
                missing.append(f'{node} has no {"publisher" if kind == "pub" else "subscription"}'
                               f' on {topic}')
        return missing


def expected_links(namespace: str) -> List[Tuple[str, str, str]]:
    """Return the (kind, topic, node) pairs a connected graph shows, rig excluded."""
    names = {t: n for n, t in contract.topics_by_name(namespace).items()}
    r = {t: names[t] for t in contract.ALL_TOPICS}
    links = [('sub', r[t], 'recorder') for t in contract.ALL_TOPICS]
    links += [('sub', r[contract.RIG_MEASUREMENT], n) for n in ('tdo', 'cdo', 'controller')]
    links += [('pub', r[contract.TDO_ESTIMATE], 'tdo'), ('pub', r[contract.CDO_ESTIMATE], 'cdo'),
              ('pub', r[contract.VALVE_COMMAND], 'controller')]
    return links


def recorded_topics(namespace: str) -> List[str]:
    """Return the resolved topics the recorder must have matched a publisher on before sample 0.

    Every sample topic (``RECORD_TOPICS``: the graph always runs both observers, so their
    estimates are recorded whichever controller runs) and ``/clock``; ``/diagnostics`` is the
    status, not the run.
    """
    names = {t: n for n, t in contract.topics_by_name(namespace).items()}
    return [names[t] for t in contract.RECORD_TOPICS + (contract.CLOCK,)]


def _scenario_yaml(scenario: Any, path: Path) -> Path:
    data = scenario.to_dict()
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'w', encoding='utf-8') as fh:
        yaml.safe_dump(data, fh, sort_keys=False)
    return path


#: Seconds the rig waits after its own matches before sample 0 (discovery of the other pairs).
START_SETTLE_S = 2.0
#: The recorder's chunk span in a graph run, s of samples (the recorder's default is 0.1 s).
#: Composed, the recorder closes its chunks on the tick's thread: closing a 0.1 s chunk cost a
#: median 556 us (max 794 us), a 0.02 s one 80 us (max 280 us), for 0.7 % more file
#: (docs/timing.md); a command that waits 0.6 ms behind a chunk close misses its 1 ms tick.
RECORDER_CHUNK_SPAN_S = 0.02
#: The same when every node is in one process: one DDS participant, no discovery between the
#: pairs (the recorder's reported matches still gate rig/start).
START_SETTLE_ONE_PROCESS_S = 0.2


def node_parameters(controller: str, scenario: Any, scenario_file: Path, bag_dir: Path,
                    seed: Optional[int], timing: str, executor: str = 'events',
                    max_steps: int = 0, gains: Any = None) -> Dict[str, Dict[str, Any]]:
    """Return the ROS parameters of every node of one graph run, keyed by node name.

    ``gains`` (a :class:`hoist_control.gains.Gains`, default ``Gains()``) is written whole: the
    observers get their own parameters from ``gains.tdo`` / ``gains.cdo`` and the controller
    every ``gains.<name>``, so the stability conditions the controller checks at start are
    checked on exactly what the observers run with.
    """
    from hoist_control.gains import Gains, gains_to_parameters, observer_parameters

    gains = Gains() if gains is None else gains
    own = observer_parameters(gains)
    design = design_parameters(scenario)
    lockstep = timing == 'lockstep'
    rig = {
        'timing': timing, 'scenario': str(scenario_file), 'seed': -1 if seed is None else seed,
        'overrides': '', 'exit_at_end': True, 'exit_on_fault': True, 'publish_clock': True,
        # configure and activate at start, whatever the rig's own default (rig_driver: false)
        'autostart': True,
        'command_timeout_s': LOCKSTEP_WATCHDOG_S if lockstep else 0.020,
        'start.measurement_subscribers': 4, 'start.command_publishers': 1,
        # Settle after the rig's own matches: the other pairs (recorder <-> controller above
        # all) may still be discovering on a loaded machine; once a recorder matched the
        # controller's commands only after 1.6 s of running (0.5 s settle).
        'start.settle_s': START_SETTLE_S, 'start.timeout_s': CONNECT_TIMEOUT_S,
        'first_command_timeout_s': 30.0 if lockstep else 0.0,
        'max_steps': int(max_steps), 'executor': executor,
        'realtime_warmup_samples': 0 if lockstep else REALTIME_WARMUP_SAMPLES,
    }
    observer = dict(design, use_sim_time=True, executor=executor)
    ctrl = dict(design, use_sim_time=True, executor=executor, controller=controller)
    ctrl.update({f'gains.{k}': v for k, v in gains_to_parameters(gains).items()})
    if lockstep:
        ctrl['estimate_timeout_s'] = LOCKSTEP_ESTIMATE_TIMEOUT_S
    recorder = {'use_sim_time': True, 'output': str(bag_dir), 'label': controller,
                'chunk_span_s': RECORDER_CHUNK_SPAN_S,
                'metadata': [f'controller={controller}', 'mode=graph', f'timing={timing}',
                             f'seed={"scenario" if seed is None else seed}',
                             f'{SCENARIO_NAME_METADATA_KEY}={getattr(scenario, "name", "")}',
                             f'{SCENARIO_METADATA_KEY}={scenario_json(scenario)}']}
    return {'recorder': recorder, 'tdo': dict(observer, **own['tdo']),
            'cdo': dict(observer, **own['cdo']), 'controller': ctrl, 'rig': rig}


def scenario_json(scenario: Any) -> str:
    """Return the scenario as the JSON text of the bag's ``hoist.scenario`` custom data.

    ``hoist-analyze`` of the bag writes it back into ``metadata.json`` (see
    :func:`hoist_experiments.analyze.scenario_of`); floats survive the round trip exactly.
    """
    return json.dumps(scenario.to_dict(), sort_keys=True, separators=(',', ':'))


def _fail(reason: str, procs: Sequence[NodeProcess], culprit: Optional[NodeProcess]) -> GraphError:
    text = reason
    if culprit is not None:
        text += f'\n--- last lines of {culprit.name} ({culprit.log_path}) ---\n{culprit.tail()}'
    return GraphError(text)


def start_fake_target(out_dir: Path, env: Mapping[str, str], scenario: Any,
                      mode: str = 'realtime', target_timeout_s: float = 0.1,
                      seed: Optional[int] = None, prefer: str = 'venv',
                      timeout_s: float = CONNECT_TIMEOUT_S) -> Tuple[NodeProcess, int]:
    """Start ``fake_rig_target`` (its own process and watchdog) on a free loopback port.

    It runs ``scenario`` (written to ``OUT/target/scenario.yaml``); its output goes to
    ``OUT/logs/fake_rig_target.log``. Returns the process and its port, for ``rig_driver``'s
    ``target_port``.

    Raises
    ------
    GraphError
        If it exits or does not report its port within ``timeout_s``.
    """
    out_dir = Path(out_dir)
    scen = _scenario_yaml(scenario, out_dir / 'target' / 'scenario.yaml')
    port_file = out_dir / 'target' / 'port'
    argv = [find_executable('hoist_plant', 'fake_rig_target', prefer), '--port', '0',
            '--bind', '127.0.0.1', '--mode', mode, '--scenario', str(scen),
            '--target-timeout-s', repr(float(target_timeout_s)), '--port-file', str(port_file)]
    if seed is not None:
        argv += ['--seed', str(int(seed))]
    proc = start_process('fake_rig_target', argv, out_dir / 'logs' / 'fake_rig_target.log', env)
    t_end = time.monotonic() + timeout_s
    while not port_file.exists():
        if proc.popen.poll() is not None or time.monotonic() > t_end:
            stop_nodes([proc])
            raise _fail(f'fake_rig_target did not report its port within {timeout_s:g} s',
                        [proc], proc)
        time.sleep(0.05)
    return proc, int(port_file.read_text(encoding='ascii'))


def process_units(layout: str, recorder: str = 'container') -> List[Tuple[str, List[str]]]:
    """Return the processes of a layout: ``(process name, node names)``, the rig's last.

    ``processes``: one per node of :data:`NODES`. ``composed``: one ``container`` with tdo,
    cdo, controller and rig, and the recorder in its own process (``recorder='process'``) or
    first in the container (``'container'``, the default).

    Raises
    ------
    GraphError
        If ``layout`` or ``recorder`` is not one of :data:`LAYOUTS` / :data:`RECORDER_PLACES`.
    """
    if layout not in LAYOUTS:
        raise GraphError(f'layout must be one of {", ".join(LAYOUTS)}, got {layout!r}')
    if recorder not in RECORDER_PLACES:
        raise GraphError(f'recorder must be one of {", ".join(RECORDER_PLACES)}, '
                         f'got {recorder!r}')
    names = [n for n, _, _ in NODES]
    if layout == 'processes':
        return [(n, [n]) for n in names]
    if recorder == 'process':
        return [('recorder', ['recorder']), (CONTAINER, [n for n in names if n != 'recorder'])]
    return [(CONTAINER, names)]


def process_flags_for(node: str, timing: str, rt_priority: Optional[int]) -> List[str]:
    """Return the process flags of ``node`` run as its own process (processes layout).

    Real time: the nodes of :data:`LOOP_NODES` get ``--rt-priority`` (the one given, else
    :data:`~hoist_msgs_py.node_runtime.DEFAULT_RT_PRIORITY`: tdo, cdo and the controller have
    no ``timing`` parameter of their own to default on), the recorder none. Lock-step: only the
    rig, and only a priority given (None: its own default, normal scheduling).
    """
    from hoist_msgs_py.node_runtime import DEFAULT_RT_PRIORITY

    if timing == 'realtime' and node in LOOP_NODES:
        return ['--rt-priority', str(int(DEFAULT_RT_PRIORITY if rt_priority is None
                                         else rt_priority))]
    if node == 'rig' and rt_priority is not None:
        return ['--rt-priority', str(int(rt_priority))]
    return []


def realtime_summary(statistics: Mapping[str, float]) -> Dict[str, Any]:
    """Return the ``realtime`` object of ``metrics.json`` from the rig's last statistics.

    ``statistics`` is the newest ``RIG_STATISTICS`` record by channel name. The rig's own
    measurements (ticks, command age shares, sample-to-command latency in ms, overruns,
    faults) and what its process ran with (``rt_priority``: the SCHED_FIFO priority the rig's
    thread had, 0: normal scheduling; ``memory_locked``); a value not known (NaN, missing) is
    None.
    """
    def num(key: str, kind: type, scale: float = 1.0) -> Any:
        value = statistics.get(key, math.nan)
        if not math.isfinite(value):
            return None
        return int(value) if kind is int else value * scale
    out: Dict[str, Any] = {key: num(key, kind) for key, kind in (
        ('ticks', int), ('share_age_ge_1', float), ('share_age_ge_2', float))}
    for q in ('p50', 'p99', 'max'):
        out[f'latency_{q}_ms'] = num(f'latency_{q}_s', float, 1e3)
    out.update({key: num(key, int) for key in ('overruns', 'faults', 'rt_priority')})
    locked = num('memory_locked', int)
    out['memory_locked'] = None if locked is None else locked == 1
    return out


def run_one(controller: str, scenario: Any, out_dir: Path, seed: Optional[int] = None,
            timing: str = 'lockstep', progress: bool = True,
            namespace: str = contract.DEFAULT_NAMESPACE, executor: str = 'events',
            max_steps: int = 0, prefer: str = 'venv',
            env: Optional[Mapping[str, str]] = None,
            rig_overrides: Optional[Mapping[str, Any]] = None,
            niceness: Optional[Mapping[str, int]] = None, gains: Any = None,
            layout: str = 'composed', recorder: str = 'container', gc_mode: str = 'freeze',
            cpu_by_node: bool = False, rig: str = 'rig_sim',
            rt_priority: Optional[int] = None,
            sim_time: str = 'shared', live_view_port: Optional[int] = None,
            intra_process: bool = True) -> Tuple[Any, float, Dict[str, Any]]:
    """Run the graph for one controller; return (RunRecord, wall_s, facts).

    ``layout`` (:data:`LAYOUTS`) and ``recorder`` (:data:`RECORDER_PLACES`) say which nodes
    share a process (:func:`process_units`); ``gc_mode`` is the container's ``--gc`` and
    ``rt_priority`` the ``--rt-priority`` of the process that holds the rig (the container;
    None: its own, SCHED_FIFO at 50 in real time and none in lock-step; 0: normal
    scheduling), and in the processes layout of the loop's processes
    (:func:`process_flags_for`), and
    ``sim_time`` its ``--sim-time`` (``'shared'``: one ``/clock`` subscription per container)
    and ``intra_process`` its ``--intra-process`` (on: no DDS between the nodes it holds);
    ``live_view_port``: the recorder serves the live view on ``ws://127.0.0.1:PORT`` while it
    records (its ``live_view.port``; None: no live view);
    ``cpu_by_node`` has the container account its callbacks' CPU time by node
    (``facts['cpu_us_per_step_by_node']``). ``niceness`` is keyed by process name. ``rig`` is
    the rig's executable: ``rig_sim``, or ``rig_driver`` against a real-time target the caller
    started (``rig_overrides`` gives its ``target_port`` ...; :func:`start_fake_target`); the
    driver gets no scenario parameters, the target has the scenario.

    Raises
    ------
    GraphError
        If a node dies before the profile ends, the graph never connects, or the bag cannot be
        read; the message names the node and shows its last output lines.
    """
    from hoist_bags.bag_reader import read_run

    out_dir = Path(out_dir)
    gdir = out_dir / 'graph' / controller
    bag_dir = out_dir / 'bags' / controller
    if bag_dir.exists():
        # Never overwrite a recorded run: that bag may be the only copy of it.
        raise GraphError(f'{bag_dir} exists already: choose another --out directory or move '
                         'the old run away (recorded bags are never overwritten)')
    env = dict(graph_environment() if env is None else env)
    domain_id = int(env['ROS_DOMAIN_ID'])
    bag_dir.parent.mkdir(parents=True, exist_ok=True)
    scen_file = _scenario_yaml(scenario, out_dir / 'graph' / 'scenario.yaml')
    params = node_parameters(controller, scenario, scen_file, bag_dir, seed, timing, executor,
                             max_steps, gains)
    # The rig also waits for rig/start, which this runner calls once the recorder has matched a
    # publisher on every topic it records (the settle time stays as a floor). Not in
    # node_parameters: whoever starts the nodes from those alone has no one to call it.
    params['rig']['start.hold'] = True
    if live_view_port is not None:
        params['recorder']['live_view.port'] = int(live_view_port)
    if rig not in RIGS:
        raise GraphError(f'rig must be one of {", ".join(RIGS)}, got {rig!r}')
    if rig != 'rig_sim':
        for key in ('scenario', 'seed', 'overrides'):
            params['rig'].pop(key)
    units = process_units(layout, recorder)
    if len(units) == 1:
        params['rig']['start.settle_s'] = START_SETTLE_ONE_PROCESS_S
    params['rig'].update(rig_overrides or {})
    ns = '/' + namespace.strip('/')
    n_total = max_steps or None
    pfiles = {name: write_params_file(gdir / f'{name}.yaml', f'{ns}/{name}', params[name])
              for name in params}
    exes = {name: (package, exe) for name, package, exe in NODES}
    exes['rig'] = ('hoist_plant', rig)
    cpu_file = gdir / 'cpu_by_node.json'
    rt_flags = [] if rt_priority is None else ['--rt-priority', str(int(rt_priority))]
    options = ['--executor', executor, '--gc', gc_mode, '--sim-time', sim_time,
               '--intra-process', 'on' if intra_process else 'off'] + (
        ['--cpu-report', str(cpu_file)] if cpu_by_node else []) + rt_flags
    procs: List[NodeProcess] = []
    facts: Dict[str, Any] = {'domain_id': domain_id, 'namespace': ns, 'timing': timing,
                             'layout': layout, 'processes': {u: m for u, m in units}}
    t0 = time.monotonic()
    old_env = {k: os.environ.get(k) for k in DDS_ENV}
    for k in DDS_ENV:                   # this process's watcher joins the graph the same way
        if k in env:
            os.environ[k] = env[k]
    bar = None
    try:
        with _Watcher(domain_id, ns) as watch:
            for unit, members in units:
                if members == ['rig']:      # a rig of its own starts on a connected graph
                    _wait_connected(watch, procs, ns)
                log = out_dir / 'logs' / controller / f'{unit}.log'
                nice = (niceness or {}).get(unit, 0)
                if members == [unit]:
                    package, exe = exes[unit]
                    procs.append(start_node(unit, find_executable(package, exe, prefer), ns,
                                            pfiles[unit], log, env, niceness=nice,
                                            flags=process_flags_for(unit, timing, rt_priority)))
                else:
                    procs.append(start_container(
                        unit, find_executable('hoist_msgs_py', 'hoist_container', prefer),
                        [(exes[m][1], ns, pfiles[m]) for m in members], log, env, options,
                        niceness=nice))
            rig = procs[-1]
            if units[-1][1] != ['rig']:     # composed: the rig holds its start (start.hold)
                _wait_connected(watch, procs, ns)
            if params['rig'].get('start.hold', False):
                _wait_recorder_then_start(watch, procs, ns)
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=n_total, desc=f'graph {controller}', unit='step',
                           leave=False, file=sys.stderr, mininterval=0.5)
            dead: Dict[str, int] = {}
            give_up: Optional[float] = None
            cpu: Dict[str, float] = {}
            cpu0: Optional[Dict[str, float]] = None
            k0 = 0
            while rig.popen.poll() is None:
                watch.spin(0.1)
                k = int(watch.rig_fact('sample_index', 0))
                if bar is not None and k > bar.n:
                    if bar.total is None and math.isfinite(watch.rig_fact('n_steps')):
                        bar.total = int(watch.rig_fact('n_steps'))
                    bar.update(k - bar.n)
                for p in procs[:-1]:
                    if p.name not in dead and p.popen.poll() is not None:
                        # A node died mid-run: let the rig's watchdog bring it to the safe
                        # state (the bag shows it), then stop the rest. The recorder is not in
                        # the loop: stop at once, the bag is all there is.
                        dead[p.name] = p.popen.returncode
                        sys.stderr.write(f'graph run {controller!r}: node {p.name!r} exited '
                                         f'with code {p.popen.returncode} mid-run\n'
                                         f'{p.tail(5)}\n')
                        wait = 0.0 if p.name == 'recorder' else (
                            float(params['rig']['command_timeout_s']) + DEATH_GRACE_S)
                        give_up = min(give_up or math.inf, time.monotonic() + wait)
                if give_up is not None and time.monotonic() > give_up:
                    break
                cpu.update({p.name: cpu_seconds(p.popen.pid) for p in procs
                            if p.popen.poll() is None})
                if cpu0 is None and k > 0:
                    cpu0, k0 = dict(cpu), k
            watch.spin(0.3)
            if cpu0 is not None:             # CPU per step while running, start-up excluded
                k1 = int(watch.rig_fact('sample_index', 0))
                facts['cpu_us_per_step'] = {n: (cpu[n] - cpu0[n]) / max(k1 - k0, 1) * 1e6
                                            for n in cpu0}
            rc = rig.popen.poll()
            statistics = dict(watch.rig_statistics)
            facts['rig_statistics'] = statistics
            facts['rig_exit_code'] = rc
            reasons = [f'node {n!r} exited with code {c} mid-run' for n, c in dead.items()]
            if rc is None:
                reasons.append('the rig was stopped')
            elif rc != 0:
                reasons.append(f'rig: {watch.rig_error}' if watch.rig_error
                               else f'rig exited with code {rc}')
                if rc != 3 and not dead:            # not a fault: a failure of the rig
                    raise _fail(f"graph run {controller!r}: node 'rig' exited with code "
                                f'{rc}', procs, rig)
            if reasons:
                facts['aborted'] = '; '.join(reasons)
    finally:
        if bar is not None:
            bar.close()
        codes = stop_nodes(procs)
        facts['exit_codes'] = codes
        for k, v in old_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    wall_total = time.monotonic() - t0
    rec_unit = next(u for u, m in units if 'recorder' in m)
    rec_proc = next((p for p in procs if p.name == rec_unit), None)
    # A recorder composed with the rig ends with the rig's code (0, or 3 after a fault).
    fine = (0, -signal.SIGINT) + ((facts.get('rig_exit_code'),) if rec_unit == units[-1][0]
                                  else ())
    if rec_proc is None or codes.get(rec_unit) not in fine:
        raise _fail(f'graph run {controller!r}: the recorder ({rec_unit}) exited with code '
                    f'{codes.get(rec_unit)}; the bag may be incomplete', procs, rec_proc)
    if cpu_by_node and cpu_file.is_file():
        k_all = max(int(watch.rig_fact('sample_index', 0)), 1)
        by_node = json.loads(cpu_file.read_text(encoding='utf-8'))
        # Without each node's longest call: the rig's first tick compiles its model.
        facts['cpu_us_per_step_by_node'] = {n: (v['cpu_s'] - v['max_call_s']) / k_all * 1e6
                                            for n, v in by_node['nodes'].items()}
        facts['cpu_us_per_step_container'] = by_node['process_cpu_s'] / k_all * 1e6
        facts['cpu_max_call_ms_by_node'] = {n: v['max_call_s'] * 1e3
                                            for n, v in by_node['nodes'].items()}
        facts['cpu_max_call_by_node'] = {n: v.get('max_call', '')
                                         for n, v in by_node['nodes'].items()}
        facts['wall_top_by_node'] = {n: v.get('wall_top', [])
                                     for n, v in by_node['nodes'].items()}
        facts['executor_gap_top'] = by_node.get('gap_top', [])
        facts['gc_by_generation'] = by_node.get('gc', {})
        facts['page_faults'] = by_node.get('page_faults', {})
    try:
        record = read_run(bag_dir, controller, namespace=ns)
    except Exception as exc:  # the reader's own errors say what is wrong with the bag
        raise _fail(f'graph run {controller!r}: cannot read the bag {bag_dir}: {exc}', procs,
                    rec_proc) from exc
    steps = int(watch.rig_fact('sample_index', 0))
    sps = watch.rig_fact('steps_per_s')
    wall_s = steps / sps if steps and math.isfinite(sps) and sps > 0 else wall_total
    facts.update(steps=steps, steps_per_s=sps, wall_total_s=wall_total, bag=str(bag_dir))
    short = {t.name: len(record.series[t.name]) if t.name in record.series else 0
             for t in contract.RECORD_TOPICS}
    short = {n: c for n, c in short.items() if c != steps}
    if short and 'aborted' not in facts:
        facts['warnings'] = [f'the bag holds {c} samples of {n}, the rig ran {steps}'
                             for n, c in short.items()]
        for w in facts['warnings']:
            sys.stderr.write(f'graph run {controller!r}: {w}\n')
    record.controller = controller
    extra: Dict[str, Any] = {'layout': layout, 'timing': timing}
    if timing == 'realtime':
        extra['realtime'] = realtime_summary(statistics)
    record.meta.update({'mode': 'graph', 'timing': timing, 'layout': layout, 'graph': facts,
                        'metrics_extra': extra,
                        'seed': seed if seed is not None else getattr(scenario, 'seed', None)})
    if 'aborted' in facts:
        record.meta['aborted'] = facts['aborted']
    return record, wall_s, facts


def _wait_for(watch: _Watcher, procs: Sequence[NodeProcess], missing_now: Any,
              t_end: float) -> List[str]:
    """Spin until ``missing_now()`` returns nothing or ``t_end``; return what is still missing.

    Raises
    ------
    GraphError
        If a started node dies meanwhile.
    """
    missing: List[str] = ['(not checked yet)']
    while time.monotonic() < t_end:
        for p in procs:
            if p.popen.poll() is not None:
                raise _fail(f'node {p.name!r} exited with code {p.popen.returncode} while the '
                            'graph was starting', procs, p)
        missing = missing_now()
        if not missing:
            return []
        watch.spin(0.1)
    return missing


def _wait_connected(watch: _Watcher, procs: Sequence[NodeProcess], ns: str) -> None:
    """Wait until the started nodes show every expected link; raise on a death or time-out."""
    links = expected_links(ns)
    missing = _wait_for(watch, procs, lambda: watch.missing_links(links),
                        time.monotonic() + CONNECT_TIMEOUT_S)
    if missing:
        culprit = next((p for p in procs if any(m.startswith(p.name + ' ') for m in missing)),
                       None)
        raise _fail(f'the graph did not connect within {CONNECT_TIMEOUT_S:g} s: '
                    + '; '.join(missing), procs, culprit)


def _wait_recorder_then_start(watch: _Watcher, procs: Sequence[NodeProcess], ns: str) -> None:
    """Wait until the recorder matched every topic it records, then release the rig.

    Raises
    ------
    GraphError
        If a node dies meanwhile, or the recorder has not matched every topic within
        ``CONNECT_TIMEOUT_S`` (the message names the unmatched topics), or rig/start fails.
    """
    topics = recorded_topics(ns)
    t_end = time.monotonic() + CONNECT_TIMEOUT_S
    unmatched = _wait_for(watch, procs, lambda: watch.unmatched_by_recorder(topics), t_end)
    if unmatched:
        seen = ('nothing seen on recorder/matched' if watch.recorder_matched is None
                else 'as recorder/matched reports')
        raise _fail(f'the recorder did not match a publisher within {CONNECT_TIMEOUT_S:g} s on: '
                    f'{", ".join(unmatched)} ({seen})', procs,
                    next((p for p in procs if p.name == 'recorder'), None))
    ok, message = watch.call_trigger(f'{ns}/{contract.START_SERVICE}',
                                     max(1.0, t_end - time.monotonic()))
    if not ok:
        raise _fail(f'rig/start failed: {message}', procs, procs[-1])


def run_graph(scenario: Any, controller_names: Sequence[str], out_dir: Any,
              seed: Optional[int] = None, timing: str = 'lockstep', progress: bool = True,
              scenario_path: Optional[str] = None, **options: Any
              ) -> Tuple[Dict[str, Any], Dict[str, float]]:
    """Run the graph once per controller; return ``(records, wall_s)`` keyed by controller.

    Parameters
    ----------
    scenario : Scenario
        The scenario (it is written to ``OUT/graph/scenario.yaml`` for the rig, so overrides
        already applied to it are kept).
    controller_names : sequence of str
        Controllers, run one after the other.
    out_dir : path
        Output directory; bags land in ``OUT/bags/<controller>/``.
    seed : int, optional
        Seed of the rig; None takes the scenario's.
    timing : str
        ``'lockstep'`` or ``'realtime'``.
    progress : bool
        Show a progress bar per controller.
    scenario_path : str, optional
        Where the scenario came from (stored in the records' meta only).
    **options
        ``namespace``, ``executor`` ('events' or 'single_threaded'), ``max_steps``,
        ``prefer`` ('venv' or 'ament'), ``env`` (full environment of the processes),
        ``rig_overrides`` (rig parameters to set, e.g. ``{'command_timeout_s': 0.05}``),
        ``gains`` (a :class:`hoist_control.gains.Gains` with the observers' parameters, written
        to the ``tdo``, ``cdo`` and ``controller`` params files; default ``Gains()``),
        ``layout`` ('composed' or 'processes'), ``recorder`` ('container' or 'process'),
        ``gc_mode``, ``cpu_by_node``, ``rig``, ``rt_priority`` (see :func:`run_one`),
        ``live_view_port`` (the recorder of each run serves the live view on this port: see
        :func:`run_one`).

    Returns
    -------
    records : dict
        ``{controller: RunRecord}``; a run the rig aborted (fault) has ``meta['aborted']``.
    wall_s : dict
        ``{controller: wall seconds of the profile}``.

    Raises
    ------
    GraphError
        If a node dies, the graph never connects or a bag is unusable.
    """
    if timing not in ('lockstep', 'realtime'):
        raise GraphError(f"timing must be 'lockstep' or 'realtime', got {timing!r}")
    live_port = options.get('live_view_port')
    records: Dict[str, Any] = {}
    wall: Dict[str, float] = {}
    for name in controller_names:
        record, wall_s, _ = run_one(name, scenario, Path(out_dir), seed=seed,
                                    timing=timing, progress=progress, **options)
        if scenario_path is not None:
            record.meta['scenario_path'] = str(scenario_path)
        if live_port is not None:
            record.meta['live_view'] = f'served by the recorder on ws://127.0.0.1:{live_port}'
        records[name] = record
        wall[name] = wall_s
    return records, wall


#: Niceness of the live view process: the graph's nodes come first on a loaded machine.
LIVE_VIEW_NICENESS = 10


def start_live_view(port: int, out_dir: Path, env: Mapping[str, str],
                    namespace: str = contract.DEFAULT_NAMESPACE,
                    prefer: str = 'venv', on_demand: bool = True) -> NodeProcess:
    """Start the ``live_view`` node as a process of its own beside a graph.

    Not what ``--live-view`` runs (the recorder serves it, :func:`run_one`); this is the other
    way, a viewer process subscribing to the topics itself, kept for ``bench/live_view.py``,
    which measures what that costs the loop. ``on_demand`` is the node's parameter: True (the
    default) subscribes to a topic only while a client watches it. It runs at niceness
    :data:`LIVE_VIEW_NICENESS` and serves ``ws://127.0.0.1:PORT``; its output goes to
    ``OUT/logs/live_view.log``.
    """
    ns = '/' + namespace.strip('/')
    pfile = write_params_file(Path(out_dir) / 'graph' / 'live_view.yaml', f'{ns}/live_view',
                              {'port': int(port), 'on_demand': bool(on_demand)})
    proc = start_node('live_view', find_executable('hoist_bags', 'live_view', prefer), ns,
                      pfile, Path(out_dir) / 'logs' / 'live_view.log', env,
                      niceness=LIVE_VIEW_NICENESS)
    sys.stderr.write(f'live view: ws://127.0.0.1:{port} (log {proc.log_path})\n')
    return proc
