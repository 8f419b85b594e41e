r"""Flux of radial fields through the edges of a facet: smooth one-dimensional integrals.

The mass of a standard normal over a polyhedron is the flux of a radial field whose
divergence is phi, a sum over the facets' edges of smooth one-dimensional integrals done with
composite Gauss-Legendre rules. Far in the density's tail the field's regular part is split
off analytically (its flux is the indicator of the origin), so the terms stay of the size of
the result; the 2D tail field serves the mass of polygons far from the origin.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from scipy.special import erf, erfc

_KAPPA = 1.0 / (4.0 * np.pi)  # int_0^inf s^2 phi_3(s) ds, phi_3 the radial 3D density
_SQRT2 = np.sqrt(2.0)
TAU_MAX = 46.0  # e^-46 ~ 1e-20: a Gaussian factor below it relative to the scale is dropped
_S_FAR = np.sqrt(2 * TAU_MAX)  # beyond |s| = 9.6 only algebraic parts remain
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_GL_X, _GL_W = (_GL_X + 1) / 2, _GL_W / 2  # on [0, 1]
# Breakpoints tau_j of the composite rule, at s_j = sqrt(alpha^2 + 2 tau_j) along a
# half-edge starting at |s| = alpha: the Gaussian factor falls by e^{-tau} over [alpha, s_j],
# so the pieces follow its decay whatever alpha. Kernels with a pole (distance >= 0.5 from the
# piece) start finer.
_TAU_ENTIRE = np.array([0, 1.1, 2.3, 3.6, 5.0, 6.6, 8.4, 10.5, 13, 16, 19.5, 24, 29.5, 36.5,
                        TAU_MAX])
_TAU_POLE = np.array([0, 0.02, 0.06, 0.16, 0.38, 0.8, 1.6, 2.9, 4.4, 6.0, 7.9, 10, 12.5, 15.2,
                      18.5, 22.5, 27.5, 34, TAU_MAX])
# Kernels k(u), u = h1^2 + s^2, of the edge integrals int h1 k(h1^2 + s^2) ds (see below).
TAIL_2D, REGULAR_3D, TAIL_3D_WHOLE, TAIL_3D_SPLIT = 1, 2, 3, 4


def _erf_over(r: NDArray[Any]) -> NDArray[Any]:
    """erf(r / sqrt 2) / r, smooth and even; sqrt(2 / pi) at 0."""
    small = r < 1e-8
    return cast(NDArray[Any],
                np.where(small, np.sqrt(2 / np.pi), erf(r / _SQRT2) / np.where(small, 1.0, r)))


def _kernel(kind: int, h1: NDArray[Any], hf: NDArray[Any], s: NDArray[Any]) -> NDArray[Any]:
    r"""h1 k(h1^2 + s^2) at nodes s (H, P); h1, hf (H, 1).

    - TAIL_2D: k = -e^{-u/2} / (2 pi u), the 2D radial field x (G_2(r) - 1/(2 pi)) / r^2
      with G_2(r) = int_0^r s phi_2(s) ds, whose flux is the mass minus the indicator of 0.
    - 3D, a facet at offset hf: F(R) = int_0^R hf g(hf^2 + rho^2) rho drho for the radial field
      x G(r) / r^3, G' = r^2 phi_3, gives k(u) = F(sqrt u) / u = hf (A(r) - A(|hf|)) / u,
      r = sqrt(hf^2 + u), A' = G / r^2:
        REGULAR_3D, G = G_3 (G_3(0) = 0): A(r) = -kappa erf(r / sqrt 2) / r, entire in u;
        TAIL_3D_WHOLE, G = G_3 - kappa: A(r) = kappa erfc(r / sqrt 2) / r;
        TAIL_3D_SPLIT: the same without the A(|hf|) term, whose sum over a facet's edges
        is hf A(|hf|) times the angle the facet subtends at its foot: zero for a foot
        outside the facet.
    """
    u = h1 * h1 + s * s
    if kind == TAIL_2D:
        return cast(NDArray[Any], -h1 * np.exp(-0.5 * u) / (2 * np.pi * u))
    r = np.sqrt(hf * hf + u)
    ah = np.abs(hf)
    if kind == REGULAR_3D:
        return cast(NDArray[Any], -_KAPPA * h1 * hf * (_erf_over(r) - _erf_over(ah)) / u)
    ec = erfc(r / _SQRT2) / r
    if kind == TAIL_3D_WHOLE:  # hf erfc(|hf|/sqrt 2)/|hf| = sign(hf) erfc(|hf|/sqrt 2)
        return cast(NDArray[Any], _KAPPA * h1 * (hf * ec - np.sign(hf) * erfc(ah / _SQRT2)) / u)
    return cast(NDArray[Any], _KAPPA * h1 * hf * ec / u)


def _far_part(kind: int, h1: NDArray[Any], hf: NDArray[Any], a: NDArray[Any],
              b: NDArray[Any]) -> NDArray[Any]:
    """int_a^b h1 k ds for S_FAR <= a <= b, where only the algebraic part of k is left:
    int h1 / u ds = atan(s / h1) and int h1 / (u r) ds = atan(hf s / (h1 r)) / hf."""
    ang = np.arctan2(b, h1) - np.arctan2(a, h1)
    if kind == TAIL_3D_WHOLE:
        return cast(NDArray[Any], -_KAPPA * np.sign(hf) * erfc(np.abs(hf) / _SQRT2) * ang)
    ra, rb = np.sqrt(hf * hf + h1 * h1 + a * a), np.sqrt(hf * hf + h1 * h1 + b * b)
    solid = np.arctan2(hf * b, h1 * rb) - np.arctan2(hf * a, h1 * ra)
    return cast(NDArray[Any], -_KAPPA * (solid - np.sign(hf) * erf(np.abs(hf) / _SQRT2) * ang))


def edge_integrals(kind: int, h1: NDArray[Any], sa: NDArray[Any], sb: NDArray[Any],
                   hf: NDArray[Any] | None = None) -> NDArray[Any]:
    r"""Per edge (E,), int_{sa}^{sb} h1 k(h1^2 + s^2) ds with the kernel ``kind``.

    The integrand is even in s, so each edge becomes two half-edges [alpha, beta] of |s|.
    Gaussian parts are integrated by composite 8-point Gauss-Legendre on pieces that follow
    the decay e^{-(s^2 - alpha^2)/2}, up to where it drops below e^{-46}; the algebraic tail
    of the 3D kernels beyond |s| = 9.6 is integrated in closed form.
    """
    hf = np.zeros_like(h1) if hf is None else hf
    ne = len(h1)
    alpha = np.concatenate([np.maximum(sa, 0), np.maximum(-sb, 0)])
    beta = np.concatenate([np.maximum(sb, 0), np.maximum(-sa, 0)])
    owner = np.concatenate([np.arange(ne), np.arange(ne)])
    keep = beta > alpha
    alpha, beta, owner = alpha[keep], beta[keep], owner[keep]
    hh1, hhf = h1[owner], hf[owner]
    out = np.zeros(ne)
    decaying = kind in (TAIL_2D, TAIL_3D_SPLIT)
    if decaying:  # nothing beyond the Gaussian window
        end = np.minimum(beta, np.sqrt(alpha * alpha + 2 * TAU_MAX))
    else:
        end = np.minimum(beta, _S_FAR)
    tau = _TAU_ENTIRE if kind == REGULAR_3D else _TAU_POLE
    near = np.flatnonzero(end > alpha)
    if near.size:
        a = alpha[near]
        bp = np.minimum(np.sqrt(a[:, None] ** 2 + 2 * tau), end[near, None])  # (H, J + 1)
        ln = np.diff(bp, axis=1)
        hp, jp = np.nonzero(ln > 0)  # the pieces that are not clipped away
        ln = ln[hp, jp]
        s = bp[hp, jp, None] + ln[:, None] * _GL_X  # (P, 8) nodes
        own = near[hp]
        f = _kernel(kind, hh1[own, None], hhf[own, None], s) @ _GL_W * ln
        out += np.bincount(owner[own], f, minlength=ne)
    if not decaying:
        far = beta > _S_FAR
        if far.any():
            a = np.maximum(alpha[far], _S_FAR)
            out += np.bincount(owner[far], _far_part(kind, hh1[far], hhf[far], a, beta[far]),
                               minlength=ne)
    return out
