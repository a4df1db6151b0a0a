r"""Sensing chain of the rig: transducer noise, 4-20 mA conditioning, 16-bit DAQ, filters.

Every analogue transducer delivers 4-20 mA; the signal conditioner turns it into 2-10 V
(``signal_span_v`` = 8 V for the full scale) and the PCI-1716 samples it with ``adc_bits``
bits over its +-10 V input range (``adc_span_v`` = 20 V). One least significant bit is
therefore

.. math:: q = \frac{FS}{V_{sig}} \, \frac{V_{adc}}{2^{n}}

in physical units (about 0.19 N for a 5 kN load cell). A reading is the true value plus white
Gaussian noise (1 sigma given per transducer), clipped to the transducer range and rounded to
the nearest LSB. The drum encoders count ``encoder_counts_per_rev`` per revolution, scaled to
rope length with the nominal drum radius.

Velocities are derived on the rig as a first-order low-pass filtered backward difference,

.. math:: v_k = v_{k-1} + \alpha \left(\frac{x_k - x_{k-1}}{T_s} - v_{k-1}\right),
   \quad \alpha = 1 - e^{-2 \pi f_c T_s},

(the exact discretisation of a first-order filter of cut-off :math:`f_c` for a held input).
"""

from __future__ import annotations

import math

import numba

from hoist_msgs_py.scenario import Sensors

__all__ = ['adc_lsb', 'quantise', 'filter_alpha', 'encoder_lsb_m']


def adc_lsb(full_scale: float, s: Sensors) -> float:
    """Return one ADC LSB in the physical unit of a transducer with range ``full_scale``."""
    return full_scale / s.signal_span_v * s.adc_span_v / float(2 ** s.adc_bits)


def encoder_lsb_m(s: Sensors, nominal_radius_m: float) -> float:
    """Return one encoder count as rope length on the nominal drum radius."""
    return 2.0 * math.pi * nominal_radius_m / float(s.encoder_counts_per_rev)


def filter_alpha(cutoff_hz: float, dt_s: float) -> float:
    """Return the gain of the discrete first-order low-pass filter of cut-off ``cutoff_hz``."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)


@numba.njit(cache=True, error_model='numpy')
def quantise(value: float, lsb: float, lo: float, hi: float) -> float:
    """Clip ``value`` to ``[lo, hi]`` and round it to the nearest multiple of ``lsb``."""
    if value < lo:
        value = lo
    elif value > hi:
        value = hi
    return math.floor(value / lsb + 0.5) * lsb
