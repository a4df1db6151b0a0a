"""hoist-tune on a tiny problem: constraints, determinism, gains.yaml (issue 11)."""

import json

import pytest
import yaml

from hoist_experiments import tune
from hoist_control.controller_node import GAIN_PREFIX, gains_from_values
from hoist_control.gains import Gains, check_stability_conditions
from hoist_experiments.priors import load_priors


@pytest.fixture(scope='module')
def tiny(tiny_priors_path):
    return load_priors(tiny_priors_path)


@pytest.fixture(scope='module')
def mdobc_run(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp('tune_mdobc')
    rep = tune.tune(tiny, 'mdobc', 2, 2, 4, 3, str(out), workers=2, batch=1, progress=False)
    return out, rep


def test_fixed_gains_are_trial_0_and_meet_the_bc_margin(mdobc_run, tiny):
    _, rep = mdobc_run
    assert rep['log'][0]['params'] == pytest.approx(tune._fixed_params('mdobc'))
    assert rep['log'][0]['feasible']
    assert tune.margin_check('bc', Gains(), tiny.base()) is None


def test_feasible_trials_meet_the_constraints_and_best_is_the_lowest(mdobc_run, tiny):
    _, rep = mdobc_run
    feas = [e for e in rep['log'] if e['feasible']]
    for e in feas:
        st = tune.settings_of('mdobc', e['params'])
        check_stability_conditions(st['gains'])
        assert tune.margin_check('mdobc', st['gains'], tiny.base()) is None
        for k, (lo, hi) in tune.SEARCH_SPACE['mdobc'].items():
            assert lo <= e['params'][k] <= hi
    assert rep['best']['value'] == min(e['value'] for e in feas)
    for e in rep['log']:
        assert e['feasible'] or e['value'] == tune.INFEASIBLE
    assert rep['test']['fixed']['rigs'] == rep['test']['tuned']['rigs'] == 2
    assert min(rep['test_per_rig']['rig']) >= tune.TEST_OFFSET > max(rep['train_rigs'])


def test_a_margin_breaking_gain_set_is_refused(tiny):
    big = tune.settings_of('bc', {'k1': 900.0, 'k2': 300.0, 'k3': 360.0})
    assert 'margin' in tune.margin_check('bc', big['gains'], tiny.base())


def test_gains_yaml_passes_the_controller_nodes_parameter_validation(mdobc_run):
    out, rep = mdobc_run
    doc = yaml.safe_load((out / 'gains.yaml').read_text())
    params = doc['/**/controller']['ros__parameters']
    assert params['controller'] == 'mdobc'
    values = {k[len(GAIN_PREFIX):]: v for k, v in params.items() if k.startswith(GAIN_PREFIX)}
    g = gains_from_values('mdobc', values)
    want = tune.settings_of('mdobc', rep['best']['params'])
    assert g == want['gains']
    assert doc['/**/tdo']['ros__parameters']['lambda_s'] == list(want['tdo'].lambda_s)
    a = doc['/**/cdo']['ros__parameters']['gain_matrix']
    assert a == [x for row in want['cdo'].gain_matrix for x in row]
    # every value is a double (the node refuses integers for doubles)
    for v in params.values():
        assert isinstance(v, (str, float)) or all(isinstance(x, float) for x in v)
    json.loads((out / 'tuning.json').read_text())


def test_same_seed_same_trials(mdobc_run, tiny, tmp_path):
    _, rep = mdobc_run
    again = tune.tune(tiny, 'mdobc', 2, 2, 4, 3, str(tmp_path), workers=1, batch=2,
                      progress=False)
    assert [e['params'] for e in again['log']] == [e['params'] for e in rep['log']]
    assert [e['value'] for e in again['log']] == [e['value'] for e in rep['log']]


@pytest.mark.parametrize('argv,words', [
    (['--controller', 'none', '--train-rigs', '1', '--test-rigs', '1', '--trials', '1',
      '--out', 'x'], 'invalid choice'),
    (['--controller', 'pi', '--train-rigs', '0', '--test-rigs', '1', '--trials', '1',
      '--out', 'x'], '--train-rigs must be a positive integer'),
    (['--controller', 'pi', '--train-rigs', '1', '--test-rigs', '1', '--trials', '1',
      '--out', 'x', '--priors', '/nonexistent.yaml'], 'cannot read priors'),
])
def test_bad_flags_exit_2(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        tune.main(argv)
    assert exc.value.code == 2 and words in capsys.readouterr().err


def test_compare_prints_the_fair_table_and_head_to_head(mdobc_run, capsys, tmp_path):
    out, _ = mdobc_run
    assert tune.main(['--compare', str(out), str(out)]) == 0
    text = capsys.readouterr().out
    assert '| mdobc | mdobc | 0% ' in text and 'tuned better on' in text
    assert tune.main(['--compare', str(tmp_path / 'none')]) == 2


def test_no_margin_drops_only_the_margin_rule(tiny):
    big = tune.settings_of('pi', {'kp_v_per_n': 0.05, 'ki_v_per_n_s': 0.5})
    base = tiny.base()
    assert 'margin' in tune._constraints('pi', big, base)
    assert tune._constraints('pi', big, base, margin=False) is None
    bad = tune.settings_of('bc', {'k1': 900.0})
    object.__setattr__(bad['gains'], 'k2', (-1.0, -1.0))
    assert '(19)' in tune._constraints('bc', bad, base, margin=False)
