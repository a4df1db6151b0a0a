"""Figures of recorded or simulated runs, like the paper's Figures 5-10 (PNG, matplotlib Agg).

:func:`write_figures` draws, from :class:`~hoist_bags.run_record.RunRecord` objects only:

- ``run_<name>.png`` per run: (a) both rope tensions F_z1 (black) and F_z2 (red) as in the
  paper, (b) their difference, (c) the TDO estimates of Delta_1, Delta_2, (d) the CDO estimates
  of d_h1, d_h2, (e) the valve voltages (applied solid, commanded dashed), (f) the cylinder
  displacements;
- ``comparison_difference.png``: the tension difference of every run, one panel each on shared
  axes, so the controllers compare at a glance.

The hoist, stop and lower phases are shaded from the ``hoist_phase`` channel (or from
``phases``). Long lines are reduced to a min/max envelope per pixel column before drawing, which
keeps every peak visible and the drawing fast.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from hoist_control.registry import DISPLAY_NAMES, display_name  # noqa: F401 (re-export)
from hoist_msgs_py.contract import (CDO_ESTIMATE, RIG_APPLIED, RIG_MEASUREMENT, TDO_ESTIMATE,
                                    VALVE_COMMAND, HoistPhase, Topic)
from hoist_bags.run_record import RunRecord

#: Shading of the phases of the hoisting profile.
PHASE_COLOURS = {HoistPhase.HOIST: ('#cfe3f7', 'hoist'), HoistPhase.STOP: ('#e6e6e6', 'stop'),
                 HoistPhase.LOWER: ('#d9f0d3', 'lower')}
#: Points per line after envelope reduction (about two per pixel column).
MAX_POINTS = 3000

Phases = Sequence[Tuple[float, float, int]]


def phase_spans(record: RunRecord) -> List[Tuple[float, float, int]]:
    """Return ``[(t_start_s, t_end_s, HoistPhase), ...]`` from the ``hoist_phase`` channel."""
    if not record.has(RIG_MEASUREMENT):
        return []
    t = record.t_s(RIG_MEASUREMENT)
    phase = np.rint(record.channel(RIG_MEASUREMENT, 'hoist_phase')).astype(np.int64)
    if t.size == 0:
        return []
    edges = np.flatnonzero(np.diff(phase)) + 1
    starts = np.concatenate(([0], edges))
    ends = np.concatenate((edges, [t.size]))
    dt = record.dt_s
    return [(float(t[s]), float(t[e - 1] + dt), int(phase[s])) for s, e in zip(starts, ends)]


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS
             ) -> Tuple[np.ndarray, np.ndarray]:
    """Reduce a line to the min and max of each of ``max_points / 2`` bins (keeps the peaks)."""
    n = t.size
    if n <= max_points:
        return t, y
    bins = max_points // 2
    size = n // bins
    m = bins * size
    tb = t[:m].reshape(bins, size)
    yb = y[:m].reshape(bins, size)
    i_min = np.argmin(yb, axis=1)
    i_max = np.argmax(yb, axis=1)
    first = np.minimum(i_min, i_max)
    second = np.maximum(i_min, i_max)
    rows = np.arange(bins)
    t_out = np.column_stack((tb[rows, first], tb[rows, second])).ravel()
    y_out = np.column_stack((yb[rows, first], yb[rows, second])).ravel()
    if m < n:
        t_out = np.concatenate((t_out, t[m:][[0, -1]]))
        y_out = np.concatenate((y_out, y[m:][[np.argmin(y[m:]), np.argmax(y[m:])]]))
    return t_out, y_out


def _shade(ax, spans: Phases) -> None:
    for t0, t1, phase in spans:
        colour = PHASE_COLOURS.get(phase)
        if colour:
            ax.axvspan(t0, t1, color=colour[0], lw=0, zorder=0)


def _plot(ax, record: RunRecord, topic: Topic, channel: str, scale: float = 1.0,
          **style) -> bool:
    if not record.has(topic):
        return False
    t, y = envelope(record.t_s(topic), record.channel(topic, channel) * scale)
    style.setdefault('lw', 0.8)
    ax.plot(t, y, **style)
    return True


def _missing(ax, topic: Topic) -> None:
    ax.text(0.5, 0.5, f'{topic.name} not recorded', transform=ax.transAxes, ha='center',
            va='center', color='0.4')


def _estimates(ax, record: RunRecord, topic: Topic, labels: Tuple[str, str], **axes) -> None:
    """Plot an observer's two estimates (black, red), or say that its topic is not recorded."""
    first, second = topic.channel_names
    if _plot(ax, record, topic, first, color='k', label=labels[0]):
        _plot(ax, record, topic, second, color='r', label=labels[1])
        ax.legend(loc='lower right', fontsize=8)
    else:
        _missing(ax, topic)
    ax.set(**axes)


