"""The node runtime of every hoist node: parameters, sample intake, status, and ``main``.

Every node of the project (``rig_sim``, ``rig_driver``, ``tdo``, ``cdo``, ``controller``,
``recorder``) is a thin :class:`rclpy.node.Node` wrapper around a pure core (the
control_toolbox ``Pid`` / ``PidROS`` split). What the wrappers share lives here, once:

- :func:`declare` declares one described parameter (an rclpy ``ParameterDescriptor`` with a
  ``FloatingPointRange`` or ``IntegerRange`` where a range says the rule) and checks its rule;
  a broken rule is a :class:`ParameterRuleError` naming the parameter and the rule;
  :func:`finite_rule`, :func:`array_rule`, :func:`int_rule` and :func:`one_of` are the rules;
- :class:`SampleIntake` is the sample-stream intake of a node that takes samples: contract
  check of the record (:func:`read_record`), malformed counting, stamp order
  (:class:`SampleOrder`), the warnings about refused samples and gaps;
- :func:`sample_publisher` and :func:`sample_subscription` create the publishers and
  subscriptions of the sample streams in serialized form (the hot path: a
  :class:`hoist_msgs_py.records.RecordCodec` writes and reads the CDR bytes, rclpy never
  converts a ``JointState`` with its 19 names); :class:`SamplePublisher` publishes a record;
- :func:`status` and :func:`diagnostic_array` build the ``/diagnostics`` messages;
  :class:`StatusSlot` says when a node's periodic status goes out (right after the node's
  output of a sample, one node per sample in a process);
- :func:`run_node` is ``main`` of every node, the ros2/demos talker idiom:
  ``rclpy.init``; build the node; spin the executor the node asks for, a timeout at a time
  (:func:`spin`; ``EventsExecutor.spin()`` without a timeout busy-loops with this wheel);
  ``except (KeyboardInterrupt, ExternalShutdownException)``; ``finally``:
  ``destroy_node()`` and ``rclpy.try_shutdown()``. A node refusing its parameters prints
  ``<label>: <message>`` on stderr and exits 2 at once
  (:func:`hoist_msgs_py.process.refuse_and_exit`).

Who owns what: the process (:func:`run_node`) owns the context and the executor; a node owns
its publishers, subscriptions, timers and the pure objects it wires to them; a node never spins.
A node that ends the process on its own (the rig after its profile, or on a fault) sets
``exit_code``; :func:`run_node` stops spinning then and returns it. See
``docs/architecture.md``.

No rclpy import at module level: the pure cores that use :class:`SampleOrder` or the rules stay
importable without ROS.
"""

from __future__ import annotations

import contextlib
import faulthandler
import math
import signal
import sys
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from hoist_msgs_py.contract import FUTURE_LIMIT_S, SAMPLE_PERIOD_S, Level, Topic, status_name
from hoist_msgs_py.records import RecordCodec, RecordError, from_msg

__all__ = [
    'EXIT_OK', 'EXIT_BAD_PARAMETER', 'EXECUTORS', 'ParameterRuleError', 'RULES',
    'check_finite', 'finite_rule', 'array_rule', 'int_rule', 'one_of', 'declare',
    'declare_dt', 'declare_executor', 'warn_unknown_overrides', 'SampleOrder',
    'log_irregular_sample', 'read_record', 'FUTURE_RESYNC_SAMPLES',
    'SampleIntake', 'SamplePublisher',
    'sample_publisher', 'sample_subscription', 'status', 'diagnostic_array', 'StatusSlot',
    'make_executor', 'realtime_scheduling', 'DEFAULT_RT_PRIORITY', 'LOCK_MEMORY_MODES',
    'lock_memory', 'memory_locked', 'thread_rt_priority', 'runs_in_real_time',
    'real_time_setup', 'normal_scheduling', 'freeze_start_up', 'quiet_sigint',
    'quiet_at_shutdown', 'spin',
    'TEARDOWN_TIMEOUT_S', 'EXIT_TEARDOWN_HUNG', 'teardown_deadline', 'shut_down',
    'USAGE', 'check_command_line', 'run_node',
]

#: Exit status of a node that ran to its end (or was stopped by SIGINT / SIGTERM).
EXIT_OK = 0
#: Exit status of a node whose parameters were refused at start.
EXIT_BAD_PARAMETER = 2
#: Exit status of a process whose teardown did not end within :data:`TEARDOWN_TIMEOUT_S`
#: (:func:`teardown_deadline`; ``faulthandler`` exits 1, as an uncaught exception does).
EXIT_TEARDOWN_HUNG = 1
#: Longest a process's teardown (``destroy_node``, ``rclpy.try_shutdown``) may take, in s;
#: below the graph runner's 10 s between SIGINT and SIGTERM.
TEARDOWN_TIMEOUT_S = 8.0
#: Executors a node can run on (parameter ``executor``).
EXECUTORS = ('events', 'single_threaded')


class ParameterRuleError(ValueError):
    """A ROS parameter breaks its rule (the message names the parameter and the rule)."""


#: Scalar rules: name -> (test, text, (lower bound, upper bound) of a FloatingPointRange).
RULES: Dict[str, Tuple[Callable[[float], bool], str, Optional[Tuple[float, float]]]] = {
    'positive': (lambda v: v > 0.0, 'must be finite and > 0', None),
    'nonnegative': (lambda v: v >= 0.0, 'must be finite and >= 0', (0.0, math.inf)),
    'unit_interval': (lambda v: 0.0 <= v < 1.0, 'must be finite and in [0, 1)', None),
}


def check_finite(name: str, value: float, rule: str = 'positive') -> float:
    """Return ``value`` if it keeps ``rule`` (a key of :data:`RULES`), else raise.

    Raises
    ------
    ParameterRuleError
        Naming ``name`` and the rule.
    """
    test, text, _ = RULES[rule]
    if not (math.isfinite(value) and test(value)):
        raise ParameterRuleError(f'parameter {name!r} {text} (got {value!r})')
    return value


