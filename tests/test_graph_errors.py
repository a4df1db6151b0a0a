"""The graph runner names the node that failed and shows its last output."""

import os

import pytest


def test_node_that_dies_at_start_is_named(tmp_path, tiny_scenario, ros_env):
    from hoist_experiments.graph import GraphOptions, run_graph
    from hoist_experiments.graph_processes import GraphError

    with pytest.raises(GraphError) as err:
        run_graph(tiny_scenario, ['no_such_controller'], tmp_path,
                  GraphOptions(progress=False, env=dict(os.environ)))
    text = str(err.value)
    assert "'controller'" in text and 'exited with code 2' in text
    assert 'no_such_controller' in text            # the node's own stderr line


def test_domain_and_discovery_kept_or_set(monkeypatch):
    from hoist_experiments.graph_processes import graph_environment

    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE', raising=False)
    for k in ('HOIST_DDS_TRANSPORT', 'FASTRTPS_DEFAULT_PROFILES_FILE',
              'FASTDDS_DEFAULT_PROFILES_FILE', 'FASTDDS_BUILTIN_TRANSPORTS', 'ROS_STATIC_PEERS'):
        monkeypatch.delenv(k, raising=False)
    env = graph_environment()
    picked = int(env['ROS_DOMAIN_ID'])
    # leased from the machine-wide allocator, and held: its lock file cannot be taken
    import fcntl

    from hoist_msgs_py.domains import DOMAIN_IDS, lock_dir
    assert picked in DOMAIN_IDS
    with open(lock_dir() / f'domain-{picked}.lock', 'rb') as fh:
        with pytest.raises(BlockingIOError):
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    assert int(graph_environment()['ROS_DOMAIN_ID']) == picked     # one lease per runner
    # LOCALHOST, spelled as the packaged UDP loopback profile (no shared memory).
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'].endswith('localhost_udp.xml')
    monkeypatch.setenv('ROS_DOMAIN_ID', '7')       # starts no node
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    env = graph_environment()
    assert env['ROS_DOMAIN_ID'] == '7' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert env['FASTDDS_BUILTIN_TRANSPORTS'] == 'UDPv4'


def test_params_file_layout(tmp_path, tiny_scenario):
    import yaml

    from hoist_experiments.graph_params import node_parameters, write_params_file

    params = node_parameters('mdobc', tiny_scenario, tmp_path / 's.yaml', tmp_path / 'bag',
                             None, 'lockstep')
    assert set(params) == {'recorder', 'tdo', 'cdo', 'controller', 'rig'}
    for name in ('tdo', 'cdo', 'controller'):
        p = params[name]
        assert p['use_sim_time'] is True and p['dt_s'] == tiny_scenario.dt_s
        for key, value in tiny_scenario.design.items():
            assert p[f'design.{key}'] == value
    assert 'use_sim_time' not in params['rig']
    path = write_params_file(tmp_path / 'rig.yaml', '/hoist/rig', params['rig'])
    data = yaml.safe_load(path.read_text())
    assert data['/hoist/rig']['ros__parameters']['timing'] == 'lockstep'


def test_an_existing_bag_is_never_overwritten(tmp_path, tiny_scenario, ros_env):
    from hoist_experiments.graph import GraphOptions, run_graph
    from hoist_experiments.graph_processes import GraphError

    old = tmp_path / 'bags' / 'pi'
    old.mkdir(parents=True)
    (old / 'metadata.yaml').write_text('the only copy of an earlier run\n')
    with pytest.raises(GraphError, match='exists already'):
        run_graph(tiny_scenario, ['pi'], tmp_path,
                  GraphOptions(progress=False, env=dict(os.environ)))
    assert (old / 'metadata.yaml').read_text() == 'the only copy of an earlier run\n'


def test_the_params_files_carry_one_gain_set_to_the_observers_and_the_controller(
        tmp_path, tiny_scenario):
    from hoist_control.gains import Gains, gains_from_parameters
    from hoist_experiments.graph_params import node_parameters
    from hoist_observers.cdo import CdoParams
    from hoist_observers.tdo import TdoParams

    g = Gains(k1=(120.0, 130.0), tdo=TdoParams((0.08, 0.12)),
              cdo=CdoParams(((25.0, 0.2), (0.1, 18.0))))
    params = node_parameters('mdobc', tiny_scenario, tmp_path / 's.yaml', tmp_path / 'bag',
                             None, 'lockstep', gains=g)
    assert TdoParams(tuple(params['tdo']['lambda_s'])) == g.tdo
    assert CdoParams(tuple(params['cdo']['gain_matrix'])) == g.cdo
    ctrl = {k[len('gains.'):]: v for k, v in params['controller'].items()
            if k.startswith('gains.')}
    assert gains_from_parameters(ctrl) == g
    # default: the defaults of every node, written out
    default = node_parameters('pi', tiny_scenario, tmp_path / 's.yaml', tmp_path / 'bag',
                              None, 'lockstep')
    assert default['tdo']['lambda_s'] == list(TdoParams().lambda_s)
