"""The topic contract of the hoist tension-control graph.

This module is the single owner of every topic name, message type, channel order, unit and QoS
of the graph. Every node, the recorder, the replay tool and the bag analysis import it; nothing
else spells a topic name or a channel index.

It is pure Python (no rclpy import), so that the science cores and the offline bag analysis can
use it on a machine without ROS.

Sample encoding
---------------
Every stream of numbers is a ``sensor_msgs/msg/JointState`` used as a *stamped record of named
channels*: ``name[j]`` is the channel name, ``position[j]`` its value in the SI unit the contract
gives, ``velocity`` and ``effort`` are empty. ``header.stamp`` is the sample time ``k * dt_s``
(simulation or rig time, which is also what ``/clock`` carries), and ``header.frame_id`` is
empty. JointState is the one type of common_interfaces with a header and named float64 arrays;
it keeps each sample of the rig in one message (atomic, one transport hop per sample) and
PlotJuggler and Foxglove plot its channels by name. See ``docs/topics.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property
from typing import Dict, Tuple

#: Namespace the graph runs in unless remapped with ``--ros-args -r __ns:=/other``.
DEFAULT_NAMESPACE = '/hoist'

#: Sample period of the rig and the control loop, seconds (the paper's 1 ms).
SAMPLE_PERIOD_S = 1e-3
#: A sample stamped more than this far ahead of the newest sample of its stream is a rogue
#: stamp (a faulty client's 10 s, 28 h, 2^31 s), s: the nodes refuse it, the recorder and the
#: live view log it at the newest sample time (the graph's stamps move by one sample period;
#: a new run starts again at 0).
FUTURE_LIMIT_S = 5.0

#: Message type of every channel record.
RECORD_TYPE = 'sensor_msgs/msg/JointState'


class HoistPhase(IntEnum):
    """Phase of the six-stage hoisting profile, as carried by the ``hoist_phase`` channel."""

    IDLE = 0
    HOIST = 1
    STOP = 2
    LOWER = 3


@dataclass(frozen=True)
class Channel:
    """One named value of a channel record.

    Parameters
    ----------
    name : str
        The entry of ``JointState.name``.
    unit : str
        SI unit of the value (``1`` for dimensionless, ``enum`` for an integer code).
    description : str
        What the value is, in the paper's symbols where it has one.
    """

    name: str
    unit: str
    description: str


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile, spelled without rclpy so that the contract stays importable offline.

    Parameters
    ----------
    reliability : str
        ``'reliable'`` or ``'best_effort'``.
    durability : str
        ``'volatile'`` or ``'transient_local'``.
    depth : int
        History depth (keep-last).
    """

    reliability: str = 'reliable'
    durability: str = 'volatile'
    depth: int = 100


#: Sample streams: reliable with a deep history (1 s at 1 kHz), so that a lock-stepped graph
#: and a recorder that falls briefly behind lose nothing.
SAMPLE_QOS = QosSpec('reliable', 'volatile', 1000)
#: ``/clock``: as rclpy's clock subscription expects it (best-effort subscribers accept it).
CLOCK_QOS = QosSpec('best_effort', 'volatile', 1)
#: ``/diagnostics``: the diagnostic_aggregator default.
DIAGNOSTICS_QOS = QosSpec('reliable', 'volatile', 10)
#: State facts (:data:`FACT_TOPICS`): the newest value only, kept for a late joiner.
STATE_QOS = QosSpec('reliable', 'transient_local', 1)


@dataclass(frozen=True)
class Topic:
    """A topic of the contract.

    Parameters
    ----------
    name : str
        Topic name, relative (resolved in the node's namespace) unless it starts with ``/``.
    msg_type : str
        ROS 2 type name, ``pkg/msg/Type``.
    publisher : str
        The node (or kind of node) that publishes it.
    description : str
        What it carries.
    channels : tuple of Channel
        For channel records: the names, in order. Empty for other types.
    qos : QosSpec
        The offered QoS.
    """

    name: str
    msg_type: str
    publisher: str
    description: str
    channels: Tuple[Channel, ...] = ()
    qos: QosSpec = SAMPLE_QOS

    @cached_property
    def channel_names(self) -> Tuple[str, ...]:
        """Return the channel names in contract order (computed once: nodes read it per sample)."""
        return tuple(c.name for c in self.channels)

    def index(self, channel: str) -> int:
        """Return the position of ``channel`` in the record.

        Raises
        ------
        KeyError
            If the topic has no such channel.
        """
        try:
            return self.channel_names.index(channel)
        except ValueError:
            raise KeyError(f'topic {self.name!r} has no channel {channel!r}; '
                           f'channels are {", ".join(self.channel_names)}') from None


