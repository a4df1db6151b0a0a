"""Long sessions: streamed metrics equal the whole record's, cycles split right, memory bounded."""

import csv
import json
import math
import pathlib
import warnings

import numpy as np
import pytest

from hoist_experiments.analyze import main as analyze_main
from hoist_experiments.metrics import compute_metrics
from hoist_experiments.session import (ENVELOPE_BINS, MinMaxEnvelope, SessionAnalysis,
                                       analyze_record)
from hoist_msgs_py import contract as c
from hoist_bags.bag_reader import BagSkippedWarning, read_run
from hoist_bags.bag_writer import BagWriter, write_run
from hoist_msgs_py.cdr import encode_joint_state
from hoist_bags.run_record import TopicSeries, record_from_arrays
from hoist_bags.synthetic import synthetic_run

ROOT = pathlib.Path(__file__).resolve().parents[1]

FIXTURE = ROOT / 'bags' / 'fixtures' / 'tiny'
H, S, L, I0 = (int(c.HoistPhase.HOIST), int(c.HoistPhase.STOP), int(c.HoistPhase.LOWER),
               int(c.HoistPhase.IDLE))
#: Samples per stage of one synthetic cycle: idle, hoist, stop, lower, idle.
STAGES = ((I0, 40), (H, 120), (S, 30), (L, 120), (I0, 40))
CYCLE = sum(n for _, n in STAGES)


def cycles_run(peaks, seed=1, name='cycles'):
    """A run of len(peaks) hoisting cycles; cycle i's |F_z1 - F_z2| peaks at peaks[i] (hoist).

    Also returns per cycle the expected (peak, rmse) over its samples (cycle 1 from the start,
    each next one from its hoist start) and the peak of its lower phase.
    """
    rng = np.random.default_rng(seed)
    phase = np.concatenate([np.full(n, p) for p, n in STAGES] * len(peaks))
    n = phase.size
    d = rng.uniform(-10.0, 10.0, n)
    lower_peaks = []
    for i, peak in enumerate(peaks):
        base = i * CYCLE
        d[base + 40 + 60] = peak if i % 2 else -peak          # in the hoist phase
        lower = base + 40 + 120 + 30 + 50
        d[lower] = 0.5 * peak
        lower_peaks.append(0.5 * peak)
    k = np.arange(n)
    meas = np.zeros((n, len(c.RIG_MEASUREMENT.channels)))
    col = c.RIG_MEASUREMENT.index
    meas[:, col('tension_1')] = 5000.0 + d / 2
    meas[:, col('tension_2')] = 5000.0 - d / 2
    meas[:, col('hoist_phase')] = phase
    meas[:, col('sample_index')] = k
    stamps = k.astype(np.int64) * 1_000_000
    record = record_from_arrays(name, {c.RIG_MEASUREMENT.name: meas}, stamps)
    diff = meas[:, col('tension_1')] - meas[:, col('tension_2')]
    starts = [0] + [i * CYCLE + 40 for i in range(1, len(peaks))] + [n]
    expected = [(float(np.max(np.abs(diff[a:b]))), math.sqrt(np.mean(diff[a:b] ** 2)))
                for a, b in zip(starts[:-1], starts[1:])]
    return record, expected, lower_peaks


def batches_of(record, size):
    n = len(record.series[c.RIG_MEASUREMENT.name])
    for a in range(0, n, size):
        yield {k: TopicSeries(s.stamps_ns[a:a + size], s.values[a:a + size])
               for k, s in record.series.items()}


def test_streamed_metrics_equal_the_whole_records_in_any_batching():
    record, _, _ = cycles_run([300.0, 250.0, 410.0, 120.0, 90.0, 333.0])
    whole = compute_metrics(record)
    for size in (1, 7, 1000, 10 ** 6):
        session = SessionAnalysis('cycles')
        for batch in batches_of(record, size):
            session.update(batch)
        m = session.metrics()
        assert m.peak_n == whole.peak_n                       # bit-identical
        assert m.rmse_n == pytest.approx(whole.rmse_n, rel=1e-12, abs=0.0)
        assert (m.steps, m.sim_s) == (whole.steps, whole.sim_s)


