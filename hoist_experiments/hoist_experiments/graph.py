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

Every option of a run is one :class:`GraphOptions` (frozen, checked when made). The parts:
:mod:`~hoist_experiments.graph_processes` (environment, start, stop, stacks, signals),
:mod:`~hoist_experiments.graph_params` (parameters and params files) and
:mod:`~hoist_experiments.graph_watcher` (the runner's own node).

Discovery: the processes get ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
unless the caller's environment sets them, and UDP instead of Fast DDS's shared-memory
transport (:mod:`hoist_msgs_py.dds_transport`; see
:func:`~hoist_experiments.graph_processes.graph_environment`).
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from hoist_experiments.graph_params import (CONNECT_TIMEOUT_S, START_SETTLE_ONE_PROCESS_S,
                                            node_parameters, write_params_file,
                                            write_scenario_yaml)
from hoist_experiments.graph_processes import (DDS_ENV, GraphError, NodeProcess, cpu_seconds,
                                               failure, find_executable, graph_environment,
                                               start_container, start_node, start_process,
                                               stop_nodes)
from hoist_experiments.graph_watcher import Watcher, wait_connected, wait_recorder_then_start
from hoist_msgs_py import contract
from hoist_msgs_py.container import GC_MODES, SIM_TIME_MODES
from hoist_msgs_py.node_runtime import DEFAULT_RT_PRIORITY, EXECUTORS

__all__ = ['DEATH_GRACE_S', 'NODES', 'LAYOUTS', 'RECORDER_PLACES', 'LOOP_NODES', 'RIGS',
           'CONTAINER', 'TIMINGS', 'PREFER', 'LIVE_VIEW_NICENESS', 'GraphOptionsError',
           'GraphOptions', 'process_units', 'process_flags_for', 'realtime_summary', 'run_one',
           'run_graph', 'start_fake_target', 'start_live_view']

#: After a node died mid-run, wait the rig's watchdog time plus this for the rig to report its
#: fault and exit, s.
DEATH_GRACE_S = 5.0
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
#: The timings of a run: the rig waits for every command (lock-step) or ticks at 1 kHz.
TIMINGS = ('lockstep', 'realtime')
#: Where :func:`~hoist_experiments.graph_processes.find_executable` looks first.
PREFER = ('venv', 'ament')
#: A namespace: ROS name tokens separated by ``/`` (leading and trailing ``/`` are dropped).
_NAMESPACE = re.compile(r'[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')


class GraphOptionsError(GraphError, ValueError):
    """A :class:`GraphOptions` field has a value no run can take; the message names it."""


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class GraphOptions:
    """How :func:`run_one` and :func:`run_graph` run the graph: every option, checked at once.

    Attributes
    ----------
    seed : int, optional
        Seed of the rig; None takes the scenario's.
    timing : str
        One of :data:`TIMINGS`.
    progress : bool
        Show a progress bar per controller.
    namespace : str
        Namespace of every node.
    executor : str
        The nodes' executor (:data:`hoist_msgs_py.node_runtime.EXECUTORS`).
    max_steps : int
        Stop the rig after this many samples (0: the whole profile).
    prefer : str
        Where the executables are looked up first (:data:`PREFER`).
    env : mapping, optional
        Full environment of the processes, with an integer ``ROS_DOMAIN_ID``; None:
        :func:`~hoist_experiments.graph_processes.graph_environment`.
    rig_overrides : mapping, optional
        Rig parameters to set, e.g. ``{'command_timeout_s': 0.05}`` or rig_driver's
        ``target_port`` (:func:`start_fake_target`).
    niceness : mapping, optional
        Niceness by process name (:func:`process_units`).
    gains : Gains, optional
        A :class:`hoist_control.gains.Gains` with the observers' parameters, written to the
        ``tdo``, ``cdo`` and ``controller`` params files; None: ``Gains()``.
    layout : str
        Which nodes share a process (:data:`LAYOUTS`, :func:`process_units`).
    recorder : str
        Where the recorder runs composed (:data:`RECORDER_PLACES`).
    gc_mode : str
        The container's ``--gc`` (:data:`hoist_msgs_py.container.GC_MODES`).
    cpu_by_node : bool
        The container accounts its callbacks' CPU time by node
        (``facts['cpu_us_per_step_by_node']``).
    rig : str
        The rig's executable (:data:`RIGS`): ``rig_sim``, or ``rig_driver`` against a real-time
        target the caller started; the driver gets no scenario parameters, the target has the
        scenario.
    rt_priority : int, optional
        ``--rt-priority`` (0..99) of the process that holds the rig (the container; None: its
        own, SCHED_FIFO at 50 in real time and none in lock-step; 0: normal scheduling), and
        in the processes layout of the loop's processes (:func:`process_flags_for`).
    sim_time : str
        The container's ``--sim-time`` (:data:`hoist_msgs_py.container.SIM_TIME_MODES`;
        ``'shared'``: one ``/clock`` subscription per container).
    live_view_port : int, optional
        The recorder serves the live view on ``ws://127.0.0.1:PORT`` (0..65535) while it
        records (its ``live_view.port``); None: no live view.
    intra_process : bool
        The container's ``--intra-process`` (on: no DDS between the nodes it holds).
    scenario_path : str, optional
        Where the scenario came from (:func:`run_graph` stores it in the records' meta only).

    Raises
    ------
    GraphOptionsError
        If a field has a value no run can take; the message names the field.
    """

    seed: Optional[int] = None
    timing: str = 'lockstep'
    progress: bool = True
    namespace: str = contract.DEFAULT_NAMESPACE
    executor: str = 'events'
    max_steps: int = 0
    prefer: str = 'venv'
    env: Optional[Mapping[str, str]] = None
    rig_overrides: Optional[Mapping[str, Any]] = None
    niceness: Optional[Mapping[str, int]] = None
    gains: Any = None
    layout: str = 'composed'
    recorder: str = 'container'
    gc_mode: str = 'freeze'
    cpu_by_node: bool = False
    rig: str = 'rig_sim'
    rt_priority: Optional[int] = None
    sim_time: str = 'shared'
    live_view_port: Optional[int] = None
    intra_process: bool = True
    scenario_path: Optional[str] = None

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> GraphOptionsError:
            return GraphOptionsError(f'GraphOptions.{name} {why}, got {getattr(self, name)!r}')

        for name, choices in (('timing', TIMINGS), ('executor', EXECUTORS), ('prefer', PREFER),
                              ('layout', LAYOUTS), ('recorder', RECORDER_PLACES),
                              ('gc_mode', GC_MODES), ('rig', RIGS),
                              ('sim_time', SIM_TIME_MODES)):
            if getattr(self, name) not in choices:
                raise bad(name, f'must be one of {", ".join(choices)}')
        for name in ('progress', 'cpu_by_node', 'intra_process'):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, 'must be True or False')
        if self.seed is not None and not _is_int(self.seed):
            raise bad('seed', 'must be an integer or None')
        if not _is_int(self.max_steps) or self.max_steps < 0:
            raise bad('max_steps', 'must be an integer >= 0 (0: the whole profile)')
        if self.rt_priority is not None and not (_is_int(self.rt_priority)
                                                 and 0 <= self.rt_priority <= 99):
            raise bad('rt_priority', 'must be an integer in 0..99 or None')
        if self.live_view_port is not None and not (_is_int(self.live_view_port)
                                                    and 0 <= self.live_view_port <= 65535):
            raise bad('live_view_port', 'must be a port in 0..65535 or None')
        if not isinstance(self.namespace, str) or not _NAMESPACE.fullmatch(
                self.namespace.strip('/')):
            raise bad('namespace', 'must be a ROS namespace (names of letters, digits and _ '
                      'between /)')
        if self.scenario_path is not None and not isinstance(self.scenario_path, (str, Path)):
            raise bad('scenario_path', 'must be a path or None')
        for name in ('env', 'rig_overrides', 'niceness'):
            value = getattr(self, name)
            if value is not None:
                if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
                    raise bad(name, 'must be a mapping with str keys or None')
                # frozen all the way down: a copy the caller cannot change under the run
                object.__setattr__(self, name, MappingProxyType(dict(value)))
        if self.env is not None:
            try:
                int(self.env['ROS_DOMAIN_ID'])
            except (KeyError, TypeError, ValueError):
                raise GraphOptionsError(
                    'GraphOptions.env must set ROS_DOMAIN_ID to an integer (graph_environment() '
                    f"makes such an environment), got {self.env.get('ROS_DOMAIN_ID')!r}") from None
        if self.niceness is not None and not all(_is_int(v) for v in self.niceness.values()):
            raise bad('niceness', 'must map process names to integers')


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
    scen = write_scenario_yaml(scenario, out_dir / 'target' / 'scenario.yaml')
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
            raise failure(f'fake_rig_target did not report its port within {timeout_s:g} s',
                          proc)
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


