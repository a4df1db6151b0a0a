"""The simulated rig: two valve-controlled tension cylinders, two ropes, two drums, a conveyance.

The physics (every equation and number) is documented in ``docs/rig-model.md``. This module
holds the compiled kernel :func:`rig_step_kernel`, which advances the rig by one sample, and
:class:`RigModel`, a thin Python wrapper around it. The offline runner may call the kernel
directly inside its own compiled loop; :meth:`RigModel.step` does nothing else than call it
with ``noise[k + 1]``, so both give bit-identical numbers.

Caution for callers that compile their own loop around :func:`rig_step_kernel` with
``numba.njit(cache=True)``: numba's cache of the caller does not notice a change of this module
(the kernel is compiled into the caller), so such a cache must be cleared when ``rig.py``
changes, or the loop must not be cached.

Arrays
------
All arrays are float64 and 1-D. Index constants below; ``i`` = rope / cylinder 1 or 2.

``state`` (``N_STATE``); the first ``N_DYN`` entries are integrated (RK4, ``sim.substeps``
substeps per sample), the rest are updated once per sample:

=================  ==============================================================  ======
index              value                                                           unit
=================  ==============================================================  ======
S_XP + i           x_pi, cylinder rod relative to its barrel, up, 0 at mid-stroke   m
S_VP + i           dx_pi/dt                                                         m/s
S_PA + i           p_i1, chamber a (lifting, cap side) pressure                     Pa
S_PB + i           p_i2, chamber b pressure                                         Pa
S_XV + i           x_vi, spool position normalised to its full opening (+-1)        1
S_WV + i           dx_vi/dt                                                         1/s
S_Q + i            q_i, rope moved over sheave i towards the drum (sheave surface)  m
S_QD + i           dq_i/dt                                                          m/s
S_SD + i           s_di, drum angle times nominal radius (what the encoder counts)  m
S_VD + i           v_di, drum speed, nominal radius times omega                     m/s
S_YC               y, conveyance height above its start                             m
S_YCD              dy/dt                                                            m/s
S_TH               theta_c, conveyance tilt (rope-1 side up positive)               rad
S_THD              dtheta_c/dt                                                      rad/s
S_ZF               z_f, frame-mode coordinate (cylinder bases move phi_i z_f)      m
S_ZFD              dz_f/dt                                                          m/s
S_WC + i           w_i, catenary string-mode amplitude                              m
S_WCD + i          dw_i/dt                                                          m/s
S_ZD + i           integral state of drum i's PI speed loop                         m/s
S_ZSH + i          LuGre bristle deflection, rope on head sheave i                  m
S_ZSE + i          LuGre bristle deflection, seals of cylinder i                    m
S_ZG + j           LuGre bristle deflection, guides on the rope-j side              m
S_T                t, time of the current sample k                                  s
S_K                k, the sample index                                              1
S_GUST             gust velocity, held over the current sample                      m/s
S_XM + i           last measured x_pi (velocity filter)                             m
S_VM + i           filtered velocity dx_pi/dt as measured                           m/s
S_EM + i           last encoder reading (drum filter)                               m
S_EVM + i          filtered drum speed as measured                                  m/s
S_PLAY + i         output of the valve's hysteresis play (spool set-point)          1
S_TF + i           tension-chain filter output (``sensors.tension_filter_hz`` > 0)  N
S_UBUF + i M + j   valve command i queued j + 1 samples ago (M = MAX_INPUT_DELAY)   V
=================  ==============================================================  ======

``params`` (``N_PARAMS``): the constants of :func:`pack_params`, one per ``P_*`` index; their
names say what they hold (SI units; derived values documented there). ``params[P_PROF:]`` is
the packed hoisting profile (:func:`hoist_plant.profile.profile_pack`).

``noise_row`` (``N_NOISE``), standard normal draws for one sample: ``N_TENSION + i``,
``N_POSITION + i``, ``N_PRESSURE + 2 i + {0: a, 1: b}``, ``N_GUST``, ``N_CATENARY + i``.

``truth_out`` (``N_TRUTH``): ``T_TENSION + i`` (F_zi, vertical side), ``T_TENSION_CAT + i``
(catenary side), ``T_FRICTION + i`` (F_fi = catenary - vertical), ``T_DELTA + i`` (Delta_i of
(8)), ``T_DH + i`` (d_hi of (8)), ``T_FDOT + i`` (dF_zi/dt), ``T_XP + i``, ``T_VP + i``,
``T_AP + i`` (d^2x_pi/dt^2), ``T_PL + i``, ``T_XPFD + i`` (design-model head-sheave velocity),
``T_YC``, ``T_TH``, ``T_ZF``, ``T_SW + i`` (rope wound in by drum i), ``T_XV + i``,
``T_GUST``, ``T_WC + i``.
"""

from __future__ import annotations

import math
from typing import Dict, Optional, Tuple

import numba
import numpy as np

# measurement channels: the one table (contract order)
from hoist_msgs_py.channels import (N_Y, Y_F1, Y_K, Y_PA1, Y_PA2, Y_PB1, Y_PB2, Y_PHASE, Y_PL1,
                                    Y_SD1, Y_V1, Y_VD1, Y_VREF, Y_XP1)
from hoist_msgs_py.scenario import MAX_INPUT_DELAY, Scenario
from hoist_plant.profile import (HoistProfile, N_PROFILE, profile_pack, profile_phase,
                                 profile_velocity)
from hoist_plant.sensors import adc_lsb, encoder_lsb_m, filter_alpha, quantise

__all__ = ['RigModel', 'rig_step_kernel', 'rig_reset_kernel', 'rope_forces', 'pack_params',
           'N_STATE', 'N_DYN', 'N_PARAMS', 'N_NOISE', 'N_TRUTH', 'N_Y']

