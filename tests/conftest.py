"""Fixtures of the system tests: isolated ROS domains, node processes, a probe node.

Every test that starts nodes gets its own ``ROS_DOMAIN_ID``, leased from the machine-wide
allocator :mod:`hoist_msgs_py.domains` (a file lock per id, shared by every checkout) and held
for the test (``ros_env``) or the session (``new_domain_id``, :data:`SESSION_DOMAINS`), and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so parallel runs on one machine never hear each
other.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import numpy as np
import pytest

from hoist_msgs_py.contract import RIG_STATUS
from hoist_msgs_py.domains import DomainLeases, allocate_domain
from toolkit import Procs, isolated_env

#: Domain ids held for the whole session (module- and session-scoped fixtures).
SESSION_DOMAINS = DomainLeases()
_session_keys = iter(range(10**9))

#: A ~0.75 s profile of the paper's rig (750 samples): enough for every stage, quick in CI.
TINY_OVERRIDES = {
    'profile.idle_start_s': 0.05, 'profile.hoist_height_m': 0.1, 'profile.peak_speed_mps': 0.5,
    'profile.accel_time_s': 0.1, 'profile.stop_s': 0.05, 'profile.idle_end_s': 0.05,
}


def pytest_configure(config: Any) -> None:
    config.addinivalue_line('markers', 'slow: a slow system test (colcon build, ~1 min)')


def pytest_sessionfinish(session: Any, exitstatus: int) -> None:
    SESSION_DOMAINS.release_all()


def next_domain_id() -> int:
    """Return a fresh domain id, held until the session ends."""
    return SESSION_DOMAINS[('new_domain_id', next(_session_keys))]


@pytest.fixture
def domain_id() -> Any:
    """A domain id of this test alone, held until it ends."""
    with allocate_domain() as lease:
        yield lease.domain_id


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch, domain_id: int) -> Dict[str, str]:
    """Environment of an isolated ROS graph (also applied to this process)."""
    env = isolated_env(domain_id)
    for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
        monkeypatch.setenv(key, env[key])
    return env


@pytest.fixture(scope='session')
def tiny_overrides() -> Dict[str, float]:
    return dict(TINY_OVERRIDES)


@pytest.fixture(scope='session')
def new_domain_id() -> Callable[[], int]:
    """Return the function that hands out a fresh domain id (for module-scoped fixtures)."""
    return next_domain_id


@pytest.fixture
def tiny_scenario() -> Any:
    from hoist_msgs_py.scenario import load_scenario
    return load_scenario(overrides=TINY_OVERRIDES)


@pytest.fixture
def procs(ros_env: Dict[str, str], tmp_path: Path) -> Any:
    ps = Procs(ros_env, tmp_path)
    yield ps
    ps.stop_all()


class Probe:
    """An in-process node that stands in for the controller (and listens to the rig).

    ``policy(k, y) -> (2,) volts or None`` answers each measurement; None sends nothing.
    """

    def __init__(self, domain_id: int, namespace: str = '/hoist',
                 name: str = 'controller') -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from hoist_msgs_py import contract
        from hoist_msgs_py.ros_qos import qos_profile

        self.c = contract
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.context)
        q = qos_profile(contract.SAMPLE_QOS)
        self.pub = self.node.create_publisher(JointState, contract.VALVE_COMMAND.name, q)
        self.y: List[tuple] = []
        #: Why each measurement the probe could not read was refused.
        self.malformed: List[str] = []
        #: (receive time, k) of every measurement, ``time.monotonic()``.
        self.y_t: List[tuple] = []
        self.applied: List[tuple] = []
        self.diag: List[Any] = []
        #: The typed facts of the rig (rig/statistics records, rig/error texts), in order.
        self.statistics: List[Any] = []
        self.errors: List[str] = []
        self.clock: List[int] = []
        self.policy: Callable[[int, np.ndarray], Optional[Any]] = lambda k, y: [0.0, 0.0]
        self.node.create_subscription(JointState, contract.RIG_MEASUREMENT.name, self._on_y, q)
        self.node.create_subscription(JointState, contract.RIG_APPLIED.name, self._on_applied,
                                      q)
        self.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                                      self.diag.append, qos_profile(contract.DIAGNOSTICS.qos))
        self.node.create_subscription(JointState, contract.RIG_STATISTICS.name,
                                      self.statistics.append,
                                      qos_profile(contract.RIG_STATISTICS.qos))
        self.node.create_subscription(String, contract.RIG_ERROR.name,
                                      lambda m: self.errors.append(m.data),
                                      qos_profile(contract.RIG_ERROR.qos))
        # The contract's best-effort /clock, with history to spare: at depth 1 a probe that is
        # late on a loaded machine keeps only the newest (29 of 40 taken once in a make test
        # beside two busy loops).
        self.node.create_subscription(
            Clock, contract.CLOCK.name,
            lambda m: self.clock.append(m.clock.sec * 10**9 + m.clock.nanosec),
            qos_profile(contract.CLOCK.qos, 1000))
        self.ex = EventsExecutor(context=self.context)
        self.ex.add_node(self.node)

    def _on_y(self, msg: Any) -> None:
        from hoist_msgs_py.records import RecordError, from_msg, sample_of, to_msg
        try:
            _, y = from_msg(self.c.RIG_MEASUREMENT, msg)
        except RecordError as exc:          # a test's own bad input: kept, never answered
            self.malformed.append(str(exc))
            return
        k = sample_of(msg)
        self.y_t.append((time.monotonic(), k))
        self.y.append((k, y))
        u = self.policy(k, y)
        if u is not None:
            self.pub.publish(to_msg(self.c.VALVE_COMMAND, self.c.stamp_to_ns(k), u))

    def _on_applied(self, msg: Any) -> None:
        from hoist_msgs_py.records import RecordError, from_msg, sample_of
        try:
            self.applied.append((sample_of(msg), from_msg(self.c.RIG_APPLIED, msg)[1]))
        except RecordError as exc:
            self.malformed.append(str(exc))

    def spin_until(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if cond():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return cond()

    def call(self, service: str, timeout_s: float = 10.0) -> Any:
        from std_srvs.srv import Trigger
        cli = self.node.create_client(Trigger, service)
        assert self.spin_until(cli.service_is_ready, timeout_s), f'{service} not available'
        fut = cli.call_async(Trigger.Request())
        assert self.spin_until(fut.done, timeout_s), f'{service} did not answer'
        return fut.result()

    def rig_statistics(self) -> Dict[str, float]:
        """Return the newest rig/statistics record by channel name ({} before the first)."""
        from hoist_msgs_py.records import by_name
        return by_name(self.c.RIG_STATISTICS, self.statistics[-1]) if self.statistics else {}

    def rig_values(self) -> Dict[str, str]:
        """Return what the rig's newest status shows (its text), and its message."""
        return self.status_values(RIG_STATUS.name)

    def status_values(self, name: str) -> Dict[str, str]:
        """Return what the newest status called ``name`` shows (its text), and its message."""
        for arr in reversed(self.diag):
            for st in arr.status:
                if st.name == name:
                    return {kv.key: kv.value for kv in st.values} | {'message': st.message}
        return {}

    def publisher(self, topic: Any) -> Any:
        """Return a publisher of the contract sample topic ``topic`` (contract QoS)."""
        from sensor_msgs.msg import JointState

        from hoist_msgs_py.ros_qos import qos_profile
        return self.node.create_publisher(JointState, topic.name, qos_profile(topic.qos))

    def listen(self, topic: Any) -> List[tuple]:
        """Subscribe to the sample topic ``topic``; return the list its ``(k, values)`` go to."""
        from sensor_msgs.msg import JointState

        from hoist_msgs_py.records import from_msg, sample_of
        from hoist_msgs_py.ros_qos import qos_profile
        got: List[tuple] = []
        self.node.create_subscription(
            JointState, topic.name, lambda m: got.append((sample_of(m), from_msg(topic, m)[1])),
            qos_profile(topic.qos))
        return got

    def close(self) -> None:
        import rclpy
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def probe(ros_env: Dict[str, str]) -> Any:
    p = Probe(int(ros_env['ROS_DOMAIN_ID']))
    yield p
    p.close()


@pytest.fixture
def make_probe(ros_env: Dict[str, str]) -> Any:
    """Return ``make(name) -> Probe`` on the test's domain; the probes close at teardown."""
    made: List[Probe] = []

    def make(name: str = 'controller') -> Probe:
        made.append(Probe(int(ros_env['ROS_DOMAIN_ID']), name=name))
        return made[-1]
    yield make
    for p in made:
        p.close()
