"""Scenario: every parameter of the simulated rig, loaded from one YAML file and validated once.

A scenario is a tree of frozen dataclasses, one per physical subsystem, aggregated in
:class:`Scenario`. The numbers live only in the YAML files of ``hoist_msgs_py/scenarios/``
(``paper_rig.yaml`` is the default, the paper's rig); the dataclasses hold no defaults, so a
missing key is an error, as is an unknown one. See ``docs/rig-model.md`` for the meaning and
the source of every value.

A YAML file may start with ``base: other.yaml`` (a path relative to the file): the other
file is loaded first and this file's keys replace its keys (deep merge). ``short.yaml`` uses
it to shorten the profile of ``paper_rig.yaml`` for CI.

Overrides are dotted keys, ``{'profile.hoist_height_m': 0.3, 'sim.substeps': 8}``, applied
after the file and validated like it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Tuple, Type, Union

import yaml

__all__ = [
    'ScenarioError', 'Hydraulics', 'Valve', 'Cylinders', 'Ropes', 'Drums', 'Conveyance',
    'Structure', 'Disturbances', 'Sensors', 'ProfileParams', 'Sim', 'Scenario', 'load_scenario',
    'load_named_scenario', 'load_yaml_file', 'NAMED_SCENARIOS', 'DEFAULT_SCENARIO',
    'MAX_INPUT_DELAY',
]

#: File name of the packaged default scenario (the paper's rig).
DEFAULT_SCENARIO = 'paper_rig.yaml'

#: Largest valve.input_delay_samples (the size of the rig kernel's command buffer).
MAX_INPUT_DELAY = 8


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message names the dotted parameter."""


# Rules a field can carry in its metadata ('rule'); each is (predicate, text).
_RULES = {
    'gt0': (lambda v: v > 0, 'must be > 0'),
    'ge0': (lambda v: v >= 0, 'must be >= 0'),
    'unit': (lambda v: 0 <= v <= 1, 'must be within [0, 1]'),
    'open_unit': (lambda v: 0 < v < 1, 'must be within (0, 1)'),
    'any': (lambda v: True, ''),
}


def _p(rule: str = 'gt0', pair: bool = False, integer: bool = False, doc: str = '') -> Any:
    """Declare a scenario parameter with its validation rule (no default value)."""
    return field(metadata={'rule': rule, 'pair': pair, 'integer': integer, 'doc': doc})


@dataclass(frozen=True)
class Hydraulics:
    """Cylinder chambers and supply (Table 2)."""

    piston_area_m2: float = _p(doc='A_p, effective piston area (both sides, double rod)')
    total_volume_m3: float = _p(doc='V_t, total volume of both chambers and lines')
    bulk_modulus_pa: float = _p(doc='beta_e, effective bulk modulus')
    leakage_m3_per_s_pa: float = _p('ge0', doc='C_tl, internal cross-piston leakage')
    supply_pressure_pa: float = _p(doc='p_s, supply pressure')
    tank_pressure_pa: float = _p('ge0', doc='p_t, return (tank) pressure, lower bound')
    min_volume_fraction: float = _p('open_unit', doc='floor of a chamber volume, x V_t/2')


@dataclass(frozen=True)
class Valve:
    """Critically centred servo valve, orifice law (6) scaled by the rated point of (7)."""

    rated_flow_m3_per_s: float = _p(doc='Q_r, rated load flow at Delta p_r')
    rated_pressure_drop_pa: float = _p(doc='Delta p_r, valve pressure drop at Q_r')
    max_voltage_v: float = _p(doc='u_max; the valve saturates beyond it')
    bandwidth_hz: float = _p(doc='natural frequency of the second-order spool dynamics')
    damping_ratio: float = _p(doc='damping ratio of the spool dynamics')
    null_bias_v: Tuple[float, float] = _p('any', pair=True, doc='null offset per valve')
    linear_region_pa: float = _p(doc='orifice law linearised below this pressure drop')
    hysteresis_fraction: float = _p('unit', doc='width of the input play, fraction of u_max')
    dead_zone_fraction: float = _p('ge0', doc='spool overlap: no flow while |x_v| is below '
                                   'it, fraction of full opening (0: critically centred)')
    input_delay_samples: int = _p('ge0', integer=True,
                                  doc='whole samples between a command and its application '
                                      '(transport / computation delay; 0: none)')


