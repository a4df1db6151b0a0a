"""The graph runner's options (one frozen GraphOptions) and its parts' public names.

No ROS graph.
"""

import dataclasses
import importlib
import inspect

import pytest

from hoist_experiments.graph import GraphOptions, GraphOptionsError
from hoist_experiments.graph_processes import GraphError

#: The runner's modules: each exports only what it defines.
PARTS = ('hoist_experiments.graph', 'hoist_experiments.graph_processes',
         'hoist_experiments.graph_params', 'hoist_experiments.graph_watcher')


def test_the_defaults_are_the_runs_defaults():
    o = GraphOptions()
    assert (o.seed, o.timing, o.progress, o.namespace, o.executor, o.max_steps, o.prefer) == (
        None, 'lockstep', True, '/hoist', 'events', 0, 'venv')
    assert (o.env, o.rig_overrides, o.niceness, o.gains) == (None, None, None, None)
    assert (o.layout, o.recorder, o.gc_mode, o.cpu_by_node, o.rig, o.rt_priority) == (
        'composed', 'container', 'freeze', False, 'rig_sim', None)
    assert (o.sim_time, o.live_view_port, o.intra_process, o.scenario_path) == (
        'shared', None, True, None)


def test_options_are_frozen_and_keep_their_own_copy_of_each_mapping():
    overrides = {'command_timeout_s': 0.05}
    env = {'ROS_DOMAIN_ID': '7'}                    # starts no node
    o = GraphOptions(rig_overrides=overrides, env=env)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.layout = 'processes'
    overrides['command_timeout_s'] = 9.0
    assert o.rig_overrides == {'command_timeout_s': 0.05}
    with pytest.raises(TypeError):
        o.rig_overrides['command_timeout_s'] = 1.0
    assert dataclasses.replace(o, layout='processes').layout == 'processes'


@pytest.mark.parametrize('field, value, words', [
    ('layout', 'one', "GraphOptions.layout must be one of composed, processes, got 'one'"),
    ('recorder', 'thread', 'GraphOptions.recorder must be one of container, process'),
    ('timing', 'fast', 'GraphOptions.timing must be one of lockstep, realtime'),
    ('executor', 'multi', 'GraphOptions.executor must be one of events, single_threaded'),
    ('prefer', 'pip', 'GraphOptions.prefer must be one of venv, ament'),
    ('gc_mode', 'never', 'GraphOptions.gc_mode must be one of default, freeze, off'),
    ('rig', 'rig_real', 'GraphOptions.rig must be one of rig_sim, rig_driver'),
    ('sim_time', 'own', 'GraphOptions.sim_time must be one of shared, per-node'),
    ('progress', 'yes', 'GraphOptions.progress must be True or False'),
    ('intra_process', 1, 'GraphOptions.intra_process must be True or False'),
    ('seed', 1.5, 'GraphOptions.seed must be an integer or None'),
    ('seed', True, 'GraphOptions.seed must be an integer or None'),
    ('max_steps', -1, 'GraphOptions.max_steps must be an integer >= 0'),
    ('rt_priority', 100, 'GraphOptions.rt_priority must be an integer in 0..99'),
    ('live_view_port', 70000, 'GraphOptions.live_view_port must be a port in 0..65535'),
    ('namespace', 'a b', 'GraphOptions.namespace must be a ROS namespace'),
    ('namespace', '/', 'GraphOptions.namespace must be a ROS namespace'),
    ('rig_overrides', [('a', 1)], 'GraphOptions.rig_overrides must be a mapping'),
    ('niceness', {'rig': 'high'}, 'GraphOptions.niceness must map process names to integers'),
    ('env', {'PATH': '/bin'}, 'GraphOptions.env must set ROS_DOMAIN_ID to an integer'),
    ('env', {'ROS_DOMAIN_ID': 'x'}, 'GraphOptions.env must set ROS_DOMAIN_ID to an integer'),
])
def test_a_bad_option_is_refused_naming_its_field(field, value, words):
    with pytest.raises(GraphOptionsError) as err:
        GraphOptions(**{field: value})
    assert words in str(err.value)
    assert isinstance(err.value, GraphError) and isinstance(err.value, ValueError)


def test_good_values_at_the_edges_are_taken():
    o = GraphOptions(rt_priority=0, live_view_port=0, namespace='/a/b_2/', seed=0,
                     max_steps=10, niceness={'rig': -5}, timing='realtime')
    assert o.rt_priority == 0 and o.namespace == '/a/b_2/' and o.niceness == {'rig': -5}


@pytest.mark.parametrize('name', PARTS)
def test_each_part_exports_only_what_it_defines(name):
    module = importlib.import_module(name)
    for public in module.__all__:
        obj = getattr(module, public)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            assert obj.__module__ == name, f'{name} re-exports {public} of {obj.__module__}'


def test_no_name_is_exported_by_two_parts():
    seen = {}
    for name in PARTS:
        for public in importlib.import_module(name).__all__:
            assert public not in seen, f'{public}: {seen.get(public)} and {name}'
            seen[public] = name
