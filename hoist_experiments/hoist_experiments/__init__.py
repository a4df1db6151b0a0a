"""Experiments of the hoist graph: runs, sweeps, tuning, calibration, analysis and figures.

The lab's layer: the graph runner (:mod:`~hoist_experiments.graph`), the offline and batch
runs, ``hoist-sweep`` (dask), ``hoist-tune`` (optuna), ``hoist-calibrate``, ``hoist-analyze``
and the figures. The public API below loads its modules on first use, so that the bag analysis
(metrics, results, figures) needs neither numba nor rclpy.
"""

from hoist_msgs_py.exports import lazy_exports

#: Public name -> module that defines it (imported on first use: see
#: :mod:`hoist_msgs_py.exports`).
_EXPORTS = {
    'run_offline': 'hoist_experiments.offline',
    'RunMetrics': 'hoist_experiments.metrics',
    'compute_metrics': 'hoist_experiments.metrics',
    'write_results': 'hoist_experiments.results',
    'write_figures': 'hoist_experiments.figures',
    'SessionAnalysis': 'hoist_experiments.session',
    'GraphError': 'hoist_experiments.graph_processes',
    'GraphOptions': 'hoist_experiments.graph',
    'run_graph': 'hoist_experiments.graph',
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
