"""Priors as data: distributions over scenario parameters, and the rigs drawn from them.

A priors file (YAML; the packaged one is ``hoist_experiments/config/priors.yaml``, its ranges
from docs/fidelity.md and docs/robustness.md) names a base scenario and, per parameter, a
distribution and the scenario keys it sets:

.. code-block:: yaml

    base_scenario: paper_rig.yaml
    parameters:
      valve_bandwidth_hz: {dist: log_uniform, low: 40.0, high: 150.0,
                           set: [valve.bandwidth_hz]}
      input_delay_samples: {dist: choice, values: [0, 1, 2], set: [valve.input_delay_samples]}

Rig ``i`` of seed ``S`` is drawn from ``numpy.random.SeedSequence(S, spawn_key=(i,))`` only:
its first child draws the parameters (in file order, one draw each), its second gives the seed
of the rig's own randomness. So a rig does not depend on which worker draws it, in which order,
or on how many rigs there are.
"""

from __future__ import annotations

import math
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from hoist_msgs_py.scenario import load_yaml_file

__all__ = ['PriorsError', 'Prior', 'Priors', 'load_priors', 'default_priors_path',
           'rig_seed_sequence', 'DISTRIBUTIONS']

#: Distribution names a prior may use.
DISTRIBUTIONS = ('uniform', 'log_uniform', 'choice')

_KEY = re.compile(r'^([a-z_]+)\.([a-z0-9_]+)(?:\[([01])\])?$')


class PriorsError(ValueError):
    """A priors file is invalid; the message names the file, the parameter and the rule."""


@dataclass(frozen=True)
class Target:
    """One scenario key a prior sets: ``offset + scale * value`` (element ``index`` of a pair)."""

    section: str
    param: str
    index: Optional[int]
    offset: float = 0.0
    scale: float = 1.0


@dataclass(frozen=True)
class Prior:
    """One parameter's distribution and the scenario keys it sets."""

    name: str
    dist: str
    low: float = float('nan')
    high: float = float('nan')
    values: Tuple[Any, ...] = ()
    targets: Tuple[Target, ...] = ()
    if_true: Tuple[Tuple[Target, str], ...] = ()

    def draw(self, rng: np.random.Generator) -> Any:
        """Draw one value (exactly one call of ``rng``)."""
        if self.dist == 'uniform':
            return float(rng.uniform(self.low, self.high))
        if self.dist == 'log_uniform':
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        v = self.values[int(rng.integers(len(self.values)))]
        return v.item() if isinstance(v, np.generic) else v


def rig_seed_sequence(seed: int, rig: int) -> np.random.SeedSequence:
    """Return the seed sequence of rig ``rig`` of sweep seed ``seed`` (depends on both only)."""
    return np.random.SeedSequence(int(seed), spawn_key=(int(rig),))


@dataclass(frozen=True)
class Priors:
    """A parsed priors file."""

    path: str
    base_scenario: str
    priors: Tuple[Prior, ...]

    @property
    def names(self) -> List[str]:
        """Parameter names, in file order (the draw order)."""
        return [p.name for p in self.priors]

    def sample(self, seed: int, rig: int) -> Tuple[Dict[str, Any], int]:
        """Return ``(parameters, rig_noise_seed)`` of rig ``rig`` of seed ``seed``."""
        ss_params, ss_noise = rig_seed_sequence(seed, rig).spawn(2)
        rng = np.random.Generator(np.random.PCG64(ss_params))
        values = {p.name: p.draw(rng) for p in self.priors}
        noise_seed = int(ss_noise.generate_state(1, np.uint32)[0])
        return values, noise_seed

    def overrides(self, values: Mapping[str, Any], base: Any) -> Dict[str, Any]:
        """Return the dotted-key overrides of ``values`` on the base scenario ``base``."""
        out: Dict[str, Any] = {}

        def put(t: Target, v: Any) -> None:
            key = f'{t.section}.{t.param}'
            x = t.offset + t.scale * v if not isinstance(v, bool) else v
            if t.index is None:
                out[key] = x
                return
            cur = out.get(key)
            if cur is None:
                cur = list(getattr(getattr(base, t.section), t.param))
            cur = list(cur)
            cur[t.index] = x
            out[key] = cur

        for p in self.priors:
            v = values[p.name]
            for t in p.targets:
                put(t, v)
            if v is True:
                for t, other in p.if_true:
                    put(t, values[other])
        return out

    def base(self) -> Any:
        """Return the base scenario (loaded and validated)."""
        from hoist_msgs_py.scenario import load_scenario, packaged_scenario_path

        path = self.base_scenario
        if not os.path.isabs(path) and not os.path.exists(
                os.path.join(os.path.dirname(self.path), path)):
            path = packaged_scenario_path(path)
        elif not os.path.isabs(path):
            path = os.path.join(os.path.dirname(self.path), path)
        return load_scenario(path)

    def scenario(self, values: Mapping[str, Any], base: Any = None) -> Any:
        """Return the base scenario with ``values`` applied (validated by the loader)."""
        base = self.base() if base is None else base
        return base.replace(self.overrides(values, base))


