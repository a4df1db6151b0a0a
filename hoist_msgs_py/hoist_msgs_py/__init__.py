"""Topic contract, rig description and node runtime of the hoist graph.

The contract fixes topic names, types, channel order, units and QoS for every node; the rig
description (:mod:`hoist_msgs_py.scenario`) is the one source of the rig's parameters for the
plant, the observers and the controllers. The public
API below imports without rclpy (the node modules are not part of it).
"""

from hoist_msgs_py.exports import lazy_exports

#: Public name -> module that defines it (imported on first use: see
#: :mod:`hoist_msgs_py.exports`).
_EXPORTS = {
    'DEFAULT_NAMESPACE': 'hoist_msgs_py.contract',
    'SAMPLE_PERIOD_S': 'hoist_msgs_py.contract',
    'RECORD_TYPE': 'hoist_msgs_py.contract',
    'HoistPhase': 'hoist_msgs_py.contract',
    'Channel': 'hoist_msgs_py.contract',
    'QosSpec': 'hoist_msgs_py.contract',
    'Topic': 'hoist_msgs_py.contract',
    'RIG_MEASUREMENT': 'hoist_msgs_py.contract',
    'RIG_APPLIED': 'hoist_msgs_py.contract',
    'TDO_ESTIMATE': 'hoist_msgs_py.contract',
    'CDO_ESTIMATE': 'hoist_msgs_py.contract',
    'VALVE_COMMAND': 'hoist_msgs_py.contract',
    'CLOCK': 'hoist_msgs_py.contract',
    'DIAGNOSTICS': 'hoist_msgs_py.contract',
    'RECORD_TOPICS': 'hoist_msgs_py.contract',
    'ALL_TOPICS': 'hoist_msgs_py.contract',
    'SCENARIO_METADATA_KEY': 'hoist_msgs_py.contract',
    'topics_by_name': 'hoist_msgs_py.contract',
    'stamp_to_ns': 'hoist_msgs_py.contract',
    'ns_to_sample': 'hoist_msgs_py.contract',
    'MEASUREMENT_INDEX': 'hoist_msgs_py.channels',
    'N_Y': 'hoist_msgs_py.channels',
    'CdrError': 'hoist_msgs_py.cdr',
    'encode_joint_state': 'hoist_msgs_py.cdr',
    'decode_joint_state': 'hoist_msgs_py.cdr',
    'decode_joint_states': 'hoist_msgs_py.cdr',
    'encode_clock': 'hoist_msgs_py.cdr',
    'RecordError': 'hoist_msgs_py.records',
    'to_msg': 'hoist_msgs_py.records',
    'from_msg': 'hoist_msgs_py.records',
    'RecordCodec': 'hoist_msgs_py.records',
    'Scenario': 'hoist_msgs_py.scenario',
    'ScenarioError': 'hoist_msgs_py.scenario',
    'load_scenario': 'hoist_msgs_py.scenario',
    'load_named_scenario': 'hoist_msgs_py.scenario',
    'packaged_scenario_path': 'hoist_msgs_py.scenario',
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
