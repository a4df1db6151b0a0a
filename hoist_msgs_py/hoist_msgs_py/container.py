"""``hoist_container``: several nodes in one process on one executor (composition).

In the spirit of rclcpp's component container (``component_container``), without the load
service: the node list and each node's ``--ros-args`` are given on the command line, every node
gets exactly the arguments it would get as its own process (params files, remaps, namespace),
and all of them are added to ONE executor that the process owns and spins a timeout at a time
(:func:`hoist_msgs_py.node_runtime.spin`, never ``spin()`` without one). The nodes do not
know they share a process; they are wired by the same topics. ``--intra-process on`` (the
default) hands the messages between them over without DDS
(:class:`hoist_msgs_py.intra_process.IntraProcess`, as rclcpp's intra-process manager does);
DDS still carries them to readers in other processes. ``off``: Fast DDS delivers inside the
process as it does between processes.

.. code-block:: text

    hoist_container [--executor events|single_threaded] [--gc default|freeze|off]
                    [--rt-priority N] [--lock-memory auto|on|off] [--intra-process on|off]
                    [--cpu-report FILE]
                    --node tdo --ros-args -r __ns:=/hoist --params-file tdo.yaml
                    --node controller --ros-args -r __ns:=/hoist --params-file ctrl.yaml
                    --node rig_sim --ros-args -r __ns:=/hoist --params-file rig.yaml

The process ends when a node sets ``exit_code`` (the rig, when its profile ends or on a fault:
its code is the process's) or on SIGINT / SIGTERM (exit 0); then every node is destroyed in the
reverse order of construction (the rig first, so its backend goes to 0 V; the recorder closes
its bag). A node refusing its parameters: ``hoist_container: <node>: <message>`` on stderr,
exit 2, before anything spins.

How a node name is resolved: :data:`NODE_FACTORIES` maps the names of the nodes to
``'package.module:callable'`` strings that are imported with :mod:`importlib` only when used
(as pluginlib does), so that this base package does not import the packages that depend on it;
any other ``'package.module:callable'`` is accepted as well. The callable is called as
``factory(context=..., cli_args=[...], use_global_arguments=False)`` and returns the node.

Garbage collection (``--gc``): ``freeze`` (the default) runs ``gc.collect()`` and
``gc.freeze()`` once every node is built, so that the objects of the start-up are never
scanned again by a collection in the loop; ``off`` also disables the cyclic collector while the
nodes spin (reference counting still frees everything that is not in a cycle); ``default``
leaves the collector alone. See docs/timing.md for what each costs the 1 kHz tick.

Real-time scheduling (``--rt-priority N``, 0-99): once every node is built (and has compiled
its kernels) and before the executor is made, the process's executor thread (the one that
holds the rig's tick) goes to ``SCHED_FIFO`` at priority N; by default at 50
(:data:`~hoist_msgs_py.node_runtime.DEFAULT_RT_PRIORITY`) if a node runs in real time (its
parameter ``timing`` is ``realtime``), else not; ``--rt-priority 0`` turns it off. Memory
locking (``--lock-memory``): ``auto`` (the default) ``mlockall``s the process where SCHED_FIFO
is in force, ``on`` always, ``off`` never. Where either is not permitted, a warning on stderr
says so once and the container goes on (:func:`hoist_msgs_py.node_runtime.real_time_setup`).
Combine with ``--gc freeze`` (the default). See docs/timing.md.

Sim time (``--sim-time``): every node on ``use_sim_time`` would subscribe to ``/clock`` on its
own, and each of those deliveries is a Python callback at every sample (docs/timing.md, Third
round). ``shared`` (the default) gives the process ONE ``/clock`` subscription:
:func:`share_sim_time` keeps the time source of the first node on sim time and attaches the
clocks of the others to it (rclpy's ``TimeSource.attach_clock``, the way
one time source drives several clocks), so every node reads the same time as before, set by
one callback. ``per-node`` leaves each node its own subscription (what a node gets when it runs
alone). The first node's ``use_sim_time`` then governs the shared subscription.

``--cpu-report FILE`` wraps every subscription, timer and service callback with
``time.thread_time_ns`` accounting and writes ``{node: {'cpu_s': ..., 'calls': ...}}`` and the
process's CPU time as JSON at exit (the benchmark's breakdown by node), with the count and the
total and longest wall time of the cyclic garbage collections of each generation and the page
faults (minor, major; of the process and of the executor thread) while spinning.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import json
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

__all__ = ['NODE_FACTORIES', 'ContainerError', 'resolve_factory', 'split_node_args',
           'build_nodes', 'share_sim_time', 'CpuAccount', 'run_container', 'main']

#: Node name -> ``'module:callable'`` building it (the node's own package; imported lazily).
NODE_FACTORIES: Dict[str, str] = {
    'rig_sim': 'hoist_plant.rig_sim_node:make_node',
    'rig_driver': 'hoist_plant.rig_driver_node:RigDriverNode',
    'tdo': 'hoist_observers.tdo_node:TdoNode',
    'cdo': 'hoist_observers.cdo_node:CdoNode',
    'controller': 'hoist_control.controller_node:ControllerNode',
    'recorder': 'hoist_bags.recorder_node:Recorder',
    'live_view': 'hoist_bags.live_view_node:make_node',
}
#: Values of ``--gc``.
GC_MODES = ('default', 'freeze', 'off')
#: Values of ``--sim-time``.
SIM_TIME_MODES = ('shared', 'per-node')
#: Exit status of a container whose node list or a node's parameters were refused.
EXIT_BAD_ARGUMENTS = 2


class ContainerError(ValueError):
    """The node list cannot be run: unknown node, bad factory string, no node at all."""


def resolve_factory(spec: str) -> Callable[..., Any]:
    """Return the node factory of a node name of :data:`NODE_FACTORIES` or ``'module:attr'``.

    Raises
    ------
    ContainerError
        If the name is unknown, or the module or the attribute cannot be imported (the message
        names both).
    """
    target = NODE_FACTORIES.get(spec, spec)
    module, sep, attr = target.partition(':')
    if not sep or not module or not attr:
        raise ContainerError(f'unknown node {spec!r}: choose from {", ".join(NODE_FACTORIES)} '
                             "or give 'package.module:callable'")
    try:
        obj: Any = importlib.import_module(module)
    except ImportError as exc:
        raise ContainerError(f'node {spec!r}: cannot import {module!r} ({exc})') from None
    for part in attr.split('.'):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ContainerError(f'node {spec!r}: {module!r} has no {attr!r}') from None
    if not callable(obj):
        raise ContainerError(f'node {spec!r}: {target!r} is not callable')
    return obj


def split_node_args(argv: Sequence[str]) -> Tuple[List[str], List[Tuple[str, List[str]]]]:
    """Split the command line into the container's own options and ``(node, args)`` pairs.

    Every ``--node NAME`` starts a node; what follows it up to the next ``--node`` are its
    arguments (``--ros-args ...``), passed to the node as ``cli_args``.

    Raises
    ------
    ContainerError
        If ``--node`` has no name or no node is given.
    """
    argv = list(argv)
    own: List[str] = []
    nodes: List[Tuple[str, List[str]]] = []
    i = 0
    while i < len(argv):
        if argv[i] == '--node':
            if i + 1 >= len(argv) or argv[i + 1].startswith('-'):
                raise ContainerError('--node needs a node name')
            nodes.append((argv[i + 1], []))
            i += 2
            continue
        (nodes[-1][1] if nodes else own).append(argv[i])
        i += 1
    if not nodes:
        raise ContainerError(f'no node given: --node NAME [--ros-args ...], NAME one of '
                             f'{", ".join(NODE_FACTORIES)}')
    return own, nodes


def build_nodes(nodes: Sequence[Tuple[str, Sequence[str]]], context: Any,
                refuse: Tuple[type, ...] = ()) -> List[Any]:
    """Build every node of ``nodes`` (``(name, cli_args)``) on ``context``; return them.

    A node that raises one of ``refuse`` (or :class:`ContainerError`) leaves the nodes built so
    far destroyed and the exception re-raised as :class:`ContainerError` naming the node.
    """
    built: List[Any] = []
    try:
        for name, args in nodes:
            factory = resolve_factory(name)
            try:
                built.append(factory(context=context, cli_args=list(args),
                                     use_global_arguments=False))
            except refuse as exc:
                raise ContainerError(f'{name}: {exc}') from None
    except BaseException:
        for node in reversed(built):
            node.destroy_node()
        raise
    return built


def share_sim_time(nodes: Sequence[Any]) -> List[Any]:
    """Give the nodes on sim time one ``/clock`` subscription; return the nodes sharing it.

    The first node whose ``use_sim_time`` is true keeps its time source (and its ``/clock``
    subscription); every other node on sim time has its own time source detached from it (its
    subscription destroyed) and its clock attached to the first one's, which from then on sets
    every attached clock from each ``/clock`` message. The nodes' ``use_sim_time`` parameters
    stay true, and a node's own time source still turns its clock off if its ``use_sim_time``
    is set false later.

    The time source is private to rclpy: :func:`hoist_msgs_py.rclpy_internals.time_source`.
    """
    from hoist_msgs_py.rclpy_internals import time_source

    on_sim = [n for n in nodes if n.has_parameter('use_sim_time')
              and n.get_parameter('use_sim_time').value is True]
    if len(on_sim) < 2:
        return []
    sources = [time_source(n) for n in on_sim]
    owner = sources[0]
    for source, node in zip(sources[1:], on_sim[1:]):
        source.detach_node()
        owner.attach_clock(node.get_clock())
    return on_sim


class CpuAccount:
    """Thread CPU time of every callback, by node (``time.thread_time_ns`` around each call)."""

    def __init__(self) -> None:
        self.cpu_ns: Dict[str, int] = {}
        self.calls: Dict[str, int] = {}
        #: The longest single call per node, ns: the rig's first tick opens its backend and
        #: compiles the model (seconds), which is start-up, not the cost of a sample.
        self.max_ns: Dict[str, int] = {}
        #: Which callback made that longest call, and when (``time.monotonic``).
        self.max_what: Dict[str, str] = {}
        #: The longest calls in wall time (``(ms, what)``, 3 per node) and the longest waits
        #: between the end of one callback and the start of the next (3, any node): a call
        #: whose wall time is far above its CPU time was blocked (I/O, a lock), a long wait
        #: with no callback is time the executor thread spent elsewhere.
        self.wall_top: Dict[str, List[Tuple[float, str]]] = {}
        self.gap_top: List[Tuple[float, str]] = []
        self._t_end = 0
        #: Cyclic garbage collections while spinning, by generation: count, total and longest
        #: wall time (``gc.callbacks``; :meth:`watch_gc`).
        self.gc_stats: Dict[int, Dict[str, float]] = {}
        self._gc_t0 = 0
        #: Page faults while spinning (:meth:`begin_spin` to :meth:`end_spin`).
        self.page_faults: Dict[str, int] = {}
        self._faults0: Tuple[int, ...] = ()

    @staticmethod
    def _faults() -> Tuple[int, ...]:
        import resource

        own = resource.getrusage(resource.RUSAGE_SELF)
        thread = resource.getrusage(getattr(resource, 'RUSAGE_THREAD', resource.RUSAGE_SELF))
        return own.ru_minflt, own.ru_majflt, thread.ru_minflt, thread.ru_majflt

    def begin_spin(self) -> None:
        """Start counting page faults (``getrusage``); call on the thread that spins."""
        self._faults0 = self._faults()

    def end_spin(self) -> None:
        """Stop counting page faults (on the same thread as :meth:`begin_spin`)."""
        if self._faults0:
            d = [b - a for a, b in zip(self._faults0, self._faults())]
            self.page_faults = {'minor': d[0], 'major': d[1], 'executor_thread_minor': d[2],
                                'executor_thread_major': d[3]}

    def watch_gc(self) -> None:
        """Time every cyclic collection from now on (a ``gc.callbacks`` entry)."""
        gc.callbacks.append(self._on_gc)

    def unwatch_gc(self) -> None:
        """Stop timing collections."""
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)

    def _on_gc(self, phase: str, info: Dict[str, Any]) -> None:
        if phase == 'start':
            self._gc_t0 = time.perf_counter_ns()
            return
        ms = (time.perf_counter_ns() - self._gc_t0) * 1e-6
        st = self.gc_stats.setdefault(int(info.get('generation', -1)),
                                      {'count': 0, 'total_ms': 0.0, 'max_ms': 0.0})
        st['count'] += 1
        st['total_ms'] += ms
        st['max_ms'] = max(st['max_ms'], ms)

    def wrap(self, node: Any) -> None:
        """Wrap the callbacks of ``node``'s subscriptions, timers and services (before spin)."""
        name = node.get_name()
        for table in (self.cpu_ns, self.calls, self.max_ns):
            table.setdefault(name, 0)
        for entity in (*node.subscriptions, *node.timers, *node.services):
            entity.callback = self._wrapped(name, entity.callback)

    def _wrapped(self, name: str, callback: Callable[..., Any]) -> Callable[..., Any]:
        clock = time.thread_time_ns
        cpu, calls, longest, what = self.cpu_ns, self.calls, self.max_ns, self.max_what
        inner = getattr(callback, '__wrapped__', callback)
        label = getattr(inner, '__qualname__', repr(inner))

        wall = time.perf_counter_ns
        top = self.wall_top.setdefault(name, [])

        def accounted(*args: Any) -> Any:
            w0 = wall()
            t0 = clock()
            if self._t_end and w0 - self._t_end > 2_000_000:
                self._keep(self.gap_top, (w0 - self._t_end) * 1e-6,
                           f'before {name} {label} at t={time.monotonic():.3f} s')
            try:
                return callback(*args)
            finally:
                dt = clock() - t0
                cpu[name] += dt
                calls[name] += 1
                if dt > longest[name]:
                    longest[name] = dt
                    what[name] = f'{label} at t={time.monotonic():.3f} s'
                self._t_end = wall()
                dw = self._t_end - w0
                if dw > 2_000_000:
                    self._keep(top, dw * 1e-6, f'{label} (cpu {dt * 1e-6:.2f} ms) at '
                               f't={time.monotonic():.3f} s')
        return accounted

    @staticmethod
    def _keep(top: List[Tuple[float, str]], ms: float, what: str, n: int = 3) -> None:
        top.append((ms, what))
        top.sort(reverse=True)
        del top[n:]

    def report(self) -> Dict[str, Any]:
        """Return ``{'nodes': {name: {cpu_s, calls, max_call_s}}, 'process_cpu_s': ...}``."""
        return {'nodes': {n: {'cpu_s': self.cpu_ns[n] * 1e-9, 'calls': self.calls[n],
                              'max_call_s': self.max_ns[n] * 1e-9,
                              'max_call': self.max_what.get(n, ''),
                              'wall_top': self.wall_top.get(n, [])} for n in self.cpu_ns},
                'gap_top': self.gap_top, 'process_cpu_s': time.process_time(),
                'gc': {str(g): v for g, v in sorted(self.gc_stats.items())},
                'page_faults': self.page_faults}