class _Rule:
    """A :func:`declare` rule: ``rule(value)`` is None if valid, else the rule broken (text).

    ``constraints`` is the text ``ros2 param describe`` shows; ``float_range`` /
    ``int_range`` a ``(from, to)`` the descriptor carries as ``FloatingPointRange`` /
    ``IntegerRange`` (rclpy then refuses an out-of-range ``ros2 param set`` by itself).
    """

    __slots__ = ('check', 'constraints', 'float_range', 'int_range')

    def __init__(self, check: Callable[[Any], Optional[str]], constraints: str = '',
                 float_range: Optional[Tuple[float, float]] = None,
                 int_range: Optional[Tuple[int, int]] = None) -> None:
        self.check = check
        self.constraints = constraints
        self.float_range = float_range
        self.int_range = int_range

    def __call__(self, value: Any) -> Optional[str]:
        return self.check(value)


def finite_rule(rule: str = 'positive') -> _Rule:
    """Return the :func:`declare` rule of a finite scalar double (a key of :data:`RULES`)."""
    test, text, rng = RULES[rule]
    return _Rule(lambda v: None if (math.isfinite(v) and test(v)) else text,
                 text[len('must be '):], float_range=rng)


def int_rule(lower: int = 0, upper: Optional[int] = None) -> _Rule:
    """Return the rule of an integer in ``[lower, upper]`` (``upper`` None: unbounded)."""
    text = f'must be >= {lower}' if upper is None else f'must be in [{lower}, {upper}]'
    hi = upper if upper is not None else 2 ** 63 - 1
    return _Rule(lambda v: None if lower <= v <= hi else text, text[len('must be '):],
                 int_range=(lower, hi))


def one_of(choices: Sequence[str]) -> _Rule:
    """Return the rule of a string parameter that must be one of ``choices``."""
    choices = tuple(choices)
    text = f'must be one of {", ".join(choices)}'
    return _Rule(lambda v: None if v in choices else text, ' | '.join(choices))


def array_rule(length: Optional[int], rule: Optional[str] = 'positive') -> _Rule:
    """Return the rule of a double array of ``length`` elements (None: any length)."""
    def check(values: Sequence[float]) -> Optional[str]:
        if length is not None and len(values) != length:
            return f'must have {length} elements'
        if not all(math.isfinite(v) for v in values):
            return 'must hold finite values only'
        if rule is not None and not all(RULES[rule][0](v) for v in values):
            return f'elements {RULES[rule][1]}'.replace('must be finite and ', 'must be ')
        return None
    each = '' if rule is None else f', each {RULES[rule][1][len("must be finite and "):]}'
    return _Rule(check, f'{length} values{each}' if length is not None else '')


def _type_text(ptype: Any) -> str:
    text = {'DOUBLE': 'double (write 20.0, not 20)',
            'DOUBLE_ARRAY': 'double array (write [20.0, 0.1], not [20, 0.1])',
            'INTEGER': 'integer', 'STRING': 'string', 'BOOL': 'bool',
            'STRING_ARRAY': 'string array'}
    return text.get(ptype.name, ptype.name)


def declare(node: Any, name: str, default: Any, description: str, *,
            rule: Optional[Callable[[Any], Optional[str]]] = None,
            constraints: str = '', read_only: bool = False) -> Any:
    """Declare one described parameter on ``node`` and return its checked value.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    name : str
        Parameter name.
    default : bool, int, float, str or list
        Default value; its type is the parameter's type (a list of float is a double array).
    description : str
        Text of the ``ParameterDescriptor`` (with the unit).
    rule : callable, optional
        ``rule(value)`` returns ``None`` if the value is valid, else the rule it broke (text).
        The rules of this module also carry their constraints text and range.
    constraints : str
        Human-readable rule, shown as ``additional_constraints`` (default: the rule's).
    read_only : bool
        Refuse changes after start.

    Raises
    ------
    ParameterRuleError
        If the value given (params file, ``-p``) has the wrong type or breaks ``rule``.
    """
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                                  ParameterException)
    from rclpy.parameter import Parameter

    ptype = Parameter.Type.from_parameter_value(default)
    if not constraints and isinstance(rule, _Rule):
        constraints = rule.constraints
    descriptor = ParameterDescriptor(name=name, type=ptype.value, description=description,
                                     additional_constraints=constraints, read_only=read_only)
    if isinstance(rule, _Rule) and rule.float_range is not None \
            and ptype is Parameter.Type.DOUBLE:
        lo, hi = rule.float_range
        descriptor.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi)]
    if isinstance(rule, _Rule) and rule.int_range is not None \
            and ptype is Parameter.Type.INTEGER:
        lo, hi = rule.int_range
        descriptor.integer_range = [IntegerRange(from_value=lo, to_value=hi)]
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except InvalidParameterTypeException as exc:
        raise ParameterRuleError(
            f'parameter {name!r} must be of type {_type_text(ptype)} ({exc})') from None
    except InvalidParameterValueException as exc:
        given = _given(node, name)
        broken = rule(given) if rule is not None and given is not None else None
        if broken:
            raise ParameterRuleError(f'parameter {name!r} {broken} (got {given!r})') from None
        raise ParameterRuleError(f'parameter {name!r} refused: {exc}') from None
    except ParameterException as exc:
        raise ParameterRuleError(f'parameter {name!r} refused: {exc}') from None
    if rule is not None:
        broken = rule(value)
        if broken:
            raise ParameterRuleError(f'parameter {name!r} {broken} (got {value!r})')
    return value


def _given(node: Any, name: str) -> Any:
    """Return the value given for ``name`` at start (params file, ``-p``), or None."""
    from hoist_msgs_py.rclpy_internals import parameter_overrides
    p = parameter_overrides(node).get(name)
    return None if p is None else p.value


