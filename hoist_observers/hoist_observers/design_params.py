"""ROS-parameter plumbing shared by the ``tdo``, ``cdo`` and ``controller`` nodes.

The three nodes build the same design model (8) from the same ``design.<key>`` parameters and
read the same sample period ``dt_s``; this module declares those parameters, with a description
and a rule each, and offers the small helpers the node wrappers share:

- :func:`declare` declares one described parameter and checks its rule;
- :func:`declare_design` declares every ``design.<key>`` and builds the
  :class:`~hoist_observers.design_model.DesignModel`;
- :class:`SampleOrder` keeps the stamp-order book of a sample stream (duplicates, samples out of
  order, gaps) so that every node rejects and counts the same way;
- :func:`read_record` is ``records.from_msg(..., require_finite=True)`` with the finiteness
  test done by numpy (the per-sample path of every node);
- :func:`status` builds one ``diagnostic_msgs/DiagnosticStatus``; :func:`spin` runs a node on
  the chosen executor. A contract QoS becomes an rclpy one through
  :func:`hoist_msgs_py.ros_qos.qos_profile`.

Every parameter error is a :class:`ParameterRuleError` whose message names the parameter and the
rule it broke; the nodes' ``main()`` turn it into a message on stderr and a non-zero exit.
No rclpy import at module level: the science cores stay importable without ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Callable, Dict, Mapping, Optional, Sequence, Tuple

import numpy as np

from hoist_msgs_py.contract import SAMPLE_PERIOD_S
from hoist_msgs_py.records import from_msg
from hoist_observers.design_model import DesignModel

#: Exit status of a node whose parameters were refused at start.
EXIT_BAD_PARAMETER = 2


class ParameterRuleError(ValueError):
    """A ROS parameter breaks its rule (the message names the parameter and the rule)."""


@dataclass(frozen=True)
class DesignKey:
    """One coefficient of the design model, declared as ``design.<key>``.

    Parameters
    ----------
    key : str
        Key of ``DesignModel.from_scenario_dict`` (a field of :class:`DesignModel`).
    unit : str
        SI unit.
    description : str
        What the value is, in the paper's symbols.
    rule : str
        ``'positive'`` (> 0), ``'nonnegative'`` (>= 0) or ``'unit_interval'`` (0 <= x < 1).
    """

    key: str
    unit: str
    description: str
    rule: str = 'positive'


#: The design-model keys, in the order of the :class:`DesignModel` fields: read from the
#: fields' metadata (the one table of unit, description and rule).
DESIGN_KEYS: Tuple[DesignKey, ...] = tuple(
    DesignKey(f.name, f.metadata['unit'], f.metadata['description'], f.metadata['rule'])
    for f in fields(DesignModel))

_RULES: Dict[str, Tuple[Callable[[float], bool], str]] = {
    'positive': (lambda v: v > 0.0, 'must be finite and > 0'),
    'nonnegative': (lambda v: v >= 0.0, 'must be finite and >= 0'),
    'unit_interval': (lambda v: 0.0 <= v < 1.0, 'must be finite and in [0, 1)'),
}


def default_design(scenario_file: Optional[str] = None) -> Dict[str, float]:
    """Return the design-model values of a scenario (default: the paper's rig).

    They come from ``hoist_plant.scenario.load_scenario(scenario_file).design``, the same source
    the offline runner uses, so a node started without a params file runs the default
    scenario's design.
    """
    from hoist_plant.scenario import load_scenario

    design = load_scenario(scenario_file).design
    return {k.key: float(design[k.key]) for k in DESIGN_KEYS}


def check_finite(name: str, value: float, rule: str = 'positive') -> float:
    """Return ``value`` if it keeps ``rule``, else raise :class:`ParameterRuleError`."""
    test, text = _RULES[rule]
    if not (math.isfinite(value) and test(value)):
        raise ParameterRuleError(f'parameter {name!r} {text} (got {value!r})')
    return value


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
    constraints : str
        Human-readable rule, shown as ``additional_constraints``.
    read_only : bool
        Refuse changes after start.

    Raises
    ------
    ParameterRuleError
        If the value given (params file, ``-p``) has the wrong type or breaks ``rule``.
    """
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.parameter import Parameter

    ptype = Parameter.Type.from_parameter_value(default)
    descriptor = ParameterDescriptor(name=name, type=ptype.value, description=description,
                                     additional_constraints=constraints, read_only=read_only)
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except InvalidParameterTypeException as exc:
        raise ParameterRuleError(
            f'parameter {name!r} must be of type {_type_text(ptype)} ({exc})') from None
    except InvalidParameterValueException as exc:
        raise ParameterRuleError(f'parameter {name!r} refused: {exc}') from None
    if rule is not None:
        broken = rule(value)
        if broken:
            raise ParameterRuleError(f'parameter {name!r} {broken} (got {value!r})')
    return value


def _type_text(ptype: Any) -> str:
    text = {'DOUBLE': 'double (write 20.0, not 20)',
            'DOUBLE_ARRAY': 'double array (write [20.0, 0.1], not [20, 0.1])',
            'INTEGER': 'integer', 'STRING': 'string',
            'BOOL': 'bool'}
    return text.get(ptype.name, ptype.name)


def finite_rule(rule: str = 'positive') -> Callable[[float], Optional[str]]:
    """Return a :func:`declare` rule for a scalar double (see :data:`DesignKey.rule`)."""
    test, text = _RULES[rule]
    return lambda v: None if (math.isfinite(v) and test(v)) else text


def array_rule(length: int, rule: Optional[str] = 'positive',
               ) -> Callable[[Sequence[float]], Optional[str]]:
    """Return a :func:`declare` rule for a double array of ``length`` elements."""
    def check(values: Sequence[float]) -> Optional[str]:
        if len(values) != length:
            return f'must have {length} elements'
        if not all(math.isfinite(v) for v in values):
            return 'must hold finite values only'
        if rule is not None and not all(_RULES[rule][0](v) for v in values):
            return f'elements {_RULES[rule][1]}'.replace('must be finite and ', 'must be ')
        return None
    return check


def declare_dt(node: Any) -> float:
    """Declare ``dt_s`` (sample period, s) and return it."""
    return declare(node, 'dt_s', SAMPLE_PERIOD_S,
                   "Sample period of the rig and the loop, s; must equal the rig's.",
                   rule=finite_rule('positive'), constraints='> 0', read_only=True)


def declare_design(node: Any, defaults: Optional[Mapping[str, float]] = None) -> Any:
    """Declare every ``design.<key>`` parameter and build the design model.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    defaults : mapping, optional
        Default values by key; :func:`default_design` if omitted.

    Returns
    -------
    hoist_observers.design_model.DesignModel

    Raises
    ------
    ParameterRuleError
        If a value breaks its rule or the design model refuses the set.
    """
    if defaults is None:
        scenario_file = declare(
            node, 'scenario_file', '',
            'Scenario YAML whose design section gives the defaults of the design.* parameters '
            '(empty: the packaged paper rig); a design.* parameter given explicitly wins.',
            read_only=True)
        overrides = getattr(node, '_parameter_overrides', {}) or {}
        given = {k.key: overrides[f'design.{k.key}'].value for k in DESIGN_KEYS
                 if f'design.{k.key}' in overrides}
        if len(given) == len(DESIGN_KEYS) and not scenario_file:
            defaults = given        # every value given: no scenario needed
        else:
            try:
                defaults = default_design(scenario_file or None)
            except (OSError, ValueError) as exc:
                raise ParameterRuleError(f"parameter 'scenario_file' refused: {exc}") from None
    defaults = dict(defaults)
    values: Dict[str, float] = {}
    for k in DESIGN_KEYS:
        name = f'design.{k.key}'
        values[k.key] = declare(node, name, float(defaults[k.key]),
                                f'{k.description}, {k.unit}', rule=finite_rule(k.rule),
                                constraints=_RULES[k.rule][1][len('must be '):],
                                read_only=True)
    try:
        return DesignModel.from_scenario_dict(values)
    except (ValueError, TypeError) as exc:
        raise ParameterRuleError(f'design.* parameters refused by the design model: {exc}') \
            from None


def warn_unknown_overrides(node: Any, known_prefixes: Sequence[str] = ()) -> Tuple[str, ...]:
    """Warn about parameters given to the node (params file, ``-p``) that it never declared.

    A typo in a params file would otherwise pass silently. Returns the unknown names.
    """
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    skip = ('qos_overrides.', 'use_sim_time', 'start_type_description_service') \
        + tuple(known_prefixes)
    unknown = tuple(sorted(n for n in overrides
                           if not node.has_parameter(n) and not n.startswith(skip)))
    if unknown:
        node.get_logger().warning(f'ignoring parameters this node does not have: '
                                  f'{", ".join(unknown)}')
    return unknown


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


def status(node_name: str, level: str, message: str, values: Mapping[str, Any],
           hardware_id: str = '') -> Any:
    """Build a ``diagnostic_msgs/DiagnosticStatus``.

    Parameters
    ----------
    node_name : str
        Fully qualified node name (the status name).
    level : str
        ``'ok'``, ``'warn'``, ``'error'`` or ``'stale'``.
    message : str
        Short summary.
    values : mapping
        Key-value pairs; values are formatted with ``str``.
    hardware_id : str
        Hardware id, empty for software nodes.
    """
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    levels = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
              'error': DiagnosticStatus.ERROR, 'stale': DiagnosticStatus.STALE}
    st = DiagnosticStatus(level=levels[level], name=node_name, message=message,
                          hardware_id=hardware_id)
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    return st


