import numba
import numpy as np
import pytest

from hoist_msgs_py.contract import RIG_MEASUREMENT, HoistPhase
from hoist_msgs_py.scenario import load_scenario, packaged_scenario_path
from hoist_plant import rig as rigmod
from hoist_plant.profile import HoistProfile
from hoist_plant.rig import N_TRUTH, N_Y, RigModel, rig_step_kernel

SHORT = packaged_scenario_path('short.yaml')
CH = RIG_MEASUREMENT.index
T1, T2 = CH('tension_1'), CH('tension_2')
G = 9.81


@numba.njit(cache=False)
def _run_open_loop(state, params, noise, u, n):
    """Whole profile in one compiled loop, as the offline runner does it.

    Not cached on purpose: numba's cache of a caller does not notice a changed callee
    (rig_step_kernel), so a cached loop could run a stale kernel.
    """
    y = np.zeros((n + 1, N_Y))
    tr = np.zeros((n + 1, N_TRUTH))
    row = np.zeros(N_Y)
    trow = np.zeros(N_TRUTH)
    for k in range(n):
        rig_step_kernel(state, params, noise[k + 1], u, row, trow)
        y[k + 1] = row
        tr[k + 1] = trow
    return y, tr


def run(scenario, seed=None, u=(0.0, 0.0), n=None):
    """Run open loop through RigModel.step; return y and truth, (n + 1, ...) each."""
    rig = RigModel(scenario, seed)
    n = rig.n_steps if n is None else n
    y = np.zeros((n + 1, N_Y))
    tr = np.zeros((n + 1, N_TRUTH))
    y[0] = rig.reset()
    tr[0] = rig.truth_buffer
    u = np.asarray(u, float)
    for k in range(n):
        y[k + 1] = rig.step(u)
        tr[k + 1] = rig.truth_buffer
    return y, tr


def diff_metrics(y):
    d = y[:, T1] - y[:, T2]
    return np.max(np.abs(d)), np.sqrt(np.mean(d ** 2))


@pytest.fixture(scope='module')
def paper():
    return load_scenario()


@pytest.fixture(scope='module')
def uncontrolled(paper):
    return run(paper)


def test_reset_is_static_equilibrium(paper):
    rig = RigModel(paper)
    y0 = rig.reset()
    t = rig.truth()
    m, mc = paper.cylinders.moving_mass_kg, paper.conveyance.mass_kg
    sg = paper.ropes.sin_gamma
    # the ropes carry the conveyance
    assert t['tension_n'].sum() == pytest.approx(mc * G, rel=1e-9)
    # each cylinder: A_p P_L balances the rope force of (1) and its own weight
    a = paper.hydraulics.piston_area_m2
    f_rope = t['tension_n'] * (1 + sg) + t['sheave_friction_n'] * sg
    np.testing.assert_allclose(a * t['load_pressure_pa'], f_rope + m * G, rtol=1e-9)
    assert np.all(np.abs(t['cylinder_acceleration_mps2']) < 1e-6)
    # measured within noise and quantisation
    sig = paper.sensors.tension_noise_n
    assert abs(y0[T1] + y0[T2] - mc * G) < 8 * sig
    assert y0[CH('sample_index')] == 0 and rig.k == 0 and rig.t_s == 0.0
    assert y0.shape == (len(RIG_MEASUREMENT.channels),)


def test_idle_holds_equilibrium(paper):
    """Over the first idle second the weight stays on the ropes (within guide friction)."""
    y, tr = run(paper, n=1000)
    tsum = tr[:, rigmod.T_TENSION] + tr[:, rigmod.T_TENSION + 1]
    band = sum(paper.conveyance.guide_coulomb_n)
    assert np.all(np.abs(tsum - 200 * G) <= band + 1.0)
    meas = y[:, T1] + y[:, T2]
    assert abs(meas.mean() - tsum.mean()) < 1.0
    # the load cells are noisy at the documented level
    resid = (y[:, T1] - tr[:, rigmod.T_TENSION])[1:]
    assert 0.5 * paper.sensors.tension_noise_n < resid.std() < 2 * paper.sensors.tension_noise_n


