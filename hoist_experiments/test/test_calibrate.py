"""hoist-calibrate: a twin from a bag of a rig drawn from the priors, and bad input (issue 21)."""

import json

import numpy as np
import pytest

from hoist_experiments import calibrate as cal
from hoist_experiments.calibrate_cli import main
from hoist_experiments.offline import run_offline
from hoist_experiments.priors import load_priors
from hoist_bags.bag_writer import BagWriter, encode_record, write_run
from hoist_msgs_py.contract import RIG_APPLIED, RIG_MEASUREMENT
from hoist_bags.run_record import RunRecord
from hoist_msgs_py.scenario import load_scenario

#: Seed of the drawn rig; no other test draws rigs with it.
SEED = 2121
#: A 3.8 s profile (at the drawn 0.83 m/s): eight 0.5 s windows, two of them held out.
PROFILE = {'profile.idle_start_s': 0.2, 'profile.hoist_height_m': 0.8,
           'profile.accel_time_s': 0.5, 'profile.stop_s': 0.3, 'profile.idle_end_s': 0.2}


@pytest.fixture(scope='module')
def drawn(tmp_path_factory):
    """A rig drawn from the packaged priors, recorded with the fixed-gain PI into a bag."""
    pri = load_priors()
    values, noise_seed = pri.sample(SEED, 0)
    scen = pri.scenario(values, pri.base()).replace(PROFILE)
    rec = run_offline(scen, 'pi', seed=noise_seed)
    root = tmp_path_factory.mktemp('calibrate')
    bag = root / 'bag'
    write_run(bag, rec)
    return {'values': values, 'scenario': scen, 'record': rec, 'bag': bag, 'root': root}


@pytest.fixture(scope='module')
def calibrated(drawn):
    out = drawn['root'] / 'out'
    code = main([str(drawn['bag']), '--out', str(out), '--workers', '2', '--restarts', '1',
                 '--seed', '7', '--design-ea', '1.3e6'])
    assert code == 0
    report = json.loads((out / 'calibration.json').read_text())
    return {'out': out, 'report': report}


def test_identified_parameters_cover_the_drawn_values(drawn, calibrated):
    rep = calibrated['report']['parameters']
    truth = drawn['values']
    fitted = {n: e for n, e in rep.items() if e['kind'] == 'fit'}
    identified = {n: e for n, e in fitted.items() if e['identifiability'] == 'identified'}
    assert len(identified) >= 7, {n: e['identifiability'] for n, e in fitted.items()}
    inside = [n for n, e in identified.items() if e['ci95'][0] <= truth[n] <= e['ci95'][1]]
    # docs/calibration.md: on a 3.8 s session the intervals of the valve parameters are
    # narrower than the bias the re-anchoring leaves; this rig had 8 of 10 covered and the two
    # misses within 0.3 % of their prior range when the test was written
    assert len(inside) >= len(identified) - 2, (inside, identified)
    pri = {p.name: p for p in load_priors().priors}
    for n, e in identified.items():
        width = pri[n].high - pri[n].low
        assert n in inside or abs(e['value'] - truth[n]) < 0.01 * width, (n, e, truth[n])
        assert e['ci95'][1] - e['ci95'][0] < 0.7 * width, (n, e)
    assert rep['rope_ea_known']['identifiability'] == 'not_informed'
    assert truth['input_delay_samples'] in rep['input_delay_samples']['set95']
    for n in ('tension_noise_n', 'pressure_noise_pa'):
        lo, hi = rep[n]['ci95']
        assert lo <= truth[n] <= hi, (n, rep[n], truth[n])
    assert rep['peak_speed_mps']['value'] == pytest.approx(truth['peak_speed_mps'], rel=1e-6)


def test_a_failed_fit_is_reported_as_such(calibrated):
    from hoist_experiments.calibrate_cli import fit_warning

    rep = calibrated['report']
    assert 1.0 < rep['residual_mean_square'] < 2.0 and rep['fit_warning'] is None
    assert fit_warning(1.5) is None
    assert 'local minimum' in fit_warning(128.0) and '--restarts' in fit_warning(float('nan'))


