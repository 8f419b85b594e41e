"""The gyro's low-pass filter: a second-order Butterworth biquad (the firmware's lpf2p).

Fact: src/hal/src/sensors_bmi088_bmp3xx.c@2026.08 filters each gyro axis with
``lpf2pInit(&gyroLpf[i], 1000, GYRO_LPF_CUTOFF_FREQ)``, GYRO_LPF_CUTOFF_FREQ 80 Hz, a
second-order Butterworth low-pass at a 1 kHz sample rate (src/utils/src/filter.c). The design
below is the textbook bilinear-transform Butterworth (prewarped cutoff), in direct form II.
"""

from __future__ import annotations

import math

import numba
import numpy as np


def lpf2p_coefficients(sample_hz: float, cutoff_hz: float) -> np.ndarray:
    """(b0, b1, b2, a1, a2) of the Butterworth low-pass: unit DC gain, -3 dB at cutoff."""
    if not 0.0 < cutoff_hz < sample_hz / 2.0:
        raise ValueError(f"cutoff_hz: {cutoff_hz} must lie in (0, {sample_hz / 2.0})")
    ohm = math.tan(math.pi * cutoff_hz / sample_hz)  # prewarped
    c = 1.0 + math.sqrt(2.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    a1 = 2.0 * (ohm * ohm - 1.0) / c
    a2 = (1.0 - math.sqrt(2.0) * ohm + ohm * ohm) / c
    return np.array([b0, 2.0 * b0, b0, a1, a2])


@numba.njit(cache=True)
def lpf2p_apply(coef: np.ndarray, delay: np.ndarray, sample: float) -> float:
    """One sample through the biquad; ``delay`` (2,) is its state, updated in place."""
    w0 = sample - coef[3] * delay[0] - coef[4] * delay[1]
    out = coef[0] * w0 + coef[1] * delay[0] + coef[2] * delay[1]
    delay[1] = delay[0]
    delay[0] = w0
    return out


def lpf2p_reset(coef: np.ndarray, value: float) -> np.ndarray:
    """The delay state of a filter that has seen ``value`` forever (output = value)."""
    w = value / (1.0 + coef[3] + coef[4])
    return np.array([w, w])