# ---- state ------------------------------------------------------------------------------
S_XP, S_VP, S_PA, S_PB, S_XV, S_WV, S_Q, S_QD, S_SD, S_VD = range(0, 20, 2)
S_YC, S_YCD, S_TH, S_THD, S_ZF, S_ZFD = range(20, 26)
S_WC, S_WCD, S_ZD, S_ZSH, S_ZSE, S_ZG = 26, 28, 30, 32, 34, 36
N_DYN = 38
S_T, S_K, S_GUST = 38, 39, 40
S_XM, S_VM, S_EM, S_EVM, S_PLAY = 41, 43, 45, 47, 49
S_TF = 51                # + i: tension-chain filter output (sensors.tension_filter_hz)
S_UBUF = 53              # + i * MAX_INPUT_DELAY + j: valve commands waiting (input delay)
N_STATE = S_UBUF + 2 * MAX_INPUT_DELAY

# ---- parameters -------------------------------------------------------------------------
(P_AP, P_V0, P_BETA, P_CTL, P_PS, P_PT, P_VMIN,
 P_KV, P_UMAX, P_WV, P_ZV, P_BIAS, _P_BIAS2, P_PLIN, P_HYST,
 P_M, P_B, P_XMAX, P_KSTOP, P_CSTOP, P_FSC, P_FSS, P_VSTRIB, P_S0SE, P_S1SE,
 P_EA, _P_EA2, P_TAUR, P_SG, P_LC, P_LV0, P_LC0, _P_LC02, P_LV00, _P_LV02,
 P_MSH, P_FSH, _P_FSH2, P_CSH, P_S0SH, P_S1SH,
 P_R0, P_R, _P_R2, P_KPD, _P_KPD2, P_KID, _P_KID2, P_MD, P_RIPF, P_RIPN,
 P_MC, P_JC, P_A, P_KTH, P_CTH, P_CY, P_FG, _P_FG2, P_S0G, P_S1G,
 P_F0, P_MF, P_KF, P_CF, P_PHI, _P_PHI2, P_FCYL0, _P_FCYL02,
 P_RHO, P_CDA, P_WMEAN, P_GPHI, P_GSIG, P_ECP, P_ZCAT, P_MU, P_QCAT,
 P_DT, P_NSUB, P_G,
 P_LSB_T, P_FS_T, P_SIG_T, P_LSB_P, P_FS_P, P_SIG_P, P_LSB_X, P_HX, P_SIG_X, P_ALPHA_V,
 P_LSB_E, P_ALPHA_E, P_THETA, P_L0, P_ALPHA_T, P_UDELAY, P_DZONE,
 P_NSTEPS, P_PROF) = range(100)
N_PARAMS = P_PROF + N_PROFILE

# ---- noise columns ----------------------------------------------------------------------
N_TENSION, N_POSITION, N_PRESSURE, N_GUST, N_CATENARY = 0, 2, 4, 8, 9
N_NOISE = 11

# ---- truth ------------------------------------------------------------------------------
(T_TENSION, T_TENSION_CAT, T_FRICTION, T_DELTA, T_DH, T_FDOT, T_XP, T_VP, T_AP, T_PL,
 T_XPFD) = range(0, 22, 2)
T_YC, T_TH, T_ZF = 22, 23, 24
T_SW, T_XV = 25, 27
T_GUST = 29
T_WC = 30
N_TRUTH = 32

# ---- auxiliary outputs of the derivative ------------------------------------------------
A_FV, A_FC, A_FDOT, A_ACC, A_SDOT, A_FCYL, A_EV, A_EDV, A_LV = range(0, 18, 2)
N_AUX = 18

#: Truth names returned by :meth:`RigModel.truth`: name -> (first index, count).
TRUTH_FIELDS = {
    'tension_n': (T_TENSION, 2), 'tension_catenary_n': (T_TENSION_CAT, 2),
    'sheave_friction_n': (T_FRICTION, 2), 'delta': (T_DELTA, 2), 'd_h': (T_DH, 2),
    'tension_rate_n_per_s': (T_FDOT, 2), 'cylinder_position_m': (T_XP, 2),
    'cylinder_velocity_mps': (T_VP, 2), 'cylinder_acceleration_mps2': (T_AP, 2),
    'load_pressure_pa': (T_PL, 2), 'head_sheave_velocity_mps': (T_XPFD, 2),
    'conveyance_height_m': (T_YC, 1), 'conveyance_tilt_rad': (T_TH, 1),
    'frame_displacement_m': (T_ZF, 1), 'rope_wound_m': (T_SW, 2), 'spool_position': (T_XV, 2),
    'gust_mps': (T_GUST, 1), 'catenary_amplitude_m': (T_WC, 2),
}


