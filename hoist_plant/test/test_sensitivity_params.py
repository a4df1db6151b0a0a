"""The rig's sensitivity parameters (docs/rig-model.md section 13, docs/fidelity.md).

``sensors.tension_filter_hz``, ``valve.input_delay_samples`` and ``valve.dead_zone_fraction``
are 0 in ``paper_rig.yaml`` and then leave the kernel's arithmetic untouched; the variant files
in ``scenarios/sensitivity/`` change only what their names say. Also the truth's Delta_i with
theta_i at the current rope length (the design mapping).
"""

import os

import numpy as np
import pytest
import yaml

from hoist_msgs_py.contract import RIG_MEASUREMENT
from hoist_msgs_py.scenario import ScenarioError, load_scenario, packaged_scenario_path
from hoist_plant import rig as rigmod
from hoist_plant.rig import N_TRUTH, N_Y, RigModel
from hoist_plant.sensors import filter_alpha

SCEN = os.path.dirname(packaged_scenario_path('paper_rig.yaml'))
SHORT = os.path.join(SCEN, 'short.yaml')
SENS = os.path.join(SCEN, 'sensitivity')
CH = RIG_MEASUREMENT.index
T1, T2 = CH('tension_1'), CH('tension_2')
X1, X2 = CH('cylinder_position_1'), CH('cylinder_position_2')


def run(scenario, u_seq, n=None):
    """Open loop through RigModel.step with per-sample commands u_seq (n, 2)."""
    rig = RigModel(scenario)
    n = rig.n_steps if n is None else n
    y = np.zeros((n + 1, N_Y))
    tr = np.zeros((n + 1, N_TRUTH))
    y[0] = rig.reset()
    tr[0] = rig.truth_buffer
    for k in range(n):
        y[k + 1] = rig.step(np.asarray(u_seq[k], float))
        tr[k + 1] = rig.truth_buffer
    return y, tr


def const(u, n):
    return np.tile(np.asarray(u, float), (n, 1))


def test_paper_rig_defaults_are_off():
    s = load_scenario()
    assert s.sensors.tension_filter_hz == 0.0
    assert s.valve.input_delay_samples == 0
    assert s.valve.dead_zone_fraction == 0.0


def test_truth_delta_uses_theta_at_current_rope_length():
    """Delta_i = dF/dt - theta_i(L_i) (xd_p - xd_pf), L_i = L_0 - s_di (the encoder's rope)."""
    s = load_scenario(SHORT)
    n = 2500
    y, tr = run(s, const((0.5, -0.5), n), n)
    d = s.design
    r0 = s.drums.nominal_radius_m
    for i in range(2):
        s_d = tr[:, rigmod.T_SW + i] * r0 / s.drums.radius_m[i]     # encoder scale
        theta = d['rope_ea_n'] * (1 + d['sin_gamma']) / (d['rope_free_length_m'] - s_d)
        vp = tr[:, rigmod.T_VP + i]
        xpfd = tr[:, rigmod.T_XPFD + i]
        want = tr[:, rigmod.T_FDOT + i] - theta * (vp - xpfd)
        np.testing.assert_allclose(tr[:, rigmod.T_DELTA + i], want, rtol=1e-9, atol=1e-6)
        # the rope really was wound in, so the constant-theta reading differs
        assert np.max(s_d) > 0.25
        theta0 = d['rope_ea_n'] * (1 + d['sin_gamma']) / d['rope_free_length_m']
        old = tr[:, rigmod.T_FDOT + i] - theta0 * (vp - xpfd)
        assert np.max(np.abs(old - want)) > 1.0


