r"""The univariate normal's CDF and Owen's T function on plain floats, for one cell's few
edges, where numpy's and scipy's per-call cost on arrays of five was most of the time of a
coverage step (the reference: ``scipy.special.ndtr`` and ``owens_t``).

Owen's T function is

.. math:: T(h, a) = \frac{1}{2\pi} \int_0^a \frac{e^{-h^2 (1 + x^2) / 2}}{1 + x^2} \, dx,

even in h and odd in a. For 0 <= a <= 1 a fixed 16-point Gauss-Legendre rule on [0, a]
integrates it: the factor 1/(1 + x^2) has its poles at +-i, so the rule's error falls as
about 5.8^-32 (the Bernstein ellipse of [0, 1] through i), and the Gaussian factor
e^{-h^2 a^2 x^2 / 2} is entire; where it is too sharp for 16 nodes (h a > 3), T itself is
below e^{-h^2/2} / 4 and the rule's relative error of at most 1e-9 there (measured against
scipy, tests/test_coverage_core.py) is below 2e-17 absolute. For a > 1 the identity

.. math:: T(h, a) + T(a h, 1 / a) = \tfrac12 \Phi(h) + \tfrac12 \Phi(a h) - \Phi(h) \Phi(a h)
          = \tfrac12 [\Phi(h) Q(a h) + Q(h) \Phi(a h)], \quad h \ge 0,

(Q = 1 - Phi, each from erfc without cancellation) brings it back to 1 / a < 1.
"""

from __future__ import annotations

import math

import numpy as np

_SQRT1_2 = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_INV_2PI = 1.0 / (2.0 * math.pi)


def gauss_legendre(n: int) -> tuple[tuple[float, float], ...]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return tuple(zip(((x + 1) / 2).tolist(), (w / 2).tolist()))


_T_RULE = gauss_legendre(16)


def ndtr(x: float) -> float:
    """Phi(x), the standard normal CDF, relative-accurate in the lower tail (erfc)."""
    return 0.5 * math.erfc(-x * _SQRT1_2)


def phi1(x: float) -> float:
    """The standard normal density."""
    return math.exp(-0.5 * x * x) * _INV_SQRT_2PI


def dphi(sa: float, sb: float) -> float:
    """Phi(sb) - Phi(sa) for sa <= sb, from the nearer tail (relative-accurate)."""
    if sa >= 0.0:
        return ndtr(-sa) - ndtr(-sb)
    return ndtr(sb) - ndtr(sa)


def _t_small(h: float, a: float) -> float:
    """T(h, a) for h >= 0, 0 <= a <= 1: the fixed Gauss-Legendre rule."""
    c = -0.5 * h * h
    s = 0.0
    for x, w in _T_RULE:
        ax = a * x
        u = 1.0 + ax * ax
        s += w * math.exp(c * u) / u
    return s * a * _INV_2PI


def owens_t(h: float, a: float) -> float:
    """Owen's T function T(h, a) for any real h, a (finite)."""
    if a < 0.0:
        return -owens_t(h, -a)
    h = abs(h)
    if a <= 1.0:
        return _t_small(h, a)
    ah = a * h
    return 0.5 * (ndtr(h) * ndtr(-ah) + ndtr(-h) * ndtr(ah)) - _t_small(ah, 1.0 / a)