def pack_params(s: Scenario) -> np.ndarray:
    r"""Return the float64 parameter vector of the kernel for scenario ``s``.

    Derived constants (see ``docs/rig-model.md``):

    - valve flow gain :math:`K_v = Q_r \sqrt{2 / \Delta p_r}` per unit spool opening, so that
      the load flow of a symmetric cylinder is exactly (7);
    - unstretched rope lengths :math:`l = L / (1 + F_0 / EA_i)`, :math:`F_0 = M g / 2`;
    - static cylinder force :math:`F_{cyl,0} = m g + F_0 (1 + \sin\gamma)` (the frame mode
      is counted from the deflection it causes);
    - frame stiffness :math:`m_f \omega_f^2`, damping :math:`2 \zeta_f m_f \omega_f`;
    - gust AR(1) coefficient :math:`e^{-T_s/\tau_g}` and innovation
      :math:`\sigma_g \sqrt{1 - e^{-2 T_s/\tau_g}}`;
    - catenary forcing: a held white acceleration of standard deviation
      :math:`\sqrt{4 \zeta \omega_c^3 w_{rms}^2 / T_s}` gives the requested rms amplitude.
    """
    h, v, c, r, d = s.hydraulics, s.valve, s.cylinders, s.ropes, s.drums
    cv, st, ds, se, sim = s.conveyance, s.structure, s.disturbances, s.sensors, s.sim
    p = np.zeros(N_PARAMS)
    g = sim.gravity_mps2
    f0 = 0.5 * cv.mass_kg * g
    p[P_AP] = h.piston_area_m2
    p[P_V0] = 0.5 * h.total_volume_m3
    p[P_BETA] = h.bulk_modulus_pa
    p[P_CTL] = h.leakage_m3_per_s_pa
    p[P_PS] = h.supply_pressure_pa
    p[P_PT] = h.tank_pressure_pa
    p[P_VMIN] = h.min_volume_fraction * 0.5 * h.total_volume_m3
    p[P_KV] = v.rated_flow_m3_per_s * math.sqrt(2.0 / v.rated_pressure_drop_pa)
    p[P_UMAX] = v.max_voltage_v
    p[P_WV] = 2.0 * math.pi * v.bandwidth_hz
    p[P_ZV] = v.damping_ratio
    p[P_BIAS:P_BIAS + 2] = v.null_bias_v
    p[P_PLIN] = v.linear_region_pa
    p[P_HYST] = v.hysteresis_fraction
    p[P_M] = c.moving_mass_kg
    p[P_B] = c.damping_n_s_per_m
    p[P_XMAX] = 0.5 * c.stroke_m
    p[P_KSTOP] = c.end_stop_stiffness_n_per_m
    p[P_CSTOP] = c.end_stop_damping_n_s_per_m
    p[P_FSC] = c.seal_coulomb_n
    p[P_FSS] = c.seal_static_n
    p[P_VSTRIB] = c.stribeck_velocity_mps
    p[P_S0SE] = c.seal_bristle_stiffness_n_per_m
    p[P_S1SE] = c.seal_bristle_damping_n_s_per_m
    p[P_EA:P_EA + 2] = r.ea_n
    p[P_TAUR] = r.damping_time_s
    p[P_SG] = r.sin_gamma
    p[P_LC] = r.catenary_length_m
    p[P_LV0] = r.vertical_length_m
    for i in range(2):
        p[P_LC0 + i] = r.catenary_length_m / (1.0 + f0 / r.ea_n[i])
        p[P_LV00 + i] = r.vertical_length_m / (1.0 + f0 / r.ea_n[i])
    p[P_MSH] = r.sheave_mass_kg
    p[P_FSH:P_FSH + 2] = r.sheave_coulomb_n
    p[P_CSH] = r.sheave_viscous_n_s_per_m
    p[P_S0SH] = r.sheave_bristle_stiffness_n_per_m
    p[P_S1SH] = r.sheave_bristle_damping_n_s_per_m
    p[P_R0] = d.nominal_radius_m
    p[P_R:P_R + 2] = d.radius_m
    for i in range(2):
        wd = 2.0 * math.pi * d.speed_loop_bandwidth_hz[i]
        p[P_KPD + i] = 2.0 * d.speed_loop_damping_ratio * wd
        p[P_KID + i] = wd * wd
    p[P_MD] = d.equivalent_mass_kg
    p[P_RIPF] = d.ripple_fraction
    p[P_RIPN] = d.ripple_per_rev
    p[P_MC] = cv.mass_kg
    p[P_JC] = cv.tilt_inertia_kg_m2
    p[P_A] = cv.rope_half_spacing_m
    p[P_KTH] = cv.tilt_stiffness_n_m_per_rad
    p[P_CTH] = cv.tilt_damping_n_m_s_per_rad
    p[P_CY] = cv.vertical_damping_n_s_per_m
    p[P_FG:P_FG + 2] = cv.guide_coulomb_n
    p[P_S0G] = cv.guide_bristle_stiffness_n_per_m
    p[P_S1G] = cv.guide_bristle_damping_n_s_per_m
    wf = 2.0 * math.pi * st.frequency_hz
    p[P_F0] = f0
    p[P_MF] = st.modal_mass_kg
    p[P_KF] = st.modal_mass_kg * wf * wf
    p[P_CF] = 2.0 * st.damping_ratio * st.modal_mass_kg * wf
    p[P_PHI:P_PHI + 2] = st.participation
    p[P_FCYL0:P_FCYL0 + 2] = c.moving_mass_kg * g + f0 * (1.0 + r.sin_gamma)
    p[P_RHO] = ds.air_density_kg_m3
    p[P_CDA] = ds.drag_area_m2
    p[P_WMEAN] = ds.mean_airflow_mps
    phi = math.exp(-sim.dt_s / ds.gust_time_constant_s)
    p[P_GPHI] = phi
    p[P_GSIG] = ds.gust_std_mps * math.sqrt(1.0 - phi * phi)
    p[P_ECP] = ds.pressure_centre_offset_m
    p[P_ZCAT] = ds.catenary_damping_ratio
    p[P_MU] = ds.rope_mass_per_m_kg
    wc = math.pi / r.catenary_length_m * math.sqrt(f0 / ds.rope_mass_per_m_kg)
    p[P_QCAT] = math.sqrt(4.0 * ds.catenary_damping_ratio * wc ** 3
                          * ds.catenary_rms_m ** 2 / sim.dt_s)
    p[P_DT] = sim.dt_s
    p[P_NSUB] = sim.substeps
    p[P_G] = g
    p[P_LSB_T] = adc_lsb(se.tension_full_scale_n, se)
    p[P_FS_T] = se.tension_full_scale_n
    p[P_SIG_T] = se.tension_noise_n
    p[P_LSB_P] = adc_lsb(se.pressure_full_scale_pa, se)
    p[P_FS_P] = se.pressure_full_scale_pa
    p[P_SIG_P] = se.pressure_noise_pa
    p[P_LSB_X] = adc_lsb(se.position_range_m, se)
    p[P_HX] = 0.5 * se.position_range_m
    p[P_SIG_X] = se.position_noise_m
    p[P_ALPHA_V] = filter_alpha(se.velocity_filter_hz, sim.dt_s)
    p[P_LSB_E] = encoder_lsb_m(se, d.nominal_radius_m)
    p[P_ALPHA_E] = filter_alpha(se.drum_velocity_filter_hz, sim.dt_s)
    p[P_THETA] = s.design['rope_ea_n'] * (1.0 + r.sin_gamma) / s.design['rope_free_length_m']
    p[P_L0] = s.design['rope_free_length_m']
    # sensitivity parameters; their defaults (0) leave the kernel's arithmetic untouched
    p[P_ALPHA_T] = (filter_alpha(se.tension_filter_hz, sim.dt_s)
                    if se.tension_filter_hz > 0.0 else 0.0)
    p[P_UDELAY] = v.input_delay_samples
    p[P_DZONE] = v.dead_zone_fraction
    prof = HoistProfile(s.profile)
    p[P_NSTEPS] = prof.n_steps(sim.dt_s)
    p[P_PROF:P_PROF + N_PROFILE] = profile_pack(s.profile)
    return p