def declare_dt(node: Any) -> float:
    """Declare ``dt_s`` (sample period, s) and return it."""
    return declare(node, 'dt_s', SAMPLE_PERIOD_S,
                   "Sample period of the rig and the loop, s; must equal the rig's.",
                   rule=finite_rule('positive'), read_only=True)


def declare_executor(node: Any) -> str:
    """Declare ``executor`` (``events`` or ``single_threaded``) and return it.

    It names the executor :func:`run_node` spins the node on when the node has a process of
    its own.
    """
    return declare(node, 'executor', 'events',
                   'Executor the process spins the node on: events (rclpy.experimental.'
                   'EventsExecutor, spun a timeout at a time in a loop) or single_threaded.',
                   rule=one_of(EXECUTORS), read_only=True)


def warn_unknown_overrides(node: Any, known_prefixes: Sequence[str] = ()) -> Tuple[str, ...]:
    """Warn about parameters given to the node (params file, ``-p``) that it never declared.

    A typo in a params file would otherwise pass silently. Returns the unknown names.
    """
    from hoist_msgs_py.rclpy_internals import parameter_overrides
    overrides = parameter_overrides(node)
    skip = ('qos_overrides.', 'use_sim_time', 'start_type_description_service') \
        + tuple(known_prefixes)
    unknown = tuple(sorted(n for n in overrides
                           if not node.has_parameter(n) and not n.startswith(skip)))
    if unknown:
        node.get_logger().warning(f'ignoring parameters this node does not have: '
                                  f'{", ".join(unknown)}')
    return unknown


# ---------------------------------------------------------------------- sample intake
class SampleOrder:
    """Stamp-order book of one sample stream.

    :meth:`accept` says whether sample ``k`` may be fed to the core: samples must come in
    increasing stamp order; a duplicate or older stamp is refused and counted, a jump over
    missed samples is accepted and the missed samples are counted as a gap. A stamp of 0 after
    later samples is taken as a new run (the rig was reset); :attr:`restarts` counts those.
    """

    __slots__ = ('last', 'accepted', 'out_of_order', 'gaps', 'missed', 'restarts')

    def __init__(self) -> None:
        self.last: Optional[int] = None
        self.accepted = 0
        self.out_of_order = 0
        self.gaps = 0
        self.missed = 0
        self.restarts = 0

    def accept(self, k: int) -> str:
        """Book sample ``k``; return ``'ok'``, ``'first'``, ``'gap'``, ``'restart'`` or ``'old'``.

        ``'old'`` means refuse it (duplicate or out of order); every other answer means feed it.
        """
        last = self.last
        if last is None:
            verdict = 'first'
        elif k == last + 1:
            verdict = 'ok'
        elif k > last:
            self.gaps += 1
            self.missed += k - last - 1
            verdict = 'gap'
        elif k == 0:
            self.restarts += 1
            verdict = 'restart'
        else:
            self.out_of_order += 1
            return 'old'
        self.last = k
        self.accepted += 1
        return verdict

    def as_dict(self) -> Dict[str, int]:
        """Return the counters, for diagnostics."""
        return {'samples_accepted': self.accepted, 'samples_out_of_order': self.out_of_order,
                'gaps': self.gaps, 'samples_missed': self.missed, 'run_restarts': self.restarts,
                'last_sample': -1 if self.last is None else self.last}


def log_irregular_sample(log: Any, order: SampleOrder, verdict: str, k: int,
                         throttle_s: float = 1.0) -> bool:
    """Warn about a sample that is not the successor of the last; return False to refuse it.

    ``verdict`` is what :meth:`SampleOrder.accept` said of sample ``k``: ``'old'`` (not after the
    last: refused), ``'gap'`` (samples were missed: used, counted); anything else is used
    silently here (the caller handles ``'first'`` and ``'restart'``).
    """
    if verdict == 'old':
        log.warning(f'refused sample {k}: not after the last sample {order.last} '
                    f'({order.out_of_order} refused so far)', throttle_duration_sec=throttle_s)
        return False
    if verdict == 'gap':
        log.warning(f'gap before sample {k}: {order.missed} samples missed in '
                    f'{order.gaps} gaps so far', throttle_duration_sec=throttle_s)
    return True


def read_record(topic: Topic, msg: Any,
                codec: Optional[RecordCodec] = None) -> Tuple[int, np.ndarray]:
    """Read a channel record like ``from_msg(topic, msg, require_finite=True)``, faster.

    ``msg`` is a message or its CDR ``bytes`` (a ``raw=True`` subscription's), read by
    ``codec`` (made for ``topic`` if None). The names and the count are checked by
    :func:`hoist_msgs_py.records.from_msg` (or the codec, with the same rules and errors); the
    finiteness by one numpy call instead of a Python loop over the values. A non-finite value
    is read again with ``require_finite=True`` so that the error names the channel.

    Raises
    ------
    hoist_msgs_py.records.RecordError
        As ``from_msg`` with ``require_finite=True``.
    """
    if isinstance(msg, bytes):
        return (codec or RecordCodec(topic)).decode(msg, require_finite=True)
    stamp_ns, values = from_msg(topic, msg)
    if not np.isfinite(values).all():
        from_msg(topic, msg, require_finite=True)       # raises, naming the channel
    return stamp_ns, values


#: A stamp more than :data:`hoist_msgs_py.contract.FUTURE_LIMIT_S` ahead of the stream's newest
#: sample is refused (``future``): it must neither be used nor make every correct sample after
#: it look old, unless this many successive samples of the new time follow each other: the stream
#: itself jumped (a source restarted elsewhere), and the last of them is used (a gap).
FUTURE_RESYNC_SAMPLES = 3