@dataclass(frozen=True)
class Cylinders:
    """The two vertical tension cylinders with their head sheaves (4)."""

    moving_mass_kg: float = _p(doc='m_i, rod + head sheave moving mass')
    damping_n_s_per_m: float = _p('ge0', doc='B_p, viscous damping')
    stroke_m: float = _p(doc='total usable stroke; end stops at +-stroke/2')
    end_stop_stiffness_n_per_m: float = _p(doc='stiffness of the end stops')
    end_stop_damping_n_s_per_m: float = _p('ge0', doc='damping of the end stops')
    seal_coulomb_n: float = _p('ge0', doc='seal Coulomb (sliding) friction')
    seal_static_n: float = _p('ge0', doc='seal break-away friction (Stribeck peak)')
    stribeck_velocity_mps: float = _p(doc='Stribeck velocity of the seal friction')
    seal_bristle_stiffness_n_per_m: float = _p(doc='LuGre sigma_0 of the seals')
    seal_bristle_damping_n_s_per_m: float = _p('ge0', doc='LuGre sigma_1 of the seals')


@dataclass(frozen=True)
class Ropes:
    """Two 6 mm steel ropes over the head sheaves (1)-(3)."""

    ea_n: Tuple[float, float] = _p(pair=True, doc='true axial stiffness E A of each rope')
    nominal_ea_n: float = _p(doc='E A the design model knows')
    damping_time_s: float = _p('ge0', doc='tau_r, material damping F = EA/l (e + tau_r de/dt)')
    sin_gamma: float = _p('open_unit', doc='sin of the catenary angle gamma')
    catenary_length_m: float = _p(doc='drum-to-sheave length, catenary side')
    vertical_length_m: float = _p(doc='sheave-to-conveyance length at sample 0')
    sheave_mass_kg: float = _p(doc='head sheave inertia J/R^2 seen by the rope')
    sheave_coulomb_n: Tuple[float, float] = _p('ge0', pair=True,
                                               doc='Coulomb friction of each sheave (as F_f)')
    sheave_viscous_n_s_per_m: float = _p('ge0', doc='viscous friction of the sheave bearing')
    sheave_bristle_stiffness_n_per_m: float = _p(doc='LuGre sigma_0, rope on sheave')
    sheave_bristle_damping_n_s_per_m: float = _p('ge0', doc='LuGre sigma_1, rope on sheave')


@dataclass(frozen=True)
class Drums:
    """The two winding drums on closed speed loops (encoder feedback)."""

    nominal_radius_m: float = _p(doc='drum radius the encoders scale with (Table 1: 0.4 m dia)')
    radius_m: Tuple[float, float] = _p(pair=True, doc='true effective winding radius')
    speed_loop_bandwidth_hz: Tuple[float, float] = _p(pair=True,
                                                      doc='closed-loop natural frequency')
    speed_loop_damping_ratio: float = _p(doc='closed-loop damping ratio of the PI loops')
    equivalent_mass_kg: float = _p(doc='drum + drive inertia referred to the rope, J/r^2')
    ripple_fraction: float = _p('ge0', doc='speed ripple amplitude, fraction of speed')
    ripple_per_rev: float = _p('ge0', doc='speed ripple cycles per drum revolution')


@dataclass(frozen=True)
class Conveyance:
    """The 200 kg conveyance on both ropes, in four flexible guides."""

    mass_kg: float = _p(doc='M, hoisting weight (Table 1)')
    tilt_inertia_kg_m2: float = _p(doc='J_c about the axis normal to the rope plane')
    rope_half_spacing_m: float = _p(doc='a, rope attachments at +-a from the centre')
    tilt_stiffness_n_m_per_rad: float = _p('ge0', doc='K_theta of the guides')
    tilt_damping_n_m_s_per_rad: float = _p('ge0', doc='C_theta of the guides')
    vertical_damping_n_s_per_m: float = _p('ge0', doc='viscous guide damping, vertical')
    guide_coulomb_n: Tuple[float, float] = _p('ge0', pair=True,
                                              doc='guide friction on the rope-1 / rope-2 side')
    guide_bristle_stiffness_n_per_m: float = _p(doc='LuGre sigma_0 of the guide shoes')
    guide_bristle_damping_n_s_per_m: float = _p('ge0', doc='LuGre sigma_1 of the guides')