def test_kernel_and_step_bit_identical_and_chunking():
    s = load_scenario(SHORT)
    rig = RigModel(s, seed=3)
    y0 = rig.reset()
    y_loop, tr_loop = _run_open_loop(rig.state, rig.params, rig.noise, np.zeros(2),
                                     rig.n_steps)
    y_step, tr_step = run(s, seed=3)
    assert y_step.shape[0] == rig.n_steps + 1
    assert np.array_equal(y_step[0], y0)
    assert np.array_equal(y_step[1:], y_loop[1:])
    assert np.array_equal(tr_step[1:], tr_loop[1:])
    # chunking: the first half in a compiled loop, the rest through step()
    rig2 = RigModel(s, seed=3)
    rig2.reset()
    half = rig2.n_steps // 2
    _run_open_loop(rig2.state, rig2.params, rig2.noise, np.zeros(2), half)
    assert rig2.k == half
    rest = [rig2.step(np.zeros(2)) for _ in range(rig2.n_steps - half)]
    assert np.array_equal(np.array(rest), y_step[half + 1:])


def test_warm_up_compiles_the_kernels_and_leaves_the_model_as_it_was(paper):
    warm = RigModel(paper, seed=3)
    warm.warm_up()                                  # before reset: allowed, changes nothing
    assert rigmod.rig_reset_kernel.signatures and rig_step_kernel.signatures
    cold = RigModel(paper, seed=3)
    ys = []
    for m in (warm, cold):
        y = [m.reset()]
        y += [m.step(np.array([1.0, -1.0])) for _ in range(5)]
        if m is warm:
            state = m.state.copy()
            m.warm_up()                             # mid-run: state and buffers untouched
            assert np.array_equal(m.state, state)
        y += [m.step(np.array([1.0, -1.0])) for _ in range(5)]
        ys.append(np.array(y))
    assert np.array_equal(ys[0], ys[1])


def test_seed_determinism():
    s = load_scenario(SHORT)
    a, _ = run(s, seed=1, n=500)
    b, _ = run(s, seed=1, n=500)
    c, _ = run(s, seed=2, n=500)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    # the scenario's seed is the default
    d, _ = run(s.replace({'sim.seed': 1}), n=500)
    assert np.array_equal(a, d)


def test_halving_the_step_moves_metrics_under_0_1_percent(paper, uncontrolled):
    pk, rm = diff_metrics(uncontrolled[0])
    fine = paper.replace({'sim.substeps': 2 * paper.sim.substeps})
    pk2, rm2 = diff_metrics(run(fine)[0])
    assert abs(pk2 - pk) / pk < 1e-3
    assert abs(rm2 - rm) / rm < 1e-3


def test_uncontrolled_difference_grows_holds_shrinks(paper, uncontrolled):
    y, tr = uncontrolled
    prof = HoistProfile(paper.profile)
    iv = prof.phase_intervals()
    dt = paper.dt_s
    d = tr[:, rigmod.T_TENSION] - tr[:, rigmod.T_TENSION + 1]

    def mean(t0, t1):
        return d[int(t0 / dt):int(t1 / dt)].mean()

    _, h0, h1 = iv[1]
    _, s0, s1 = iv[2]
    _, l0, l1 = iv[3]
    ta = paper.profile.accel_time_s
    idle = abs(mean(0.0, h0))
    # grows while hoisting at constant speed
    assert mean(h1 - ta - 0.5, h1 - ta) > mean(h0 + ta, h0 + ta + 0.5) + 20.0
    stop_early, stop_late = mean(s0 + 1.0, s0 + 1.5), mean(s1 - 0.5, s1)
    assert stop_early > 50.0 and stop_early > 10 * idle
    # holds while stopped (within 25 %)
    assert abs(stop_late - stop_early) < 0.25 * stop_early
    # shrinks while lowering at constant speed, and ends well below the stop value
    assert mean(l1 - ta - 0.5, l1 - ta) < mean(l0 + ta, l0 + ta + 0.5) - 20.0
    assert abs(mean(l1 + 1.0, iv[4][2])) < 0.5 * stop_late