class SampleIntake:
    """The intake of one sample stream: contract check, malformed counting, stamp order.

    :meth:`take` reads a message of ``topic``, or its CDR ``bytes`` (what a
    :func:`sample_subscription` hands over); it returns ``(k, values, verdict)`` for a
    sample to use, or None for one refused: malformed (names, count, a non-finite value, a
    stamp before 0) or stamped more than :data:`FUTURE_LIMIT_S` ahead of the newest sample
    (:attr:`future`; after :data:`FUTURE_RESYNC_SAMPLES` successive ones the stream is taken
    to have jumped), both counted and warned about in one throttled line; duplicate or older:
    counted by :attr:`order` and warned about. ``verdict`` is :meth:`SampleOrder.accept`'s
    (``'ok'``, ``'first'``, ``'gap'`` or ``'restart'``); the node handles ``'first'`` and
    ``'restart'``. :attr:`stamp_ns` is the header stamp of the last sample taken (what a
    node stamps its output with).

    Parameters
    ----------
    topic : Topic
        The contract topic.
    dt_s : float
        Sample period, s (stamp = k dt).
    log : logger
        ``warning(text, throttle_duration_sec=...)`` (an rclpy logger); None: silent.
    label : str
        What a sample is called in the warnings (``'measurement'``, ``'tdo estimate'``).
    ordered : bool
        Keep the stamp order (else every well-formed sample is used, verdict ``'ok'``).
    throttle_s : float
        Seconds between two warnings of the same kind.
    """

    __slots__ = ('topic', 'order', 'malformed', 'future', 'last_error', 'label', 'stamp_ns',
                 '_log', '_ordered', '_scale', '_throttle_s', '_codec', '_newest_k',
                 '_future_k', '_future_run', '_future_limit')

    def __init__(self, topic: Topic, dt_s: float, log: Any = None, label: str = 'sample',
                 ordered: bool = True, throttle_s: float = 1.0) -> None:
        self.topic = topic
        self.order = SampleOrder()
        self.malformed = 0
        self.future = 0
        self.last_error = ''
        self.label = label
        self._log = log
        self._ordered = ordered
        self._scale = 1.0 / (dt_s * 1e9)
        self._throttle_s = throttle_s
        self._codec = RecordCodec(topic)
        self.stamp_ns = 0
        self._newest_k: Optional[int] = None
        self._future_k: Optional[int] = None
        self._future_run = 0
        self._future_limit = int(round(FUTURE_LIMIT_S / dt_s))

    def take(self, msg: Any) -> Optional[Tuple[int, np.ndarray, str]]:
        """Read ``msg`` (a message or its bytes); return ``(k, values, verdict)`` or None."""
        try:
            if isinstance(msg, bytes):
                stamp_ns, values = self._codec.decode(msg, require_finite=True)
            else:
                stamp_ns, values = read_record(self.topic, msg)
            if stamp_ns < 0:
                raise RecordError(f'{self.topic.name}: stamp {stamp_ns} ns is before time 0')
        except RecordError as exc:
            self.malformed += 1
            self._refuse(f'({self.malformed} so far): {exc}')
            return None
        k = int(round(stamp_ns * self._scale))
        newest = self._newest_k
        if newest is not None and k > newest + self._future_limit and not self._resync(k):
            self.future += 1
            self._refuse(f'({self.future} so far): sample {k} is more than '
                         f'{FUTURE_LIMIT_S:g} s ahead of the newest, {newest}')
            return None
        self._future_k = None
        if newest is None or k > newest or self._ordered:
            self._newest_k = k
        self.stamp_ns = stamp_ns
        if not self._ordered:
            return k, values, 'ok'
        verdict = self.order.accept(k)
        if verdict != 'ok' and self._log is not None and \
                not log_irregular_sample(self._log, self.order, verdict, k, self._throttle_s):
            return None
        if verdict == 'old':
            self._newest_k = self.order.last
            return None
        return k, values, verdict

    def _resync(self, k: int) -> bool:
        """Book a sample far ahead; return True if it ends a run of successive ones."""
        if self._future_k is not None and k == self._future_k + 1:
            self._future_run += 1
        else:
            self._future_run = 1
        self._future_k = k
        return self._future_run >= FUTURE_RESYNC_SAMPLES

    def _refuse(self, text: str) -> None:
        # One call site: every refusal of this node shares the throttle (one line a second).
        self.last_error = text.partition(': ')[2]
        if self._log is not None:
            self._log.warning(f'rejected {self.label} {text}',
                              throttle_duration_sec=self._throttle_s)

    def as_dict(self) -> Dict[str, Any]:
        """Return the stamp-order counters and the refusal counts, for diagnostics."""
        values: Dict[str, Any] = dict(self.order.as_dict()) if self._ordered else {}
        values['malformed_rejected'] = self.malformed
        values['future_rejected'] = self.future
        values['last_error'] = self.last_error
        return values


class SamplePublisher:
    """The publisher of one sample stream, in serialized form (see :func:`sample_publisher`).

    :meth:`publish` sends the record stamped ``stamp_ns`` with ``values`` as the CDR bytes of
    its :class:`hoist_msgs_py.records.RecordCodec`; :attr:`publisher` is the rclpy publisher
    (``get_subscription_count`` and the like).
    """

    __slots__ = ('topic', 'publisher', 'codec', '_encode')

    def __init__(self, publisher: Any, topic: Topic) -> None:
        self.topic = topic
        self.publisher = publisher
        self.codec = RecordCodec(topic)
        self._encode = self.codec.encode

    def publish(self, stamp_ns: int, values: Any) -> None:
        """Publish one record (``values`` in contract order, float64)."""
        # publisher.publish looked up at each call: the container may take it over
        # (hoist_msgs_py.intra_process).
        self.publisher.publish(self._encode(stamp_ns, values))

    def get_subscription_count(self) -> int:
        """Return the matched subscriptions (rclpy's ``Publisher.get_subscription_count``)."""
        return self.publisher.get_subscription_count()


