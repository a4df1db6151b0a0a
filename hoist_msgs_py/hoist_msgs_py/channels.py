r"""The index table of the record channels: the one place channel names become indices.

Every number a kernel reads from a measurement vector ``y`` (``RIG_MEASUREMENT`` order) is one
of the constants below, derived from :data:`hoist_msgs_py.contract.RIG_MEASUREMENT` when this
module is imported. They are plain ``int`` module globals, so numba kernels read them as
compile-time constants; the rig model, the design model (observers and controllers) and the
safety layer import them from here instead of spelling their own.

Names follow the paper's symbols: ``F`` tension :math:`F_{zi}`, ``XP`` cylinder position
:math:`x_{pi}`, ``V`` cylinder velocity :math:`\dot x_{pi}`, ``PA``/``PB`` the cap- and rod-side
chamber pressures, ``PL`` load pressure :math:`P_{Li}`, ``SD``/``VD`` drum rope position and
winding speed, ``VREF`` the hoisting velocity reference, ``PHASE`` the profile phase and ``K``
the sample index. Per-cylinder pairs are consecutive (``Y_F2 == Y_F1 + 1`` and so on, checked
below), so ``Y_F1 + i`` addresses cylinder ``i``.

Pure Python, no numba or rclpy import.
"""

from __future__ import annotations

from typing import Dict, Tuple

from hoist_msgs_py.contract import RIG_APPLIED, RIG_MEASUREMENT

__all__ = ['Y_F1', 'Y_F2', 'Y_XP1', 'Y_XP2', 'Y_V1', 'Y_V2', 'Y_PA1', 'Y_PB1', 'Y_PA2',
           'Y_PB2', 'Y_PL1', 'Y_PL2', 'Y_SD1', 'Y_SD2', 'Y_VD1', 'Y_VD2', 'Y_VREF', 'Y_PHASE',
           'Y_K', 'N_Y', 'A_U1', 'A_U2', 'A_AGE', 'A_LATENCY', 'A_SAFE', 'N_A', 'Y_TENSION',
           'Y_POSITION', 'Y_CHAMBER', 'Y_LOAD', 'MEASUREMENT_INDEX']

#: Constant name -> contract channel name, in contract order.
_TABLE: Tuple[Tuple[str, str], ...] = (
    ('Y_F1', 'tension_1'), ('Y_F2', 'tension_2'),
    ('Y_XP1', 'cylinder_position_1'), ('Y_XP2', 'cylinder_position_2'),
    ('Y_V1', 'cylinder_velocity_1'), ('Y_V2', 'cylinder_velocity_2'),
    ('Y_PA1', 'chamber_pressure_1a'), ('Y_PB1', 'chamber_pressure_1b'),
    ('Y_PA2', 'chamber_pressure_2a'), ('Y_PB2', 'chamber_pressure_2b'),
    ('Y_PL1', 'load_pressure_1'), ('Y_PL2', 'load_pressure_2'),
    ('Y_SD1', 'drum_rope_position_1'), ('Y_SD2', 'drum_rope_position_2'),
    ('Y_VD1', 'drum_rope_velocity_1'), ('Y_VD2', 'drum_rope_velocity_2'),
    ('Y_VREF', 'hoist_velocity_reference'),
    ('Y_PHASE', 'hoist_phase'),
    ('Y_K', 'sample_index'),
)

#: Contract channel name -> index in the measurement vector.
MEASUREMENT_INDEX: Dict[str, int] = {c: RIG_MEASUREMENT.index(c) for _, c in _TABLE}

Y_F1 = MEASUREMENT_INDEX['tension_1']
Y_F2 = MEASUREMENT_INDEX['tension_2']
Y_XP1 = MEASUREMENT_INDEX['cylinder_position_1']
Y_XP2 = MEASUREMENT_INDEX['cylinder_position_2']
Y_V1 = MEASUREMENT_INDEX['cylinder_velocity_1']
Y_V2 = MEASUREMENT_INDEX['cylinder_velocity_2']
Y_PA1 = MEASUREMENT_INDEX['chamber_pressure_1a']
Y_PB1 = MEASUREMENT_INDEX['chamber_pressure_1b']
Y_PA2 = MEASUREMENT_INDEX['chamber_pressure_2a']
Y_PB2 = MEASUREMENT_INDEX['chamber_pressure_2b']
Y_PL1 = MEASUREMENT_INDEX['load_pressure_1']
Y_PL2 = MEASUREMENT_INDEX['load_pressure_2']
Y_SD1 = MEASUREMENT_INDEX['drum_rope_position_1']
Y_SD2 = MEASUREMENT_INDEX['drum_rope_position_2']
Y_VD1 = MEASUREMENT_INDEX['drum_rope_velocity_1']
Y_VD2 = MEASUREMENT_INDEX['drum_rope_velocity_2']
Y_VREF = MEASUREMENT_INDEX['hoist_velocity_reference']
Y_PHASE = MEASUREMENT_INDEX['hoist_phase']
Y_K = MEASUREMENT_INDEX['sample_index']
#: Length of the measurement vector.
N_Y = len(RIG_MEASUREMENT.channels)

#: ``RIG_APPLIED`` channels: the applied voltages (``A_U1 + i``), the command age and latency
#: and the safe-state flag.
A_U1 = RIG_APPLIED.index('valve_voltage_1')
A_U2 = RIG_APPLIED.index('valve_voltage_2')
A_AGE = RIG_APPLIED.index('command_age_samples')
A_LATENCY = RIG_APPLIED.index('command_latency_s')
A_SAFE = RIG_APPLIED.index('safe_state')
#: Length of the applied-voltage record.
N_A = len(RIG_APPLIED.channels)

#: Groups the safety layer checks: tensions, strokes, chamber and load pressures.
Y_TENSION = (Y_F1, Y_F2)
Y_POSITION = (Y_XP1, Y_XP2)
Y_CHAMBER = (Y_PA1, Y_PB1, Y_PA2, Y_PB2)
Y_LOAD = (Y_PL1, Y_PL2)


def _check() -> None:
    if len(MEASUREMENT_INDEX) != N_Y:
        missing = sorted(set(RIG_MEASUREMENT.channel_names) - set(MEASUREMENT_INDEX))
        raise ImportError(f'hoist_msgs_py.channels: no index constant for {missing}')
    for a, b in (Y_TENSION, Y_POSITION, (Y_V1, Y_V2), (Y_PL1, Y_PL2), (Y_SD1, Y_SD2),
                 (Y_VD1, Y_VD2)):
        if b != a + 1 or A_U2 != A_U1 + 1:
            raise ImportError('hoist_msgs_py.channels: per-cylinder channels must be '
                              'consecutive in RIG_MEASUREMENT')


_check()