# ---- compiled physics -------------------------------------------------------------------

@numba.njit(cache=True, error_model='numpy')
def _sqrt_orifice(dp: float, plin: float) -> float:
    """Signed square root of an orifice pressure drop, linear below ``plin`` (6)."""
    if dp >= plin:
        return math.sqrt(dp)
    if dp <= -plin:
        return -math.sqrt(-dp)
    return dp / math.sqrt(plin)


@numba.njit(cache=True, error_model='numpy')
def _lugre(v: float, z: float, f_c: float, f_s: float, v_s: float, sigma0: float,
           sigma1: float, sigma2: float, dx: np.ndarray, iz: int) -> float:
    r"""Return the LuGre friction force at sliding velocity ``v``; write dz/dt to dx[iz].

    .. math::

        \dot z = v - \sigma_0 \frac{|v|}{g(v)} z, \quad
        g(v) = F_C + (F_S - F_C) e^{-(v / v_s)^2}, \quad
        F = \sigma_0 z + \sigma_1 \dot z + \sigma_2 v
    """
    gv = f_c
    if f_s > f_c:
        gv += (f_s - f_c) * math.exp(-(v / v_s) ** 2)
    if gv > 1e-9:
        zd = v - sigma0 * abs(v) / gv * z
    else:
        zd = v
        z = 0.0
    dx[iz] = zd
    return sigma0 * z + sigma1 * zd + sigma2 * v


@numba.njit(cache=True, error_model='numpy')
def rope_forces(x: np.ndarray, p: np.ndarray, i: int, sd_w: float
                ) -> Tuple[float, float, float, float, float, float, float]:
    r"""Return the tensions of rope ``i``'s two segments at state ``x`` (docs/rig-model.md, 2).

    Hooke's law (2) per segment, with the rope's own length and material damping
    :math:`\tau_r` (the paper lumps both segments into one stiffness :math:`k_f`):

    .. math::

        F_{ci} = \frac{EA_i}{l_{ci}} (e_{ci} + \tau_r \dot e_{ci}), \quad
        F_{vi} = \frac{EA_i}{l_{vi}} (e_{vi} + \tau_r \dot e_{vi})

    ``sd_w`` is the rate of rope wound in by drum ``i``, m/s. The forces are returned as
    computed, negative when a segment is slack (the caller clamps them at 0).

    Returns
    -------
    (f_v, f_c, l_v, e_v, de_v, l_c, h)
        Vertical and catenary tension, N; the vertical segment's unstretched length, stretch
        and stretch rate; the catenary's unstretched length, m; the sheave height, m.
    """
    sgn = 1.0 - 2.0 * i
    # geometry: sheave height h_i = x_pi + phi_i z_f; rope attachment y +- a theta
    hh = x[S_XP + i] + p[P_PHI + i] * x[S_ZF]
    hd = x[S_VP + i] + p[P_PHI + i] * x[S_ZFD]
    ya = x[S_YC] + sgn * p[P_A] * x[S_TH]
    yad = x[S_YCD] + sgn * p[P_A] * x[S_THD]
    q = x[S_Q + i]
    qd = x[S_QD + i]
    w = x[S_WC + i]
    wd = x[S_WCD + i]
    # catenary side: unstretched l_c = l_c0 + q - s_w, geometric L_c + h sin(gamma) + sag
    lc = p[P_LC0 + i] + q - p[P_R + i] / p[P_R0] * x[S_SD + i]
    kc = math.pi * math.pi / (4.0 * p[P_LC])
    ec = p[P_LC] + p[P_SG] * hh + kc * w * w - lc
    ecd = p[P_SG] * hd + 2.0 * kc * w * wd - qd + sd_w
    fc = p[P_EA + i] / lc * (ec + p[P_TAUR] * ecd)                    # (2), catenary segment
    # vertical side: unstretched l_v = l_v0 - q, geometric L_v0 + h - y_att
    lv = p[P_LV00 + i] - q
    ev = p[P_LV0] + hh - ya - lv
    evd = hd - yad + qd
    fv = p[P_EA + i] / lv * (ev + p[P_TAUR] * evd)                    # (2), vertical segment
    return fv, fc, lv, ev, evd, lc, hh


