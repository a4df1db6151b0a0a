"""The private parts of rclpy this project uses, each read in this one place.

rclpy (7.1.6, the pinned wheel) has no public accessor for either:

- the parameter overrides a node was started with (params files, ``-p``): ``Node.
  _parameter_overrides``. The node runtime reads them to tell a value given at start from a
  default and to warn about given parameters a node never declares;
- a node's time source (its ``/clock`` subscription): ``Node._time_source``. The container
  gives the nodes on sim time one ``/clock`` subscription
  (:func:`hoist_msgs_py.container.share_sim_time`).

Each accessor raises :class:`RclpyInternalsError` if rclpy changes, never guesses; the tests
in ``hoist_msgs_py/test/test_rclpy_internals.py`` fail on such a release.
"""

from typing import Any, Mapping

__all__ = ['RclpyInternalsError', 'parameter_overrides', 'time_source']


class RclpyInternalsError(RuntimeError):
    """An rclpy release without a private attribute the project relies on."""


def _attribute(node: Any, name: str, what: str) -> Any:
    try:
        return getattr(node, name)
    except AttributeError:
        raise RclpyInternalsError(
            f'this rclpy has no Node.{name} ({what}); the project is tested with the '
            f'ros-jazzy-rclpy wheel of requirements-rig.txt') from None


def parameter_overrides(node: Any) -> Mapping[str, Any]:
    """Return ``{name: rclpy.parameter.Parameter}`` given to ``node`` at start."""
    return _attribute(node, '_parameter_overrides', 'the parameter overrides') or {}


def time_source(node: Any) -> Any:
    """Return the node's ``rclpy.time_source.TimeSource``."""
    return _attribute(node, '_time_source', 'the time source')