def test_tension_filter_is_a_first_order_lag_of_the_true_tension():
    fc = 20.0
    s = load_scenario(SHORT, {'sensors.tension_filter_hz': fc, 'sensors.tension_noise_n': 0.0})
    n = 2500
    y, tr = run(s, const((0.0, 0.0), n), n)
    a = filter_alpha(fc, s.dt_s)
    lsb = 5000.0 / 8.0 * 20.0 / 2 ** 16
    for i in range(2):
        f = tr[:, rigmod.T_TENSION + i]
        filt = np.empty_like(f)
        filt[0] = f[0]
        for k in range(1, len(f)):
            filt[k] = filt[k - 1] + a * (f[k] - filt[k - 1])
        np.testing.assert_allclose(y[:, T1 + i], filt, atol=0.5 * lsb + 1e-9)
        # and it is a real lag: the raw tension differs from the measured one while hoisting
        assert np.max(np.abs(y[:, T1 + i] - f)) > 10 * lsb
    s0 = load_scenario(SHORT, {'sensors.tension_noise_n': 0.0})
    y0, tr0 = run(s0, const((0.0, 0.0), 300), 300)
    np.testing.assert_allclose(y0[:, T1], tr0[:, rigmod.T_TENSION], atol=0.5 * lsb + 1e-9)


def test_input_delay_applies_the_command_d_samples_late():
    n = 600
    rng = np.random.default_rng(3)
    u = rng.uniform(-2.0, 2.0, size=(n, 2))
    d = 2
    y_d, _ = run(load_scenario(SHORT, {'valve.input_delay_samples': d}), u, n)
    shifted = np.vstack([np.zeros((d, 2)), u[:-d]])
    y_0, _ = run(load_scenario(SHORT), shifted, n)
    np.testing.assert_array_equal(y_d, y_0)          # bit-identical: the same applied inputs
    y_u, _ = run(load_scenario(SHORT), u, n)
    assert not np.array_equal(y_d, y_u)


def test_dead_zone_blocks_commands_inside_the_overlap():
    n = 800
    closed, _ = run(load_scenario(SHORT), const((0.0, 0.0), n), n)
    s_dz = load_scenario(SHORT, {'valve.dead_zone_fraction': 0.03})
    inside, _ = run(s_dz, const((0.2, -0.2), n), n)          # 2 % < 3 % overlap: no flow
    np.testing.assert_array_equal(inside[:, [X1, X2]], closed[:, [X1, X2]])
    open_, _ = run(load_scenario(SHORT), const((0.2, -0.2), n), n)
    assert abs(open_[-1, X1] - closed[-1, X1]) > 1e-3        # without overlap it moves
    beyond, _ = run(s_dz, const((1.0, -1.0), n), n)          # 10 %: 7 % net opening
    nodz, _ = run(load_scenario(SHORT), const((1.0, -1.0), n), n)
    moved_dz = beyond[-1, X1] - closed[-1, X1]
    moved = nodz[-1, X1] - closed[-1, X1]
    assert 0.5 * moved < moved_dz < 0.9 * moved


@pytest.mark.parametrize('key, value, text', [
    ('sensors.tension_filter_hz', -1.0, 'sensors.tension_filter_hz must be >= 0'),
    ('sensors.tension_filter_hz', 600.0, 'sensors.tension_filter_hz must be 0'),
    ('valve.input_delay_samples', 9, 'valve.input_delay_samples must be <= 8'),
    ('valve.input_delay_samples', 1.5, 'valve.input_delay_samples must be an int'),
    ('valve.dead_zone_fraction', 0.5, 'valve.dead_zone_fraction must be < 0.5'),
    ('valve.dead_zone_fraction', -0.1, 'valve.dead_zone_fraction must be >= 0'),
])
def test_bad_sensitivity_values_are_named(key, value, text):
    with pytest.raises(ScenarioError, match=text.replace('.', r'\.')):
        load_scenario(None, {key: value})


def _flat(d, prefix=''):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f'{prefix}{k}.'))
        else:
            out[f'{prefix}{k}'] = v
    return out


VARIANTS = sorted(f for f in os.listdir(SENS) if f.endswith('.yaml'))


def test_there_are_variants():
    assert len(VARIANTS) >= 10


@pytest.mark.parametrize('fname', VARIANTS)
def test_variant_changes_only_its_own_keys(fname):
    path = os.path.join(SENS, fname)
    with open(path, encoding='utf-8') as fh:
        raw = yaml.safe_load(fh)
    assert raw.pop('base') == '../paper_rig.yaml'
    assert raw.pop('name') == fname[:-5]
    own = _flat(raw)
    base = _flat(load_scenario().to_dict())
    var = _flat(load_scenario(path).to_dict())
    changed = {k for k in base if base[k] != var[k] and k != 'name'}
    assert changed == set(own)