def _ch(name: str, unit: str, description: str) -> Channel:
    return Channel(name, unit, description)


RIG_MEASUREMENT = Topic(
    name='rig/measurement',
    msg_type=RECORD_TYPE,
    publisher='rig_sim or rig_driver',
    description='Everything the rig measured at sample k, as the DAQ delivered it.',
    channels=(
        _ch('tension_1', 'N', 'F_z1, rope 1 tension, vertical side (load cell)'),
        _ch('tension_2', 'N', 'F_z2, rope 2 tension, vertical side (load cell)'),
        _ch('cylinder_position_1', 'm', 'x_p1, cylinder 1 rod, up positive, 0 at mid-stroke'),
        _ch('cylinder_position_2', 'm', 'x_p2, cylinder 2 rod, up positive, 0 at mid-stroke'),
        _ch('cylinder_velocity_1', 'm/s', 'dx_p1/dt, derived on the rig from x_p1'),
        _ch('cylinder_velocity_2', 'm/s', 'dx_p2/dt, derived on the rig from x_p2'),
        _ch('chamber_pressure_1a', 'Pa', 'p_11, cylinder 1 cap-side (lifting) chamber'),
        _ch('chamber_pressure_1b', 'Pa', 'p_12, cylinder 1 rod-side chamber'),
        _ch('chamber_pressure_2a', 'Pa', 'p_21, cylinder 2 cap-side (lifting) chamber'),
        _ch('chamber_pressure_2b', 'Pa', 'p_22, cylinder 2 rod-side chamber'),
        _ch('load_pressure_1', 'Pa', 'P_L1 = p_11 - p_12'),
        _ch('load_pressure_2', 'Pa', 'P_L2 = p_21 - p_22'),
        _ch('drum_rope_position_1', 'm', 'rope wound in by drum 1 since the start '
            '(encoder angle times nominal drum radius)'),
        _ch('drum_rope_position_2', 'm', 'rope wound in by drum 2 since the start'),
        _ch('drum_rope_velocity_1', 'm/s', 'winding speed of drum 1 (encoder), up positive'),
        _ch('drum_rope_velocity_2', 'm/s', 'winding speed of drum 2 (encoder), up positive'),
        _ch('hoist_velocity_reference', 'm/s', 'six-stage hoisting velocity reference, up '
            'positive'),
        _ch('hoist_phase', 'enum', 'HoistPhase: 0 idle, 1 hoist, 2 stop, 3 lower'),
        _ch('sample_index', '1', 'k, the rig step counter (sample time = k * dt_s)'),
    ),
)

RIG_APPLIED = Topic(
    name='rig/applied_voltage',
    msg_type=RECORD_TYPE,
    publisher='rig_sim or rig_driver',
    description='What the rig applied to the servo valves over sample k, and how fresh it was.',
    channels=(
        _ch('valve_voltage_1', 'V', 'u_L1 applied (after clamping and safety)'),
        _ch('valve_voltage_2', 'V', 'u_L2 applied'),
        _ch('command_age_samples', '1', 'k minus the stamp sample of the applied command '
            '(0 in lock-step; -1 if no command has arrived yet)'),
        _ch('command_latency_s', 's', 'wall time from publishing measurement k to receiving '
            'the command stamped k; NaN when none was received for this k and for every '
            'sample stepped lock-step (wall time has no meaning there; statistics go to '
            '/diagnostics)'),
        _ch('safe_state', '1', '1 while the rig holds the valves at 0 V for a fault, else 0'),
    ),
)

TDO_ESTIMATE = Topic(
    name='tdo/estimate',
    msg_type=RECORD_TYPE,
    publisher='tdo',
    description='Traditional disturbance observer (9)-(12): estimates of Delta_i from sample k.',
    channels=(
        _ch('delta_hat_1', 'N/s', 'Delta^_1, disturbance in the tension equation of rope 1'),
        _ch('delta_hat_2', 'N/s', 'Delta^_2, disturbance in the tension equation of rope 2'),
    ),
)