def sample_publisher(node: Any, topic: Topic) -> SamplePublisher:
    """Create ``node``'s publisher of the contract sample stream ``topic`` (its QoS)."""
    from sensor_msgs.msg import JointState

    from hoist_msgs_py.ros_qos import qos_profile

    return SamplePublisher(node.create_publisher(JointState, topic.name,
                                                 qos_profile(topic.qos)), topic)


def sample_subscription(node: Any, topic: Topic, callback: Callable[[bytes], Any]) -> Any:
    """Subscribe ``node`` to the sample stream ``topic`` (its QoS); ``callback`` gets bytes.

    ``raw=True``: rclpy hands the CDR of the record as it came, read by
    :class:`SampleIntake` (or :class:`hoist_msgs_py.records.RecordCodec`).
    """
    from sensor_msgs.msg import JointState

    from hoist_msgs_py.ros_qos import qos_profile

    return node.create_subscription(JointState, topic.name, callback, qos_profile(topic.qos),
                                    raw=True)


# ---------------------------------------------------------------------- diagnostics
def _format(value: Any) -> str:
    return f'{value:.6g}' if isinstance(value, float) else str(value)


def status(node_name: str, task: str, level: str, message: str, values: Mapping[str, Any],
           hardware_id: str) -> Any:
    """Build a ``diagnostic_msgs/DiagnosticStatus`` in the diagnostic_updater conventions.

    Parameters
    ----------
    node_name : str
        The node's name (``node.get_name()``, no namespace).
    task : str
        The task reported on (the contract's :class:`hoist_msgs_py.contract.Status` ``task``);
        the status is named ``'<node_name>: <task>'`` (:func:`hoist_msgs_py.contract.
        status_name`).
    level : str
        ``'ok'``, ``'warn'``, ``'error'`` or ``'stale'`` (the byte values 0-3 of
        :class:`hoist_msgs_py.contract.Level`).
    message : str
        Short summary.
    values : mapping
        Key-value pairs; floats are written with 6 significant digits, the rest with ``str``.
    hardware_id : str
        The device reported on, or the node's name for a software node; never empty.

    Raises
    ------
    ValueError
        If ``hardware_id`` is empty or ``level`` unknown.
    """
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    if not hardware_id:
        raise ValueError(f'status {status_name(node_name, task)!r}: hardware_id must be set')
    try:
        byte = bytes([Level[level.upper()]])
    except KeyError:
        raise ValueError(f'status level {level!r}: must be ok, warn, error or stale') from None
    st = DiagnosticStatus(level=byte, name=status_name(node_name, task), message=message,
                          hardware_id=hardware_id)
    st.values = [KeyValue(key=str(k), value=_format(v)) for k, v in values.items()]
    return st


def diagnostic_array(stamp_ns: int, statuses: Sequence[Any]) -> Any:
    """Build a ``diagnostic_msgs/DiagnosticArray`` stamped ``stamp_ns`` holding ``statuses``."""
    from diagnostic_msgs.msg import DiagnosticArray

    arr = DiagnosticArray()
    arr.header.stamp.sec, arr.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    arr.status = list(statuses)
    return arr


class StatusSlot:
    """When a node's periodic ``/diagnostics`` status is built and published.

    A status must not land between a measurement and its command (docs/timing.md, Second
    round). The timer only makes it due (:meth:`due`); the node calls :meth:`after_output`
    with the sample ``k`` it has just published its output of, and the status goes out then,
    unless another node of the process sent one in sample ``k`` (the slot is process-wide). An
    idle node sends its status from the timer at once.

    Parameters
    ----------
    publish : callable
        Builds and publishes the status (the node's own method).
    """

    #: The last sample in which a status went out in this process (shared by every node).
    _last_k: List[Optional[int]] = [None]

    __slots__ = ('_publish', '_due', '_outputs')

    def __init__(self, publish: Callable[[], Any]) -> None:
        self._publish = publish
        self._due = False
        self._outputs = 0

    def due(self) -> None:
        """End a period (the node's timer): publish at the next output, or now if idle."""
        if self._outputs == 0:
            self._due = False
            self._publish()
        else:
            self._due = True
        self._outputs = 0

    def after_output(self, k: int) -> None:
        """Publish a due status now: the node has just published its output of sample ``k``."""
        self._outputs += 1
        if self._due and StatusSlot._last_k[0] != k:
            StatusSlot._last_k[0] = k
            self._due = False
            self._publish()

    def take(self, k: int) -> bool:
        """Claim sample ``k`` for a status sent on another schedule; False if it is taken."""
        if StatusSlot._last_k[0] == k:
            return False
        StatusSlot._last_k[0] = k
        return True


# ---------------------------------------------------------------------- the process
def make_executor(name: str, context: Any) -> Any:
    """Return the executor ``name`` (one of :data:`EXECUTORS`) on ``context``.

    ``events`` is ``rclpy.experimental.EventsExecutor``; ``single_threaded`` rclpy's default.
    """
    if name == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context)


def realtime_scheduling(priority: int, warn: Callable[[str], Any]) -> bool:
    """Put the calling thread under ``SCHED_FIFO`` at ``priority`` (1-99); False if refused.

    Opt-in, for the thread that holds the rig's tick (the executor's): a FIFO thread runs
    before every normal thread of the machine whenever it is ready, so other processes' work
    no longer delays a tick (the kernel's real-time throttling still leaves them 5 % of each
    second). Threads created afterwards by this thread inherit the policy (the executor's own
    timer thread: create the executor after this call); the DDS threads rclpy started before
    keep theirs. Without the permission (``CAP_SYS_NICE`` or an ``rtprio`` limit) the call
    is refused: ``warn(text)`` says so and the caller goes on at normal priority.
    """
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, AttributeError, ValueError) as exc:
        warn(f'real-time scheduling (SCHED_FIFO, priority {priority}) refused: {exc}; '
             'running at normal priority (needs CAP_SYS_NICE or `ulimit -r`)')
        return False
    return True


