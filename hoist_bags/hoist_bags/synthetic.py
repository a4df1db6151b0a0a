"""A synthetic run (no ROS, no rig model) for the bag tests, benchmarks and the fixture bag."""

from pathlib import Path

import numpy as np

from hoist_bags.run_record import RunRecord, record_from_arrays
from hoist_msgs_py import contract as c

__all__ = ['synthetic_run', 'write_incident_bag', 'write_ros2_bag_record_like']


def synthetic_run(n: int, controller: str = 'synthetic', seed: int = 0) -> RunRecord:
    """Return a RunRecord of n samples whose channels look like a hoisting run."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    t = k * c.SAMPLE_PERIOD_S
    third = max(n // 3, 1)
    phase = np.where(k < third, c.HoistPhase.HOIST,
                     np.where(k < 2 * third, c.HoistPhase.STOP, c.HoistPhase.LOWER))
    diff = 80.0 * np.sin(2 * np.pi * t / max(t[-1], 1e-3)) + rng.normal(0, 5.0, n)
    meas = np.zeros((n, len(c.RIG_MEASUREMENT.channels)))
    col = c.RIG_MEASUREMENT.index
    meas[:, col('tension_1')] = 1000.0 + diff / 2
    meas[:, col('tension_2')] = 1000.0 - diff / 2
    meas[:, col('cylinder_position_1')] = 2e-3 * np.sin(t)
    meas[:, col('cylinder_position_2')] = -2e-3 * np.sin(t)
    meas[:, col('hoist_phase')] = phase
    meas[:, col('sample_index')] = k
    applied = np.zeros((n, len(c.RIG_APPLIED.channels)))
    applied[:, 0] = np.clip(diff / 50, -10, 10)
    applied[:, 1] = -applied[:, 0]
    arrays = {c.RIG_MEASUREMENT.name: meas, c.RIG_APPLIED.name: applied,
              c.TDO_ESTIMATE.name: np.column_stack((diff, -diff)),
              c.CDO_ESTIMATE.name: np.column_stack((np.cos(t), -np.cos(t))) * 0.01,
              c.VALVE_COMMAND.name: applied[:, :2].copy()}
    stamps = np.array([c.stamp_to_ns(i) for i in k], dtype=np.int64)
    return record_from_arrays(controller, arrays, stamps)


def write_incident_bag(path: Path) -> Path:
    """Write a bag of an incident at ``path`` and return the path.

    Four samples of measurements and commands; at sample 1 three commands that break the
    contract: reversed names, a stamp 2^31-1 s, garbage CDR.
    """
    from hoist_bags.bag_writer import BagWriter
    from hoist_msgs_py.cdr import encode_joint_state

    names = list(c.VALVE_COMMAND.channel_names)
    y_names = c.RIG_MEASUREMENT.channel_names
    with BagWriter(path, topics=(c.RIG_MEASUREMENT, c.VALVE_COMMAND)) as w:
        for k in range(4):
            w.write(c.RIG_MEASUREMENT, encode_joint_state(k * 1_000_000, y_names,
                                                          np.zeros(len(y_names))))
            w.write(c.VALVE_COMMAND, encode_joint_state(k * 1_000_000, names, [1.0, 2.0]))
            if k == 1:
                w.write(c.VALVE_COMMAND, encode_joint_state(k * 1_000_000, names[::-1],
                                                            [3.0, 4.0]))
                w.write(c.VALVE_COMMAND, encode_joint_state((2 ** 31 - 1) * 10 ** 9, names,
                                                            [5.0, 6.0]))
                w.write(c.VALVE_COMMAND, b'\x00\x01\x00\x00' + bytes(12))
    return Path(path)


def write_ros2_bag_record_like(path: Path, run: RunRecord, storage: str = 'SQLITE3',
                               namespace: str = '/rig7') -> Path:
    """Write ``run`` as ``ros2 bag record`` would, at ``path``; return the path.

    Receive-time log times, the topics under ``namespace``, one foreign topic beside;
    ``storage`` is 'SQLITE3' or 'MCAP'.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from hoist_msgs_py.cdr import encode_joint_state

    ts = get_typestore(Stores.ROS2_JAZZY)
    n = len(run.series[c.RIG_MEASUREMENT.name].stamps_ns)
    with Writer(path, version=8, storage_plugin=getattr(StoragePlugin, storage)) as writer:
        conns = {t: writer.add_connection(f'{namespace}/{t.name}', t.msg_type, typestore=ts)
                 for t in c.RECORD_TOPICS}
        other = writer.add_connection('/rosout_like', 'std_msgs/msg/String', typestore=ts)
        for k in range(n):
            recv = 1_700_000_000_000_000_000 + k * 1_000_000 + 3000
            for topic, conn in conns.items():
                writer.write(conn, recv, encode_joint_state(
                    c.stamp_to_ns(k), topic.channel_names,
                    run.series[topic.name].values[k].tolist()))
            writer.write(other, recv, bytes(ts.serialize_cdr(
                ts.types['std_msgs/msg/String'](data='x'), 'std_msgs/msg/String')))
    return Path(path)
