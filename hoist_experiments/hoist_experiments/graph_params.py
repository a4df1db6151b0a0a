"""The graph runner's node parameters and the params files it writes.

:func:`node_parameters` gives every node of one run its ROS parameters: the rig the scenario
file and the run's timing, the observers and the controller the design model
(``design.<key>``, ``dt_s``: :func:`design_parameters`) and the gains, the recorder where its
bag goes and the bag's metadata (the whole scenario as JSON, :func:`scenario_json`).
:func:`write_params_file` writes one node's ``--params-file``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, Mapping, Optional

import yaml

from hoist_msgs_py.contract import SCENARIO_METADATA_KEY, SCENARIO_NAME_METADATA_KEY

__all__ = ['LOCKSTEP_WATCHDOG_S', 'LOCKSTEP_ESTIMATE_TIMEOUT_S', 'REALTIME_WARMUP_SAMPLES',
           'CONNECT_TIMEOUT_S', 'START_SETTLE_S', 'RECORDER_CHUNK_SPAN_S',
           'START_SETTLE_ONE_PROCESS_S', 'write_params_file', 'write_scenario_yaml',
           'design_parameters', 'node_parameters', 'scenario_json']

#: Wall-clock watchdog of the rig in a lock-step experiment, s. The rig's default (20 ms) is
#: for a real rig; a lock-stepped simulation on a loaded machine must not abort a run for a
#: scheduler hiccup, and the sim time does not advance while it waits. See docs/timing.md.
LOCKSTEP_WATCHDOG_S = 5.0
#: Controller's wait for an observer estimate in a lock-step experiment, s (< the watchdog).
LOCKSTEP_ESTIMATE_TIMEOUT_S = 2.0
#: Real time: samples run lock-step before the 1 kHz tick starts, so that every node has run
#: (and JIT-loaded) its core once; the profile's idle start covers them. See docs/timing.md.
REALTIME_WARMUP_SAMPLES = 100
#: Longest wait for the graph to connect (includes the nodes' start-up and JIT warm-up), s.
CONNECT_TIMEOUT_S = 90.0
#: Seconds the rig waits after its own matches before sample 0 (discovery of the other pairs).
START_SETTLE_S = 2.0
#: The same when every node is in one process: one DDS participant, no discovery between the
#: pairs (the recorder's reported matches still gate rig/start).
START_SETTLE_ONE_PROCESS_S = 0.2
#: The recorder's chunk span in a graph run, s of samples (the recorder's default is 0.1 s).
#: Composed, the recorder closes its chunks on the tick's thread, and a command that waits
#: behind a chunk close misses its 1 ms tick: a shorter chunk closes faster for a little more
#: file (the measurements: docs/timing.md, Composition, "Where the recorder runs").
RECORDER_CHUNK_SPAN_S = 0.02


def write_params_file(path: Path, node_fqn: str, params: Mapping[str, Any]) -> Path:
    """Write a ``--params-file`` YAML for one node (``{node_fqn: {ros__parameters: ...}}``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'w', encoding='utf-8') as fh:
        yaml.safe_dump({node_fqn: {'ros__parameters': dict(params)}}, fh, sort_keys=True)
    return path


def design_parameters(scenario: Any) -> Dict[str, Any]:
    """Return the ``design.<key>`` and ``dt_s`` parameters of the observers and controller."""
    out: Dict[str, Any] = {f'design.{k}': float(v) for k, v in scenario.design.items()}
    out['dt_s'] = float(scenario.dt_s)
    return out


def write_scenario_yaml(scenario: Any, path: Path) -> Path:
    """Write ``scenario`` as the YAML file a rig (``scenario`` parameter) or target reads."""
    data = scenario.to_dict()
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'w', encoding='utf-8') as fh:
        yaml.safe_dump(data, fh, sort_keys=False)
    return path


def node_parameters(controller: str, scenario: Any, scenario_file: Path, bag_dir: Path,
                    seed: Optional[int], timing: str, executor: str = 'events',
                    max_steps: int = 0, gains: Any = None) -> Dict[str, Dict[str, Any]]:
    """Return the ROS parameters of every node of one graph run, keyed by node name.

    ``gains`` (a :class:`hoist_control.gains.Gains`, default ``Gains()``) is written whole: the
    observers get their own parameters from ``gains.tdo`` / ``gains.cdo`` and the controller
    every ``gains.<name>``, so the stability conditions the controller checks at start are
    checked on exactly what the observers run with.
    """
    from hoist_control.gains import Gains, gains_to_parameters, observer_parameters

    gains = Gains() if gains is None else gains
    own = observer_parameters(gains)
    design = design_parameters(scenario)
    lockstep = timing == 'lockstep'
    rig = {
        'timing': timing, 'scenario': str(scenario_file), 'seed': -1 if seed is None else seed,
        'overrides': '', 'exit_at_end': True, 'exit_on_fault': True, 'publish_clock': True,
        # configure and activate at start, whatever the rig's own default (rig_driver: false)
        'autostart': True,
        'command_timeout_s': LOCKSTEP_WATCHDOG_S if lockstep else 0.020,
        'start.measurement_subscribers': 4, 'start.command_publishers': 1,
        # Settle after the rig's own matches: the other pairs (recorder <-> controller above
        # all) may still be discovering on a loaded machine; once a recorder matched the
        # controller's commands only after 1.6 s of running (0.5 s settle).
        'start.settle_s': START_SETTLE_S, 'start.timeout_s': CONNECT_TIMEOUT_S,
        'first_command_timeout_s': 30.0 if lockstep else 0.0,
        'max_steps': int(max_steps), 'executor': executor,
        'realtime_warmup_samples': 0 if lockstep else REALTIME_WARMUP_SAMPLES,
    }
    observer = dict(design, use_sim_time=True, executor=executor)
    ctrl = dict(design, use_sim_time=True, executor=executor, controller=controller)
    ctrl.update({f'gains.{k}': v for k, v in gains_to_parameters(gains).items()})
    if lockstep:
        ctrl['estimate_timeout_s'] = LOCKSTEP_ESTIMATE_TIMEOUT_S
    recorder = {'use_sim_time': True, 'output': str(bag_dir), 'label': controller,
                'chunk_span_s': RECORDER_CHUNK_SPAN_S,
                'metadata': [f'controller={controller}', 'mode=graph', f'timing={timing}',
                             f'seed={"scenario" if seed is None else seed}',
                             f'{SCENARIO_NAME_METADATA_KEY}={getattr(scenario, "name", "")}',
                             f'{SCENARIO_METADATA_KEY}={scenario_json(scenario)}']}
    return {'recorder': recorder, 'tdo': dict(observer, **own['tdo']),
            'cdo': dict(observer, **own['cdo']), 'controller': ctrl, 'rig': rig}


def scenario_json(scenario: Any) -> str:
    """Return the scenario as the JSON text of the bag's ``hoist.scenario`` custom data.

    ``hoist-analyze`` of the bag writes it back into ``metadata.json`` (see
    :func:`hoist_experiments.analyze.scenario_of`); floats survive the round trip exactly.
    """
    return json.dumps(scenario.to_dict(), sort_keys=True, separators=(',', ':'))
