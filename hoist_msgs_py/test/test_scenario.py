import json
import os

import pytest

from hoist_msgs_py.scenario import ScenarioError, load_scenario

DESIGN_KEYS = {
    'piston_area_m2', 'moving_mass_kg', 'damping_n_s_per_m', 'leakage_m3_per_s_pa',
    'total_volume_m3', 'bulk_modulus_pa', 'supply_pressure_pa', 'rated_pressure_drop_pa',
    'rated_flow_m3_per_s', 'max_voltage_v', 'sin_gamma', 'rope_ea_n', 'rope_free_length_m',
    'stroke_m', 'gravity_mps2', 'nominal_drum_radius_m',
}

SCEN_DIR = os.path.join(os.path.dirname(__file__), '..', 'hoist_msgs_py', 'scenarios')


def test_default_loads_table2_verbatim():
    s = load_scenario()
    assert s.name == 'paper_rig'
    assert s.hydraulics.piston_area_m2 == 1.88e-3
    assert s.hydraulics.total_volume_m3 == 0.38e-3
    assert s.hydraulics.bulk_modulus_pa == 6.9e8
    assert s.hydraulics.leakage_m3_per_s_pa == 6.9e-13
    assert s.hydraulics.supply_pressure_pa == 15e6
    assert s.cylinders.moving_mass_kg == 110.0
    assert s.cylinders.damping_n_s_per_m == 25000.0
    assert s.valve.rated_pressure_drop_pa == 21e6
    assert s.valve.rated_flow_m3_per_s == pytest.approx(30e-3 / 60.0)
    assert s.valve.max_voltage_v == 10.0
    assert s.profile.hoist_height_m == 4.5
    assert s.conveyance.mass_kg == 200.0
    assert s.dt_s == 1e-3
    assert isinstance(s.seed, int)


def test_design_keys_exact_and_values():
    s = load_scenario()
    d = s.design
    assert set(d) == DESIGN_KEYS
    assert all(isinstance(v, float) for v in d.values())
    assert d['sin_gamma'] == s.ropes.sin_gamma
    # free length: geometric length shortened by the static stretch at M g / 2
    f0 = 0.5 * 200.0 * d['gravity_mps2']
    geo = s.ropes.catenary_length_m + s.ropes.vertical_length_m
    assert d['rope_free_length_m'] == pytest.approx(geo / (1 + f0 / d['rope_ea_n']))
    assert d['rope_free_length_m'] < geo


def test_to_dict_is_json_and_round_trips(tmp_path):
    s = load_scenario()
    d = s.to_dict()
    text = json.dumps(d)
    assert 'supply_pressure_pa' in text
    import yaml
    p = tmp_path / 'copy.yaml'
    p.write_text(yaml.safe_dump(d))
    assert load_scenario(p) == s


def test_short_scenario_inherits_and_is_short():
    from hoist_plant.profile import HoistProfile
    s = load_scenario(os.path.join(SCEN_DIR, 'short.yaml'))
    base = load_scenario()
    assert s.name == 'short'
    assert s.hydraulics == base.hydraulics
    assert 2.5 < HoistProfile(s.profile).duration_s < 4.0


def test_overrides_apply_and_validate():
    s = load_scenario(overrides={'profile.hoist_height_m': 0.3, 'sim.substeps': 8,
                                 'drums.radius_m': (0.2, 0.2)})
    assert s.profile.hoist_height_m == 0.3
    assert s.sim.substeps == 8
    assert s.drums.radius_m == (0.2, 0.2)
    s2 = s.replace({'sim.seed': 7})
    assert s2.seed == 7 and s2.profile.hoist_height_m == 0.3


@pytest.mark.parametrize('key, value, words', [
    ('hydraulics.supply_pressure_pa', -1.0, ['hydraulics.supply_pressure_pa', '> 0', '-1.0']),
    ('hydraulics.piston_area_m2', -1e-3, ['hydraulics.piston_area_m2', '> 0']),
    ('sim.dt_s', 0.0, ['sim.dt_s', '> 0']),
    ('sim.substeps', 0, ['sim.substeps', '>= 1']),
    ('sim.seed', 1.5, ['sim.seed', 'int']),
    ('sim.seed', 'abc', ['sim.seed']),
    ('ropes.sin_gamma', 1.5, ['ropes.sin_gamma', '(0, 1)']),
    ('drums.radius_m', [0.2], ['drums.radius_m', 'two']),
    ('drums.radius_m', [0.2, -0.2], ['drums.radius_m[1]', '> 0']),
    ('hydraulics.leakage_m3_per_s_pa', float('nan'), ['leakage', 'finite']),
    ('valve.max_voltage_v', True, ['valve.max_voltage_v', 'number']),
    ('cylinders.stroke_m', 0.5, ['cylinders.stroke_m', 'oil']),
    ('profile.hoist_height_m', 6.0, ['profile.hoist_height_m', 'vertical_length_m']),
])
def test_invalid_values_name_the_parameter(key, value, words):
    with pytest.raises(ScenarioError) as err:
        load_scenario(overrides={key: value})
    for w in words:
        assert w in str(err.value)
    assert isinstance(err.value, ValueError)


def test_unknown_keys_are_refused(tmp_path):
    with pytest.raises(ScenarioError, match='hydraulics.bogus'):
        load_scenario(overrides={'hydraulics.bogus': 1.0})
    with pytest.raises(ScenarioError, match='nosection'):
        load_scenario(overrides={'nosection.x': 1.0})
    p = tmp_path / 'bad.yaml'
    p.write_text(f'base: {os.path.abspath(os.path.join(SCEN_DIR, "paper_rig.yaml"))}\n'
                 'valve:\n  colour: 3\n')
    with pytest.raises(ScenarioError, match='valve.colour is not a parameter'):
        load_scenario(p)
    p.write_text(f'base: {os.path.abspath(os.path.join(SCEN_DIR, "paper_rig.yaml"))}\n'
                 'extras:\n  a: 1\n')
    with pytest.raises(ScenarioError, match='extras is not a scenario section'):
        load_scenario(p)


def test_missing_key_and_bad_files(tmp_path):
    import yaml
    d = load_scenario().to_dict()
    del d['valve']['bandwidth_hz']
    p = tmp_path / 'missing.yaml'
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(ScenarioError, match='valve.bandwidth_hz is missing'):
        load_scenario(p)
    with pytest.raises(ScenarioError, match='cannot read'):
        load_scenario(tmp_path / 'nope.yaml')
    p.write_text('a: [1, 2\n')
    with pytest.raises(ScenarioError, match='not valid YAML'):
        load_scenario(p)


def test_packaged_scenario_path_finds_the_shipped_files():
    from hoist_msgs_py.scenario import load_scenario, packaged_scenario_path

    assert load_scenario(packaged_scenario_path('short.yaml')).name == 'short'
    assert os.path.isfile(packaged_scenario_path('sensitivity/tension_lag_20hz.yaml'))
    assert not os.path.isfile(packaged_scenario_path('no_such.yaml'))


def test_named_scenarios_are_the_packaged_files_and_a_path_is_a_path():
    from hoist_msgs_py.scenario import load_named_scenario, packaged_scenario_path
    assert load_named_scenario('paper').name == load_scenario().name
    assert load_named_scenario('short').name == 'short'
    path = packaged_scenario_path('short.yaml')
    assert load_named_scenario(path).name == 'short'
    with pytest.raises(ScenarioError):
        load_named_scenario('no_such_scenario.yaml')
