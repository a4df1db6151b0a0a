"""Recording, replay and the live view of the hoist graph (MCAP bags, Foxglove).

The public API below imports without rclpy (the node modules are not part of it).
"""

from hoist_msgs_py.exports import lazy_exports

#: Public name -> module that defines it (imported on first use: see
#: :mod:`hoist_msgs_py.exports`).
_EXPORTS = {
    'TopicSeries': 'hoist_bags.run_record',
    'RunRecord': 'hoist_bags.run_record',
    'record_from_arrays': 'hoist_bags.run_record',
    'BagError': 'hoist_bags.bag_reader',
    'BagTruncatedWarning': 'hoist_bags.bag_reader',
    'BagSource': 'hoist_bags.bag_reader',
    'read_run': 'hoist_bags.bag_reader',
    'BagStream': 'hoist_bags.bag_stream',
    'BagWriteError': 'hoist_bags.bag_writer',
    'BagWriter': 'hoist_bags.bag_writer',
    'WriterParams': 'hoist_bags.bag_writer',
    'write_run': 'hoist_bags.bag_writer',
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