CDO_ESTIMATE = Topic(
    name='cdo/estimate',
    msg_type=RECORD_TYPE,
    publisher='cdo',
    description='Coupled disturbance observer (13)-(15): estimates of d_hi from sample k.',
    channels=(
        _ch('d_hat_h1', 'm/s^2', 'd^_h1, disturbance in the velocity equation of cylinder 1'),
        _ch('d_hat_h2', 'm/s^2', 'd^_h2, disturbance in the velocity equation of cylinder 2'),
    ),
)

VALVE_COMMAND = Topic(
    name='controller/valve_command',
    msg_type=RECORD_TYPE,
    publisher='controller',
    description='Servo-valve voltage command computed from measurement k (stamped k).',
    channels=(
        _ch('valve_voltage_1', 'V', 'u_L1 commanded, within +-10 V'),
        _ch('valve_voltage_2', 'V', 'u_L2 commanded, within +-10 V'),
    ),
)

CLOCK = Topic(
    name='/clock',
    msg_type='rosgraph_msgs/msg/Clock',
    publisher='rig_sim (lock-step) or hoist-replay',
    description='Sample time k * dt_s; every node runs on it with use_sim_time.',
    qos=CLOCK_QOS,
)

DIAGNOSTICS = Topic(
    name='/diagnostics',
    msg_type='diagnostic_msgs/msg/DiagnosticArray',
    publisher='every node',
    description='Status, faults and timing statistics.',
    qos=DIAGNOSTICS_QOS,
)

# ------------------------------------------------------------------ typed graph API
# What a program learns from a node comes typed, on these topics; /diagnostics says the same
# for people and monitors and is never parsed (tests/test_no_diagnostics_parsing.py).

RIG_STATISTICS = Topic(
    name='rig/statistics',
    msg_type=RECORD_TYPE,
    publisher='rig_sim or rig_driver',
    description='The progress, safety counters and timing statistics of the rig loop, as '
                'numbers (/diagnostics shows them as text): sent with the status of the rig, '
                'every '
                'diagnostics_period_s, on a fault, a reset, a transition and at the end; '
                'stamped with the sample k it stands at; NaN where not known (yet).',
    channels=(
        _ch('sample_index', '1', 'k, the sample the rig stands at'),
        _ch('n_steps', '1', 'samples in the profile (NaN: endless, or not configured yet)'),
        _ch('profile_complete', '1', '1 once the profile has ended, else 0'),
        _ch('safe_state', '1', '1 while a fault is latched (valves at 0 V), else 0'),
        _ch('faults', '1', 'faults latched since the start'),
        _ch('commands', '1', 'valve commands taken by the safety layer'),
        _ch('rejected_nonfinite', '1', 'commands refused for a NaN or infinite voltage'),
        _ch('rejected_malformed', '1', 'commands refused by the record codec'),
        _ch('clamped', '1', 'commands clamped to +-voltage_max_v'),
        _ch('stale', '1', 'commands older than the watchdog window'),
        _ch('future', '1', 'commands stamped after the sample the rig stands at'),
        _ch('commands_while_inactive', '1', 'valve commands ignored outside *active*'),
        _ch('steps_per_s', '1/s', 'samples stepped per wall second since the first command '
            '(real time: since the warm-up)'),
        _ch('ticks', '1', 'samples applied (real time: since the warm-up)'),
        _ch('latency_n', '1', 'sample-to-command latencies received (real time)'),
        _ch('latency_p50_s', 's', 'median wall time from y[k] out to command k in'),
        _ch('latency_p99_s', 's', '99th percentile of the same'),
        _ch('latency_max_s', 's', 'largest of the same'),
        _ch('share_age_ge_1', '1', 'share of samples applied with a command >= 1 sample old'),
        _ch('share_age_ge_2', '1', 'share of samples applied with a command >= 2 samples old'),
        _ch('max_age_samples', '1', 'oldest command applied, samples'),
        _ch('overruns', '1', 'real-time ticks more than a period late'),
        _ch('step_publish_s', 's', 'lock-step: mean time per step publishing y[k+1] and /clock'),
        _ch('step_wait_command_s', 's', 'lock-step: mean time per step waiting for the command'),
        _ch('step_apply_s', 's', 'lock-step: mean time per step applying it (safety, '
            'rig/applied_voltage)'),
        _ch('step_backend_s', 's', 'lock-step: mean time per step in the backend and the limit '
            'check'),
        _ch('rt_priority', '1', 'SCHED_FIFO priority of the thread of the rig (0: normal '
            'scheduling)'),
        _ch('memory_locked', '1', '1 if mlockall is in force, else 0'),
    ),
    qos=STATE_QOS,
)