def _container_cpu_facts(cpu_file: Path, steps: int) -> Dict[str, Any]:
    """Return the facts of the container's ``--cpu-report`` file after a run of ``steps``."""
    k_all = max(steps, 1)
    by_node = json.loads(cpu_file.read_text(encoding='utf-8'))
    nodes = by_node['nodes']
    return {
        # Without each node's longest call: the rig's first tick compiles its model.
        'cpu_us_per_step_by_node': {n: (v['cpu_s'] - v['max_call_s']) / k_all * 1e6
                                    for n, v in nodes.items()},
        'cpu_us_per_step_container': by_node['process_cpu_s'] / k_all * 1e6,
        'cpu_max_call_ms_by_node': {n: v['max_call_s'] * 1e3 for n, v in nodes.items()},
        'cpu_max_call_by_node': {n: v.get('max_call', '') for n, v in nodes.items()},
        'wall_top_by_node': {n: v.get('wall_top', []) for n, v in nodes.items()},
        'executor_gap_top': by_node.get('gap_top', []),
        'gc_by_generation': by_node.get('gc', {}),
        'page_faults': by_node.get('page_faults', {}),
    }


def run_one(controller: str, scenario: Any, out_dir: Path,
            options: Optional[GraphOptions] = None) -> Tuple[Any, float, Dict[str, Any]]:
    """Run the graph for one controller; return (RunRecord, wall_s, facts).

    Parameters
    ----------
    controller : str
        The controller the ``controller`` node runs.
    scenario : Scenario
        The scenario (written to ``OUT/graph/scenario.yaml`` for the rig).
    out_dir : path
        Output directory; the bag lands in ``OUT/bags/<controller>/``.
    options : GraphOptions, optional
        How to run it (None: ``GraphOptions()``); ``scenario_path`` is :func:`run_graph`'s.

    Raises
    ------
    GraphError
        If a node dies before the profile ends, the graph never connects, or the bag cannot be
        read; the message names the node and shows its last output lines.
    """
    from hoist_bags.bag_reader import read_run

    o = GraphOptions() if options is None else options
    out_dir = Path(out_dir)
    gdir = out_dir / 'graph' / controller
    bag_dir = out_dir / 'bags' / controller
    if bag_dir.exists():
        # Never overwrite a recorded run: that bag may be the only copy of it.
        raise GraphError(f'{bag_dir} exists already: choose another --out directory or move '
                         'the old run away (recorded bags are never overwritten)')
    env = dict(graph_environment() if o.env is None else o.env)
    domain_id = int(env['ROS_DOMAIN_ID'])
    bag_dir.parent.mkdir(parents=True, exist_ok=True)
    scen_file = write_scenario_yaml(scenario, out_dir / 'graph' / 'scenario.yaml')
    params = node_parameters(controller, scenario, scen_file, bag_dir, o.seed, o.timing,
                             o.executor, o.max_steps, o.gains)
    # The rig also waits for rig/start, which this runner calls once the recorder has matched a
    # publisher on every topic it records (the settle time stays as a floor). Not in
    # node_parameters: whoever starts the nodes from those alone has no one to call it.
    params['rig']['start.hold'] = True
    if o.live_view_port is not None:
        params['recorder']['live_view.port'] = o.live_view_port
    if o.rig != 'rig_sim':
        for key in ('scenario', 'seed', 'overrides'):
            params['rig'].pop(key)
    units = process_units(o.layout, o.recorder)
    if len(units) == 1:
        params['rig']['start.settle_s'] = START_SETTLE_ONE_PROCESS_S
    params['rig'].update(o.rig_overrides or {})
    ns = '/' + o.namespace.strip('/')
    n_total = o.max_steps or None
    pfiles = {name: write_params_file(gdir / f'{name}.yaml', f'{ns}/{name}', params[name])
              for name in params}
    exes = {name: (package, exe) for name, package, exe in NODES}
    exes['rig'] = ('hoist_plant', o.rig)
    cpu_file = gdir / 'cpu_by_node.json'
    rt_flags = [] if o.rt_priority is None else ['--rt-priority', str(o.rt_priority)]
    container_flags = ['--executor', o.executor, '--gc', o.gc_mode, '--sim-time', o.sim_time,
                       '--intra-process', 'on' if o.intra_process else 'off'] + (
        ['--cpu-report', str(cpu_file)] if o.cpu_by_node else []) + rt_flags
    procs: List[NodeProcess] = []
    facts: Dict[str, Any] = {'domain_id': domain_id, 'namespace': ns, 'timing': o.timing,
                             'layout': o.layout, 'processes': {u: m for u, m in units}}
    t0 = time.monotonic()
    old_env = {k: os.environ.get(k) for k in DDS_ENV}
    for k in DDS_ENV:                   # this process's watcher joins the graph the same way
        if k in env:
            os.environ[k] = env[k]
    bar = None
    try:
        with Watcher(domain_id, ns) as watch:
            for unit, members in units:
                if members == ['rig']:      # a rig of its own starts on a connected graph
                    wait_connected(watch, procs, ns)
                log = out_dir / 'logs' / controller / f'{unit}.log'
                nice = (o.niceness or {}).get(unit, 0)
                if members == [unit]:
                    package, exe = exes[unit]
                    flags = process_flags_for(unit, o.timing, o.rt_priority)
                    procs.append(start_node(unit, find_executable(package, exe, o.prefer), ns,
                                            pfiles[unit], log, env, niceness=nice,
                                            flags=flags))
                else:
                    procs.append(start_container(
                        unit, find_executable('hoist_msgs_py', 'hoist_container', o.prefer),
                        [(exes[m][1], ns, pfiles[m]) for m in members], log, env,
                        container_flags, niceness=nice))
            rig = procs[-1]
            if units[-1][1] != ['rig']:     # composed: the rig holds its start (start.hold)
                wait_connected(watch, procs, ns)
            if params['rig'].get('start.hold', False):
                wait_recorder_then_start(watch, procs, ns)
            if o.progress:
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
                    raise failure(f"graph run {controller!r}: node 'rig' exited with code "
                                  f'{rc}', rig)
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
        raise failure(f'graph run {controller!r}: the recorder ({rec_unit}) exited with code '
                      f'{codes.get(rec_unit)}; the bag may be incomplete', rec_proc)
    if o.cpu_by_node and cpu_file.is_file():
        facts.update(_container_cpu_facts(cpu_file, int(watch.rig_fact('sample_index', 0))))
    try:
        record = read_run(bag_dir, controller, namespace=ns)
    except Exception as exc:  # the reader's own errors say what is wrong with the bag
        raise failure(f'graph run {controller!r}: cannot read the bag {bag_dir}: {exc}',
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
    extra: Dict[str, Any] = {'layout': o.layout, 'timing': o.timing}
    if o.timing == 'realtime':
        extra['realtime'] = realtime_summary(statistics)
    record.meta.update({'mode': 'graph', 'timing': o.timing, 'layout': o.layout, 'graph': facts,
                        'metrics_extra': extra,
                        'seed': o.seed if o.seed is not None else getattr(scenario, 'seed', None)})
    if 'aborted' in facts:
        record.meta['aborted'] = facts['aborted']
    return record, wall_s, facts


def run_graph(scenario: Any, controller_names: Sequence[str], out_dir: Any,
              options: Optional[GraphOptions] = None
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
    options : GraphOptions, optional
        How to run each (None: ``GraphOptions()``); :func:`run_one` takes the same.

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
    options = GraphOptions() if options is None else options
    records: Dict[str, Any] = {}
    wall: Dict[str, float] = {}
    for name in controller_names:
        record, wall_s, _ = run_one(name, scenario, Path(out_dir), options)
        if options.scenario_path is not None:
            record.meta['scenario_path'] = str(options.scenario_path)
        if options.live_view_port is not None:
            record.meta['live_view'] = ('served by the recorder on '
                                        f'ws://127.0.0.1:{options.live_view_port}')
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
