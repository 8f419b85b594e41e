"""The tail field's flux through a half-edge (``moments2d._tail_half_edge``, the costliest
loop of a cell's moments far from a component) compiled by numba, for mixtures of many
components: 9x faster per cell with 32 components (bench/bench_coverage_core.py).

Loaded only by ``moments2d.cell_moments_2d`` for a mixture of at least ``JIT_COMPONENTS``
components, because numba (with llvmlite) adds about 52 MB to a process's resident memory
(measured, ru_maxrss): the seed's one-component agents never import it. The machine code is
cached next to this file (``cache=True``), as plant/fused.py's, so a process loads it rather
than compiling. The same algorithm as the plain-float one, to round-off (numba's exp and
sqrt against the math module's; tests/test_coverage_core.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np

from .moments2d import _GL8, _TAU_POLE, TAU_MAX

_TAU = np.array(_TAU_POLE)
_GX = np.array([x for x, _ in _GL8])
_GW = np.array([w for _, w in _GL8])
_INV_2PI = 1.0 / (2.0 * math.pi)


def _half_edge(h1: float, alpha: float, beta: float) -> float:
    end = min(beta, math.sqrt(alpha * alpha + 2.0 * TAU_MAX))
    if end <= alpha:
        return 0.0
    hh = h1 * h1
    a2 = alpha * alpha
    total = 0.0
    left = alpha
    for j in range(1, _TAU.shape[0]):
        right = min(math.sqrt(a2 + 2.0 * _TAU[j]), end)
        ln = right - left
        if ln > 0.0:
            piece = 0.0
            for k in range(_GX.shape[0]):
                s = left + ln * _GX[k]
                u = hh + s * s
                piece += _GW[k] * math.exp(-0.5 * u) / u
            total += piece * ln
        if right >= end:
            break
        left = right
    return -h1 * total * _INV_2PI


tail_half_edge: Callable[[float, float, float], float] = numba.njit(
    cache=True, nogil=True)(_half_edge)