def test_calibrated_uncontrolled_metrics(uncontrolled):
    """The only calibrated case, as README.md gives it: within 0.3 % (peak) and 3.1 % (RMSE)
    of the paper's 417.9 N and 106.5 N (416.95 N and 109.74 N: -0.23 %, +3.01 %)."""
    pk, rm = diff_metrics(uncontrolled[0])
    print(f'uncontrolled: peak {pk:.2f} N ({pk / 417.9225 - 1:+.2%}), RMSE {rm:.2f} N '
          f'({rm / 106.5372 - 1:+.2%})')
    assert pk == pytest.approx(417.9225, rel=0.003)
    assert rm == pytest.approx(106.5372, rel=0.031)


def test_truth_delta_and_dh_follow_design_model(paper):
    """Delta and d_h are the residuals of (8) with the design mapping (docs/rig-model.md)."""
    s = load_scenario(SHORT)
    y, tr = run(s, u=(0.5, -0.5))
    dt = s.dt_s
    d = s.design
    sg = d['sin_gamma']
    for i in range(2):
        # theta_i(L_i), L_i = L_0 - s_di (encoder scale), the design mapping of docs/rig-model.md
        s_d = tr[:, rigmod.T_SW + i] * s.drums.nominal_radius_m / s.drums.radius_m[i]
        theta = d['rope_ea_n'] * (1 + sg) / (d['rope_free_length_m'] - s_d)
        f = tr[:, rigmod.T_TENSION + i]
        fdot = tr[:, rigmod.T_FDOT + i]
        # the analytic tension rate matches a central difference of the true tension
        fd = (f[2:] - f[:-2]) / (2 * dt)
        err = np.abs(fd - fdot[1:-1])
        assert np.median(err) < 0.02 * np.sqrt(np.mean(fdot ** 2))
        vp = tr[:, rigmod.T_VP + i]
        xpfd = tr[:, rigmod.T_XPFD + i]
        np.testing.assert_allclose(tr[:, rigmod.T_DELTA + i], fdot - theta * (vp - xpfd),
                                   rtol=1e-9, atol=1e-6)
        acc = tr[:, rigmod.T_AP + i]
        pl = tr[:, rigmod.T_PL + i]
        m = d['moving_mass_kg']
        dh = acc - d['piston_area_m2'] / m * pl + d['damping_n_s_per_m'] / m * vp \
            + (1 + sg) / m * f
        np.testing.assert_allclose(tr[:, rigmod.T_DH + i], dh, rtol=1e-12, atol=1e-9)
        ad = (vp[2:] - vp[:-2]) / (2 * dt)
        assert np.median(np.abs(ad - acc[1:-1])) < 0.05 * np.sqrt(np.mean(acc ** 2)) + 1e-3
    # design head-sheave velocity: -(v_di - mean v_d) / (1 + sin gamma), antisymmetric
    np.testing.assert_allclose(tr[:, rigmod.T_XPFD], -tr[:, rigmod.T_XPFD + 1], atol=1e-15)