#: ``--rt-priority`` of a real-time run when none is given (ros2_control's controller manager
#: uses 50 too); a lock-step run keeps normal scheduling unless a priority is given.
DEFAULT_RT_PRIORITY = 50
#: Values of ``--lock-memory``: ``auto`` locks where real-time scheduling is in force.
LOCK_MEMORY_MODES = ('auto', 'on', 'off')
_MCL_CURRENT, _MCL_FUTURE = 1, 2
#: Whether :func:`lock_memory` locked this process's memory (one flag per process).
_memory_locked = [False]


def lock_memory(warn: Callable[[str], Any]) -> bool:
    """Lock the process's pages in RAM, now and to come (``mlockall(MCL_CURRENT|MCL_FUTURE)``).

    As ros2_control's ``lock_memory``: no page of the process is paged out or faulted in again
    (every mapping made from now on is faulted in when it is made, not at its first touch in a
    tick). Without the permission (``CAP_IPC_LOCK`` or an ``RLIMIT_MEMLOCK`` as large as the
    process) the call is refused: ``warn(text)`` says so and the caller goes on; False then.
    """
    import ctypes
    import os

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        failed = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0
        err = ctypes.get_errno()
    except (OSError, AttributeError) as exc:
        failed, err = True, getattr(exc, 'errno', None) or 0
    if failed:
        warn(f'memory locking (mlockall) refused: {os.strerror(err) if err else "no mlockall"}; '
             'running with pageable memory (needs CAP_IPC_LOCK or `ulimit -l unlimited`)')
        return False
    _memory_locked[0] = True
    return True


def memory_locked() -> bool:
    """Whether :func:`lock_memory` has locked this process's memory."""
    return _memory_locked[0]


def thread_rt_priority() -> int:
    """Return the real-time priority of the calling thread (0: not SCHED_FIFO / SCHED_RR)."""
    import os

    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            return int(os.sched_getparam(0).sched_priority)
    except (OSError, AttributeError):
        pass
    return 0


def normal_scheduling() -> int:
    """Put every thread of this process back under normal scheduling; return how many moved.

    For the teardown after a real-time spin: the executor's thread and the threads it started
    (which inherited SCHED_FIFO) go back to ``SCHED_OTHER`` before the executor and the nodes
    are destroyed (lowering a priority needs no permission): a teardown under SCHED_FIFO can
    crash (docs/timing.md, Before sample 0).
    """
    import os

    moved = 0
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            if os.sched_getscheduler(tid) in (os.SCHED_FIFO, os.SCHED_RR):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                moved += 1
        except (OSError, AttributeError):
            pass                        # a thread that ended meanwhile
    return moved


def runs_in_real_time(nodes: Sequence[Any]) -> bool:
    """Whether a node of ``nodes`` runs on the wall clock (parameter ``timing`` realtime)."""
    return any(n.has_parameter('timing') and n.get_parameter('timing').value == 'realtime'
               for n in nodes)


def real_time_setup(nodes: Sequence[Any], rt_priority: Optional[int], lock: str,
                    warn: Callable[[str], Any]) -> Dict[str, Any]:
    """Set the process up for its loop once ``nodes`` are built; return what is in force.

    ``rt_priority`` None: :data:`DEFAULT_RT_PRIORITY` if a node runs in real time
    (:func:`runs_in_real_time`), else 0; 0: normal scheduling; N: SCHED_FIFO at N for the
    calling thread (:func:`realtime_scheduling`). ``lock`` (:data:`LOCK_MEMORY_MODES`):
    ``auto`` locks the memory (:func:`lock_memory`) where SCHED_FIFO was obtained, ``on``
    always, ``off`` never. What the scheduler or the kernel refuses is said once by ``warn``
    and the process goes on. Call it on the thread that will spin, before the executor is made
    (its threads inherit the policy) and after every node has been built and warmed up.

    Returns
    -------
    dict
        ``{'rt_priority': priority obtained (0: normal), 'memory_locked': bool}``.
    """
    if lock not in LOCK_MEMORY_MODES:
        raise ValueError(f'lock must be one of {", ".join(LOCK_MEMORY_MODES)}, got {lock!r}')
    if rt_priority is None:
        rt_priority = DEFAULT_RT_PRIORITY if runs_in_real_time(nodes) else 0
    got = rt_priority if rt_priority > 0 and realtime_scheduling(rt_priority, warn) else 0
    locked = (lock == 'on' or (lock == 'auto' and got > 0)) and lock_memory(warn)
    return {'rt_priority': got, 'memory_locked': bool(locked)}


def freeze_start_up(only_if_frozen: bool = False) -> bool:
    """Collect, then freeze every object so far out of the cyclic collector's sight.

    ``gc.collect(); gc.freeze()``: what start-up built (modules, compiled kernels, nodes) is
    never scanned again by a collection in the loop. ``only_if_frozen``: only if the process
    has frozen its start-up before (``gc.get_freeze_count()``), for what is built late, as the
    rig's backend opened at its first tick; a process that leaves the collector alone
    (``hoist_container --gc default``) is left alone. Returns whether it froze.
    """
    import gc

    if only_if_frozen and not gc.get_freeze_count():
        return False
    gc.collect()
    gc.freeze()
    return True


def quiet_sigint() -> None:
    """Make SIGINT end the spin loop instead of raising KeyboardInterrupt in a callback.

    Call before ``rclpy.init``. rclpy's own handler (installed by ``init``) shuts the context
    down and then chains to the Python handler installed here, which does nothing: the
    default one raises KeyboardInterrupt wherever Python happens to be, often inside a
    subscription callback, where the executor logs it as a FATAL error with a traceback.
    :func:`run_node` instead sees the shut-down context and the process exits 0.
    """
    signal.signal(signal.SIGINT, _on_sigint)