@dataclass(frozen=True)
class Structure:
    """The frame mode on which both cylinders stand (couples them: d_12, d_21 of (4))."""

    modal_mass_kg: float = _p(doc='modal mass of the frame mode')
    frequency_hz: float = _p(doc='natural frequency of the frame mode')
    damping_ratio: float = _p('ge0', doc='modal damping ratio')
    participation: Tuple[float, float] = _p('any', pair=True,
                                            doc='mode shape at cylinder 1 and 2')


@dataclass(frozen=True)
class Disturbances:
    """Airflow on the conveyance (seeded gusts) and rope vibration."""

    air_density_kg_m3: float = _p(doc='rho_air')
    drag_area_m2: float = _p('ge0', doc='C_d times frontal area of the conveyance')
    mean_airflow_mps: float = _p('any', doc='mean vertical airflow, up positive')
    gust_std_mps: float = _p('ge0', doc='standard deviation of the gust velocity')
    gust_time_constant_s: float = _p(doc='correlation time of the gusts (Ornstein-Uhlenbeck)')
    pressure_centre_offset_m: float = _p('any', doc='centre of pressure offset towards rope 1')
    catenary_damping_ratio: float = _p('ge0', doc='damping ratio of the catenary string mode')
    catenary_rms_m: float = _p('ge0', doc='rms transverse amplitude of that mode (seeded)')
    rope_mass_per_m_kg: float = _p(doc='mass per length of the rope (string mode)')


@dataclass(frozen=True)
class Sensors:
    """Transducers and the 16-bit DAQ (PCI-1716), 1 kHz."""

    adc_bits: int = _p(integer=True, doc='ADC resolution')
    adc_span_v: float = _p(doc='ADC input span (+-10 V: 20 V)')
    signal_span_v: float = _p(doc='conditioned signal span (2-10 V: 8 V)')
    tension_full_scale_n: float = _p(doc='load cell range, 0..FS')
    tension_noise_n: float = _p('ge0', doc='load cell + conditioner noise, 1 sigma')
    tension_filter_hz: float = _p('ge0', doc='first-order low-pass of the tension chain '
                                  '(load cell, transmitter, conditioner); 0: none')
    pressure_full_scale_pa: float = _p(doc='pressure transducer range, 0..FS')
    pressure_noise_pa: float = _p('ge0', doc='pressure noise, 1 sigma')
    position_range_m: float = _p(doc='displacement transducer range, centred')
    position_noise_m: float = _p('ge0', doc='displacement noise, 1 sigma')
    velocity_filter_hz: float = _p(doc='cut-off of the rig-side velocity filter')
    encoder_counts_per_rev: int = _p(integer=True, doc='drum encoder counts per revolution')
    drum_velocity_filter_hz: float = _p(doc='cut-off of the drum speed filter')


@dataclass(frozen=True)
class ProfileParams:
    """Six-stage hoisting velocity profile (Figure 4 is lost: see docs/rig-model.md)."""

    idle_start_s: float = _p('ge0', doc='idle before hoisting')
    hoist_height_m: float = _p(doc='hoisting height (Table 1: 4.5 m)')
    peak_speed_mps: float = _p(doc='constant-speed stage velocity')
    accel_time_s: float = _p(doc='duration of each acceleration / deceleration stage')
    stop_s: float = _p('ge0', doc='stop at the top')
    idle_end_s: float = _p('ge0', doc='idle after lowering')


@dataclass(frozen=True)
class Sim:
    """Sampling and integration."""

    dt_s: float = _p(doc='sample period (the paper: 1 ms)')
    substeps: int = _p(integer=True, doc='RK4 substeps per sample')
    seed: int = _p('ge0', integer=True, doc='seed of every random number')
    gravity_mps2: float = _p(doc='g')


_SECTIONS = (
    ('hydraulics', Hydraulics), ('valve', Valve), ('cylinders', Cylinders), ('ropes', Ropes),
    ('drums', Drums), ('conveyance', Conveyance), ('structure', Structure),
    ('disturbances', Disturbances), ('sensors', Sensors), ('profile', ProfileParams),
    ('sim', Sim),
)