def test_valve_sign_and_saturation():
    s = load_scenario(SHORT)
    y, tr = run(s, u=(2.0, 0.0), n=200)
    # a positive voltage raises cylinder 1 (chamber a fills) and tightens rope 1
    assert tr[-1, rigmod.T_XP] > 1e-3
    assert tr[-1, rigmod.T_TENSION] > tr[-1, rigmod.T_TENSION + 1] + 50.0
    assert y[-1, CH('chamber_pressure_1a')] > y[0, CH('chamber_pressure_1a')]
    a, _ = run(s, u=(10.0, -10.0), n=100)
    b, _ = run(s, u=(1e3, -1e3), n=100)
    assert np.array_equal(a, b)
    # pressures stay within [0, p_s] even at the end stop
    y, tr = run(s, u=(10.0, 10.0), n=1500)
    ps = s.hydraulics.supply_pressure_pa
    for name in ('chamber_pressure_1a', 'chamber_pressure_1b', 'chamber_pressure_2a',
                 'chamber_pressure_2b'):
        assert np.all(y[:, CH(name)] >= 0.0) and np.all(y[:, CH(name)] <= ps + 1e5)
    assert tr[-1, rigmod.T_XP] == pytest.approx(0.5 * s.cylinders.stroke_m, abs=2e-3)


def test_step_past_end_keeps_drums_still():
    s = load_scenario(SHORT)
    rig = RigModel(s)
    rig.reset()
    while not rig.done:
        rig.step(np.zeros(2))
    assert rig.k == rig.n_steps and rig.done
    pos = rig.truth()['rope_wound_m']
    for _ in range(300):
        y = rig.step(np.zeros(2))
    assert rig.k == rig.n_steps + 300
    np.testing.assert_allclose(rig.truth()['rope_wound_m'], pos, atol=2e-4)
    assert y[CH('hoist_velocity_reference')] == 0.0
    assert y[CH('hoist_phase')] == HoistPhase.IDLE
    assert np.all(np.isfinite(y))


def test_measurement_channels(paper, uncontrolled):
    y, tr = uncontrolled
    k = np.arange(y.shape[0])
    np.testing.assert_array_equal(y[:, CH('sample_index')], k)
    np.testing.assert_allclose(y[:, CH('load_pressure_1')],
                               y[:, CH('chamber_pressure_1a')]
                               - y[:, CH('chamber_pressure_1b')])
    prof = HoistProfile(paper.profile)
    for kk in (0, 7500, 12000, 20000):
        assert y[kk, CH('hoist_velocity_reference')] == prof.velocity_mps(kk * paper.dt_s)
        assert y[kk, CH('hoist_phase')] == int(prof.phase(kk * paper.dt_s))
    # drum encoders see the hoist (4.5 m) to within the radius mismatch and count LSB
    top = int(prof.phase_intervals()[2][1] / paper.dt_s) + 500
    assert y[top, CH('drum_rope_position_1')] == pytest.approx(4.5, abs=5e-3)
    # the drum speed follows the reference
    vd = y[:, CH('drum_rope_velocity_1')]
    vr = y[:, CH('hoist_velocity_reference')]
    assert np.max(np.abs(vd - vr)) < 0.2
    # the rig-side velocity is the derivative of the position (filtered)
    x = y[:, CH('cylinder_position_1')]
    v = y[:, CH('cylinder_velocity_1')]
    drift = (x[-1] - x[1000]) / ((y.shape[0] - 1001) * paper.dt_s)
    assert v[1000:].mean() == pytest.approx(drift, rel=0.05)


@pytest.mark.parametrize('p_l', [0.0, 3.0e6, -2.0e6])
def test_valve_flow_is_exactly_7(paper, p_l):
    """With symmetric chamber pressures the load flow equals (7) for x_v = u / u_max."""
    params = rigmod.pack_params(paper)
    h = paper.hydraulics
    d = paper.design
    for xv in (1.0, 0.3, -0.6):
        x = np.zeros(rigmod.N_DYN)
        x[rigmod.S_PA] = 0.5 * (h.supply_pressure_pa + p_l)
        x[rigmod.S_PB] = 0.5 * (h.supply_pressure_pa - p_l)
        x[rigmod.S_XV] = xv
        dx = np.zeros(rigmod.N_DYN)
        aux = np.zeros(rigmod.N_AUX)
        rigmod._derivatives(x, 0.0, params, np.zeros(2), 0.0, np.zeros(2), dx, aux)
        v0 = 0.5 * h.total_volume_m3
        leak = h.leakage_m3_per_s_pa * p_l
        q_a = dx[rigmod.S_PA] * v0 / h.bulk_modulus_pa + leak
        q_b = -dx[rigmod.S_PB] * v0 / h.bulk_modulus_pa + leak
        q_l = 0.5 * (q_a + q_b)
        expect = xv * d['rated_flow_m3_per_s'] * np.sqrt(
            (d['supply_pressure_pa'] - np.sign(xv) * p_l) / d['rated_pressure_drop_pa'])
        assert q_l == pytest.approx(expect, rel=1e-9)
        assert q_a == pytest.approx(q_b, rel=1e-9)


