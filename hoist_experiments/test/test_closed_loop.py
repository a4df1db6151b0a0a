"""The one compiled closed loop: recording choices, the non-finite stop, chunks, one signature."""

import numpy as np
import pytest

from hoist_experiments.closed_loop import closed_loop, closed_loop_rig, loop_for, record_arrays
from hoist_control.controllers import make_controller, mode_of
from hoist_observers.cdo import Cdo
from hoist_observers.design_model import DesignModel, design_plant_kernel
from hoist_observers.tdo import Tdo


@pytest.fixture(scope='module')
def short_scenario():
    from hoist_msgs_py.scenario import load_scenario, packaged_scenario_path
    return load_scenario(packaged_scenario_path('short.yaml'))


def _setup(scenario, name='mdobc', seed=2):
    """Return a fresh rig, the loop's state arguments (before the records) and the sizes."""
    from hoist_plant.rig import RigModel
    rig = RigModel(scenario, seed=seed)
    y = np.array(rig.reset())
    design = DesignModel.from_scenario_dict(scenario.design)
    tdo, cdo = Tdo(design, dt_s=rig.dt_s), Cdo(design, dt_s=rig.dt_s)
    ctrl = make_controller(name, design, None, rig.dt_s)
    args = [y, rig.state, rig.params, rig.noise, rig.truth_buffer.copy(), tdo.state,
            tdo.kernel_params, cdo.state, cdo.kernel_params, mode_of(name), ctrl.state,
            ctrl.kernel_params, np.zeros(2), np.zeros(2), 10.0]
    return rig, args, int(rig.n_steps), y.shape[0], rig.truth_buffer.shape[0]


def test_chunks_equal_one_call_and_the_difference_record_equals_the_full_one(short_scenario):
    rig, args, n, n_y, n_t = _setup(short_scenario)
    one = record_arrays(n, n_y, n_t, n)
    assert closed_loop_rig(0, n, *args, False, *one) == n
    rig, args, n, n_y, n_t = _setup(short_scenario)
    chunked = record_arrays(n, n_y, n_t, n)
    for k0 in range(0, n, 333):
        closed_loop_rig(k0, min(n, k0 + 333), *args, False, *chunked)
    for a, b in zip(one, chunked):
        assert np.array_equal(a, b)
    rig, args, n, n_y, n_t = _setup(short_scenario)
    diff_only = record_arrays(0, n_y, n_t, n)
    assert closed_loop_rig(0, n, *args, True, *diff_only) == n
    assert np.array_equal(diff_only[-1], one[0][:, 0] - one[0][:, 1])   # F_z1 - F_z2 of y[k]
    assert all(a.size == 0 for a in diff_only[:-1])


def _design_plant_args(n, name='pi'):
    """Return a design-model plant and the loop's arguments before the records."""
    from hoist_observers.design_model import TABLE2_DESIGN, DesignPlant
    m = DesignModel.from_scenario_dict(TABLE2_DESIGN)
    plant = DesignPlant(m, 1e-3, n_steps=n)
    y = np.array(plant.reset())
    tdo, cdo, ctrl = Tdo(m), Cdo(m), make_controller(name, m)
    return plant, [y, plant.state, plant.params, plant.noise, plant.truth_buffer.copy(),
                   tdo.state, tdo.kernel_params, cdo.state, cdo.kernel_params, mode_of(name),
                   ctrl.state, ctrl.kernel_params, np.zeros(2), np.zeros(2), 10.0]


@pytest.mark.parametrize('stop', [True, False])
def test_a_non_finite_tension_difference_stops_the_run_where_asked(stop):
    n = 200
    plant, args = _design_plant_args(n)
    loop = loop_for(design_plant_kernel)
    rec = record_arrays(n, args[0].shape[0], plant.truth_buffer.shape[0], n)
    assert loop(0, 50, *args, stop, *rec) == 50
    plant.state[:] = np.nan                         # y[51] is the first non-finite sample
    assert loop(50, n, *args, stop, *rec) == (51 if stop else n)
    diffs = rec[-1]
    assert np.isfinite(diffs[:51]).all() and np.isnan(diffs[51])
    assert np.isnan(rec[0][51, 0])


def test_a_record_array_shorter_than_the_run_is_refused(short_scenario):
    rig, args, n, n_y, n_t = _setup(short_scenario)
    rec = list(record_arrays(11, n_y, n_t, 0))
    rec[4] = np.empty((10, 2))                      # u[k] for 10 samples, asked for 11
    with pytest.raises(ValueError, match='fewer rows than k1'):
        closed_loop_rig(0, 11, *args, False, *rec)
    with pytest.raises(ValueError, match='fewer rows than k1'):
        closed_loop_rig(0, 11, *args, False, *record_arrays(0, n_y, n_t, 10))


def test_the_rig_model_has_its_cached_loop_and_other_plants_the_generic_one():
    from hoist_plant.rig import rig_step_kernel
    assert loop_for(rig_step_kernel) is closed_loop_rig
    plant, args = _design_plant_args(200)
    rec = record_arrays(200, args[0].shape[0], plant.truth_buffer.shape[0], 0)
    assert loop_for(design_plant_kernel)(0, 200, *args, False, *rec) == 200
    assert np.isfinite(rec[0]).all()
    assert any('design_plant_kernel' in str(sig[0]) for sig in closed_loop.signatures)


def test_offline_and_batch_run_one_compiled_signature(short_scenario):
    """The offline run and the batch pass the same argument types: one compilation."""
    from hoist_experiments.batch import run_rig_metrics
    from hoist_experiments.offline import run_offline
    run_offline(short_scenario, 'pi', seed=1)
    run_rig_metrics(short_scenario, ['none', 'mdobc'], 1)
    assert len(closed_loop_rig.signatures) == 1