def _parser() -> argparse.ArgumentParser:
    from hoist_msgs_py.node_runtime import LOCK_MEMORY_MODES

    parser = argparse.ArgumentParser(
        prog='hoist_container', description='Run several hoist nodes in one process on one '
        'executor; each node takes its own --ros-args after --node NAME.')
    parser.add_argument('--executor', choices=('events', 'single_threaded'), default='events',
                        help='executor of the process (default events)')
    parser.add_argument('--gc', choices=GC_MODES, default='freeze',
                        help='garbage collection while spinning (default freeze)')
    parser.add_argument('--sim-time', choices=SIM_TIME_MODES, default='shared',
                        help='nodes on sim time: one /clock subscription for the process '
                        '(shared, the default) or one per node (per-node)')
    parser.add_argument('--spin-timeout-s', type=float, default=0.1,
                        help="longest spin between two checks of the nodes' exit_code, s "
                        '(default 0.1)')
    parser.add_argument('--rt-priority', type=int, default=None, metavar='N',
                        help='run the executor thread under SCHED_FIFO at priority N (0-99; '
                        '0: normal scheduling; default 50 if a node runs in real time, else 0); '
                        'a warning if not permitted')
    parser.add_argument('--lock-memory', choices=LOCK_MEMORY_MODES, default='auto',
                        help='mlockall the process: auto (default) where SCHED_FIFO is in '
                        'force, on, off; a warning if not permitted')
    parser.add_argument('--intra-process', choices=('on', 'off'), default='on',
                        help='deliver messages between the nodes of this process without DDS '
                        '(on, the default) or through DDS as separate processes do (off)')
    parser.add_argument('--cpu-report', default=None, metavar='FILE',
                        help="write the CPU time of each node's callbacks to FILE (JSON)")
    return parser