@dataclass(frozen=True)
class Scenario:
    """All parameters of one simulated rig.

    Build it with :func:`load_scenario`; every value has been validated.
    """

    hydraulics: Hydraulics
    valve: Valve
    cylinders: Cylinders
    ropes: Ropes
    drums: Drums
    conveyance: Conveyance
    structure: Structure
    disturbances: Disturbances
    sensors: Sensors
    profile: ProfileParams
    sim: Sim
    name: str = 'scenario'

    @property
    def seed(self) -> int:
        """Seed of all randomness of a run (``sim.seed``)."""
        return self.sim.seed

    @property
    def dt_s(self) -> float:
        """Sample period in seconds (``sim.dt_s``)."""
        return self.sim.dt_s

    @property
    def rope_free_length_m(self) -> float:
        r"""Nominal free (unstretched) length of each rope, drum to conveyance, at sample 0.

        .. math:: L_0 = (L_c + L_{v,0}) / (1 + F_0 / EA), \quad F_0 = M g / 2
        """
        f0 = 0.5 * self.conveyance.mass_kg * self.sim.gravity_mps2
        lengths = self.ropes.catenary_length_m + self.ropes.vertical_length_m
        return lengths / (1.0 + f0 / self.ropes.nominal_ea_n)

    @property
    def design(self) -> Dict[str, float]:
        """Nominal design-model values that observers and controllers may know."""
        return {
            'piston_area_m2': self.hydraulics.piston_area_m2,
            'moving_mass_kg': self.cylinders.moving_mass_kg,
            'damping_n_s_per_m': self.cylinders.damping_n_s_per_m,
            'leakage_m3_per_s_pa': self.hydraulics.leakage_m3_per_s_pa,
            'total_volume_m3': self.hydraulics.total_volume_m3,
            'bulk_modulus_pa': self.hydraulics.bulk_modulus_pa,
            'supply_pressure_pa': self.hydraulics.supply_pressure_pa,
            'rated_pressure_drop_pa': self.valve.rated_pressure_drop_pa,
            'rated_flow_m3_per_s': self.valve.rated_flow_m3_per_s,
            'max_voltage_v': self.valve.max_voltage_v,
            'sin_gamma': self.ropes.sin_gamma,
            'rope_ea_n': self.ropes.nominal_ea_n,
            'rope_free_length_m': self.rope_free_length_m,
            'stroke_m': self.cylinders.stroke_m,
            'gravity_mps2': self.sim.gravity_mps2,
            'nominal_drum_radius_m': self.drums.nominal_radius_m,
        }

    def to_dict(self) -> Dict[str, Any]:
        """Return the scenario as a JSON-able dict (sections of plain values)."""
        out: Dict[str, Any] = {'name': self.name}
        for name, _ in _SECTIONS:
            sec = getattr(self, name)
            out[name] = {f.name: (list(v) if isinstance(v := getattr(sec, f.name), tuple)
                                  else v) for f in fields(sec)}
        return out

    def replace(self, overrides: Mapping[str, Any]) -> 'Scenario':
        """Return a copy with dotted-key overrides applied and validated."""
        data = self.to_dict()
        _apply_overrides(data, overrides)
        return _build(data, self.name)


def _check_value(dotted: str, value: Any, meta: Mapping[str, Any]) -> Any:
    """Validate and normalise one parameter value."""
    if meta['pair']:
        if (not isinstance(value, (list, tuple)) or len(value) != 2):
            raise ScenarioError(f'{dotted} must be a list of two numbers (got {value!r})')
        return tuple(_check_scalar(f'{dotted}[{j}]', v, meta) for j, v in enumerate(value))
    return _check_scalar(dotted, value, meta)


def _check_scalar(dotted: str, value: Any, meta: Mapping[str, Any]) -> Any:
    if isinstance(value, bool):
        raise ScenarioError(f'{dotted} must be a number (got {value!r})')
    if isinstance(value, str):
        # PyYAML (YAML 1.1) reads 6.9e8 without a decimal point as a string.
        try:
            value = float(value)
        except ValueError:
            raise ScenarioError(f'{dotted} must be a number (got {value!r})') from None
    if meta['integer']:
        if not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ScenarioError(f'{dotted} must be an int (got {value!r})')
        if dotted.endswith('substeps') and value < 1:
            raise ScenarioError(f'{dotted} must be >= 1 (got {value!r})')
    else:
        if not isinstance(value, (int, float)):
            raise ScenarioError(f'{dotted} must be a number (got {value!r})')
        value = float(value)
        if not math.isfinite(value):
            raise ScenarioError(f'{dotted} must be finite (got {value!r})')
    pred, text = _RULES[meta['rule']]
    if not pred(value):
        raise ScenarioError(f'{dotted} {text} (got {value!r})')
    return value