def test_cycles_are_split_at_each_hoist_start_with_their_known_peaks():
    peaks = [300.0, 250.0, 410.0, 120.0, 90.0, 333.0]
    record, expected, lower_peaks = cycles_run(peaks)
    session = SessionAnalysis('cycles')
    for batch in batches_of(record, 97):                    # boundaries fall inside batches
        session.update(batch)
    rows = session.cycle_rows()
    assert [r['cycle'] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert [r['peak_n'] for r in rows] == peaks
    for r, (peak, rmse), low in zip(rows, expected, lower_peaks):
        assert r['peak_n'] == peak and r['rmse_n'] == pytest.approx(rmse, rel=1e-12)
        assert r['hoist_peak_n'] == peak and r['lower_peak_n'] == low
        assert r['stop_peak_n'] <= 10.0
    assert rows[0]['t_start_s'] == 0.0 and rows[1]['t_start_s'] == pytest.approx(0.390)
    assert rows[-1]['t_end_s'] == pytest.approx(6 * CYCLE * 1e-3)
    assert sum(r['samples'] for r in rows) == 6 * CYCLE
    assert session.worst_cycle().cycle == 3
    assert rows[2]['t_peak_s'] == pytest.approx((2 * CYCLE + 100) * 1e-3)


def test_a_one_profile_run_is_one_cycle_equal_to_the_session():
    record = synthetic_run(900)
    session = analyze_record(record)
    (row,) = session.cycle_rows()
    m = compute_metrics(record)
    assert row['peak_n'] == m.peak_n and row['rmse_n'] == pytest.approx(m.rmse_n, rel=1e-12)


def test_memory_is_bounded_by_structure_whatever_the_length():
    """An hour of samples through the accumulators: what they hold does not grow."""
    session = SessionAnalysis('long')
    held = None
    n_batch = 20_000
    y_channels = len(c.RIG_MEASUREMENT.channels)
    col = c.RIG_MEASUREMENT.index
    for b in range(180):                                 # 3.6 million samples
        k = np.arange(b * n_batch, (b + 1) * n_batch)
        y = np.zeros((n_batch, y_channels))
        y[:, col('tension_1')] = np.sin(k * 1e-3)
        y[:, col('hoist_phase')] = np.where((k // 5000) % 2, H, L)   # a cycle each 10 s
        y[:, col('sample_index')] = k
        session.update({c.RIG_MEASUREMENT.name: TopicSeries(k * 1_000_000, y)})
        sizes = ({n: e.lo.shape for n, e in session.envelopes.items()},
                 session.difference.lo.shape)
        assert held is None or sizes == held
        held = sizes
    env = session.envelopes[c.RIG_MEASUREMENT.name]
    assert env.lo.shape == (ENVELOPE_BINS, y_channels)
    assert ENVELOPE_BINS // 2 <= np.count_nonzero(env.count) <= ENVELOPE_BINS
    assert len(session.splitter.cycles) == 360
    assert len(session.spans) == 720
    assert session.stats.n == 3_600_000


def test_the_envelope_keeps_every_extreme_and_spans_the_data():
    rng = np.random.default_rng(3)
    t = np.arange(200_000, dtype=np.int64) * 1_000_000
    y = rng.normal(size=(t.size, 2))
    env = MinMaxEnvelope(2, bins=100)
    for a in range(0, t.size, 7_777):
        env.update(t[a:a + 7_777], y[a:a + 7_777])
    s = env.series()
    np.testing.assert_array_equal(np.nanmax(s.values, axis=0), y.max(axis=0))
    np.testing.assert_array_equal(np.nanmin(s.values, axis=0), y.min(axis=0))
    assert s.stamps_ns.size <= 200 and s.stamps_ns[-1] >= t[-1] - env.width_ns
    # Each bin's min and max are those of the samples in it.
    w = env.width_ns
    i = 17
    inside = (t >= i * w) & (t < (i + 1) * w)
    assert env.lo[i, 0] == y[inside, 0].min() and env.hi[i, 1] == y[inside, 1].max()


def test_hoist_analyze_of_a_multi_cycle_bag_writes_cycles_and_equal_metrics(tmp_path):
    peaks = [300.0, 250.0, 410.0, 120.0]
    record, expected, _ = cycles_run(peaks)
    write_run(tmp_path / 'cycles', record)
    out = tmp_path / 'an'
    assert analyze_main([str(tmp_path / 'cycles'), '--out', str(out), '--no-progress']) == 0
    got = json.loads((out / 'metrics.json').read_text())['controllers']['cycles']
    whole = compute_metrics(read_run(tmp_path / 'cycles'))
    assert got['peak_n'] == whole.peak_n and got['steps'] == whole.steps
    assert got['rmse_n'] == pytest.approx(whole.rmse_n, rel=1e-12, abs=0.0)
    rows = list(csv.DictReader((out / 'cycles.csv').open()))
    assert [float(r['peak_n']) for r in rows] == peaks
    assert [int(r['cycle']) for r in rows] == [1, 2, 3, 4]
    assert all(r['run'] == 'cycles' for r in rows)
    for r, (_, rmse) in zip(rows, expected):
        assert float(r['rmse_n']) == pytest.approx(rmse, rel=1e-12)
    md = (out / 'cycles.md').read_text()
    assert 'largest peak in cycle 3 (410.0 N)' in md
    figs = sorted(p.name for p in (out / 'figures').iterdir())
    assert figs == ['comparison_difference.png', 'cycle_trend.png', 'run_cycles.png',
                    'run_cycles_worst_cycle.png']
    assert json.loads((out / 'bags.json').read_text())['cycles']['cycles'] == 4


def test_hoist_analyze_reads_an_incident_bag_with_a_skipped_warning(tmp_path):
    y_names = c.RIG_MEASUREMENT.channel_names
    col = c.RIG_MEASUREMENT.index
    with BagWriter(tmp_path / 'b', topics=(c.RIG_MEASUREMENT,)) as w:
        for k in range(50):
            y = np.zeros(len(y_names))
            y[col('tension_1')], y[col('sample_index')] = float(k), k
            w.write(c.RIG_MEASUREMENT, encode_joint_state(k * 1_000_000, y_names, y))
            if k == 20:
                w.write(c.RIG_MEASUREMENT, encode_joint_state(k * 1_000_000, y_names[::-1], y))
    with pytest.warns(BagSkippedWarning, match=r'left out 1 message\(s\)'):
        assert analyze_main([str(tmp_path / 'b'), '--out', str(tmp_path / 'an'),
                             '--no-progress', '--no-figures']) == 0
    got = json.loads((tmp_path / 'an' / 'metrics.json').read_text())['controllers']['b']
    assert got['peak_n'] == 49.0 and got['steps'] == 50


def test_hoist_analyze_of_a_truncated_bag_warns_and_analyses_up_to_the_cut(tmp_path, capsys):
    record, _, _ = cycles_run([300.0, 250.0, 410.0, 120.0])
    write_run(tmp_path / 'cycles', record)
    data = next((tmp_path / 'cycles').glob('*.mcap')).read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(data[:len(data) * 3 // 5])
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        expected = compute_metrics(read_run(tmp_path / 'cut.mcap'))
    assert analyze_main([str(tmp_path / 'cut.mcap'), '--out', str(tmp_path / 'an'),
                         '--no-figures']) == 0
    err = capsys.readouterr().err
    assert 'was cut short' in err
    got = json.loads((tmp_path / 'an' / 'metrics.json').read_text())['controllers']['cut']
    assert got['peak_n'] == expected.peak_n and got['steps'] == expected.steps


def test_the_progress_bar_goes_to_stderr_and_can_be_turned_off(tmp_path, capsys):
    assert analyze_main([str(FIXTURE), '--out', str(tmp_path / 'a'), '--no-figures']) == 0
    captured = capsys.readouterr()
    assert 'B/s' in captured.err or 'it/s' in captured.err or '%' in captured.err
    assert '%|' not in captured.out
    assert analyze_main([str(FIXTURE), '--out', str(tmp_path / 'b'), '--no-figures',
                         '--no-progress']) == 0
    assert capsys.readouterr().err == ''


def test_a_bad_zoom_length_is_refused_with_a_clear_error(tmp_path, capsys):
    assert analyze_main([str(FIXTURE), '--out', str(tmp_path / 'a'), '--zoom-max-s', '0']) == 2
    assert '--zoom-max-s must be > 0 s, got 0.0' in capsys.readouterr().err


def test_the_worst_cycle_is_read_again_at_full_resolution_and_capped_around_its_peak(tmp_path):
    from hoist_experiments.analyze import stream_run
    peaks = [300.0, 250.0, 410.0, 120.0]
    record, _, _ = cycles_run(peaks)
    write_run(tmp_path / 'cycles', record)
    run, _ = stream_run(str(tmp_path / 'cycles'))
    zoom, spans, k = run.zoom
    y = zoom.series[c.RIG_MEASUREMENT.name]
    first = 2 * CYCLE + 40                                   # cycle 3 starts at its hoist
    np.testing.assert_array_equal(y.stamps_ns, np.arange(first, 3 * CYCLE + 40) * 1_000_000)
    np.testing.assert_array_equal(y.values, record.series[c.RIG_MEASUREMENT.name].values[
        first:3 * CYCLE + 40])
    assert k == 3 and [p for _, _, p in spans] == [H, S, L, I0]
    run, _ = stream_run(str(tmp_path / 'cycles'), zoom_max_s=0.02)
    t = run.zoom[0].series[c.RIG_MEASUREMENT.name].stamps_ns
    peak_ns = (2 * CYCLE + 100) * 1_000_000
    assert t[0] == peak_ns - 10_000_000 and t[-1] == peak_ns + 10_000_000
