"""hoist-analyze and the figures: metrics from bags equal the run's, figures, bad input."""

import json
import pathlib
import sys

import numpy as np
import pytest

from hoist_experiments.analyze import main as analyze_main
from hoist_experiments.figures import phase_spans, write_figures
from hoist_msgs_py import contract as c
from hoist_bags.bag_reader import read_run
from hoist_bags.bag_writer import write_run
from hoist_bags.synthetic import synthetic_run

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'bags' / 'fixtures'))     # make_fixture.py, a script

TINY = {'profile.idle_start_s': 0.05, 'profile.hoist_height_m': 0.1,
        'profile.peak_speed_mps': 0.5, 'profile.accel_time_s': 0.1, 'profile.stop_s': 0.05,
        'profile.idle_end_s': 0.05}


@pytest.fixture(scope='module')
def offline_runs():
    from hoist_experiments.offline import run_offline
    from hoist_msgs_py.scenario import load_scenario
    scenario = load_scenario(overrides=TINY)
    return scenario, {name: run_offline(scenario, name) for name in ('none', 'mdobc')}


def test_analyze_reproduces_the_metrics_of_the_recorded_runs_exactly(tmp_path, offline_runs):
    from hoist_experiments.results import write_results
    scenario, runs = offline_runs
    direct = write_results(tmp_path / 'direct', 'offline', {}, runs, {}, figures=False)
    bags = []
    for name, run in runs.items():
        write_run(tmp_path / 'bags' / name, run)
        bags.append(str(tmp_path / 'bags' / name))
    assert analyze_main([*bags, '--out', str(tmp_path / 'an'), '--no-figures']) == 0
    doc = json.loads((tmp_path / 'an' / 'metrics.json').read_text())
    assert doc['mode'] == 'bag' and set(doc['controllers']) == {'none', 'mdobc'}
    for name, m in direct.items():
        got = doc['controllers'][name]
        # The peak is bit-identical; the streamed RMSE sums the squares batch by batch.
        assert (got['peak_n'], got['steps'], got['sim_s']) == (m.peak_n, m.steps, m.sim_s), name
        assert got['rmse_n'] == pytest.approx(m.rmse_n, rel=1e-12, abs=0.0), name
    table = (tmp_path / 'an' / 'table3.md').read_text()
    assert '| MDOBC |' in table
    found = json.loads((tmp_path / 'an' / 'bags.json').read_text())
    assert found['mdobc']['truncated'] is False and found['mdobc']['missing_samples'] == 0


def test_figures_are_written_for_each_run_and_compared(tmp_path, offline_runs):
    _, runs = offline_runs
    partial = synthetic_run(300, 'only_y')
    partial.series = {c.RIG_MEASUREMENT.name: partial.series[c.RIG_MEASUREMENT.name]}
    paths = write_figures(tmp_path / 'fig', {**runs, 'only_y': partial})
    names = sorted(p.name for p in paths)
    assert names == ['comparison_difference.png', 'run_mdobc.png', 'run_none.png',
                     'run_only_y.png']
    for p in paths:
        assert p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and p.stat().st_size > 20_000


def test_phase_spans_follow_the_hoist_phase_channel():
    run = synthetic_run(900)
    spans = phase_spans(run)
    assert [p for _, _, p in spans] == [c.HoistPhase.HOIST, c.HoistPhase.STOP,
                                        c.HoistPhase.LOWER]
    assert spans[0][0] == 0.0 and spans[1][0] == pytest.approx(0.3)
    assert spans[-1][1] == pytest.approx(0.9)


def test_analyze_refuses_what_is_no_bag(tmp_path, capsys):
    (tmp_path / 'x.txt').write_text('no bag')
    assert analyze_main([str(tmp_path / 'x.txt'), '--out', str(tmp_path / 'o')]) == 2
    assert 'is not a bag' in capsys.readouterr().err
    assert analyze_main([str(tmp_path / 'missing'), '--out', str(tmp_path / 'o')]) == 2
    assert 'no such file or directory' in capsys.readouterr().err
    write_run(tmp_path / 'b', synthetic_run(50))
    assert analyze_main([str(tmp_path / 'b'), '--names', 'a', 'b', '--out',
                         str(tmp_path / 'o')]) == 2
    assert '--names: 2 names for 1 bags' in capsys.readouterr().err


def test_fixture_bag_is_reproducible_and_readable(tmp_path):
    from make_fixture import make
    fixture = ROOT / 'bags' / 'fixtures' / 'tiny'
    fresh = make(tmp_path / 'tiny')
    for name in ('tiny.mcap', 'metadata.yaml'):
        assert (fresh / name).read_bytes() == (fixture / name).read_bytes(), name
    run = read_run(fixture)
    assert run.controller == 'fixture'
    np.testing.assert_array_equal(run.channel(c.RIG_MEASUREMENT, 'sample_index'),
                                  np.arange(100))