@numba.njit(cache=True, error_model='numpy')
def _derivatives(x: np.ndarray, t: float, p: np.ndarray, r_sp: np.ndarray, gust: float,
                 fcat: np.ndarray, dx: np.ndarray, aux: np.ndarray) -> None:
    """Right-hand side of the rig's equations of motion (docs/rig-model.md, sections 2-8).

    ``r_sp`` is the spool set-point of each valve (normalised, after saturation and play),
    ``gust`` the held gust velocity and ``fcat`` the held catenary forcing.
    """
    sg = p[P_SG]
    g = p[P_G]
    vref = profile_velocity(t, p[P_PROF:])
    # first the ropes, drums, sheaves and cylinder forces; then the frame mode (it needs the
    # forces of both cylinders), the cylinder accelerations and the conveyance
    fv = aux[A_FV:A_FV + 2]          # scratch views into aux: no allocation per call
    fc = aux[A_FC:A_FC + 2]
    fcyl = aux[A_FCYL:A_FCYL + 2]
    edv = aux[A_EDV:A_EDV + 2]
    ev = aux[A_EV:A_EV + 2]
    lv = aux[A_LV:A_LV + 2]
    sdot = aux[A_SDOT:A_SDOT + 2]
    for i in range(2):
        # drums: PI speed loops (closed-loop natural frequency omega_d, damping zeta_d) on
        # an equivalent mass m_d loaded by the catenary tension, with speed ripple
        vd = x[S_VD + i]
        ev_d = vref - vd
        dx[S_ZD + i] = p[P_KID + i] * ev_d
        ripple = 1.0 + p[P_RIPF] * math.sin(p[P_RIPN] * x[S_SD + i] / p[P_R0] + 2.1 * i)
        sdot[i] = vd * ripple
        dx[S_SD + i] = sdot[i]
        sd_w = p[P_R + i] / p[P_R0] * sdot[i]             # rope wound in, true radius
        fvi, fci, lvi, evi, evd, lc, hh = rope_forces(x, p, i, sd_w)
        fc[i] = fci if fci > 0.0 else 0.0
        # drum load: the change of the catenary pull (the loop integrator holds F_0)
        dx[S_VD + i] = p[P_KPD + i] * ev_d + x[S_ZD + i] \
            - (fc[i] * p[P_R + i] / p[P_R0] - p[P_F0]) / p[P_MD]
        fv[i] = fvi if fvi > 0.0 else 0.0
        ev[i] = evi
        edv[i] = evd
        lv[i] = lvi
        qd = x[S_QD + i]
        w = x[S_WC + i]
        wd = x[S_WCD + i]
        # head sheave: F_c - F_v = Coulomb + viscous bearing friction (the F_f of (1))
        ffr = _lugre(qd, x[S_ZSH + i], p[P_FSH + i], p[P_FSH + i], 1.0, p[P_S0SH],
                     p[P_S1SH], p[P_CSH], dx, S_ZSH + i)
        dx[S_Q + i] = qd
        dx[S_QD + i] = (fc[i] - fv[i] - ffr) / p[P_MSH]      # (1): F_f = F_c - F_z at the sheave
        # catenary string mode: omega_c^2 = pi^2 F_c / (mu L_c^2)
        wc2 = math.pi * math.pi * (fc[i] if fc[i] > 1.0 else 1.0) / (p[P_MU] * p[P_LC] ** 2)
        dx[S_WC + i] = wd
        dx[S_WCD + i] = -wc2 * w - 2.0 * p[P_ZCAT] * math.sqrt(wc2) * wd + fcat[i]
        # servo valve: second-order spool driven towards the torque-motor output r_i
        # (clamped voltage through the hysteresis play, computed once per sample)
        xv = x[S_XV + i]
        wv = p[P_WV]
        dx[S_XV + i] = x[S_WV + i]
        dx[S_WV + i] = wv * wv * (r_sp[i] - xv) - 2.0 * p[P_ZV] * wv * x[S_WV + i]
        if xv > 1.0:
            xv = 1.0
        elif xv < -1.0:
            xv = -1.0
        dzone = p[P_DZONE]
        if dzone > 0.0:
            # overlapped spool: no metering edge opens while |x_v| < dead zone; beyond it the
            # opening grows from 0, rescaled so that full opening still passes Q_r
            if xv > dzone:
                xv = (xv - dzone) / (1.0 - dzone)
            elif xv < -dzone:
                xv = (xv + dzone) / (1.0 - dzone)
            else:
                xv = 0.0
        # chamber flows through the critically centred valve, orifice form (6)
        pa = x[S_PA + i]
        pb = x[S_PB + i]
        plin = p[P_PLIN]
        if xv >= 0.0:
            qa = p[P_KV] * xv * _sqrt_orifice(p[P_PS] - pa, plin)     # (6), P -> A
            qb = p[P_KV] * xv * _sqrt_orifice(pb - p[P_PT], plin)     # (6), B -> T
        else:
            qa = p[P_KV] * xv * _sqrt_orifice(pa - p[P_PT], plin)     # (6), A -> T
            qb = p[P_KV] * xv * _sqrt_orifice(p[P_PS] - pb, plin)     # (6), P -> B
        xp = x[S_XP + i]
        vp = x[S_VP + i]
        leak = p[P_CTL] * (pa - pb)
        va = p[P_V0] + p[P_AP] * xp
        vb = p[P_V0] - p[P_AP] * xp
        if va < p[P_VMIN]:
            va = p[P_VMIN]
        if vb < p[P_VMIN]:
            vb = p[P_VMIN]
        dx[S_PA + i] = p[P_BETA] / va * (qa - p[P_AP] * vp - leak)     # (5), chamber a
        dx[S_PB + i] = p[P_BETA] / vb * (-qb + p[P_AP] * vp + leak)    # (5), chamber b
        # force on the rod from oil, seal friction (Stribeck), damping and end stops
        fs = _lugre(vp, x[S_ZSE + i], p[P_FSC], p[P_FSS], p[P_VSTRIB], p[P_S0SE],
                    p[P_S1SE], 0.0, dx, S_ZSE + i)
        fstop = 0.0
        if xp > p[P_XMAX]:
            fstop = -p[P_KSTOP] * (xp - p[P_XMAX]) - p[P_CSTOP] * vp
        elif xp < -p[P_XMAX]:
            fstop = -p[P_KSTOP] * (xp + p[P_XMAX]) - p[P_CSTOP] * vp
        fcyl[i] = p[P_AP] * (pa - pb) - p[P_B] * vp - fs + fstop
        dx[S_XP + i] = vp
    # frame mode: driven by the reaction of both cylinders on their bases
    zdd = (-p[P_KF] * x[S_ZF] - p[P_CF] * x[S_ZFD]
           - p[P_PHI] * (fcyl[0] - p[P_FCYL0])
           - p[P_PHI + 1] * (fcyl[1] - p[P_FCYL0 + 1])) / p[P_MF]
    dx[S_ZF] = x[S_ZFD]
    dx[S_ZFD] = zdd
    for i in range(2):
        # (4) with (1): m xdd = A P_L - F_z - (F_z + F_f) sin(gamma) - B xd - m g - F_s - m phi zdd
        acc = (fcyl[i] - fv[i] - fc[i] * sg - p[P_M] * g) / p[P_M] - p[P_PHI + i] * zdd
        dx[S_VP + i] = acc
        aux[A_ACC + i] = acc
    # conveyance: vertical and tilt motion in the guides, airflow, guide friction
    a = p[P_A]
    wrel = p[P_WMEAN] + gust - x[S_YCD]
    fair = 0.5 * p[P_RHO] * p[P_CDA] * wrel * abs(wrel)
    fg1 = _lugre(x[S_YCD] + a * x[S_THD], x[S_ZG], p[P_FG], p[P_FG], 1.0, p[P_S0G],
                 p[P_S1G], 0.0, dx, S_ZG)
    fg2 = _lugre(x[S_YCD] - a * x[S_THD], x[S_ZG + 1], p[P_FG + 1], p[P_FG + 1], 1.0,
                 p[P_S0G], p[P_S1G], 0.0, dx, S_ZG + 1)
    ydd = (fv[0] + fv[1] - p[P_MC] * g - fg1 - fg2 - p[P_CY] * x[S_YCD] + fair) / p[P_MC]
    thdd = (a * (fv[0] - fv[1]) - a * (fg1 - fg2) - p[P_KTH] * x[S_TH] - p[P_CTH] * x[S_THD]
            + fair * p[P_ECP]) / p[P_JC]
    dx[S_YC] = x[S_YCD]
    dx[S_YCD] = ydd
    dx[S_TH] = x[S_THD]
    dx[S_THD] = thdd
    # rate of the vertical-side tension, for the truth (analytic)
    for i in range(2):
        sgn = 1.0 - 2.0 * i
        if fv[i] > 0.0:
            hdd = dx[S_VP + i] + p[P_PHI + i] * zdd
            edd = hdd - (ydd + sgn * a * thdd) + dx[S_QD + i]
            lvd = -x[S_QD + i]
            k = p[P_EA + i] / lv[i]
            aux[A_FDOT + i] = k * (edv[i] + p[P_TAUR] * edd) \
                - k * (ev[i] + p[P_TAUR] * edv[i]) * lvd / lv[i]
        else:
            aux[A_FDOT + i] = 0.0


