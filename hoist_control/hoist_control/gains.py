"""Gains of the six controllers and the stability conditions after (19).

The paper's backstepping gains :math:`k_{i1} = 3000, k_{i2} = 1000, k_{i3} = 1200` (1/s) are
not stable in the 1 ms loop (``docs/controllers.md``, section *Gains*): the closed loop they
ask for has poles near 1000-3000 rad/s, beyond what a 1 kHz sampled loop with a servo-valve
lag can hold. ``Gains()`` is the one gain set shared by BC, TDO-BC, CDO-BC and MDOBC, found
by the procedure of :func:`hoist_control.tuning.stable_gain_scale`: the paper's gains times
the largest common scale (0.1411) for which BC on the design model (8) in the 1 ms loop, with
the scenario's valve dynamics (80 Hz, damping 0.7) and velocity filter (50 Hz), is stable at
both ends of the rope, then halved (a margin of 2 on the common scale): k_i1 = 211.7,
k_i2 = 70.6, k_i3 = 84.7 1/s.

:class:`Gains` holds the observers' own parameter objects
(:class:`~hoist_observers.tdo.TdoParams`, :class:`~hoist_observers.cdo.CdoParams`), not copies
of their fields: the conditions after (19) couple the controller's gains to the observers', and
they are checked on exactly the objects the observers run with (the graph runner writes the
``tdo``, ``cdo`` and ``controller`` params files from one ``Gains``, with
:func:`observer_parameters` and :func:`gains_to_parameters`). This module holds the data and
the conditions only; the tuning procedure is :mod:`hoist_control.tuning` (so that
``controllers`` -> ``gains`` has no way back).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union

import numpy as np

from hoist_observers.cdo import CdoParams
from hoist_observers.tdo import TdoParams

__all__ = ['PAPER_K', 'GAIN_MARGIN', 'STABLE_SCALE_LIMIT', 'DEFAULT_SCALE', 'GainError', 'Gains',
           'paper_gains', 'check_stability_conditions', 'gains_to_parameters',
           'gains_from_parameters', 'observer_parameters']

#: The paper's backstepping gains (Section 4.2), 1/s.
PAPER_K = (3000.0, 1000.0, 1200.0)

#: Margin divided into the largest stable common scale.
GAIN_MARGIN = 2.0

#: Result of :func:`stable_gain_scale` for the default scenario (see docs/controllers.md);
#: the test suite re-runs the procedure and checks it.
STABLE_SCALE_LIMIT = 0.14113000256571137

#: The common scale of the paper's gains the controllers use.
DEFAULT_SCALE = STABLE_SCALE_LIMIT / GAIN_MARGIN


class GainError(ValueError):
    """A gain set breaks a rule or a stability condition (the message names it)."""


def _pair(name: str, value) -> Tuple[float, float]:
    if isinstance(value, (int, float)):
        value = (value, value)
    vals = tuple(float(v) for v in value)
    if len(vals) != 2:
        raise GainError(f'gain {name} must have 2 elements, one per cylinder (got {len(vals)})')
    for i, v in enumerate(vals):
        if not math.isfinite(v):
            raise GainError(f'gain {name}[{i}] must be finite (got {v})')
    return vals


@dataclass(frozen=True)
class Gains:
    r"""Gains of every controller (one set; each controller reads the ones it uses).

    Parameters
    ----------
    k1, k2, k3 : tuple of float
        Backstepping gains :math:`k_{i1}, k_{i2}, k_{i3}` per cylinder, 1/s (> 0).
    kp_v_per_n : float
        PI proportional gain :math:`K_p`, V/N (the paper's 0.012).
    ki_v_per_n_s : float
        PI integral gain :math:`K_I`, V/(N s) (the paper's 0.05, read as a gain on the time
        integral of the error; as a gain on the raw sample sum it would be 50 V/(N s) and the
        loop unstable, see docs/controllers.md).
    centring_rate_per_s : float
        :math:`\omega_c`, rate of the common-mode centring loop, 1/s (> 0): the cylinders'
        mean position returns to mid-stroke with the time constant :math:`1/\omega_c`.
    accel_filter_s : float
        Time constant of the first-order filter on the difference quotient of the head-sheave
        velocity (the only derivative not taken analytically), s (> 0).
    tdo : TdoParams
        The TDO's parameters (:math:`\lambda_i`, s), for the condition
        :math:`1/\lambda_i > 1/(4 k_{i1})`; the very object the TDO is built with. A sequence
        of two values is taken as ``TdoParams(lambda_s=...)``.
    cdo : CdoParams
        The CDO's parameters (:math:`\mathbf A`, 1/s), for the condition
        :math:`k_{dii} > 1/(4 k_{i2})`; the very object the CDO is built with. A 2x2 (or flat 4)
        sequence is taken as ``CdoParams(gain_matrix=...)``.
    """

    k1: Tuple[float, float] = (PAPER_K[0] * DEFAULT_SCALE,) * 2
    k2: Tuple[float, float] = (PAPER_K[1] * DEFAULT_SCALE,) * 2
    k3: Tuple[float, float] = (PAPER_K[2] * DEFAULT_SCALE,) * 2
    kp_v_per_n: float = 0.012
    ki_v_per_n_s: float = 0.05
    centring_rate_per_s: float = 0.5
    accel_filter_s: float = 0.01
    tdo: TdoParams = field(default_factory=TdoParams)
    cdo: CdoParams = field(default_factory=CdoParams)

    def __post_init__(self) -> None:
        for name in ('k1', 'k2', 'k3'):
            object.__setattr__(self, name, _pair(name, getattr(self, name)))
        for name in ('kp_v_per_n', 'ki_v_per_n_s', 'centring_rate_per_s', 'accel_filter_s'):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise GainError(f'gain {name} must be a finite number (got {v!r})')
            object.__setattr__(self, name, float(v))
        for name in ('kp_v_per_n', 'ki_v_per_n_s'):
            if getattr(self, name) < 0.0:
                raise GainError(f'gain {name} must be >= 0 (got {getattr(self, name)})')
        for name in ('centring_rate_per_s', 'accel_filter_s'):
            if getattr(self, name) <= 0.0:
                raise GainError(f'gain {name} must be > 0 (got {getattr(self, name)})')
        if not isinstance(self.tdo, TdoParams):
            try:
                object.__setattr__(self, 'tdo', TdoParams(lambda_s=tuple(self.tdo)))
            except (TypeError, ValueError) as exc:
                raise GainError(f'gain lambda_s refused by the TDO: {exc}') from None
        if not isinstance(self.cdo, CdoParams):
            try:
                object.__setattr__(self, 'cdo', CdoParams(gain_matrix=self.cdo))
            except (TypeError, ValueError) as exc:
                raise GainError(f'gain cdo_gain_matrix refused by the CDO: {exc}') from None

    @property
    def lambda_s(self) -> Tuple[float, float]:
        r"""The TDO's :math:`\lambda_1, \lambda_2`, s (``tdo.lambda_s``)."""
        return self.tdo.lambda_s

    @property
    def cdo_gain_matrix(self) -> Tuple[Tuple[float, float], Tuple[float, float]]:
        r"""The CDO's :math:`\mathbf A`, 1/s (``cdo.gain_matrix``)."""
        return self.cdo.gain_matrix

    def scaled(self, scale: float) -> 'Gains':
        """Return these gains with the paper's backstepping gains times ``scale``."""
        return replace(self, k1=(PAPER_K[0] * scale,) * 2, k2=(PAPER_K[1] * scale,) * 2,
                       k3=(PAPER_K[2] * scale,) * 2)


def paper_gains() -> Gains:
    """Return the paper's gains of Section 4.2 (unstable in the 1 ms loop, see module doc)."""
    return Gains().scaled(1.0)


def check_stability_conditions(g: Gains) -> None:
    r"""Check the conditions after (19); raise :class:`GainError` naming the broken one.

    With the weights of docs/controllers.md the conditions keep the paper's form:
    :math:`k_{ij} > 0`; :math:`k_{dii} > 1/(4 k_{i2})` and, because :math:`k_{d12} \ne -k_{d21}`
    in the experiment (NOTES), the same for the smallest eigenvalue of the symmetric part of
    :math:`\mathbf A`, which is what the cross term :math:`\tilde d^T \mathbf A \tilde d` needs;
    :math:`1/\lambda_i > 1/(4 k_{i1})`.
    """
    for name in ('k1', 'k2', 'k3'):
        for i, v in enumerate(getattr(g, name)):
            if not v > 0.0:
                raise GainError(f'stability condition k_{i + 1}{name[1]} > 0 broken '
                                f'({name}[{i}] = {v})')
    a = np.array(g.cdo.gain_matrix)
    sym_min = float(np.linalg.eigvalsh(0.5 * (a + a.T)).min())
    for i in range(2):
        bound = 1.0 / (4.0 * g.k2[i])
        if not a[i, i] > bound:
            raise GainError(f'stability condition k_d{i + 1}{i + 1} > 1/(4 k_{i + 1}2) broken '
                            f'({a[i, i]} <= {bound})')
    for i in range(2):
        bound = 1.0 / (4.0 * g.k2[i])
        if not sym_min > bound:
            raise GainError(f'stability condition lambda_min((A + A^T)/2) > 1/(4 k_{i + 1}2) '
                            f'broken ({sym_min} <= {bound})')
    for i in range(2):
        lam = g.tdo.lambda_s[i]
        if not lam > 0.0:
            raise GainError(f'stability condition lambda_{i + 1} > 0 broken ({lam})')
        if not 1.0 / lam > 1.0 / (4.0 * g.k1[i]):
            raise GainError(f'stability condition 1/lambda_{i + 1} > 1/(4 k_{i + 1}1) broken '
                            f'({1.0 / lam} <= {1.0 / (4.0 * g.k1[i])})')


#: Names of the flat parameters that stand for the observer parameter objects.
_OBSERVER_FIELDS = {'tdo': 'lambda_s', 'cdo': 'cdo_gain_matrix'}

ParameterValue = Union[float, List[float]]


def gains_to_parameters(g: Gains) -> Dict[str, ParameterValue]:
    """Return ``g`` as flat parameter values: the controller's ``gains.<name>`` parameters.

    Pairs become lists of 2, the TDO's parameters ``lambda_s`` and the CDO's matrix
    ``cdo_gain_matrix`` (4 values, row-major), in the order of the :class:`Gains` fields.
    :func:`gains_from_parameters` is the inverse.
    """
    out: Dict[str, ParameterValue] = {}
    for f in fields(g):
        if f.name == 'tdo':
            out['lambda_s'] = [float(v) for v in g.tdo.lambda_s]
        elif f.name == 'cdo':
            out['cdo_gain_matrix'] = [float(v) for row in g.cdo.gain_matrix for v in row]
        else:
            v = getattr(g, f.name)
            out[f.name] = [float(x) for x in v] if isinstance(v, tuple) else float(v)
    return out


def gains_from_parameters(values: Mapping[str, Any], base: Optional[Gains] = None) -> Gains:
    """Return ``base`` (default :class:`Gains()`) with the flat parameter ``values`` applied.

    Raises
    ------
    GainError
        For an unknown name or a value that breaks a rule (the message names it).
    """
    base = Gains() if base is None else base
    known = set(gains_to_parameters(base))
    unknown = sorted(set(values) - known)
    if unknown:
        raise GainError(f'unknown gains {", ".join(unknown)}; known: {", ".join(sorted(known))}')
    kwargs: Dict[str, Any] = {}
    for name, v in values.items():
        if name == 'lambda_s':
            kwargs['tdo'] = tuple(v)
        elif name == 'cdo_gain_matrix':
            kwargs['cdo'] = tuple(v)
        else:
            kwargs[name] = tuple(v) if isinstance(v, (list, tuple)) else v
    return replace(base, **kwargs)


def observer_parameters(g: Gains) -> Dict[str, Dict[str, List[float]]]:
    """Return the ``tdo`` and ``cdo`` nodes' own parameters for the observers of ``g``.

    ``{'tdo': {'lambda_s': [...]}, 'cdo': {'gain_matrix': [4 values, row-major]}}``: with these
    and :func:`gains_to_parameters` for the controller, the nodes run with exactly the
    parameters the stability conditions were checked on.
    """
    return {'tdo': {'lambda_s': [float(v) for v in g.tdo.lambda_s]},
            'cdo': {'gain_matrix': [float(v) for row in g.cdo.gain_matrix for v in row]}}