def test_twin_predicts_held_out_windows_near_the_noise_floor(drawn, calibrated):
    held = calibrated['report']['heldout']
    assert held['samples'] > 400
    # the noise floor: RMSE of the recorded F1 - F2 against the rig's noise-free tensions
    rec = drawn['record']
    y = rec.series[RIG_MEASUREMENT.name].values
    diff = y[:, 0] - y[:, 1]
    true_chain = drawn['scenario'].sensors.tension_noise_n * np.sqrt(2.0)
    assert held['noise_floor_diff_n'] == pytest.approx(true_chain, rel=0.05)
    assert held['diff_rmse_n'] < 1.15 * held['noise_floor_diff_n'], held
    assert held['diff_rmse_n'] < 0.2 * np.std(diff)


def test_twin_files_load_as_scenario_and_priors(drawn, calibrated):
    out = calibrated['out']
    twin = load_scenario(out / 'twin.yaml')
    vals = calibrated['report']['values']
    assert twin.conveyance.mass_kg == pytest.approx(vals['payload_kg'])
    assert twin.valve.input_delay_samples == vals['input_delay_samples']
    assert twin.profile == drawn['scenario'].profile.__class__(
        **{k.split('.')[1]: pytest.approx(v, abs=1e-6)
           for k, v in calibrated['report']['sessions'][0]['profile'].items()})
    assert twin.ropes.nominal_ea_n == 1.3e6          # the deployed design, --design-ea
    pri = load_priors(out / 'twin_priors.yaml')
    assert pri.base().conveyance.mass_kg == pytest.approx(vals['payload_kg'])
    assert 'peak_speed_mps' not in pri.names and 'rope_ea_known' not in pri.names
    lo, hi = calibrated['report']['parameters']['payload_kg']['ci95']
    drawn_rig, _ = pri.sample(0, 0)
    assert lo <= drawn_rig['payload_kg'] <= hi
    report = (out / 'report.md').read_text()
    assert 'Held-out windows' in report and 'figures/heldout.png' in report
    assert (out / 'figures' / 'heldout.png').stat().st_size > 1000
    corr = np.array(calibrated['report']['correlation'])
    assert np.allclose(np.diag(corr), 1.0) and np.allclose(corr, corr.T)


def test_a_second_run_reuses_the_finished_fits(drawn, calibrated, capsys):
    out = calibrated['out']
    parts = sorted((out / 'parts').glob('fit-*.json'))
    stamps = [p.stat().st_mtime_ns for p in parts]
    code = main([str(drawn['bag']), '--out', str(out), '--workers', '2', '--restarts', '1',
                 '--seed', '7', '--no-figures', '--design-ea', '1.3e6'])
    assert code == 0
    assert [p.stat().st_mtime_ns for p in parts] == stamps
    again = json.loads((out / 'calibration.json').read_text())
    assert again['values'] == calibrated['report']['values']
    code = main([str(drawn['bag']), '--out', str(out), '--restarts', '1', '--seed', '8'])
    assert code == 2
    assert 'another seed' in capsys.readouterr().err


def test_twin_tune_deploy_on_the_drawn_rig(drawn, calibrated):
    """Twin -> tune -> deploy at the smallest size (docs/calibration.md, section 6).

    hoist-tune on the twin's priors; every gain set it tried then runs on the twin and on the
    drawn rig (the truth) with the same noise: the twin must predict each one's RMSE of
    F_z1 - F_z2 and so rank them as the truth does, and the twin-tuned gains must get most of
    the improvement over the fixed gains that the truth's best candidate gets.
    """
    from hoist_experiments.batch import run_rig_metrics
    from hoist_experiments.tune import main as tune_main
    from hoist_experiments.tune import settings_of

    out = calibrated['out']
    tdir = drawn['root'] / 'tune_twin'
    code = tune_main(['--controller', 'pi', '--priors', str(out / 'twin_priors.yaml'),
                      '--train-rigs', '1', '--test-rigs', '1', '--trials', '4', '--seed', '5',
                      '--workers', '1', '--out', str(tdir)])
    assert code == 0
    rep = json.loads((tdir / 'tuning.json').read_text())
    twin = load_scenario(out / 'twin.yaml')
    # the deployed controllers' design is the one the twin was given (--design-ea)
    truth = drawn['scenario'].replace({'ropes.nominal_ea_n': twin.ropes.nominal_ea_n})
    seed = drawn['record'].meta.get('seed', 0) + 1

    def rmse(scen, params):
        return run_rig_metrics(scen, ['pi'], seed, gains={'pi': settings_of('pi', params)[
            'gains']})['pi']['rmse_n']

    tried = [e['params'] for e in rep['log'] if e.get('feasible')]
    assert len(tried) >= 3, rep['log']
    on_truth = np.array([rmse(truth, prm) for prm in tried])
    on_twin = np.array([rmse(twin, prm) for prm in tried])
    # within 1.1 % when written
    np.testing.assert_allclose(on_twin, on_truth, rtol=0.03)
    assert np.argmin(on_twin) == np.argmin(on_truth), (on_twin, on_truth)
    fixed = rmse(truth, {})
    tuned = rmse(truth, rep['best']['params'])
    best = float(on_truth.min())
    assert best < 0.95 * fixed, (fixed, on_truth)
    # the share of the best candidate's improvement the twin-tuned gains get: 0.95 when written
    assert (fixed - tuned) / (fixed - best) > 0.8, (fixed, tuned, best)