RIG_BACKEND = Topic(
    name='rig/backend',
    msg_type=RECORD_TYPE,
    publisher='rig_driver (a backend with counters of its own)',
    description='The counters of the backend (RigBackend.diagnostics(), numbers only; the UDP '
                'link of rig_driver: tx_packets, rx_accepted, rx_rejected_<reason>, '
                'skipped_samples, rtt_mean_s ...): name[j] a counter, position[j] its value, '
                'as the backend names them; sent with rig/statistics; never by a backend '
                'without counters (rig_sim).',
    qos=STATE_QOS,
)

RIG_ERROR = Topic(
    name='rig/error',
    msg_type='std_msgs/msg/String',
    publisher='rig_sim or rig_driver',
    description='Why the rig is in error, as its ERROR status says it (`fault: <reason>` '
                'while a fault is latched, `configure failed: <why>` after a refused '
                'configure); empty while there is none. Sent when it changes and on every '
                'refused configure.',
    qos=STATE_QOS,
)

RECORDER_MATCHED = Topic(
    name='recorder/matched',
    msg_type=RECORD_TYPE,
    publisher='recorder',
    description='Publishers matched by each recording subscription: name[j] is a recorded '
                'topic (resolved), position[j] its matched publishers; sent at start and '
                'whenever a count changes (the graph runner releases the rig once every topic '
                'it records has one).',
    qos=STATE_QOS,
)

RECORDER_RECEIVED = Topic(
    name='recorder/received',
    msg_type=RECORD_TYPE,
    publisher='recorder',
    description='Messages each recording subscription has received: name[j] is a recorded '
                'topic (resolved), position[j] its count; sent with each recorder status '
                '(every diagnostics period) and when the bag closes.',
    qos=STATE_QOS,
)

CONTROLLER_READY = Topic(
    name='controller/ready',
    msg_type='std_msgs/msg/Bool',
    publisher='controller',
    description='True once the controller has discovered the measurement of the rig and the '
                'estimates of every observer it uses; sent at start and when it changes.',
    qos=STATE_QOS,
)

#: The typed facts of the graph (not recorded: the bag holds the run, /diagnostics the status).
FACT_TOPICS: Tuple[Topic, ...] = (RIG_STATISTICS, RIG_BACKEND, RIG_ERROR, RECORDER_MATCHED,
                                  RECORDER_RECEIVED, CONTROLLER_READY)

#: The sample streams, in the order the recorder and the analysis list them.
RECORD_TOPICS: Tuple[Topic, ...] = (RIG_MEASUREMENT, RIG_APPLIED, TDO_ESTIMATE, CDO_ESTIMATE,
                                    VALVE_COMMAND)

#: Everything a graph run records.
ALL_TOPICS: Tuple[Topic, ...] = RECORD_TOPICS + (CLOCK, DIAGNOSTICS)

#: Bag ``custom_data`` key of the whole scenario (JSON) a graph run records; what
#: ``hoist-analyze`` reads back.
SCENARIO_METADATA_KEY = 'hoist.scenario'
#: Bag ``custom_data`` key of the scenario's name.
SCENARIO_NAME_METADATA_KEY = 'scenario'


@dataclass(frozen=True)
class Service:
    """A service of the contract.

    Parameters
    ----------
    name : str
        Service name, relative (resolved in the node's namespace).
    srv_type : str
        ROS 2 type name, ``pkg/srv/Type``.
    server : str
        The node that serves it.
    description : str
        What a call does and answers.
    """

    name: str
    srv_type: str
    server: str
    description: str


#: Services of the rig (std_srvs/srv/Trigger), relative names.
RESET_FAULT_SERVICE = 'rig/reset_fault'
ESTOP_SERVICE = 'rig/estop'
#: Releases a rig started with ``start.hold`` (the graph runner calls it once the recorder has
#: matched a publisher on every topic it must record).
START_SERVICE = 'rig/start'