def _phase_legend(fig, spans: Phases) -> None:
    from matplotlib.patches import Patch
    present = sorted({p for _, _, p in spans if p in PHASE_COLOURS})
    if present:
        handles = [Patch(color=PHASE_COLOURS[p][0], label=PHASE_COLOURS[p][1])
                   for p in present]
        fig.legend(handles=handles, loc='lower center', ncol=len(handles), fontsize=9,
                   frameon=False, title='phase of the hoisting profile (idle unshaded)',
                   title_fontsize=9)


def _peak_rmse(record: RunRecord) -> Tuple[float, float]:
    if 'table3' in record.meta:          # an envelope record of a streamed session
        return record.meta['table3']
    from hoist_experiments.metrics import compute_metrics
    try:
        m = compute_metrics(record)
    except ValueError:
        return float('nan'), float('nan')
    return m.peak_n, m.rmse_n


def _difference(record: RunRecord) -> Tuple[np.ndarray, np.ndarray]:
    if 'difference_envelope' in record.meta:
        return record.meta['difference_envelope']
    f1 = record.channel(RIG_MEASUREMENT, 'tension_1')
    f2 = record.channel(RIG_MEASUREMENT, 'tension_2')
    return record.t_s(RIG_MEASUREMENT), f1 - f2


def run_figure(path: Path, name: str, record: RunRecord, spans: Phases) -> Path:
    """Draw the six panels of one run into ``path`` (PNG) and return it."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 9.5), dpi=100)
    axes = fig.subplots(3, 2, sharex=True)
    fig.subplots_adjust(left=0.07, right=0.985, bottom=0.1, top=0.93, wspace=0.17, hspace=0.24)
    fig.suptitle(f'{display_name(name)}: rope tensions, estimates and actuation', fontsize=12)
    for ax in axes.ravel():
        _shade(ax, spans)
        ax.grid(True, lw=0.3, alpha=0.6)
    (a, b), (c, d), (e, f) = axes
    if _plot(a, record, RIG_MEASUREMENT, 'tension_1', color='k', label='$F_{z1}$'):
        _plot(a, record, RIG_MEASUREMENT, 'tension_2', color='r', label='$F_{z2}$')
        a.legend(loc='lower right', fontsize=8)
        t, diff = _difference(record)
        b.plot(*envelope(t, diff), color='tab:blue', lw=0.8)
        b.axhline(0.0, color='0.3', lw=0.5)
        peak, rms = _peak_rmse(record)
        b.text(0.01, 0.97, f'peak {peak:.1f} N, RMSE {rms:.1f} N (Table 3 metrics)',
               transform=b.transAxes, va='top', fontsize=8,
               bbox=dict(facecolor='white', alpha=0.7, lw=0))
    else:
        _missing(a, RIG_MEASUREMENT)
        _missing(b, RIG_MEASUREMENT)
    a.set(title='(a) rope tensions', ylabel='tension [N]')
    b.set(title='(b) tension difference $F_{z1} - F_{z2}$', ylabel='difference [N]')
    _estimates(c, record, TDO_ESTIMATE, (r'$\hat\Delta_1$', r'$\hat\Delta_2$'),
               title=r'(c) TDO estimates $\hat\Delta_i$', ylabel=r'$\hat\Delta$ [N/s]')
    _estimates(d, record, CDO_ESTIMATE, (r'$\hat d_{h1}$', r'$\hat d_{h2}$'),
               title=r'(d) CDO estimates $\hat d_{hi}$', ylabel=r'$\hat d_h$ [m/s$^2$]')
    wide = dict(lw=3.0, alpha=0.35)
    drew = _plot(e, record, VALVE_COMMAND, 'valve_voltage_1', color='0.5',
                 label='$u_{L1}$ commanded (wide)', **wide)
    drew |= _plot(e, record, VALVE_COMMAND, 'valve_voltage_2', color='salmon',
                  label='$u_{L2}$ commanded (wide)', **wide)
    drew |= _plot(e, record, RIG_APPLIED, 'valve_voltage_1', color='k', label='$u_{L1}$ applied')
    drew |= _plot(e, record, RIG_APPLIED, 'valve_voltage_2', color='r', label='$u_{L2}$ applied')
    if drew:
        e.legend(loc='lower right', fontsize=7, ncol=2)
    else:
        _missing(e, RIG_APPLIED)
    e.set(title='(e) servo-valve voltages', ylabel='voltage [V]', xlabel='time [s]')
    if _plot(f, record, RIG_MEASUREMENT, 'cylinder_position_1', 1e3, color='k',
             label='$x_{p1}$'):
        _plot(f, record, RIG_MEASUREMENT, 'cylinder_position_2', 1e3, color='r',
              label='$x_{p2}$')
        f.legend(loc='lower right', fontsize=8)
    else:
        _missing(f, RIG_MEASUREMENT)
    f.set(title='(f) cylinder displacements (0 at mid-stroke)', ylabel='displacement [mm]',
          xlabel='time [s]')
    _phase_legend(fig, spans)
    fig.savefig(path, pil_kwargs={'compress_level': 1})
    return path


def comparison_figure(path: Path, records: Mapping[str, RunRecord],
                      spans_of: Mapping[str, Phases]) -> Path:
    """Draw the tension difference of every run, one panel each, shared axes; return ``path``."""
    from matplotlib.figure import Figure

    names = [n for n, r in records.items() if r.has(RIG_MEASUREMENT)]
    n = max(len(names), 1)
    height = 1.7 * n + 1.4
    fig = Figure(figsize=(11, height), dpi=100)
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True, sharey=True))
    fig.subplots_adjust(left=0.08, right=0.985, bottom=0.95 / height, top=1 - 0.5 / height,
                        hspace=0.12)
    fig.suptitle('Tension difference $F_{z1} - F_{z2}$ by controller', fontsize=12)
    for ax, name in zip(axes, names):
        record = records[name]
        _shade(ax, spans_of.get(name, []))
        t, diff = _difference(record)
        ax.plot(*envelope(t, diff), color='tab:blue', lw=0.7)
        ax.axhline(0.0, color='0.3', lw=0.5)
        ax.grid(True, lw=0.3, alpha=0.6)
        peak, rms = _peak_rmse(record)
        ax.set_ylabel('difference [N]')
        ax.text(0.005, 0.95, f'{display_name(name)}: peak {peak:.1f} N, RMSE {rms:.1f} N',
                transform=ax.transAxes, va='top', fontsize=9,
                bbox=dict(facecolor='white', alpha=0.75, lw=0))
    if not names:
        axes[0].text(0.5, 0.5, 'no run with rig/measurement', transform=axes[0].transAxes,
                     ha='center')
    axes[-1].set_xlabel('time [s]')
    _phase_legend(fig, [s for name in names for s in spans_of.get(name, [])])
    fig.savefig(path, pil_kwargs={'compress_level': 1})
    return path


def write_figures(fig_dir: os.PathLike | str, records: Mapping[str, RunRecord],
                  phases: Optional[Phases] = None) -> List[Path]:
    """Write the PNG figures of ``records`` into ``fig_dir`` and return their paths.

    Parameters
    ----------
    fig_dir : path-like
        Directory (created if missing).
    records : dict
        ``{controller name or label: RunRecord}``.
    phases : sequence of (t_start_s, t_end_s, HoistPhase), optional
        Phases to shade; default: from each record's ``hoist_phase`` channel.

    Returns
    -------
    list of Path
        ``run_<name>.png`` per record, then ``comparison_difference.png``.
    """
    import matplotlib
    matplotlib.use('Agg')

    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    spans_of: Dict[str, Phases] = {
        name: (list(phases) if phases is not None else phase_spans(rec))
        for name, rec in records.items()}
    out = [run_figure(fig_dir / f'run_{_safe(name)}.png', name, rec, spans_of[name])
           for name, rec in records.items()]
    if records:
        out.append(comparison_figure(fig_dir / 'comparison_difference.png', records, spans_of))
    return out


def _safe(name: str) -> str:
    return ''.join(ch if ch.isalnum() or ch in '-_.' else '_' for ch in name) or 'run'


def cycle_trend_figure(path: Path, rows_of: Mapping[str, Sequence[Mapping[str, float]]]
                       ) -> Path:
    """Draw the per-cycle peak and RMSE against the cycle number, one line per run.

    Parameters
    ----------
    path : Path
        The PNG to write.
    rows_of : mapping
        ``{run name: [cycle row, ...]}``, rows as
        :meth:`hoist_experiments.session.CycleStats.row` (``cycle``, ``peak_n``, ``rmse_n``).
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 6.5), dpi=100)
    top, bottom = fig.subplots(2, 1, sharex=True)
    fig.subplots_adjust(left=0.08, right=0.985, bottom=0.09, top=0.92, hspace=0.12)
    fig.suptitle('Per hoisting cycle: peak and RMSE of $F_{z1} - F_{z2}$', fontsize=12)
    for name, rows in rows_of.items():
        k = [r['cycle'] for r in rows]
        style = dict(marker='o', ms=3, lw=0.9, label=display_name(name))
        top.plot(k, [r['peak_n'] for r in rows], **style)
        bottom.plot(k, [r['rmse_n'] for r in rows], **style)
    top.set(ylabel='peak [N]')
    bottom.set(ylabel='RMSE [N]', xlabel='cycle')
    for ax in (top, bottom):
        ax.grid(True, lw=0.3, alpha=0.6)
    if rows_of:
        top.legend(loc='best', fontsize=8, ncol=min(len(rows_of), 6))
    from matplotlib.ticker import MaxNLocator
    bottom.xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.savefig(path, pil_kwargs={'compress_level': 1})
    return path