def _bad(argv, capsys):
    code = main(argv)
    return code, capsys.readouterr().err


def test_a_parameter_not_in_the_priors_is_refused(drawn, tmp_path, capsys):
    code, err = _bad([str(drawn['bag']), '--out', str(tmp_path / 'o'), '--params',
                      'payload_kg,cable_colour'], capsys)
    assert code == 2 and 'cable_colour not in the priors' in err and 'payload_kg' in err


def test_a_bag_without_the_applied_voltages_is_refused(drawn, tmp_path, capsys):
    rec = drawn['record']
    only = RunRecord(rec.controller, {RIG_MEASUREMENT.name: rec.series[RIG_MEASUREMENT.name]},
                     rec.dt_s)
    write_run(tmp_path / 'bag', only)
    code, err = _bad([str(tmp_path / 'bag'), '--out', str(tmp_path / 'o')], capsys)
    assert code == 2 and 'no rig/applied_voltage messages' in err, err


def test_a_bag_of_another_contract_is_refused(drawn, tmp_path, capsys):
    rec = drawn['record']
    names = list(RIG_MEASUREMENT.channel_names)
    names[0] = 'rope_force_1'
    with BagWriter(tmp_path / 'bag', topics=[RIG_MEASUREMENT, RIG_APPLIED]) as w:
        ym, ua = rec.series[RIG_MEASUREMENT.name], rec.series[RIG_APPLIED.name]
        for k in range(50):
            w.write(RIG_MEASUREMENT, encode_record(int(ym.stamps_ns[k]), names,
                                                   ym.values[k].tolist()))
            w.write(RIG_APPLIED, encode_record(int(ua.stamps_ns[k]), RIG_APPLIED.channel_names,
                                               ua.values[k].tolist()))
    code, err = _bad([str(tmp_path / 'bag'), '--out', str(tmp_path / 'o')], capsys)
    assert code == 2 and 'no rig/measurement messages of this contract' in err, err
    assert 'break the contract' in err, err
    code, err = _bad([str(tmp_path / 'nothing'), '--out', str(tmp_path / 'o')], capsys)
    assert code == 2 and 'no such file or directory' in err


def test_a_cut_short_bag_gives_a_stated_partial_session(drawn, tmp_path, capsys):
    src = drawn['bag']
    dst = tmp_path / 'cut'
    dst.mkdir()
    mcap = next(src.glob('*.mcap'))
    data = mcap.read_bytes()
    (dst / mcap.name).write_bytes(data[:int(len(data) * 0.6)])
    s = cal.load_session(dst)
    assert s.truncated and any('cut short' in n for n in s.notes)
    assert 0.2 * drawn['record'].series[RIG_MEASUREMENT.name].values.shape[0] < s.n
    assert s.n < 0.8 * drawn['record'].series[RIG_MEASUREMENT.name].values.shape[0]
    tiny = tmp_path / 'tiny'
    tiny.mkdir()
    (tiny / mcap.name).write_bytes(data[:int(len(data) * 0.02)])
    code, err = _bad([str(tiny), '--out', str(tmp_path / 'o')], capsys)
    assert code == 2 and 'no contract topic in the bag' in err, err


