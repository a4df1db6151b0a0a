"""hoist-sweep: priors, seeding, the batch path, Wilson intervals, resume (issue 11)."""

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from hoist_experiments import batch, closed_loop, stats, sweep
from hoist_control.controllers import CONTROLLERS
from hoist_experiments.metrics import compute_metrics
from hoist_experiments.offline import run_offline
from hoist_experiments.priors import PriorsError, load_priors


@pytest.fixture
def tiny(tiny_priors_path):
    return load_priors(tiny_priors_path)


def test_wilson_interval_reference_values():
    # Wilson (1927) score interval, z = 1.96: textbook values (e.g. Newcombe 1998, table I)
    lo, hi = stats.wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = stats.wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = stats.wilson_interval(81, 263)
    assert lo == pytest.approx(0.2553, abs=1e-4) and hi == pytest.approx(0.3662, abs=1e-4)
    lo, hi = stats.wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=1e-4)
    with pytest.raises(ValueError):
        stats.wilson_interval(3, 2)


def test_claims_count_failed_runs_as_worse():
    per = {'peak_n': {'pi': np.array([1.0, np.inf, 3.0, np.nan]),
                      'none': np.array([2.0, 5.0, np.inf, 1.0])}}
    (c,) = stats.claim_table(per, [('pi', 'none')])
    assert (c['holds'], c['rigs']) == (2, 4)


def test_spearman_matches_a_monotone_map_and_ties():
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert stats.spearman(x, np.exp(x)) == pytest.approx(1.0)
    assert stats.spearman(x, -x ** 3) == pytest.approx(-1.0)
    assert math.isnan(stats.spearman(x, np.ones(5)))


def test_packaged_priors_cite_fidelity_and_draw_valid_rigs():
    pri = load_priors()
    assert len(pri.names) == 15
    base = pri.base()
    for i in range(20):
        values, noise_seed = pri.sample(3, i)
        scen = pri.scenario(values, base)
        assert 10.0 <= scen.sensors.tension_filter_hz <= 100.0
        assert scen.valve.input_delay_samples in (0, 1, 2)
        assert scen.ropes.ea_n[0] == scen.ropes.ea_n[1] == values['rope_ea_n']
        want = values['rope_ea_n'] if values['rope_ea_known'] else 1.4e6
        assert scen.ropes.nominal_ea_n == want
        assert scen.drums.radius_m[0] - 0.2 == pytest.approx(values['drum_mismatch_m'])
        assert 0 <= noise_seed < 2 ** 32


def test_a_rig_depends_on_seed_and_index_only(tiny):
    a = [tiny.sample(7, i) for i in (0, 1, 2, 3)]
    b = [tiny.sample(7, i) for i in (3, 2, 1, 0)][::-1]
    assert a == b
    assert tiny.sample(7, 0) != tiny.sample(8, 0)
    assert tiny.sample(7, 0) != tiny.sample(7, 1)


@pytest.mark.parametrize('text,words', [
    ('parameters: {x: {dist: normal, low: 0, high: 1, set: [valve.bandwidth_hz]}}',
     'parameters.x.dist must be one of uniform, log_uniform, choice'),
    ('parameters: {x: {dist: uniform, low: 2, high: 1, set: [valve.bandwidth_hz]}}',
     'low must be < high'),
    ('parameters: {x: {dist: log_uniform, low: 0, high: 1, set: [valve.bandwidth_hz]}}',
     'low must be > 0 for log_uniform'),
    ('parameters: {x: {dist: uniform, low: 1, high: 2, set: [valve.bandwith_hz]}}',
     'valve.bandwith_hz is not a scenario parameter'),
    ('parameters: {x: {dist: uniform, low: 1, high: 2, set: [ropes.ea_n]}}',
     'is a pair'),
    ('parameters: {x: {dist: uniform, high: 2, set: [valve.bandwidth_hz]}}', 'low is missing'),
    ('parameters: {x: {dist: choice, values: [], set: [valve.bandwidth_hz]}}',
     'non-empty list'),
    ('parameters: {x: {dist: uniform, low: 1, high: 2}}', 'sets no scenario key'),
    ('parameters: {x: {dist: uniform, low: 1, high: 2, set: [valve.bandwidth_hz], lo: 3}}',
     'unknown field(s) lo'),
    ('parameters: {x: {dist: uniform, low: -5, high: -1, set: [valve.bandwidth_hz]}}',
     'a drawn rig is not a valid scenario: valve.bandwidth_hz must be > 0'),
    ('parameters: [1, 2]', 'parameters must be a non-empty mapping'),
    ('base_scenario: nowhere.yaml\nparameters: {x: {dist: uniform, low: 1, high: 2, '
     'set: [valve.bandwidth_hz]}}', 'base_scenario'),
    ('parameters: {x: [', 'not valid YAML'),
])
def test_priors_errors_name_what_is_wrong(tmp_path, text, words):
    p = tmp_path / 'bad.yaml'
    p.write_text(text)
    with pytest.raises(PriorsError) as exc:
        load_priors(p)
    assert words in str(exc.value)
    assert str(p) in str(exc.value)


def test_missing_priors_file_is_named():
    with pytest.raises(PriorsError, match='cannot read priors file'):
        load_priors('/nonexistent/priors.yaml')


