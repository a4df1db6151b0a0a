r"""Analysis of long sessions in bounded memory: Table 3 per session, per cycle and per phase.

A rig runs the hoisting profile cycle after cycle. :class:`SessionAnalysis` takes the samples
of a run batch by batch (from :class:`hoist_bags.bag_stream.BagStream`, or a whole
:class:`~hoist_bags.run_record.RunRecord` as one batch) and accumulates

- the Table 3 figures of the whole session (:class:`DifferenceStats`: peak and RMSE of
  :math:`F_{z1} - F_{z2}`, as :func:`hoist_experiments.metrics.compute_metrics`);
- the same per hoisting cycle and, within each, per phase (:class:`CycleSplitter`);
- min/max envelopes per time bin of every channel (:class:`MinMaxEnvelope`), for figures that
  stay readable and fast however long the run, and the phase spans for their shading.

Nothing it holds grows with the samples: the envelopes have a fixed number of bins, the cycle
table one row per cycle.

**Equality with the whole-record metrics.** The peak is a maximum: bit-identical to
``compute_metrics`` of the whole record. The RMSE sums the squares batch by batch (numpy's
pairwise sum within a batch, a compensated sum across batches) where ``compute_metrics`` takes
``np.mean`` of all squares at once; the two agree to well within 1e-12 relative (tested), not
bit for bit.

**Cycles.** Cycle 1 starts at the first sample; each later cycle starts at a sample whose
``hoist_phase`` is HOIST after one that was not, once the current cycle has had a HOIST sample
(so the idle before the first hoist belongs to cycle 1, and a one-profile run is one cycle
equal to the whole session). A cycle ends where the next one starts: hoist, stop, lower and the
idle after it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from hoist_msgs_py.channels import Y_F1, Y_F2, Y_PHASE
from hoist_msgs_py.contract import RECORD_TOPICS, RIG_MEASUREMENT, SAMPLE_PERIOD_S, HoistPhase
from hoist_bags.run_record import RunRecord, TopicSeries

__all__ = ['DifferenceStats', 'CycleStats', 'CycleSplitter', 'MinMaxEnvelope',
           'SessionAnalysis', 'analyze_record', 'PHASE_NAMES', 'ENVELOPE_BINS']

#: Phase code -> name, for the per-phase columns.
PHASE_NAMES = {int(p): p.name.lower() for p in HoistPhase}
#: Bins of an envelope: at most this many, at least half (about one per pixel column).
ENVELOPE_BINS = 1500


class DifferenceStats:
    r"""Peak and RMSE of the tension difference, accumulated batch by batch.

    .. math::

        \mathrm{peak} = \max_k |d_k|, \qquad
        \mathrm{RMSE} = \sqrt{\tfrac{1}{n} \textstyle\sum_k d_k^2}, \qquad
        d_k = F_{z1}[k] - F_{z2}[k]

    (the paper's (46) with :math:`R_{in} = 0`, as :mod:`hoist_experiments.metrics`).
    """

    __slots__ = ('n', 'peak', 't_peak_ns', '_sum', '_comp', 'first_bad')

    def __init__(self) -> None:
        self.n = 0
        self.peak = -math.inf
        self.t_peak_ns = -1
        self._sum = 0.0
        self._comp = 0.0
        #: Index (in the session) of the first non-finite difference, or -1.
        self.first_bad = -1

    def update(self, d: np.ndarray, stamps_ns: Optional[np.ndarray] = None) -> None:
        """Add the differences ``d`` (and their stamps, for the time of the peak)."""
        if not d.size:
            return
        finite = np.isfinite(d)
        if not finite.all() and self.first_bad < 0:
            self.first_bad = self.n + int(np.argmin(finite))
        a = np.abs(d)
        i = int(np.argmax(a))
        if a[i] > self.peak or self.n == 0:
            self.peak = float(a[i])
            if stamps_ns is not None:
                self.t_peak_ns = int(stamps_ns[i])
        s = float(np.sum(d * d))
        t = self._sum + s                      # Neumaier's compensated sum
        if abs(self._sum) >= abs(s):
            self._comp += (self._sum - t) + s
        else:
            self._comp += (s - t) + self._sum
        self._sum = t
        self.n += int(d.size)

    @property
    def peak_n(self) -> float:
        """Return the peak absolute difference, N (NaN without samples)."""
        return self.peak if self.n else float('nan')

    @property
    def rmse_n(self) -> float:
        """Return the RMSE of the difference, N (NaN without samples)."""
        return math.sqrt((self._sum + self._comp) / self.n) if self.n else float('nan')


@dataclass
class CycleStats:
    """One hoisting cycle: its span and the difference statistics, whole and per phase."""

    cycle: int
    start_ns: int
    end_ns: int = -1
    whole: DifferenceStats = field(default_factory=DifferenceStats)
    phases: Dict[int, DifferenceStats] = field(default_factory=dict)
    had_hoist: bool = False

    def row(self, dt_s: float = SAMPLE_PERIOD_S) -> Dict[str, float]:
        """Return the cycle as a flat row (times in s, figures in N)."""
        out = {'cycle': self.cycle, 't_start_s': self.start_ns * 1e-9,
               't_end_s': self.end_ns * 1e-9 + dt_s, 'samples': self.whole.n,
               'peak_n': self.whole.peak_n, 'rmse_n': self.whole.rmse_n,
               't_peak_s': self.whole.t_peak_ns * 1e-9}
        for code, name in PHASE_NAMES.items():
            st = self.phases.get(code)
            out[f'{name}_peak_n'] = st.peak_n if st else float('nan')
            out[f'{name}_rmse_n'] = st.rmse_n if st else float('nan')
        return out


class CycleSplitter:
    """Split a stream of (stamp, phase, difference) samples into hoisting cycles."""

    def __init__(self) -> None:
        self.cycles: List[CycleStats] = []
        self._prev_hoist = False

    def update(self, stamps_ns: np.ndarray, phase: np.ndarray, d: np.ndarray) -> None:
        """Add a batch of samples in stamp order."""
        n = stamps_ns.size
        if not n:
            return
        if not self.cycles:
            self.cycles.append(CycleStats(1, int(stamps_ns[0])))
        hoist = phase == int(HoistPhase.HOIST)
        before = np.concatenate(([self._prev_hoist], hoist[:-1]))
        entries = np.flatnonzero(hoist & ~before).tolist()
        bounds = [0] + entries + [n]
        for a, b in zip(bounds[:-1], bounds[1:]):
            if a == b:
                continue
            cur = self.cycles[-1]
            if a in entries and cur.had_hoist:
                cur = CycleStats(len(self.cycles) + 1, int(stamps_ns[a]))
                self.cycles.append(cur)
            self._add(cur, stamps_ns[a:b], phase[a:b], d[a:b], hoist[a:b])
        self._prev_hoist = bool(hoist[-1])

    @staticmethod
    def _add(cur: CycleStats, t: np.ndarray, p: np.ndarray, d: np.ndarray,
             hoist: np.ndarray) -> None:
        cur.whole.update(d, t)
        cur.end_ns = int(t[-1])
        cur.had_hoist |= bool(hoist.any())
        for code in np.unique(p).tolist():
            m = p == code
            cur.phases.setdefault(int(code), DifferenceStats()).update(d[m], t[m])


class MinMaxEnvelope:
    """Min and max of every channel per time bin, in bounded memory whatever the duration.

    The bins start ``width_ns`` wide from the first stamp; when a stamp falls beyond the last
    of the ``bins`` bins, neighbouring bins are merged in pairs and the width doubles, so the
    envelope always spans the data with between ``bins / 2`` and ``bins`` bins. NaN values
    are ignored.

    Parameters
    ----------
    n_channels : int
        Channels per sample.
    bins : int
        Number of bins held (even).
    width_ns : int
        Initial bin width.
    """

    def __init__(self, n_channels: int, bins: int = ENVELOPE_BINS,
                 width_ns: int = 1_000_000) -> None:
        self.bins = int(bins) + int(bins) % 2
        self.width_ns = int(width_ns)
        self.t0_ns: Optional[int] = None
        self.lo = np.full((self.bins, n_channels), np.nan)
        self.hi = np.full((self.bins, n_channels), np.nan)
        self.count = np.zeros(self.bins, dtype=np.int64)

    def _coarsen(self) -> None:
        half = self.bins // 2
        self.lo[:half] = np.fmin(self.lo[0::2], self.lo[1::2])
        self.hi[:half] = np.fmax(self.hi[0::2], self.hi[1::2])
        self.count[:half] = self.count[0::2] + self.count[1::2]
        self.lo[half:] = np.nan
        self.hi[half:] = np.nan
        self.count[half:] = 0
        self.width_ns *= 2

    def update(self, stamps_ns: np.ndarray, values: np.ndarray) -> None:
        """Add samples: ``(n,)`` stamps and ``(n, n_channels)`` values."""
        if not stamps_ns.size:
            return
        if self.t0_ns is None:
            self.t0_ns = int(stamps_ns.min())
        rel = np.maximum(stamps_ns - self.t0_ns, 0)
        while int(rel.max()) // self.width_ns >= self.bins:
            self._coarsen()
        idx = rel // self.width_ns
        if idx.size > 1 and np.any(np.diff(idx) < 0):
            order = np.argsort(idx, kind='stable')
            idx, values = idx[order], values[order]
        starts = np.concatenate(([0], np.flatnonzero(np.diff(idx)) + 1))
        u = idx[starts]
        self.lo[u] = np.fmin(self.lo[u], np.fmin.reduceat(values, starts, axis=0))
        self.hi[u] = np.fmax(self.hi[u], np.fmax.reduceat(values, starts, axis=0))
        self.count[u] += np.diff(np.concatenate((starts, [idx.size])))

    def series(self) -> TopicSeries:
        """Return the envelope as a series: per bin, its min then its max at the bin's centre."""
        used = np.flatnonzero(self.count)
        if self.t0_ns is None or not used.size:
            return TopicSeries(np.zeros(0, np.int64), np.zeros((0, self.lo.shape[1])))
        t = self.t0_ns + (used * self.width_ns + self.width_ns // 2)
        stamps = np.repeat(t, 2).astype(np.int64)
        values = np.empty((2 * used.size, self.lo.shape[1]))
        values[0::2] = self.lo[used]
        values[1::2] = self.hi[used]
        return TopicSeries(stamps, values)

    @property
    def held_values(self) -> int:
        """Return the number of floats held (fixed: ``2 * bins * n_channels``)."""
        return int(self.lo.size + self.hi.size)


class SessionAnalysis:
    """Accumulate the metrics, cycles, envelopes and phase spans of one run, batch by batch.

    Parameters
    ----------
    name : str
        The run's name.
    dt_s : float
        Sample period.
    envelopes : bool
        Also keep the min/max envelopes and phase spans (for figures).
    """

    #: Phase spans held at most (a flickering phase channel must not fill the memory).
    MAX_SPANS = 20_000

    def __init__(self, name: str, dt_s: float = SAMPLE_PERIOD_S,
                 envelopes: bool = True) -> None:
        self.name = name
        self.dt_s = dt_s
        self.stats = DifferenceStats()
        self.splitter = CycleSplitter()
        self.envelopes: Optional[Dict[str, MinMaxEnvelope]] = {} if envelopes else None
        self.difference: Optional[MinMaxEnvelope] = MinMaxEnvelope(1) if envelopes else None
        self.spans: List[List[float]] = []
        self._last_phase: Optional[int] = None

    def update(self, batch: Dict[str, TopicSeries]) -> None:
        """Add one batch ``{topic name: TopicSeries}`` (samples in stamp order per topic)."""
        y = batch.get(RIG_MEASUREMENT.name)
        if y is not None and len(y):
            d = y.values[:, Y_F1] - y.values[:, Y_F2]
            self.stats.update(d, y.stamps_ns)
            phase = np.rint(np.nan_to_num(y.values[:, Y_PHASE], nan=-1.0)).astype(np.int64)
            self.splitter.update(y.stamps_ns, phase, d)
            if self.difference is not None:
                self.difference.update(y.stamps_ns, d[:, None])
                self._spans(y.t_s, phase)
        if self.envelopes is not None:
            for topic in RECORD_TOPICS:
                s = batch.get(topic.name)
                if s is not None and len(s):
                    env = self.envelopes.get(topic.name)
                    if env is None:
                        env = self.envelopes[topic.name] = MinMaxEnvelope(len(topic.channels))
                    env.update(s.stamps_ns, s.values)

    def _spans(self, t: np.ndarray, phase: np.ndarray) -> None:
        edges = np.flatnonzero(np.diff(phase)) + 1
        starts = np.concatenate(([0], edges)).tolist()
        for i in starts:
            p = int(phase[i])
            if p == self._last_phase and self.spans:
                continue
            if len(self.spans) >= self.MAX_SPANS:
                break
            if self.spans:
                self.spans[-1][1] = float(t[i])
            self.spans.append([float(t[i]), float(t[i]), p])
            self._last_phase = p
        if self.spans:
            self.spans[-1][1] = float(t[-1]) + self.dt_s
        self._last_phase = int(phase[-1])

    # -- results ------------------------------------------------------------------------------
    def metrics(self, wall_s: Optional[float] = None):
        """Return the whole session's :class:`~hoist_experiments.metrics.RunMetrics`.

        Raises
        ------
        ValueError
            As :func:`~hoist_experiments.metrics.compute_metrics`: no samples, or a non-finite
            tension difference.
        """
        from hoist_experiments.metrics import RunMetrics
        if not self.stats.n:
            raise ValueError(f'run {self.name!r} holds no {RIG_MEASUREMENT.name} samples')
        if self.stats.first_bad >= 0:
            raise ValueError(f'run {self.name!r}: tension difference not finite at sample '
                             f'{self.stats.first_bad}')
        n = self.stats.n
        return RunMetrics(peak_n=self.stats.peak_n, rmse_n=self.stats.rmse_n,
                          sim_s=float(n * self.dt_s),
                          wall_s=float('nan') if wall_s is None else float(wall_s), steps=n)

    def cycle_rows(self) -> List[Dict[str, float]]:
        """Return one row per cycle (see :meth:`CycleStats.row`)."""
        return [c.row(self.dt_s) for c in self.splitter.cycles]

    def worst_cycle(self) -> Optional[CycleStats]:
        """Return the cycle with the largest peak (None without samples)."""
        cycles = [c for c in self.splitter.cycles if c.whole.n]
        return max(cycles, key=lambda c: c.whole.peak) if cycles else None

    def phase_spans(self) -> List[Tuple[float, float, int]]:
        """Return ``[(t_start_s, t_end_s, phase), ...]`` as :func:`figures.phase_spans`."""
        return [(a, b, int(p)) for a, b, p in self.spans]

    def envelope_record(self, meta: Optional[dict] = None) -> RunRecord:
        """Return the envelopes as a :class:`RunRecord` the figures draw as they are.

        ``meta['difference_envelope']`` holds ``(t_s, d)`` of the difference envelope and
        ``meta['table3']`` the session's ``(peak, RMSE)``, since neither can be derived from
        the envelopes of the two tensions.
        """
        series = {k: e.series() for k, e in (self.envelopes or {}).items()}
        out = dict(meta or {})
        if self.difference is not None:
            d = self.difference.series()
            out['difference_envelope'] = (d.t_s, d.values[:, 0])
        out['table3'] = (self.stats.peak_n, self.stats.rmse_n)
        return RunRecord(self.name, series, self.dt_s, out)


def analyze_record(record: RunRecord, envelopes: bool = False) -> SessionAnalysis:
    """Return the :class:`SessionAnalysis` of a whole record taken as one batch."""
    session = SessionAnalysis(record.controller, record.dt_s, envelopes)
    session.update(dict(record.series))
    return session