#: Executors a node can run on (parameter ``executor``).
EXECUTORS = ('events', 'single_threaded')


def declare_executor(node: Any) -> str:
    """Declare ``executor`` (``events`` or ``single_threaded``) and return it."""
    return declare(node, 'executor', 'events',
                   'Executor the node spins on: events (rclpy.experimental.EventsExecutor, '
                   'spun with spin_once in a loop) or single_threaded.',
                   rule=lambda v: None if v in EXECUTORS else f'must be one of {EXECUTORS}',
                   constraints=' | '.join(EXECUTORS), read_only=True)


def spin(node: Any, executor: str = 'events', timeout_s: float = 0.1) -> None:
    """Spin ``node`` until the context shuts down.

    ``events`` uses ``rclpy.experimental.EventsExecutor``; with this rclpy wheel its ``spin()``
    without a timeout busy-loops and runs no callbacks, so it is driven by ``spin_once`` in a
    loop. ``single_threaded`` is rclpy's default executor.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    if executor == 'events':
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor(context=node.context)
    else:
        ex = SingleThreadedExecutor(context=node.context)
    ex.add_node(node)
    try:
        while rclpy.ok(context=node.context):
            ex.spin_once(timeout_sec=timeout_s)
    finally:
        ex.remove_node(node)
        ex.shutdown()


def log_irregular_sample(log: Any, order: 'SampleOrder', verdict: str, k: int,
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


def run_node(label: str, factory: Callable[[], Any],
             args: Optional[Sequence[str]] = None) -> int:
    """Run a node in the Jazzy talker idiom and return the process's exit status.

    ``rclpy.init``; build the node (a :class:`ParameterRuleError` is printed as
    ``<label>: <message>`` and gives :data:`EXIT_BAD_PARAMETER`); spin it on its chosen
    executor; ``KeyboardInterrupt`` and ``ExternalShutdownException`` end it cleanly;
    ``finally``: ``destroy_node`` and ``rclpy.try_shutdown``. The ``tdo``, ``cdo`` and
    ``controller`` entry points are this call.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from hoist_msgs_py import dds_transport
    from hoist_msgs_py.process import refuse_and_exit

    dds_transport.configure()
    rclpy.init(args=args)
    node = None
    try:
        node = factory()
        spin(node, node.executor_name)
    except ParameterRuleError as exc:
        refuse_and_exit(label, str(exc), EXIT_BAD_PARAMETER)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def read_record(topic: Any, msg: Any) -> Tuple[int, np.ndarray]:
    """Read a channel record like ``from_msg(topic, msg, require_finite=True)``, faster.

    The names and the count are checked by :func:`hoist_msgs_py.records.from_msg`; the
    finiteness by one numpy call instead of a Python loop over the values. A non-finite value
    is read again with ``require_finite=True`` so that the error names the channel.

    Raises
    ------
    hoist_msgs_py.records.RecordError
        As ``from_msg`` with ``require_finite=True``.
    """
    stamp_ns, values = from_msg(topic, msg)
    if not np.isfinite(values).all():
        from_msg(topic, msg, require_finite=True)       # raises, naming the channel
    return stamp_ns, values