@numba.njit(cache=True, error_model='numpy')
def _measure(state: np.ndarray, params: np.ndarray, noise_row: np.ndarray, aux: np.ndarray,
             y_out: np.ndarray, first: bool) -> None:
    """Sample every sensor at the current state (docs/rig-model.md, section 9)."""
    p = params
    for i in range(2):
        f_chain = aux[A_FV + i]
        if p[P_ALPHA_T] > 0.0:
            # first-order lag of the load cell / transmitter / conditioner chain, ahead of
            # the noise and the ADC; it starts at the true tension (the rig at rest)
            if first:
                f_chain = aux[A_FV + i]
            else:
                f_chain = state[S_TF + i] + p[P_ALPHA_T] * (aux[A_FV + i] - state[S_TF + i])
            state[S_TF + i] = f_chain
        y_out[Y_F1 + i] = quantise(f_chain + p[P_SIG_T] * noise_row[N_TENSION + i],
                                   p[P_LSB_T], 0.0, p[P_FS_T])
        xm = quantise(state[S_XP + i] + p[P_SIG_X] * noise_row[N_POSITION + i],
                      p[P_LSB_X], -p[P_HX], p[P_HX])
        pa = quantise(state[S_PA + i] + p[P_SIG_P] * noise_row[N_PRESSURE + 2 * i],
                      p[P_LSB_P], 0.0, p[P_FS_P])
        pb = quantise(state[S_PB + i] + p[P_SIG_P] * noise_row[N_PRESSURE + 2 * i + 1],
                      p[P_LSB_P], 0.0, p[P_FS_P])
        em = quantise(state[S_SD + i], p[P_LSB_E], -1e9, 1e9)
        if first:
            vm = 0.0
            evm = 0.0
        else:
            vm = state[S_VM + i] + p[P_ALPHA_V] * ((xm - state[S_XM + i]) / p[P_DT]
                                                   - state[S_VM + i])
            evm = state[S_EVM + i] + p[P_ALPHA_E] * ((em - state[S_EM + i]) / p[P_DT]
                                                     - state[S_EVM + i])
        state[S_XM + i] = xm
        state[S_VM + i] = vm
        state[S_EM + i] = em
        state[S_EVM + i] = evm
        y_out[Y_XP1 + i] = xm
        y_out[Y_V1 + i] = vm
        y_out[Y_SD1 + i] = em
        y_out[Y_VD1 + i] = evm
        y_out[Y_PL1 + i] = pa - pb
        if i == 0:
            y_out[Y_PA1] = pa
            y_out[Y_PB1] = pb
        else:
            y_out[Y_PA2] = pa
            y_out[Y_PB2] = pb
    t = state[S_T]
    y_out[Y_VREF] = profile_velocity(t, p[P_PROF:])
    y_out[Y_PHASE] = profile_phase(t, p[P_PROF:])
    y_out[Y_K] = state[S_K]