#: Every service of the graph.
SERVICES: Tuple[Service, ...] = (
    Service(RESET_FAULT_SERVICE, 'std_srvs/srv/Trigger', 'rig_sim or rig_driver',
            'clear a latched fault (refused while a limit is still crossed)'),
    Service(ESTOP_SERVICE, 'std_srvs/srv/Trigger', 'rig_sim or rig_driver',
            'e-stop: valves to 0 V and latch a fault at once'),
    Service(START_SERVICE, 'std_srvs/srv/Trigger', 'rig_sim or rig_driver',
            'release a rig started with `start.hold` (the graph runner, once '
            '`recorder/matched` shows a publisher on every topic it records)'),
)


# ------------------------------------------------------------------ /diagnostics
#: Default period of every node's ``/diagnostics`` status, s of wall time (diagnostic_updater's
#: ``diagnostic_updater.period`` default); a status is also sent at once when it changes level.
DIAGNOSTIC_PERIOD_S = 1.0


class Level(IntEnum):
    """Status levels, the byte values of ``diagnostic_msgs/msg/DiagnosticStatus``."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


def level_of(value: object) -> Level:
    """Return the :class:`Level` of a ``DiagnosticStatus.level`` (rclpy gives a 1-byte bytes).

    Raises
    ------
    ValueError
        If it is not one of the four levels.
    """
    n = int.from_bytes(value, 'little') if isinstance(value, (bytes, bytearray)) \
        else int(value)  # type: ignore[call-overload]
    return Level(n)


@dataclass(frozen=True)
class Status:
    """One status a node publishes on ``/diagnostics``, in the diagnostic_updater conventions.

    Its name is ``'<node>: <task>'`` with the node's *name* (not its namespace), as
    diagnostic_updater names a task's status; ``hardware_id`` is always set (the device, or the
    node's name for a software node).

    Parameters
    ----------
    node : str
        The node's name as the contract starts it.
    task : str
        What the status reports on.
    description : str
        What its level and values say.
    """

    node: str
    task: str
    description: str

    @property
    def name(self) -> str:
        """The ``DiagnosticStatus.name``: ``'<node>: <task>'``."""
        return status_name(self.node, self.task)


def status_name(node: str, task: str) -> str:
    """Return the status name of ``task`` of the node named ``node`` (``'rig: safety'``)."""
    return f'{node}: {task}'


RIG_STATUS = Status(
    'rig', 'safety', 'the rig loop: lifecycle state, safety layer (ERROR while a fault is '
    'latched or after a failed configure), timing statistics, the link counters of the '
    'backend; '
    'hardware_id names the backend (the simulation, or the UDP target)')
TDO_STATUS = Status('tdo', 'observer', 'sample intake (WARN: malformed, missed or out-of-order '
                    'samples) and callback cost')
CDO_STATUS = Status('cdo', 'observer', 'as the tdo')
CONTROLLER_STATUS = Status('controller', 'control', 'controller, estimates in use (WARN: an '
                           'observer silent, plain BC used), sample intake')
RECORDER_STATUS = Status('recorder', 'bag', 'the bag written, messages and matched publishers '
                         'per topic')
LIVE_VIEW_STATUS = Status('live_view', 'server', 'the Foxglove WebSocket server: url, clients, '
                          'messages forwarded per topic')
#: Every status of the graph, in the order the nodes start.
STATUSES: Tuple[Status, ...] = (RECORDER_STATUS, TDO_STATUS, CDO_STATUS, CONTROLLER_STATUS,
                                RIG_STATUS, LIVE_VIEW_STATUS)


def topics_by_name(namespace: str = DEFAULT_NAMESPACE) -> Dict[str, Topic]:
    """Return every contract topic keyed by its fully resolved name in ``namespace``.

    Parameters
    ----------
    namespace : str
        The graph namespace, for example ``'/hoist'`` or ``'/rig2'``.
    """
    return {resolve(t.name, namespace): t for t in ALL_TOPICS}


def resolve(name: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """Return the topic or service ``name`` of the contract resolved in ``namespace``."""
    if name.startswith('/'):
        return name
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return f'{ns}/{name}'


def stamp_to_ns(k: int, dt_s: float = SAMPLE_PERIOD_S) -> int:
    """Return the header stamp of sample ``k`` in integer nanoseconds (exact for 1 ms)."""
    return int(round(k * dt_s * 1e9))


def ns_to_sample(stamp_ns: int, dt_s: float = SAMPLE_PERIOD_S) -> int:
    """Return the sample index of a header stamp given in integer nanoseconds."""
    return int(round(stamp_ns / (dt_s * 1e9)))