@pytest.mark.parametrize('argv,words', [
    (['--rigs', '0', '--out', 'x'], '--rigs must be a positive integer'),
    (['--rigs', '2', '--out', 'x', '--controllers', 'pi,lqr'], "'lqr'"),
    (['--rigs', '2', '--out', 'x', '--seed', '-1'], 'seed'),
    (['--rigs', '2', '--out', 'x', '--workers', 'two'], '--workers'),
    (['--rigs', '2', '--out', 'x', '--scheduler', 'tcp://a b'], 'scheduler'),
    (['--rigs', '2', '--out', 'x', '--priors', '/nonexistent.yaml'], 'cannot read priors'),
    (['--rigs', '2'], '--out'),
])
def test_bad_flags_exit_2_naming_them(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        sweep.main(argv)
    assert exc.value.code == 2
    assert words in capsys.readouterr().err


def test_resume_flag_without_a_sweep_is_an_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        sweep.main(['--rigs', '1', '--out', str(tmp_path / 'new'), '--resume'])
    assert exc.value.code == 2 and 'no sweep to resume' in capsys.readouterr().err


def test_batch_metrics_are_bit_identical_to_run_offline(tiny):
    values, seed = tiny.sample(0, 1)
    scen = tiny.scenario(values)
    res = batch.run_rig_metrics(scen, CONTROLLERS, seed)
    for name in CONTROLLERS:
        m = compute_metrics(run_offline(scen, name, seed=seed))
        assert res[name]['peak_n'] == m.peak_n and res[name]['rmse_n'] == m.rmse_n, name
        assert res[name]['sim_s'] == pytest.approx(m.sim_s)


def test_the_cached_loop_carries_the_sources_digest():
    digest = closed_loop._sources_digest()
    assert closed_loop.closed_loop_rig._cache._cache_file._source_stamp[1] == digest


def test_the_closed_loop_cache_is_reused_by_another_process(tmp_path):
    """A second process loads the one loop from the cache, for the offline run and the batch."""
    code = ('from hoist_msgs_py.scenario import load_scenario, packaged_scenario_path\n'
            'from hoist_experiments.offline import run_offline\n'
            'from hoist_experiments.batch import run_rig_metrics\n'
            'from hoist_experiments.closed_loop import closed_loop_rig\n'
            "scen = load_scenario(packaged_scenario_path('short.yaml'))\n"
            "run_offline(scen, 'mdobc')\n"
            "run_rig_metrics(scen, ['pi'], 1)\n"
            'print(sum(closed_loop_rig.stats.cache_hits.values()), '
            'sum(closed_loop_rig.stats.cache_misses.values()), '
            'len(closed_loop_rig.signatures))\n')
    outs = [subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                           check=True, timeout=300).stdout.split() for _ in range(2)]
    hits, misses, signatures = map(int, outs[1])
    assert hits >= 1 and misses == 0 and signatures == 1


def _values(out):
    df = pd.read_parquet(out / 'results.parquet')
    return df.sort_values(['rig', 'controller']).reset_index(drop=True)


def test_one_worker_or_two_give_identical_results_and_resume_continues(tiny, tmp_path):
    names = ['pi', 'mdobc']
    one, two = tmp_path / 'one', tmp_path / 'two'
    sweep.run_sweep(tiny, 4, names, 5, str(one), workers=1, batch=1, progress=False,
                    figures=False)
    # two workers, in two goes: the first stops after 2 rigs, the second continues
    sweep.run_sweep(tiny, 2, names, 5, str(two), workers=2, batch=1, progress=False,
                    figures=False)
    (two / 'parts' / sweep.part_name(1, 1)).unlink()        # as if interrupted mid-batch
    s = sweep.run_sweep(tiny, 4, names, 5, str(two), workers=2, batch=1, progress=False,
                        figures=True)
    man = json.loads((two / 'sweep.json').read_text())
    assert [r['batches_run'] for r in man['runs']] == [2, 3]
    a, b = _values(one), _values(two)
    assert len(a) == 8
    pd.testing.assert_frame_equal(a, b, check_exact=True)          # to the last bit
    assert s['rigs'] == 4 and s['complete']
    assert {c['claim'] for c in s['claims']} == {'mdobc < pi'}
    assert set(a.columns) >= {'rig', 'controller', 'peak_n', 'rmse_n', 'diverged',
                              'tension_lag_hz', 'rope_ea_known', 'noise_seed'}
    assert (two / 'figures' / 'mdobc_pi_ratio.png').is_file()
    summ = json.loads((two / 'summary.json').read_text())
    assert summ['sim_s'] == pytest.approx(float(a['sim_s'].sum()))
    # another seed into the same directory is refused
    with pytest.raises(sweep.SweepDirError, match='another seed'):
        sweep.run_sweep(tiny, 4, names, 6, str(two), workers=1, progress=False)


def test_ctrl_c_keeps_the_finished_batches_and_a_rerun_continues(tiny, tmp_path,
                                                                 monkeypatch):
    out = tmp_path / 'cut'
    real = sweep.write_part
    calls = []

    def write_then_interrupt(*args):
        calls.append(real(*args))
        if len(calls) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(sweep, 'write_part', write_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(tiny, 5, ['pi'], 1, str(out), workers=1, batch=1, progress=False,
                        figures=False)
    summ = json.loads((out / 'summary.json').read_text())
    assert summ['rigs'] == 2 and not summ['complete']
    assert len(pd.read_parquet(out / 'results.parquet')) == 2
    monkeypatch.setattr(sweep, 'write_part', real)
    # a larger batch size is refused; more rigs with the same settings continue
    with pytest.raises(sweep.SweepDirError, match='another batch'):
        sweep.run_sweep(tiny, 5, ['pi'], 1, str(out), workers=1, batch=2, progress=False)
    s = sweep.run_sweep(tiny, 6, ['pi'], 1, str(out), workers=1, batch=1, progress=False,
                        figures=False)
    assert s['complete'] and s['rigs'] == 6
    man = json.loads((out / 'sweep.json').read_text())
    assert man['runs'][0]['interrupted'] and man['runs'][-1]['batches_run'] == 4
    df = pd.read_parquet(out / 'results.parquet')
    assert df['rig'].tolist() == list(range(6))