def _on_sigint(signum: int, frame: Any) -> None:
    """Python-level SIGINT handler: rclpy has already shut the context down."""


def quiet_at_shutdown(node: Any, callback: Callable[..., Any]) -> Callable[..., Any]:
    """Return ``callback`` wrapped so that an error caused by a shut-down context is dropped.

    SIGINT or SIGTERM shut the context down at once, possibly while a callback runs; its next
    ``publish`` then raises ("publisher's context is invalid") and the executor would log the
    exception as FATAL with a traceback. The process is ending anyway: the wrapper drops an
    exception raised once the context is no longer ok, and re-raises every other.
    """
    import rclpy

    context = node.context

    def wrapped(*args: Any) -> Any:
        try:
            return callback(*args)
        except Exception:  # noqa: BLE001 - re-raised unless the context has shut down
            if rclpy.ok(context=context):
                raise
            return None
    wrapped.__doc__ = callback.__doc__
    wrapped.__wrapped__ = callback          # type: ignore[attr-defined]  # who is inside
    return wrapped


def spin(executor: Any, nodes: Sequence[Any], timeout_s: float = 0.1,
         until: Any = None) -> Optional[int]:
    """Spin ``executor`` until the context shuts down or a node sets ``exit_code``.

    Spins ``timeout_s`` at a time in a loop; returns the ``exit_code`` of the first node of
    ``nodes`` that set one, None after a shutdown. The nodes must have been added to the
    executor. A shut-down context (SIGINT, SIGTERM) makes the executor raise ``RuntimeError``
    ("Unable to convert call argument") or ``ExternalShutdownException``: both end the loop
    quietly.

    The ``EventsExecutor`` is spun in batches: ``spin_until_future_complete`` of a future
    nobody completes, ``timeout_s`` at a time, handles every event of that time in C++ before
    it returns, where ``spin_once`` came back to Python after each callback (docs/timing.md,
    Composition). Other executors get ``spin_once(timeout_s)``. Only the nodes that have an
    ``exit_code`` attribute when the loop starts are asked. ``until`` (an
    ``rclpy.task.Future``): once it is done, its result
    is returned or its exception raised (the intra-process delivery's failure,
    :attr:`hoist_msgs_py.intra_process.IntraProcess.failed`).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.task import Future

    context = executor.context
    ok = context.ok
    done = Future() if until is None else until
    if isinstance(executor, SingleThreadedExecutor):
        def spin_for(seconds: float) -> None:
            executor.spin_once(timeout_sec=seconds)
    else:
        def spin_for(seconds: float) -> None:
            executor.spin_until_future_complete(done, timeout_sec=seconds)
    enders = [node for node in nodes if hasattr(node, 'exit_code')]
    try:
        while ok():
            for node in enders:
                code = node.exit_code
                if code is not None:
                    return int(code)
            if done.done():
                return done.result()
            spin_for(timeout_s)
    except (RuntimeError, ExternalShutdownException):
        if rclpy.ok(context=context):
            raise
    return None


@contextlib.contextmanager
def teardown_deadline(timeout_s: float = TEARDOWN_TIMEOUT_S) -> Iterator[None]:
    """Bound the teardown in the block: past ``timeout_s``, print every stack and exit 1.

    A teardown blocked in a native call holding the GIL can be ended neither by a signal
    handler nor by a Python thread (docs/real-rig.md, Known limits of the host side).
    ``faulthandler``'s watchdog is a C thread that needs no GIL: it writes ``Timeout
    (0:00:08)!`` and every thread's Python stack to stderr, then calls ``_exit(1)``
    (:data:`EXIT_TEARDOWN_HUNG`). Whatever the block finished before (a recorder
    closes its bag first in its ``destroy_node``) is kept; a normal teardown cancels the timer.
    """
    out = sys.stderr
    try:
        out.fileno()
    except (AttributeError, OSError, ValueError):   # a replaced stderr (pytest's capture)
        out = sys.__stderr__
    out.flush()
    faulthandler.dump_traceback_later(timeout_s, exit=True, file=out)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


def shut_down(nodes: Sequence[Any]) -> None:
    """End a node process: destroy ``nodes`` in order, then shut rclpy down.

    ``destroy_node`` of each, then ``rclpy.try_shutdown``, the whole bounded by
    :func:`teardown_deadline`. :func:`run_node` and
    :func:`hoist_msgs_py.container.run_container` both end so.
    """
    import rclpy

    with teardown_deadline():
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()


#: What ``<node> --help`` prints (``{label}``: the executable's name).
USAGE = """usage: {label} [--rt-priority N] [--lock-memory auto|on|off]
       [--ros-args [-p NAME:=VALUE]... [--params-file FILE] [-r FROM:=TO]...]