def write_session_figures(fig_dir: os.PathLike | str, envelopes: Mapping[str, RunRecord],
                          spans_of: Mapping[str, Phases],
                          rows_of: Mapping[str, Sequence[Mapping[str, float]]],
                          zooms: Mapping[str, Tuple[RunRecord, Phases, int]]) -> List[Path]:
    """Write the figures of streamed sessions (:func:`hoist_experiments.analyze.analyze`).

    Parameters
    ----------
    fig_dir : path-like
        Directory (created if missing).
    envelopes : mapping
        ``{name: envelope record}`` (:meth:`hoist_experiments.session.SessionAnalysis.
        envelope_record`): drawn as ``run_<name>.png`` and in ``comparison_difference.png``.
    spans_of : mapping
        ``{name: phase spans}`` to shade.
    rows_of : mapping
        ``{name: cycle rows}`` for ``cycle_trend.png``.
    zooms : mapping
        ``{name: (record of the worst cycle at full resolution, its spans, cycle number)}``,
        drawn as ``run_<name>_worst_cycle.png``.

    Returns
    -------
    list of Path
        The figures written.
    """
    import matplotlib
    matplotlib.use('Agg')

    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    out = [run_figure(fig_dir / f'run_{_safe(name)}.png', name, rec, spans_of.get(name, []))
           for name, rec in envelopes.items()]
    for name, (rec, spans, k) in zooms.items():
        out.append(run_figure(fig_dir / f'run_{_safe(name)}_worst_cycle.png',
                              f'{display_name(name)}, cycle {k} (largest peak)', rec, spans))
    if envelopes:
        out.append(comparison_figure(fig_dir / 'comparison_difference.png', envelopes,
                                     spans_of))
    if rows_of:
        out.append(cycle_trend_figure(fig_dir / 'cycle_trend.png', rows_of))
    return out