def _build(data: Mapping[str, Any], name: str) -> Scenario:
    """Build and validate a Scenario from a nested dict."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f'scenario must be a mapping of sections (got {type(data).__name__})')
    known = {s for s, _ in _SECTIONS} | {'name'}
    for key in data:
        if key not in known:
            raise ScenarioError(f'{key} is not a scenario section; sections are '
                                f'{", ".join(s for s, _ in _SECTIONS)}')
    sections = {}
    for sec_name, cls in _SECTIONS:
        raw = data.get(sec_name)
        if not isinstance(raw, Mapping):
            raise ScenarioError(f'{sec_name} section is missing or not a mapping')
        names = {f.name for f in fields(cls)}
        for key in raw:
            if key not in names:
                raise ScenarioError(f'{sec_name}.{key} is not a parameter; {sec_name} has '
                                    f'{", ".join(sorted(names))}')
        kwargs = {}
        for f in fields(cls):
            dotted = f'{sec_name}.{f.name}'
            if f.name not in raw:
                raise ScenarioError(f'{dotted} is missing')
            kwargs[f.name] = _check_value(dotted, raw[f.name], f.metadata)
        sections[sec_name] = cls(**kwargs)
    scen = Scenario(**sections, name=str(data.get('name', name)))
    _check_relations(scen)
    return scen


def _check_relations(s: Scenario) -> None:
    """Rules that involve more than one parameter."""
    h, c = s.hydraulics, s.cylinders
    if h.tank_pressure_pa >= h.supply_pressure_pa:
        raise ScenarioError(f'hydraulics.tank_pressure_pa must be < hydraulics.'
                            f'supply_pressure_pa (got {h.tank_pressure_pa!r})')
    half_oil = h.total_volume_m3 / (2.0 * h.piston_area_m2)
    if c.stroke_m / 2.0 >= half_oil * (1.0 - h.min_volume_fraction):
        raise ScenarioError(f'cylinders.stroke_m must leave oil in the chambers: stroke/2 < '
                            f'(1 - min_volume_fraction) V_t / (2 A_p) = '
                            f'{half_oil * (1.0 - h.min_volume_fraction):.4g} m '
                            f'(got {c.stroke_m!r})')
    if s.cylinders.seal_static_n < s.cylinders.seal_coulomb_n:
        raise ScenarioError('cylinders.seal_static_n must be >= cylinders.seal_coulomb_n '
                            f'(got {s.cylinders.seal_static_n!r})')
    p = s.profile
    if s.sensors.adc_span_v < s.sensors.signal_span_v:
        raise ScenarioError('sensors.signal_span_v must be <= sensors.adc_span_v '
                            f'(got {s.sensors.signal_span_v!r})')
    if s.valve.dead_zone_fraction >= 0.5:
        raise ScenarioError('valve.dead_zone_fraction must be < 0.5 '
                            f'(got {s.valve.dead_zone_fraction!r})')
    if s.valve.input_delay_samples > MAX_INPUT_DELAY:
        raise ScenarioError(f'valve.input_delay_samples must be <= {MAX_INPUT_DELAY} '
                            f'(got {s.valve.input_delay_samples!r})')
    if 0.0 < s.sensors.tension_filter_hz and s.sensors.tension_filter_hz * s.sim.dt_s > 0.5:
        raise ScenarioError('sensors.tension_filter_hz must be 0 (no filter) or below the '
                            f'Nyquist frequency 1 / (2 sim.dt_s) (got '
                            f'{s.sensors.tension_filter_hz!r})')
    if s.sim.substeps > 1000:
        raise ScenarioError(f'sim.substeps must be <= 1000 (got {s.sim.substeps!r})')
    if p.hoist_height_m >= s.ropes.vertical_length_m:
        raise ScenarioError('profile.hoist_height_m must be < ropes.vertical_length_m (the '
                            f'conveyance would hit the sheave) (got {p.hoist_height_m!r})')


def _deep_merge(base: Dict[str, Any], top: Mapping[str, Any]) -> Dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _deep_merge(dict(out[k]), v)
        else:
            out[k] = v
    return out


def load_yaml_file(path: Union[str, os.PathLike], what: str,
                   error: Type[Exception] = ValueError) -> Any:
    """Return the content of the YAML file ``path``, a ``what`` file (``'scenario'``).

    Raises
    ------
    error
        ``cannot read <what> file '<path>': <why>`` or ``<what> file '<path>' is not valid
        YAML: <where>``.
    """
    p = os.fspath(path)
    try:
        with open(p, encoding='utf-8') as fh:
            return yaml.safe_load(fh)
    except OSError as exc:
        raise error(f'cannot read {what} file {p!r}: {exc.strerror or exc}') from None
    except yaml.YAMLError as exc:
        raise error(f'{what} file {p!r} is not valid YAML: {exc}') from None


def _read_yaml(path: Union[str, os.PathLike], depth: int = 0) -> Dict[str, Any]:
    if depth > 8:
        raise ScenarioError(f'{path}: base files nest too deeply')
    data = load_yaml_file(path, 'scenario', ScenarioError)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError(f'scenario file {os.fspath(path)!r} must hold a mapping')
    base = data.pop('base', None)
    if base is not None:
        base_path = os.path.join(os.path.dirname(os.fspath(path)), str(base))
        data = _deep_merge(_read_yaml(base_path, depth + 1), data)
    return data


def _apply_overrides(data: Dict[str, Any], overrides: Mapping[str, Any]) -> None:
    for key, value in overrides.items():
        parts = str(key).split('.')
        if len(parts) != 2:
            raise ScenarioError(f'override {key!r} must be a dotted key section.parameter')
        sec, par = parts
        if sec not in data or not isinstance(data[sec], dict):
            raise ScenarioError(f'{key} is not a parameter: no section {sec!r}')
        if par not in data[sec]:
            raise ScenarioError(f'{key} is not a parameter of section {sec!r}')
        data[sec][par] = list(value) if isinstance(value, tuple) else value


def packaged_scenario_path(name: str) -> str:
    """Return the path of a scenario file shipped with the package.

    Parameters
    ----------
    name : str
        File name under ``hoist_msgs_py/scenarios``, e.g. ``'short.yaml'`` or
        ``'sensitivity/tension_lag_20hz.yaml'``.
    """
    ref = resources.files('hoist_msgs_py') / 'scenarios' / name
    if not ref.is_file():
        # Run from the repository root, ``hoist_msgs_py`` can resolve to the ament package
        # directory (a namespace package); the module's own directory is the same data.
        ref = Path(__file__).resolve().parent / 'scenarios' / name
    return str(ref)


def _default_path() -> str:
    return packaged_scenario_path(DEFAULT_SCENARIO)


def load_scenario(path: Optional[Union[str, os.PathLike]] = None,
                  overrides: Optional[Mapping[str, Any]] = None) -> Scenario:
    """Load, merge and validate a scenario.

    Parameters
    ----------
    path : str or os.PathLike, optional
        A scenario YAML file; None loads the packaged ``paper_rig.yaml``.
    overrides : dict, optional
        Dotted keys, e.g. ``{'profile.hoist_height_m': 0.3, 'sim.substeps': 8}``.

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    ScenarioError
        If the file cannot be read, a key is unknown or missing, or a value breaks its rule;
        the message names the dotted parameter and the rule.
    """
    p = _default_path() if path is None else os.fspath(path)
    data = _read_yaml(p)
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    if overrides:
        _apply_overrides(data, overrides)
    name = data.pop('name', os.path.splitext(os.path.basename(p))[0])
    return _build(data, name)


#: Short names of packaged scenarios the benchmarks and tools take instead of a path.
NAMED_SCENARIOS = {'paper': DEFAULT_SCENARIO, 'short': 'short.yaml'}


def load_named_scenario(name: str) -> Scenario:
    """Load a packaged scenario by short name (:data:`NAMED_SCENARIOS`), else a YAML path.

    Raises
    ------
    ScenarioError
        As :func:`load_scenario`, for a path that is not a valid scenario file.
    """
    if name in NAMED_SCENARIOS:
        return load_scenario(packaged_scenario_path(NAMED_SCENARIOS[name]))
    return load_scenario(name)
