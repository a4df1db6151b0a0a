"""A recorded run as arrays: what the offline runner produces and what a bag is read into.

Metrics, tables and figures take a :class:`RunRecord`, so an offline run, a graph run and a bag
recorded on a real rig are analysed by the same code.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Optional

import numpy as np

from hoist_msgs_py.contract import RECORD_TOPICS, SAMPLE_PERIOD_S, Topic


@dataclass
class TopicSeries:
    """The samples of one channel-record topic.

    Parameters
    ----------
    stamps_ns : numpy.ndarray
        Header stamps, int64 nanoseconds, shape ``(n,)``.
    values : numpy.ndarray
        Channel values, float64, shape ``(n, len(topic.channels))``, contract order.
    """

    stamps_ns: np.ndarray
    values: np.ndarray

    @property
    def t_s(self) -> np.ndarray:
        """Return the stamps in seconds."""
        return self.stamps_ns.astype(np.float64) * 1e-9

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])


@dataclass
class RunRecord:
    """One run of one controller.

    Parameters
    ----------
    controller : str
        Controller name (``none``, ``pi``, ``bc``, ``tdo_bc``, ``cdo_bc``, ``mdobc``) or, for a
        bag of unknown origin, a label.
    series : dict
        ``{topic.name: TopicSeries}`` for the channel-record topics present.
    dt_s : float
        Sample period.
    meta : dict
        Free-form facts about the run (scenario, seed, mode, truth signals of a simulation ...).
    """

    controller: str
    series: Dict[str, TopicSeries]
    dt_s: float = SAMPLE_PERIOD_S
    meta: Dict[str, Any] = field(default_factory=dict)

    def has(self, topic: Topic) -> bool:
        """Return whether the record holds samples of ``topic``."""
        return topic.name in self.series and len(self.series[topic.name]) > 0

    def channel(self, topic: Topic, name: str) -> np.ndarray:
        """Return one channel of ``topic`` as a float64 array.

        Raises
        ------
        KeyError
            If the topic is not in the record or has no such channel.
        """
        if topic.name not in self.series:
            raise KeyError(f'run {self.controller!r} has no samples of {topic.name}')
        return self.series[topic.name].values[:, topic.index(name)]

    def t_s(self, topic: Topic) -> np.ndarray:
        """Return the sample times of ``topic`` in seconds."""
        return self.series[topic.name].t_s


def empty_series(topic: Topic, n: int) -> TopicSeries:
    """Return a preallocated series of ``n`` samples for ``topic`` (values NaN)."""
    return TopicSeries(np.zeros(n, dtype=np.int64),
                       np.full((n, len(topic.channels)), np.nan, dtype=np.float64))


def record_from_arrays(controller: str, arrays: Dict[str, np.ndarray], stamps_ns: np.ndarray,
                       dt_s: float = SAMPLE_PERIOD_S,
                       meta: Optional[Dict[str, Any]] = None) -> RunRecord:
    """Build a record whose topics all share one stamp vector (the offline runner's case).

    Parameters
    ----------
    controller : str
        Controller name.
    arrays : dict
        ``{topic.name: values (n, channels)}`` for some of ``RECORD_TOPICS``.
    stamps_ns : numpy.ndarray
        The common stamps, shape ``(n,)``.
    dt_s : float
        Sample period.
    meta : dict, optional
        Facts about the run.
    """
    known = {t.name: t for t in RECORD_TOPICS}
    series = {}
    for name, values in arrays.items():
        topic = known[name]
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (stamps_ns.shape[0], len(topic.channels)):
            raise ValueError(f'{name}: values of shape {values.shape}, expected '
                             f'({stamps_ns.shape[0]}, {len(topic.channels)})')
        series[name] = TopicSeries(np.asarray(stamps_ns, dtype=np.int64), values)
    return RunRecord(controller, series, dt_s, dict(meta or {}))
