import json
import math
import sys

import numpy as np
import pytest

from hoist_experiments.metrics import compute_metrics, tension_difference
from hoist_experiments.results import PAPER_TABLE3, table3_markdown, write_results
from hoist_msgs_py.contract import RIG_MEASUREMENT, stamp_to_ns
from hoist_bags.run_record import record_from_arrays


def record(name, diff, mean=1000.0):
    n = len(diff)
    y = np.zeros((n, len(RIG_MEASUREMENT.channels)))
    y[:, RIG_MEASUREMENT.index('tension_1')] = mean + 0.5 * np.asarray(diff)
    y[:, RIG_MEASUREMENT.index('tension_2')] = mean - 0.5 * np.asarray(diff)
    stamps = np.array([stamp_to_ns(k) for k in range(n)], dtype=np.int64)
    return record_from_arrays(name, {RIG_MEASUREMENT.name: y}, stamps)


def test_peak_and_rmse_of_the_measured_difference():
    diff = np.array([0.0, 3.0, -4.0, 1.0])
    m = compute_metrics(record('pi', diff), wall_s=0.25)
    assert m.peak_n == pytest.approx(4.0)
    assert m.rmse_n == pytest.approx(math.sqrt((9 + 16 + 1) / 4))
    assert m.sim_s == pytest.approx(4e-3) and m.steps == 4 and m.wall_s == 0.25
    np.testing.assert_allclose(tension_difference(record('x', diff)), diff)


def test_a_sign_flip_changes_nothing_and_a_nan_is_refused():
    diff = np.sin(np.linspace(0, 10, 500)) * 50.0
    assert compute_metrics(record('a', diff)) .rmse_n == pytest.approx(
        compute_metrics(record('b', -diff)).rmse_n)
    bad = diff.copy()
    bad[17] = np.nan
    with pytest.raises(ValueError, match='sample 17'):
        compute_metrics(record('c', bad))


def test_write_results_writes_the_exact_json_and_the_table(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, 'hoist_experiments.figures', None)   # figures unavailable
    recs = {'mdobc': record('mdobc', [1.0, -2.0]), 'none': record('none', [10.0, 0.0]),
            'pi': record('pi', [2.0, 2.0])}
    with pytest.warns(RuntimeWarning, match='figures skipped'):
        write_results(tmp_path, 'offline', {'name': 'short', 'sim': {'dt_s': 1e-3}}, recs,
                      {'none': 1.5, 'pi': 2.0})
    doc = json.loads((tmp_path / 'metrics.json').read_text())
    assert set(doc) == {'mode', 'scenario', 'controllers'}
    assert doc['mode'] == 'offline' and doc['scenario']['name'] == 'short'
    assert list(doc['controllers']) == ['none', 'pi', 'mdobc']        # Table 3 order
    for name, entry in doc['controllers'].items():
        assert set(entry) == {'peak_n', 'rmse_n', 'sim_s', 'wall_s', 'steps'}
    assert doc['controllers']['none']['peak_n'] == 10.0
    assert doc['controllers']['mdobc']['wall_s'] is None             # unknown: null
    table = (tmp_path / 'table3.md').read_text()
    assert '417.9' in table and 'MDOBC' in table
    # MDOBC / PI on peak: 2 / 2
    assert '| MDOBC | 190.3 | 2.0 | 0.011 | 0.755 | 1.000 |' in table


def test_table_states_whether_the_ranking_holds():
    from hoist_experiments.metrics import RunMetrics
    good = {n: RunMetrics(p, r, 1.0, 1.0, 1) for n, (p, r) in PAPER_TABLE3.items()}
    text = table3_markdown(good)
    assert text.count("(the paper's order)") == 2
    bad = dict(good)
    bad['pi'] = RunMetrics(1.0, 1.0, 1.0, 1.0, 1)
    assert 'differs from the paper' in table3_markdown(bad)