def default_priors_path() -> str:
    """Return the path of the packaged ``priors.yaml``."""
    here = Path(__file__).resolve().parent.parent / 'config' / 'priors.yaml'
    if here.is_file():
        return str(here)
    return os.path.join(sys.prefix, 'share', 'hoist_experiments', 'config', 'priors.yaml')


def _num(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise PriorsError(f'{where} must be a number (got {v!r})')
    try:
        x = float(v)
    except ValueError:
        raise PriorsError(f'{where} must be a number (got {v!r})') from None
    if not math.isfinite(x):
        raise PriorsError(f'{where} must be finite (got {v!r})')
    return x


def _target(where: str, spec: Any, base: Any) -> Target:
    if isinstance(spec, str):
        spec = {'key': spec}
    if not isinstance(spec, Mapping) or 'key' not in spec:
        raise PriorsError(f'{where} must be a scenario key "section.param" or a mapping with '
                          f'key (and optional offset, scale) (got {spec!r})')
    unknown = set(spec) - {'key', 'offset', 'scale'}
    if unknown:
        raise PriorsError(f'{where} has unknown field(s) {", ".join(sorted(unknown))}')
    m = _KEY.match(str(spec['key']))
    if not m:
        raise PriorsError(f'{where}: {spec["key"]!r} is not a scenario key '
                          f'"section.param" or "section.param[0|1]"')
    sec, par, idx = m.group(1), m.group(2), m.group(3)
    section = getattr(base, sec, None)
    if section is None or not hasattr(section, par) or sec == 'name':
        raise PriorsError(f'{where}: {sec}.{par} is not a scenario parameter')
    cur = getattr(section, par)
    if idx is not None and not isinstance(cur, tuple):
        raise PriorsError(f'{where}: {sec}.{par} is not a pair; drop the [{idx}]')
    if idx is None and isinstance(cur, tuple):
        raise PriorsError(f'{where}: {sec}.{par} is a pair; set [0] and [1]')
    return Target(sec, par, None if idx is None else int(idx),
                  _num(f'{where}.offset', spec.get('offset', 0.0)),
                  _num(f'{where}.scale', spec.get('scale', 1.0)))


def _prior(path: str, name: str, spec: Any, base: Any, names: Sequence[str]) -> Prior:
    where = f'{path}: parameters.{name}'
    if not isinstance(spec, Mapping):
        raise PriorsError(f'{where} must be a mapping with dist and set')
    allowed = {'dist', 'low', 'high', 'values', 'set', 'if_true', 'source'}
    unknown = set(spec) - allowed
    if unknown:
        raise PriorsError(f'{where} has unknown field(s) {", ".join(sorted(unknown))}; '
                          f'allowed: {", ".join(sorted(allowed))}')
    dist = spec.get('dist')
    if dist not in DISTRIBUTIONS:
        raise PriorsError(f'{where}.dist must be one of {", ".join(DISTRIBUTIONS)} '
                          f'(got {dist!r})')
    low = high = float('nan')
    values: Tuple[Any, ...] = ()
    if dist in ('uniform', 'log_uniform'):
        for k in ('low', 'high'):
            if k not in spec:
                raise PriorsError(f'{where}.{k} is missing ({dist} needs low and high)')
        low, high = _num(f'{where}.low', spec['low']), _num(f'{where}.high', spec['high'])
        if not low < high:
            raise PriorsError(f'{where}: low must be < high (got {low} and {high})')
        if dist == 'log_uniform' and not low > 0.0:
            raise PriorsError(f'{where}.low must be > 0 for log_uniform (got {low})')
    else:
        vals = spec.get('values')
        if not isinstance(vals, list) or not vals:
            raise PriorsError(f'{where}.values must be a non-empty list (choice)')
        for j, v in enumerate(vals):
            if not isinstance(v, (bool, int, float)):
                raise PriorsError(f'{where}.values[{j}] must be a number or true/false '
                                  f'(got {v!r})')
        values = tuple(vals)
    sets = spec.get('set', [])
    if not isinstance(sets, list):
        raise PriorsError(f'{where}.set must be a list of scenario keys')
    targets = tuple(_target(f'{where}.set[{j}]', t, base) for j, t in enumerate(sets))
    if_true: List[Tuple[Target, str]] = []
    if 'if_true' in spec:
        if dist != 'choice' or set(values) - {True, False} or \
                not all(isinstance(v, bool) for v in values):
            raise PriorsError(f'{where}.if_true needs a choice of true/false')
        it = spec['if_true']
        if not isinstance(it, Mapping):
            raise PriorsError(f'{where}.if_true must map scenario keys to parameter names')
        for key, other in it.items():
            if other not in names or other == name:
                raise PriorsError(f'{where}.if_true: {other!r} is not another parameter of '
                                  f'this file')
            if_true.append((_target(f'{where}.if_true.{key}', str(key), base), str(other)))
    if not targets and not if_true:
        raise PriorsError(f'{where} sets no scenario key (set or if_true)')
    return Prior(name, str(dist), low, high, values, targets, tuple(if_true))


def load_priors(path: Optional[Union[str, os.PathLike]] = None) -> Priors:
    """Load and check a priors file (None: the packaged one).

    Checks the distributions and that every key it sets exists, then draws one rig and builds
    its scenario, so that a value the scenario rules refuse is reported here.

    Raises
    ------
    PriorsError
        Naming the file, the parameter and what is wrong.
    """
    p = default_priors_path() if path is None else os.fspath(path)
    data = load_yaml_file(p, 'priors', PriorsError)
    if not isinstance(data, Mapping):
        raise PriorsError(f'priors file {p!r} must hold a mapping with base_scenario and '
                          f'parameters')
    unknown = set(data) - {'base_scenario', 'parameters'}
    if unknown:
        raise PriorsError(f'{p}: unknown top-level key(s) {", ".join(sorted(unknown))}; '
                          f'allowed: base_scenario, parameters')
    params = data.get('parameters')
    if not isinstance(params, Mapping) or not params:
        raise PriorsError(f'{p}: parameters must be a non-empty mapping')
    base_name = str(data.get('base_scenario', 'paper_rig.yaml'))
    from hoist_msgs_py.scenario import ScenarioError

    pri = Priors(p, base_name, ())
    try:
        base = pri.base()
    except ScenarioError as exc:
        raise PriorsError(f'{p}: base_scenario {base_name!r}: {exc}') from None
    names = [str(n) for n in params]
    priors = tuple(_prior(p, str(n), s, base, names) for n, s in params.items())
    seen: Dict[str, str] = {}
    for pr in priors:
        for t in pr.targets:
            key = f'{t.section}.{t.param}' + ('' if t.index is None else f'[{t.index}]')
            if key in seen:
                raise PriorsError(f'{p}: {key} is set by both {seen[key]} and {pr.name}')
            seen[key] = pr.name
    out = Priors(p, base_name, priors)
    values, _ = out.sample(0, 0)
    try:
        out.scenario(values, base)
    except ScenarioError as exc:
        raise PriorsError(f'{p}: a drawn rig is not a valid scenario: {exc}') from None
    return out
