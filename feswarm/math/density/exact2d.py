r"""The standard normal over polygons, exactly, and the boundary identities for its moments.

Each Gaussian component is integrated exactly up to one-dimensional integrals, by the
divergence theorem in whitened coordinates x = L^{-1} (q - m), S = L L^T: with phi the
standard normal density,

.. math:: \int_P x \phi = -\oint n \phi, \qquad
          \int_P x x^T \phi = I \int_P \phi - \oint n x^T \phi,

and on a facet at offset h, phi_d(x) = phi_1(h) phi_{d-1}(y), so the boundary terms are
moments of a (d-1)-dimensional standard normal over the facet, which recurse to closed
forms (Phi, Owen's T) in 2D. The polyhedra of 3D (``exact3d``) build on this module: the
polygons' mass (for their facets), the moments' record and their conditioning test.
"""

from __future__ import annotations

from typing import Any, NamedTuple, cast

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr, owens_t

from .geometry import Geometry
from .radial import TAIL_2D, TAU_MAX, edge_integrals


def phi1(x: NDArray[Any]) -> NDArray[Any]:
    return cast(NDArray[Any], np.exp(-0.5 * x * x) / np.sqrt(2 * np.pi))


def dPhi(sa: NDArray[Any], sb: NDArray[Any]) -> NDArray[Any]:
    """Phi(sb) - Phi(sa) for sa <= sb, from the nearer tail (relative-accurate)."""
    return cast(NDArray[Any], np.where(sa >= 0, ndtr(-sa) - ndtr(-sb), ndtr(sb) - ndtr(sa)))


def _owen_edges(h1: NDArray[Any], sa: NDArray[Any], sb: NDArray[Any]) -> NDArray[Any]:
    """Per edge, the standard bivariate normal mass of the signed triangle (0, a, b):
    sign(h1) (W(|h1|, sb) - W(|h1|, sa)), W(h, s) = atan2(s, h) / (2 pi) - T(h, s / h) the
    mass of the right triangle (0, foot, point at s), T Owen's T function."""
    ah = np.abs(h1)
    ok = ah > 1e-300
    ah = np.where(ok, ah, 1.0)

    def w(s: NDArray[Any]) -> NDArray[Any]:
        return cast(NDArray[Any], np.arctan2(s, ah) / (2 * np.pi) - owens_t(ah, s / ah))

    return np.where(ok, np.sign(h1) * (w(sb) - w(sa)), 0.0)


def near_distance(h1: NDArray[Any], sa: NDArray[Any], sb: NDArray[Any]) -> NDArray[Any]:
    """Distance from the origin (foot) to each edge segment: hypot(h1, nearest |s|)."""
    return cast(NDArray[Any], np.hypot(h1, np.maximum(np.maximum(sa, -sb), 0.0)))


def polygon_mass(h1: NDArray[Any], sa: NDArray[Any], sb: NDArray[Any], group: NDArray[Any],
                 n_groups: int) -> tuple[NDArray[Any], NDArray[Any]]:
    """Standard bivariate normal mass of polygons about their own origin, (G,), and the sum
    of the magnitudes of its terms (G,), from their edges: outward offsets h1, positions
    sa < sb along the edge of its ends, polygon index ``group``.

    Near the origin (inside, or within 0.5) the exact Owen's T sum; farther, the flux of the
    tail field (the angles' sum, which is zero, dropped), so the terms stay of the size of
    the mass."""
    dist = near_distance(h1, sa, sb)
    if n_groups == 1:
        dmin = np.array([dist.min()])
        tail = np.full(len(h1), bool((h1 < 0).any() and dmin[0] >= 0.5))
    else:
        outside = np.bincount(group, h1 < 0, minlength=n_groups) > 0
        dmin = np.full(n_groups, np.inf)
        np.minimum.at(dmin, group, dist)
        tail = (outside & (dmin >= 0.5))[group]
    terms = np.zeros(len(h1))
    if not tail.all():
        r = ~tail
        terms[r] = _owen_edges(h1[r], sa[r], sb[r])
    if tail.any():
        t = tail & (dist * dist - dmin[group] ** 2 <= 2 * TAU_MAX)  # others ~ e^-46 of it
        terms[t] = edge_integrals(TAIL_2D, h1[t], sa[t], sb[t])
    return (np.bincount(group, terms, minlength=n_groups),
            np.bincount(group, np.abs(terms), minlength=n_groups))


class PhiMoments(NamedTuple):
    """Standard normal moments over the whitened cell, and the sum of their terms'
    magnitudes (in units of M0's) for the conditioning test."""

    m0: float
    m1: NDArray[Any]
    m2: NDArray[Any]
    abs_terms: float


def phi_moments_2d(geo: Geometry, mean: NDArray[Any], inv: NDArray[Any]) -> PhiMoments:
    x = (geo.poly - mean) @ inv.T  # (V, 2), still counter-clockwise (det L^{-1} > 0)
    a, b = x, np.concatenate([x[1:], x[:1]])
    t = b - a
    t /= np.linalg.norm(t, axis=1)[:, None]
    nrm = np.column_stack([t[:, 1], -t[:, 0]])  # outward
    h = np.einsum("ij,ij->i", nrm, a)
    sa, sb = np.einsum("ij,ij->i", t, a), np.einsum("ij,ij->i", t, b)
    masses, m0_abs = polygon_mass(h, sa, sb, np.zeros(len(h), dtype=int), 1)
    m0 = float(masses[0])
    w0 = phi1(h) * dPhi(sa, sb)  # int_e phi dl
    m1 = -nrm.T @ w0  # -sum_e n_e int_e phi
    jx = (h * w0)[:, None] * nrm + (phi1(h) * (phi1(sa) - phi1(sb)))[:, None] * t
    m2 = m0 * np.eye(2) - nrm.T @ jx  # I M0 - sum_e n_e (int_e x phi)^T
    return PhiMoments(m0, m1, 0.5 * (m2 + m2.T), abs_terms(m0_abs[0], m0, m1, m2, w0, jx))


def abs_terms(m0_abs: float, m0: float, m1: NDArray[Any], m2: NDArray[Any], w: NDArray[Any],
              jx: NDArray[Any]) -> float:
    """Condition of the boundary sums, as the magnitude of their terms in units of the mass:
    the mass's own, and the first's and second's against |M1| + M0 and tr M2 + M0."""
    m0 = abs(m0)
    s1 = np.abs(w).sum() * m0 / (np.linalg.norm(m1) + m0 + 1e-300)
    s2 = np.abs(jx).sum() * m0 / (abs(np.trace(m2)) + m0 + 1e-300)
    return float(max(m0_abs, s1, s2))