@numba.njit(cache=True, error_model='numpy')
def _truth(state: np.ndarray, params: np.ndarray, aux: np.ndarray,
           truth_out: np.ndarray) -> None:
    """Fill the truth vector from the state and the auxiliary outputs at the sample."""
    p = params
    sg = p[P_SG]
    vmean = 0.5 * (aux[A_SDOT] + aux[A_SDOT + 1])
    for i in range(2):
        fv = aux[A_FV + i]
        fc = aux[A_FC + i]
        truth_out[T_TENSION + i] = fv
        truth_out[T_TENSION_CAT + i] = fc
        truth_out[T_FRICTION + i] = fc - fv
        truth_out[T_FDOT + i] = aux[A_FDOT + i]
        xpfd = -(aux[A_SDOT + i] - vmean) / (1.0 + sg)                    # design x_pf rate
        truth_out[T_XPFD + i] = xpfd
        vp = state[S_VP + i]
        # theta_i(L_i) = EA_nom (1 + sin gamma) / L_i, L_i = L_0 - s_di (the encoder's wound
        # rope), the design mapping of docs/rig-model.md section 3 (as design_model.theta_i)
        length = p[P_L0] - state[S_SD + i]
        if length < 0.05 * p[P_L0]:
            length = 0.05 * p[P_L0]
        theta = p[P_THETA] * p[P_L0] / length
        # (8) first row: dF_z/dt = theta_i (xd_p - xd_pf) + Delta
        truth_out[T_DELTA + i] = aux[A_FDOT + i] - theta * (vp - xpfd)
        pl = state[S_PA + i] - state[S_PB + i]
        # (8) second row with theta_3 = (1 + sin gamma) / m
        truth_out[T_DH + i] = aux[A_ACC + i] - p[P_AP] / p[P_M] * pl + p[P_B] / p[P_M] * vp \
            + (1.0 + sg) / p[P_M] * fv
        truth_out[T_XP + i] = state[S_XP + i]
        truth_out[T_VP + i] = vp
        truth_out[T_AP + i] = aux[A_ACC + i]
        truth_out[T_PL + i] = pl
        truth_out[T_SW + i] = p[P_R + i] / p[P_R0] * state[S_SD + i]
        truth_out[T_XV + i] = state[S_XV + i]
        truth_out[T_WC + i] = state[S_WC + i]
    truth_out[T_YC] = state[S_YC]
    truth_out[T_TH] = state[S_TH]
    truth_out[T_ZF] = state[S_ZF]
    truth_out[T_GUST] = state[S_GUST]


@numba.njit(cache=True, error_model='numpy')
def _clamp_pressures(x: np.ndarray, p: np.ndarray) -> None:
    """Keep chamber pressures within [p_t, p_s] (cavitation / relief)."""
    for j in range(4):
        idx = S_PA + j
        if x[idx] < p[P_PT]:
            x[idx] = p[P_PT]
        elif x[idx] > p[P_PS]:
            x[idx] = p[P_PS]


@numba.njit(cache=True, error_model='numpy')
def rig_step_kernel(state: np.ndarray, params: np.ndarray, noise_row: np.ndarray,
                    u_v: np.ndarray, y_out: np.ndarray, truth_out: np.ndarray) -> None:
    """Advance the rig by one sample and sample its sensors.

    The valve voltages ``u_v`` are held over the sample (zero-order hold) and clamped to
    +-u_max inside the valve model; the state is integrated with classical RK4 in
    ``sim.substeps`` equal substeps. Gusts (AR(1)) and the catenary forcing are drawn from
    ``noise_row`` and held over the sample.

    Parameters
    ----------
    state : numpy.ndarray
        (N_STATE,) rig state at sample k, mutated to sample k + 1.
    params : numpy.ndarray
        (N_PARAMS,) from :func:`pack_params`.
    noise_row : numpy.ndarray
        (N_NOISE,) standard normal draws of sample k + 1.
    u_v : numpy.ndarray
        (2,) valve voltages, V.
    y_out : numpy.ndarray
        (N_Y,) written with the measurement y[k + 1] in contract order.
    truth_out : numpy.ndarray
        (N_TRUTH,) written with the true values at sample k + 1.
    """
    p = params
    gust = p[P_GPHI] * state[S_GUST] + p[P_GSIG] * noise_row[N_GUST]
    state[S_GUST] = gust
    fcat = np.empty(2)
    fcat[0] = p[P_QCAT] * noise_row[N_CATENARY]
    fcat[1] = p[P_QCAT] * noise_row[N_CATENARY + 1]
    r_sp = np.empty(2)
    nd = int(p[P_UDELAY])
    for i in range(2):
        ui = u_v[i]
        if nd > 0:
            # transport / computation delay: apply the command of nd samples ago (0 V
            # before the first ones arrive), queue this one
            base = S_UBUF + i * MAX_INPUT_DELAY
            ui = state[base + nd - 1]
            for j in range(nd - 1, 0, -1):
                state[base + j] = state[base + j - 1]
            state[base] = u_v[i]
        if ui > p[P_UMAX]:                       # the valve saturates at +-u_max
            ui = p[P_UMAX]
        elif ui < -p[P_UMAX]:
            ui = -p[P_UMAX]
        un = (ui + p[P_BIAS + i]) / p[P_UMAX]
        half = 0.5 * p[P_HYST]
        r = state[S_PLAY + i]                    # hysteresis: play of width h_v
        if un > r + half:
            r = un - half
        elif un < r - half:
            r = un + half
        state[S_PLAY + i] = r
        r_sp[i] = r
    nsub = int(p[P_NSUB])
    h = p[P_DT] / nsub
    t0 = state[S_T]
    x = state[:N_DYN]
    k1 = np.empty(N_DYN)
    k2 = np.empty(N_DYN)
    k3 = np.empty(N_DYN)
    k4 = np.empty(N_DYN)
    xt = np.empty(N_DYN)
    aux = np.empty(N_AUX)
    for j in range(nsub):
        t = t0 + j * h
        _derivatives(x, t, p, r_sp, gust, fcat, k1, aux)
        for n in range(N_DYN):
            xt[n] = x[n] + 0.5 * h * k1[n]
        _derivatives(xt, t + 0.5 * h, p, r_sp, gust, fcat, k2, aux)
        for n in range(N_DYN):
            xt[n] = x[n] + 0.5 * h * k2[n]
        _derivatives(xt, t + 0.5 * h, p, r_sp, gust, fcat, k3, aux)
        for n in range(N_DYN):
            xt[n] = x[n] + h * k3[n]
        _derivatives(xt, t + h, p, r_sp, gust, fcat, k4, aux)
        for n in range(N_DYN):
            x[n] += h / 6.0 * (k1[n] + 2.0 * k2[n] + 2.0 * k3[n] + k4[n])
        _clamp_pressures(x, p)
    state[S_K] += 1.0
    state[S_T] = state[S_K] * p[P_DT]
    _derivatives(x, state[S_T], p, r_sp, gust, fcat, k1, aux)
    _truth(state, p, aux, truth_out)
    _measure(state, p, noise_row, aux, y_out, False)


