"""Compiled before the clock starts: no numba kernel compiles, or loads, inside a tick.

A composed lock-step graph (rig_sim, tdo, cdo, controller in one ``hoist_container`` process,
:func:`hoist_msgs_py.container.run_container`) runs in a fresh interpreter whose numba
dispatchers record every signature they add (compiled or loaded from numba's cache) and in
which phase of the process: while the nodes are built, or once the executor spins. A kernel
that a core calls on a tick without a warm-up when its node is built compiles at its first
call, in the spin, and fails the test; so does a warm-up on arguments of other types than the
tick's (a second signature). The kernels the cores call are named, and must be compiled when
the spin starts. See docs/timing.md ("Before sample 0").
"""

from __future__ import annotations

import json
import subprocess
import sys

#: The kernels the cores call from Python on every sample: ``(module, name)``.
TICK_KERNELS = (
    ('hoist_plant.rig', 'rig_reset_kernel'),
    ('hoist_plant.rig', 'rig_step_kernel'),
    ('hoist_observers.tdo', 'tdo_step_kernel'),
    ('hoist_observers.cdo', 'cdo_step_kernel'),
    ('hoist_control.controllers', 'controller_step_kernel'),
)

#: Runs in the child: hooks numba's dispatchers and the spin, runs the container, prints JSON.
PROBE = r"""
import importlib, json, sys
import numba.core.dispatcher as nd

phase = ['build']
added = []
_compile = nd.Dispatcher.compile


def compile(self, sig):
    n = len(self.overloads)
    try:
        return _compile(self, sig)
    finally:
        if len(self.overloads) > n:
            added.append([phase[0], f'{self.py_func.__module__}.{self.py_func.__name__}',
                          str(sig)])


nd.Dispatcher.compile = compile

from hoist_msgs_py import container, node_runtime

kernels = [tuple(k) for k in json.loads(sys.argv[1])]
signed = {}
_spin = node_runtime.spin


def spin(executor, nodes, timeout_s=0.1, **kwargs):
    for module, name in kernels:
        signed[f'{module}.{name}'] = [
            str(s) for s in getattr(importlib.import_module(module), name).signatures]
    phase[0] = 'spin'
    return _spin(executor, nodes, timeout_s, **kwargs)


node_runtime.spin = spin
ros = ['--ros-args', '-r', '__ns:=/warm']
rig = ros + ['-p', 'timing:=lockstep', '-p', 'max_steps:=40', '-p', 'exit_at_end:=true',
             '-p', 'exit_linger_s:=0.0', '-p', 'command_timeout_s:=10.0',
             '-p', 'start.measurement_subscribers:=3', '-p', 'start.command_publishers:=1',
             '-p', 'start.timeout_s:=60.0']
code = container.run_container([('tdo', ros), ('cdo', ros),
                                ('controller', ros + ['-p', 'controller:=pi']),
                                ('rig_sim', rig)], gc_mode='freeze')
print('PROBE ' + json.dumps({'code': code, 'added': added, 'signed': signed}), flush=True)
"""


def test_every_tick_kernel_is_compiled_while_the_nodes_are_built(ros_env):
    proc = subprocess.run([sys.executable, '-c', PROBE, json.dumps(TICK_KERNELS)],
                          env=ros_env, capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith('PROBE ')), None)
    assert proc.returncode == 0 and line is not None, out
    result = json.loads(line[len('PROBE '):])
    assert result['code'] == 0, out                 # the rig ran its 40 samples to the end
    names = {f'{m}.{n}' for m, n in TICK_KERNELS}
    assert set(result['signed']) == names, 'the spin hook did not run: ' + out
    unsigned = [k for k, sigs in result['signed'].items() if not sigs]
    assert not unsigned, f'not compiled when the spin started: {unsigned}'
    late = [f'{name}{sig}' for ph, name, sig in result['added'] if ph == 'spin']
    assert not late, f'compiled or loaded inside the spin (a tick): {late}'
    # the hook saw the warm-ups (it can see a compilation at all)
    built = {name for ph, name, _ in result['added'] if ph == 'build'}
    assert names <= built, built