def test_frame_mode_couples_the_cylinders():
    """A valve step on cylinder 1 shakes cylinder 2 through the frame (d_21 of (4))."""
    base = load_scenario(SHORT)
    _, tr_c = run(base, u=(3.0, 0.0), n=300)
    _, tr_0 = run(base.replace({'structure.participation': [1.0, 0.0]}), u=(3.0, 0.0), n=300)
    a_c = tr_c[:, rigmod.T_AP + 1]
    a_0 = tr_0[:, rigmod.T_AP + 1]
    assert np.std(a_c) > 3 * np.std(a_0)
    assert np.max(np.abs(tr_c[:, rigmod.T_ZF])) > 1e-5


def test_sheave_friction_switches_with_rope_direction(paper, uncontrolled):
    _, tr = uncontrolled
    prof = HoistProfile(paper.profile)
    iv = prof.phase_intervals()
    ta = paper.profile.accel_time_s
    k = lambda t: int(t / paper.dt_s)  # noqa: E731
    ff = tr[:, rigmod.T_FRICTION]
    hoist = ff[k(iv[1][1] + ta):k(iv[1][2] - ta)].mean()
    lower = ff[k(iv[3][1] + ta):k(iv[3][2] - ta)].mean()
    coulomb = paper.ropes.sheave_coulomb_n[0]
    assert hoist > 0.8 * coulomb and lower < -0.8 * coulomb
    # stopped: the sheave sticks, the friction stays within its Coulomb band
    stop = ff[k(iv[2][1] + 1.0):k(iv[2][2])]
    assert np.all(np.abs(stop) <= coulomb * 1.05)


def test_valve_hysteresis_play():
    s = load_scenario(SHORT)
    half_v = 0.5 * s.valve.hysteresis_fraction * s.valve.max_voltage_v
    assert half_v > 0
    _, tr_in = run(s, u=(0.9 * half_v, 0.0), n=200)
    _, tr_0 = run(s, u=(0.0, 0.0), n=200)
    assert np.array_equal(tr_in, tr_0)               # inside the play: the spool stays put
    _, tr_out = run(s, u=(half_v + 0.1, 0.0), n=200)
    assert tr_out[-1, rigmod.T_XV] == pytest.approx(0.1 / s.valve.max_voltage_v, rel=1e-3)


def test_rope_stiffer_when_short(paper):
    """k = EA / l follows the free length: a cylinder push tightens a short rope more."""
    def push_stiffness(t_s):
        rig = RigModel(paper)
        rig.reset()
        while rig.t_s < t_s - 1e-9:
            rig.step(np.zeros(2))
        t0 = rig.truth()
        for _ in range(20):
            rig.step(np.array([1.5, 0.0]))
        t1 = rig.truth()
        dx = t1['cylinder_position_m'][0] - t0['cylinder_position_m'][0]
        df = t1['tension_n'][0] - t0['tension_n'][0]
        assert dx > 1e-4
        return df / dx

    iv = HoistProfile(paper.profile).phase_intervals()
    bottom = push_stiffness(iv[0][2] - 1.0)          # idle at the bottom
    top = push_stiffness(iv[2][1] + 2.0)             # stopped at the top
    assert top > 1.8 * bottom > 0.0               # 4.8e5 vs 2.1e5 N/m here