def test_profile_is_rebuilt_from_the_recorded_reference(drawn):
    s = cal.load_session(drawn['bag'])
    p = drawn['scenario'].profile
    assert s.profile['profile.hoist_height_m'] == pytest.approx(p.hoist_height_m, rel=1e-6)
    assert s.profile['profile.accel_time_s'] == pytest.approx(p.accel_time_s, rel=1e-6)
    assert s.profile['profile.idle_start_s'] == pytest.approx(p.idle_start_s, abs=1e-6)
    assert s.profile_error_mps < 1e-6


def test_parameter_transform_round_trips_and_prior_median():
    pri = {p.name: p for p in load_priors().priors}
    for n in ('tension_lag_hz', 'payload_kg', 'null_shift_1_v'):
        for x in (pri[n].low * 1.01 if pri[n].low > 0 else pri[n].low + 0.01,
                  0.5 * (pri[n].low + pri[n].high)):
            assert cal.to_value(pri[n], cal.to_z(pri[n], x)) == pytest.approx(x, rel=1e-9)
    assert cal.prior_median(pri['tension_lag_hz']) == pytest.approx(np.sqrt(10.0 * 100.0))
    assert cal.prior_median(pri['input_delay_samples']) == 1
    kinds = {n: i.kind for n, i in cal.classify_parameters(load_priors()).items()}
    assert kinds['rope_ea_known'] == 'design' and kinds['tension_noise_n'] == 'noise'
    assert kinds['peak_speed_mps'] == 'profile' and kinds['input_delay_samples'] == 'discrete'


def test_a_parameter_the_replay_does_not_see_is_reported_not_informed(drawn, tmp_path):
    # the twin runs without gusts, so the gust level cannot move the residual: its posterior
    # is its prior; the payload moves every tension
    pri_path = tmp_path / 'priors.yaml'
    pri_path.write_text(
        'base_scenario: paper_rig.yaml\n'
        'parameters:\n'
        '  payload_kg: {dist: uniform, low: 150.0, high: 250.0, set: [conveyance.mass_kg]}\n'
        '  gust_std_mps: {dist: uniform, low: 0.5, high: 4.0,\n'
        '                 set: [disturbances.gust_std_mps]}\n')
    pri = load_priors(pri_path)
    s = cal.load_session(drawn['bag'])
    scales = {'tension': 2.0, 'pressure': 4.0e4, 'position': 5.0e-6, 'velocity': 1.5e-3}
    truth = drawn['scenario']
    fixed = {}
    prob = cal.Problem([s], pri, ['payload_kg', 'gust_std_mps'], fixed, scales)
    res = cal.fit_restart(prob, [0.0, 0.0], max_nfev=15)
    sd = np.sqrt(np.diag(np.array(res['cov_sandwich'])))
    assert res['jac_col_norm'][1] == 0.0
    assert sd[1] / cal.Z_SD == pytest.approx(1.0, abs=1e-6)
    assert sd[0] / cal.Z_SD < 0.2        # the other parameters sit at the base scenario's
    payload = cal.to_value(prob.by_name['payload_kg'], res['z'][0])
    assert payload == pytest.approx(truth.conveyance.mass_kg, rel=0.02)


def test_table3_file_and_widened_priors(tmp_path, capsys):
    from hoist_experiments import calibrate_table3 as t3

    bad = tmp_path / 't.yaml'
    bad.write_text('none: {peak_n: 417.9, rmse_n: 106.5}\npi: {peak_n: 252.2}\n')
    with pytest.raises(cal.CalibrationError, match="row 'pi' must have peak_n and rmse_n"):
        t3.load_table(str(bad))
    pri = load_priors()
    wide = {p.name: p for p in t3.widen(pri, 2.0).priors}
    by = {p.name: p for p in pri.priors}
    assert wide['payload_kg'].low == pytest.approx(100.0)
    assert wide['payload_kg'].high == pytest.approx(300.0)
    assert wide['dead_zone_fraction'].low == 0.0                    # clipped at the limit
    assert wide['drum_mismatch_m'].low == 0.0
    assert wide['tension_lag_hz'].low == pytest.approx(10.0 / np.sqrt(10.0))
    assert wide['input_delay_samples'] == by['input_delay_samples']
    with pytest.raises(SystemExit) as exc:          # argparse's usage error
        main([str(tmp_path), '--table3', str(bad), '--out', str(tmp_path / 'o')])
    assert exc.value.code == 2 and 'not bags' in capsys.readouterr().err