def run_container(nodes: Sequence[Tuple[str, Sequence[str]]], executor_name: str = 'events',
                  gc_mode: str = 'freeze', timeout_s: float = 0.1,
                  cpu_report: Optional[str] = None, args: Optional[Sequence[str]] = None,
                  rt_priority: Optional[int] = None, sim_time: str = 'shared',
                  lock_memory: str = 'auto', intra_process: bool = True) -> int:
    """Build ``nodes`` in this process, spin them on one executor; return the exit status.

    The talker idiom of :func:`hoist_msgs_py.node_runtime.run_node`, for several nodes:
    UDP instead of shared memory, ``rclpy.init``, build, spin until a node sets ``exit_code``
    or the context shuts down, ``finally`` destroy every node (last built first) and
    ``rclpy.try_shutdown`` (:func:`~hoist_msgs_py.node_runtime.shut_down`).
    ``rt_priority`` and ``lock_memory``: :func:`hoist_msgs_py.node_runtime.real_time_setup`
    (None: SCHED_FIFO at 50 if a node runs in real time); ``sim_time`` ``'shared'``: one
    ``/clock`` subscription (:func:`share_sim_time`); ``intra_process``: messages between the
    nodes go through :class:`hoist_msgs_py.intra_process.IntraProcess`, DDS only to readers in
    other processes.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from hoist_msgs_py import dds_transport
    from hoist_msgs_py.intra_process import IntraProcess
    from hoist_msgs_py.node_runtime import (EXIT_OK, ParameterRuleError, make_executor,
                                            normal_scheduling, quiet_sigint,
                                            real_time_setup, shut_down, spin)
    from hoist_msgs_py.process import refuse_and_exit

    quiet_sigint()
    dds_transport.configure()
    rclpy.init(args=list(args or []))       # the node args are the nodes' own, not global
    built: List[Any] = []
    account = CpuAccount() if cpu_report else None
    code: Optional[int] = None
    try:
        try:
            built = build_nodes(nodes, rclpy.get_default_context(),
                                refuse=(ParameterRuleError,))
        except ContainerError as exc:
            refuse_and_exit('hoist_container', str(exc), EXIT_BAD_ARGUMENTS)
        except Exception:
            if rclpy.ok():
                raise
            return EXIT_OK              # SIGINT while building: rclpy shut the context down
        if sim_time == 'shared':
            share_sim_time(built)
        real_time_setup(built, rt_priority, lock_memory,
                        lambda text: print(f'hoist_container: {text}', file=sys.stderr,
                                           flush=True))
        executor = make_executor(executor_name, rclpy.get_default_context())
        for node in built:
            if account is not None:
                account.wrap(node)
            executor.add_node(node)
        intra = IntraProcess(executor, built).attach() if intra_process else None
        if gc_mode != 'default':
            gc.collect()
            gc.freeze()                 # start-up objects: never scanned again
        if gc_mode == 'off':
            gc.disable()
        if account is not None:
            account.watch_gc()
            account.begin_spin()
        try:
            code = spin(executor, built, timeout_s,
                        until=intra.failed if intra is not None else None)
        finally:
            if account is not None:
                account.end_spin()
            normal_scheduling()         # tear down at normal priority (docs/timing.md)
            gc.enable()
            if intra is not None:
                intra.detach()
            for node in built:
                executor.remove_node(node)
            executor.shutdown()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        shut_down(list(reversed(built)))
        if account is not None and cpu_report:
            with open(cpu_report, 'w', encoding='utf-8') as fh:
                json.dump(account.report(), fh, indent=1)
    return EXIT_OK if code is None else int(code)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``hoist_container``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    try:
        own, nodes = split_node_args(argv)
    except ContainerError as exc:
        parser.error(str(exc))
    opts = parser.parse_args(own)
    for name, _ in nodes:
        try:
            resolve_factory(name)
        except ContainerError as exc:
            parser.error(str(exc))
    if opts.rt_priority is not None and not 0 <= opts.rt_priority <= 99:
        parser.error(f'--rt-priority must be in [0, 99] (got {opts.rt_priority})')
    return run_container(nodes, opts.executor, opts.gc, opts.spin_timeout_s, opts.cpu_report,
                         rt_priority=opts.rt_priority, sim_time=opts.sim_time,
                         lock_memory=opts.lock_memory,
                         intra_process=opts.intra_process == 'on')


if __name__ == '__main__':
    sys.exit(main())