A ROS 2 node of the hoist project. Its parameters are set as ROS arguments; each one is
declared with its description and rule (docs/nodes.md, docs/real-rig.md and docs/bags.md
list them); a value that breaks its rule is refused at start, exit 2. The process flags
(docs/timing.md): --rt-priority N runs the node's thread under SCHED_FIFO at N (1-99; 0:
normal scheduling; default 50 if the node runs in real time, parameter timing:=realtime,
else 0); --lock-memory locks the process's memory (mlockall; auto, the default: where
SCHED_FIFO is in force). Either is skipped with a warning where not permitted.
"""


def process_flags(args: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    """Read a node process's own flags ``--rt-priority N`` and ``--lock-memory MODE``.

    Returns ``{'rt_priority': int or None, 'lock': str, 'rest': [...]}`` (None and
    ``'auto'`` if not given); ``rest`` is every other argument outside the ROS arguments
    (``argv[0]`` dropped). ``args`` None reads ``sys.argv``.

    Raises
    ------
    ValueError
        Naming the flag whose value is missing or wrong.
    """
    from rclpy.utilities import remove_ros_args

    extra = list(remove_ros_args(list(sys.argv if args is None else args))[1:])
    out: Dict[str, Any] = {'rt_priority': None, 'lock': 'auto', 'rest': []}
    i = 0
    while i < len(extra):
        flag, sep, value = extra[i].partition('=')
        if flag not in ('--rt-priority', '--lock-memory'):
            out['rest'].append(extra[i])
            i += 1
            continue
        if not sep:
            if i + 1 >= len(extra):
                raise ValueError(f'{flag} needs a value')
            value = extra[i + 1]
            i += 1
        i += 1
        if flag == '--lock-memory':
            if value not in LOCK_MEMORY_MODES:
                raise ValueError(f'--lock-memory must be one of {", ".join(LOCK_MEMORY_MODES)} '
                                 f'(got {value!r})')
            out['lock'] = value
            continue
        try:
            priority = int(value)
        except ValueError:
            priority = -1
        if not 0 <= priority <= 99:
            raise ValueError(f'--rt-priority must be an integer in [0, 99] (got {value!r})')
        out['rt_priority'] = priority
    return out


def check_command_line(label: str, args: Optional[Sequence[str]] = None) -> Optional[int]:
    """Look at a node's command line before anything starts; return an exit status or None.

    A node takes ROS arguments (after ``--ros-args``) and the process flags of
    :func:`process_flags` only. ``-h`` / ``--help`` prints :data:`USAGE` and returns
    :data:`EXIT_OK`; a process flag with a bad value, or any other argument outside
    ``--ros-args``, is refused, naming it, with :data:`EXIT_BAD_PARAMETER` (a mistyped flag
    must not start a rig that ignores it); ``None``: the line is fine, start the node.

    Parameters
    ----------
    label : str
        The executable's name, e.g. ``'rig_sim'``.
    args : sequence of str, optional
        The command line, ``argv[0]`` first; ``sys.argv`` if None.
    """
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    extra = remove_ros_args(argv)[1:]
    if not extra:
        return None
    if any(a in ('-h', '--help') for a in extra):
        print(USAGE.format(label=label), end='', flush=True)
        return EXIT_OK
    try:
        extra = process_flags(argv)['rest']
    except ValueError as exc:
        print(f'{label}: {exc}', file=sys.stderr, flush=True)
        return EXIT_BAD_PARAMETER
    if not extra:
        return None
    print(f'{label}: unrecognised arguments: {" ".join(extra)} (a node takes ROS arguments '
          f'and --rt-priority / --lock-memory only: {label} --ros-args -p NAME:=VALUE; '
          '--help shows the usage)',
          file=sys.stderr, flush=True)
    return EXIT_BAD_PARAMETER


def run_node(label: str, factory: Callable[[], Any], args: Optional[Sequence[str]] = None,
             *, refuse: Tuple[type, ...] = (ParameterRuleError,),
             timeout_s: float = 0.1, own_flags: bool = False) -> int:
    """Run one node as a process in the Jazzy talker idiom; return the exit status.

    :func:`check_command_line` first (``--help``, or a flag outside ``--ros-args`` refused
    with exit 2; skipped with ``own_flags`` for an executable that parsed its own flags);
    the process flags ``--rt-priority`` / ``--lock-memory`` (:func:`process_flags`) are
    applied once the node is built (:func:`real_time_setup`), and the start-up objects frozen
    (:func:`freeze_start_up`) before the executor spins;
    :func:`hoist_msgs_py.dds_transport.configure` (UDP, not shared memory); ``rclpy.init``;
    build the node with ``factory()`` (an exception of ``refuse`` is printed as
    ``<label>: <message>`` on stderr and the process exits :data:`EXIT_BAD_PARAMETER` at once);
    spin it (:func:`spin`, ``timeout_s`` at a time) on the executor its ``executor_name`` names
    (``events`` if it has none) until the context shuts down or the node sets ``exit_code``;
    ``KeyboardInterrupt`` and ``ExternalShutdownException`` end it cleanly, and so does SIGINT
    or SIGTERM while the node is still being built (its next rclpy call raises on the shut-down
    context: exit 0, no traceback); ``finally``: :func:`shut_down` (``destroy_node`` and
    ``rclpy.try_shutdown``, a hung teardown exits 1 with every stack printed).

    Returns
    -------
    int
        The node's ``exit_code`` if it set one, else :data:`EXIT_OK`.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from hoist_msgs_py import dds_transport
    from hoist_msgs_py.process import refuse_and_exit

    flags: Dict[str, Any] = {'rt_priority': None, 'lock': 'auto'}
    if not own_flags:
        verdict = check_command_line(label, args)
        if verdict is not None:
            return verdict
        flags = process_flags(args)
    quiet_sigint()                      # SIGINT: leave the loop below, no traceback
    dds_transport.configure()           # UDP, never shared memory (a dead reader stalls it)
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = factory()
        except refuse as exc:
            refuse_and_exit(label, str(exc), EXIT_BAD_PARAMETER)
        except Exception:
            if rclpy.ok():
                raise
            return EXIT_OK              # SIGINT while building: rclpy shut the context down
        real_time_setup([node], flags['rt_priority'], flags['lock'],
                        lambda text: print(f'{label}: {text}', file=sys.stderr, flush=True))
        executor = make_executor(getattr(node, 'executor_name', 'events'), node.context)
        executor.add_node(node)
        freeze_start_up()               # start-up objects: never scanned again
        try:
            spin(executor, [node], timeout_s)
        finally:
            normal_scheduling()         # tear down at normal priority
            executor.remove_node(node)
            executor.shutdown()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        shut_down([node] if node is not None else [])
    code = getattr(node, 'exit_code', None)
    return EXIT_OK if code is None else int(code)