@numba.njit(cache=True, error_model='numpy')
def rig_reset_kernel(state: np.ndarray, params: np.ndarray, noise_row: np.ndarray,
                     y_out: np.ndarray, truth_out: np.ndarray) -> None:
    """Put the rig at rest in static equilibrium (sample 0) and sample its sensors.

    Conveyance level at its start height, both ropes at :math:`F_0 = M g / 2`, sheaves
    unloaded by friction, cylinders at mid-stroke with :math:`P_L = F_{cyl,0} / A_p`, chamber
    pressures symmetric about :math:`p_s / 2`, valves closed, drums still.
    """
    p = params
    for n in range(N_STATE):
        state[n] = 0.0
    for i in range(2):
        pl0 = p[P_FCYL0 + i] / p[P_AP]
        state[S_PA + i] = 0.5 * (p[P_PS] + pl0)
        state[S_PB + i] = 0.5 * (p[P_PS] - pl0)
    u0 = np.zeros(2)
    fcat = np.zeros(2)
    dx = np.empty(N_DYN)
    aux = np.empty(N_AUX)
    _derivatives(state[:N_DYN], 0.0, p, u0, 0.0, fcat, dx, aux)
    _truth(state, p, aux, truth_out)
    _measure(state, p, noise_row, aux, y_out, True)


class RigModel:
    """The simulated rig, one sample per :meth:`step`.

    Parameters
    ----------
    scenario : Scenario
        The rig's parameters.
    seed : int, optional
        Seed of all randomness (sensor noise, gusts, rope forcing); None uses
        ``scenario.seed``.

    Attributes
    ----------
    state, params : numpy.ndarray
        Kernel arrays (see the module docstring).
    noise : numpy.ndarray
        (n_steps + 1, N_NOISE) standard normals drawn at :meth:`reset` from
        ``numpy.random.Generator(PCG64(seed))``; row k serves sample k. Past the end of the
        profile the rows are reused cyclically.
    truth_buffer : numpy.ndarray
        (N_TRUTH,) true values at the current sample.
    """

    def __init__(self, scenario: Scenario, seed: Optional[int] = None) -> None:
        self.scenario = scenario
        self.seed = int(scenario.seed if seed is None else seed)
        self.profile = HoistProfile(scenario.profile)
        self.dt_s = scenario.dt_s
        self.params = pack_params(scenario)
        self._n_steps = int(self.params[P_NSTEPS])
        self.state = np.zeros(N_STATE)
        self.truth_buffer = np.zeros(N_TRUTH)
        self.noise = np.zeros((self._n_steps + 1, N_NOISE))
        self._y = np.zeros(N_Y)
        self._u = np.zeros(2)
        self._reset_done = False

    @property
    def n_steps(self) -> int:
        """Samples in the profile (steps from sample 0 to the end)."""
        return self._n_steps

    @property
    def k(self) -> int:
        """Index of the current sample."""
        return int(self.state[S_K])

    @property
    def t_s(self) -> float:
        """Time of the current sample, seconds."""
        return float(self.state[S_T])

    @property
    def done(self) -> bool:
        """True once the profile's last sample has been reached."""
        return self.k >= self._n_steps

    def reset(self) -> np.ndarray:
        """Draw the noise, put the rig at rest and return y[0] (contract order)."""
        rng = np.random.Generator(np.random.PCG64(self.seed))
        self.noise = rng.standard_normal((self._n_steps + 1, N_NOISE))
        rig_reset_kernel(self.state, self.params, self.noise[0], self._y, self.truth_buffer)
        self._reset_done = True
        return self._y.copy()

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernels :meth:`reset` and :meth:`step` call.

        Calls each once on scratch arrays of the dtypes and layouts those methods pass (one
        reset and one step at 0 V from it), so that their first call in a run costs no
        compilation; the model itself (state, noise, buffers) is left as it was.
        """
        state = np.zeros_like(self.state)
        noise_row = np.zeros(N_NOISE)
        y = np.zeros_like(self._y)
        truth = np.zeros_like(self.truth_buffer)
        rig_reset_kernel(state, self.params, noise_row, y, truth)
        rig_step_kernel(state, self.params, noise_row, np.zeros_like(self._u), y, truth)

    def step(self, u_v: np.ndarray) -> np.ndarray:
        """Apply the valve voltages ``u_v`` (2,) over one sample and return y[k + 1]."""
        if not self._reset_done:
            raise RuntimeError('RigModel.step called before reset()')
        u = np.asarray(u_v, dtype=np.float64)
        if u.shape != (2,):
            raise ValueError(f'u_v must have shape (2,) (got {u.shape})')
        self._u[:] = u
        row = (self.k + 1) % (self._n_steps + 1)
        rig_step_kernel(self.state, self.params, self.noise[row], self._u, self._y,
                        self.truth_buffer)
        return self._y.copy()

    def truth(self) -> Dict[str, np.ndarray]:
        """Return the true internal values at the current sample (copies)."""
        tb = self.truth_buffer
        out = {}
        for name, (i0, n) in TRUTH_FIELDS.items():
            out[name] = tb[i0:i0 + n].copy() if n > 1 else float(tb[i0])
        return out
