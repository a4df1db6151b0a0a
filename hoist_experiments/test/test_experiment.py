import json
import sys

import pytest

from hoist_experiments import experiment
from hoist_control.controllers import CONTROLLERS


def test_controller_lists():
    assert experiment.parse_controllers('all') == list(CONTROLLERS)
    assert experiment.parse_controllers(' pi, mdobc ,pi') == ['pi', 'mdobc']


@pytest.mark.parametrize('argv,words', [
    (['--controllers', 'pi,lqr,foo', '--out', 'x'], "'lqr', 'foo'"),
    (['--mode', 'online', '--out', 'x'], 'online'),
    (['--seed', '-3', '--out', 'x'], 'seed'),
    (['--controllers', 'pi'], '--out'),
    (['--mode', 'graph', '--rt-priority', '100', '--out', 'x'], 'priority must be an integer'),
    (['--mode', 'graph', '--rt-priority', '50', '--out', 'x'], 'only with --mode graph --timing'),
    (['--rt-priority', '50', '--timing', 'realtime', '--out', 'x'], 'only with --mode graph'),
    (['--intra-process', 'off', '--out', 'x'], '--intra-process: only with --mode graph'),
    (['--mode', 'graph', '--layout', 'processes', '--intra-process', 'on', '--out', 'x'],
     '--intra-process: only with --mode graph --layout composed'),
    (['--mode', 'graph', '--intra-process', 'maybe', '--out', 'x'], "'maybe'"),
])
def test_bad_flags_get_an_argparse_error_naming_them(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        experiment.main(argv)
    assert exc.value.code == 2
    assert words in capsys.readouterr().err


def test_bad_scenario_file_is_named(tmp_path, capsys):
    with pytest.raises(SystemExit):
        experiment.main(['--scenario', str(tmp_path / 'missing.yaml'), '--out', str(tmp_path)])
    assert 'missing.yaml' in capsys.readouterr().err


def test_offline_run_writes_results(tmp_path, capsys, monkeypatch):
    scenario = pytest.importorskip('hoist_msgs_py.scenario')
    monkeypatch.setitem(sys.modules, 'hoist_experiments.figures', None)
    short = scenario.packaged_scenario_path('short.yaml')
    with pytest.warns(RuntimeWarning):
        rc = experiment.main(['--mode', 'offline', '--controllers', 'none,mdobc',
                              '--scenario', str(short), '--seed', '1',
                              '--out', str(tmp_path)])
    assert rc == 0
    doc = json.loads((tmp_path / 'metrics.json').read_text())
    assert doc['mode'] == 'offline' and list(doc['controllers']) == ['none', 'mdobc']
    entry = doc['controllers']['mdobc']
    assert entry['steps'] > 0 and entry['sim_s'] == pytest.approx(entry['steps'] * 1e-3)
    assert entry['wall_s'] > 0
    assert doc['controllers']['none']['peak_n'] > entry['peak_n']
    out = capsys.readouterr().out
    assert 'Table 3' in out and 'MDOBC' in out


def test_no_figures_writes_the_tables_only(tmp_path, recwarn):
    from hoist_msgs_py.scenario import packaged_scenario_path

    assert experiment.main(['--controllers', 'none', '--scenario',
                            str(packaged_scenario_path('short.yaml')), '--no-figures',
                            '--out', str(tmp_path)]) == 0
    assert (tmp_path / 'metrics.json').exists() and (tmp_path / 'table3.md').exists()
    assert not (tmp_path / 'figures').exists()
    assert not [w for w in recwarn if 'figures' in str(w.message)]


def _fake_graph(monkeypatch, run_graph):
    """Put ``run_graph`` in the graph runner's place, its signal handling left out; return the
    GraphError the runner raises."""
    from hoist_experiments import graph, graph_processes

    monkeypatch.setattr(graph, 'run_graph', run_graph)
    monkeypatch.setattr(graph_processes, 'stop_on_signals', lambda: None)
    monkeypatch.setitem(sys.modules, 'hoist_experiments.figures', None)
    return graph_processes.GraphError


def test_graph_mode_calls_run_graph(tmp_path, monkeypatch):
    scenario = pytest.importorskip('hoist_msgs_py.scenario')
    from hoist_experiments.graph import GraphOptions
    from hoist_experiments.offline import run_offline
    calls = {}

    def run_graph(scen, names, out_dir, options):
        calls.update(names=names, out_dir=out_dir, options=options)
        records = {n: run_offline(scen, n, seed=options.seed) for n in names}
        for rec in records.values():         # what graph.run_one puts there
            rec.meta['metrics_extra'] = {'layout': options.layout, 'timing': options.timing,
                                         'realtime': {'ticks': 3, 'share_age_ge_1': 0.0}}
        return records, {n: 1.0 for n in names}

    _fake_graph(monkeypatch, run_graph)
    short = scenario.packaged_scenario_path('short.yaml')
    with pytest.warns(RuntimeWarning):
        rc = experiment.main(['--mode', 'graph', '--controllers', 'pi', '--scenario',
                              str(short), '--out', str(tmp_path), '--seed', '2'])
    assert rc == 0
    assert calls == dict(names=['pi'], out_dir=str(tmp_path),
                         options=GraphOptions(seed=2, timing='lockstep', layout='composed'))
    doc = json.loads((tmp_path / 'metrics.json').read_text())
    assert doc['mode'] == 'graph' and doc['controllers']['pi']['wall_s'] == 1.0
    pi = doc['controllers']['pi']
    assert pi['layout'] == 'composed' and pi['timing'] == 'lockstep'
    assert pi['realtime'] == {'ticks': 3, 'share_age_ge_1': 0.0}
    # real time: the priority given goes to the graph runner (none given: the processes' own)
    with pytest.warns(RuntimeWarning):
        assert experiment.main(['--mode', 'graph', '--controllers', 'pi', '--scenario',
                                str(short), '--out', str(tmp_path / 'rt'), '--timing',
                                'realtime', '--rt-priority', '0']) == 0
    assert calls['options'].timing == 'realtime' and calls['options'].rt_priority == 0
    assert calls['options'].intra_process is True
    with pytest.warns(RuntimeWarning):
        assert experiment.main(['--mode', 'graph', '--controllers', 'pi', '--scenario',
                                str(short), '--out', str(tmp_path / 'off'),
                                '--intra-process', 'off']) == 0
    assert calls['options'].intra_process is False


def test_aborted_graph_run_is_reported_and_its_results_kept(tmp_path, capsys, monkeypatch):
    scenario = pytest.importorskip('hoist_msgs_py.scenario')
    from hoist_experiments.offline import run_offline

    def run_graph(scen, names, out_dir, options):
        records = {n: run_offline(scen, n, seed=options.seed) for n in names}
        records['pi'].meta['aborted'] = "node 'controller' exited with code -9 mid-run"
        return records, {n: 1.0 for n in names}

    _fake_graph(monkeypatch, run_graph)
    short = scenario.packaged_scenario_path('short.yaml')
    with pytest.warns(RuntimeWarning):
        rc = experiment.main(['--mode', 'graph', '--controllers', 'none,pi', '--scenario',
                              str(short), '--out', str(tmp_path)])
    assert rc == experiment.EXIT_ABORTED
    doc = json.loads((tmp_path / 'metrics.json').read_text())
    assert 'code -9' in doc['controllers']['pi']['aborted']
    assert 'aborted' not in doc['controllers']['none']
    table = (tmp_path / 'table3.md').read_text()
    assert 'PI (aborted)' in table and 'Aborted: PI: node' in table
    assert "run 'pi' was aborted" in capsys.readouterr().err


def test_graph_that_cannot_run_exits_1_naming_the_cause(tmp_path, capsys, monkeypatch):
    pytest.importorskip('hoist_msgs_py.scenario')
    holder = {}

    def run_graph(*args, **kwargs):
        raise holder['error']("node 'tdo' exited with code 2 at start: parameter lambda_s")

    holder['error'] = _fake_graph(monkeypatch, run_graph)
    rc = experiment.main(['--mode', 'graph', '--controllers', 'pi', '--out', str(tmp_path)])
    assert rc == 1
    assert "node 'tdo' exited with code 2" in capsys.readouterr().err
    assert not (tmp_path / 'metrics.json').exists()
