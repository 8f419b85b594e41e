"""The reference integration of the density over a convex cell: adaptive volume quadrature.

The cell is split into simplices (a fan from its vertex centroid), each integrated with a
collapsed Gauss-Legendre rule (Duffy's transform of a tensor rule) and refined adaptively
into 2^d children (edge midpoints) until the children's sum agrees with the parent's value.
The refinement keeps the relative error below ``rtol`` for any cell size; it is slow
(milliseconds in 2D, up to seconds in 3D) and serves as the reference in the tests, and as
the fallback of ``cell_moments`` for a component whose boundary terms cancel.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, cast

import numpy as np
import scipy.spatial
from numpy.typing import NDArray

from .mixture import GaussianMixture, Moments

_MAX_POINTS = 1 << 22  # nodes held at once by the volume quadrature (~100 MB in 3D)


@lru_cache(maxsize=16)
def simplex_rule(d: int, n: int) -> tuple[NDArray[Any], NDArray[Any]]:
    """Barycentric points (P, d + 1) and weights (P,) on the unit simplex, summing to its
    volume 1/d!: collapsed Gauss-Legendre with n points per direction."""
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = (x + 1) / 2, w / 2  # on [0, 1]
    # One name per grid in both branches (meshgrid's result shapes differ with d).
    u: NDArray[Any]
    v: NDArray[Any]
    wu: NDArray[Any]
    wv: NDArray[Any]
    wt: NDArray[Any]
    s: NDArray[Any]
    t: NDArray[Any]
    if d == 2:
        u, v = np.meshgrid(x, x, indexing="ij")
        wu, wv = np.meshgrid(w, w, indexing="ij")
        s, t = u, (1 - u) * v
        wt = wu * wv * (1 - u)  # Duffy's Jacobian
        lam = np.stack([1 - s - t, s, t], axis=-1).reshape(-1, 3)
    elif d == 3:
        u, v, z = np.meshgrid(x, x, x, indexing="ij")
        wu, wv, wz = np.meshgrid(w, w, w, indexing="ij")
        s, t, r = u, (1 - u) * v, (1 - u) * (1 - v) * z
        wt = wu * wv * wz * (1 - u) ** 2 * (1 - v)
        lam = np.stack([1 - s - t - r, s, t, r], axis=-1).reshape(-1, 4)
    else:
        raise ValueError(f"simplices of dimension 2 or 3 only, not {d}")
    return lam, wt.ravel()


def _simplex_integrals(simplices: NDArray[Any], rho: GaussianMixture, n: int) -> NDArray[Any]:
    """Per simplex (S, d+1, d) the stacked integrals [mass, first (d), second (d*d)]."""
    d = simplices.shape[-1]
    lam, w = simplex_rule(d, n)
    pts = np.einsum("pk,skd->spd", lam, simplices)  # (S, P, d)
    edges = simplices[:, 1:] - simplices[:, :1]
    vol = np.abs(np.linalg.det(edges))  # |det| = d! * volume; the rule's weights sum to 1/d!
    f = rho.pdf(pts) * w * vol[:, None]  # (S, P)
    mass = f.sum(axis=1)
    first = np.einsum("sp,spd->sd", f, pts)
    second = np.einsum("sp,spi,spj->sij", f, pts, pts).reshape(len(simplices), -1)
    return np.column_stack([mass, first, second])


def _children(simplices: NDArray[Any]) -> NDArray[Any]:
    """Split every simplex at its edge midpoints: 4 triangles, or 8 tetrahedra (Bey)."""
    d = simplices.shape[-1]
    v = [simplices[:, k] for k in range(d + 1)]

    def mid(a: int, b: int) -> NDArray[Any]:
        return cast(NDArray[Any], (v[a] + v[b]) / 2)

    kids: list[tuple[NDArray[Any], ...]]
    if d == 2:
        m01, m02, m12 = mid(0, 1), mid(0, 2), mid(1, 2)
        kids = [(v[0], m01, m02), (m01, v[1], m12), (m02, m12, v[2]), (m01, m12, m02)]
    else:
        m01, m02, m03 = mid(0, 1), mid(0, 2), mid(0, 3)
        m12, m13, m23 = mid(1, 2), mid(1, 3), mid(2, 3)
        kids = [(v[0], m01, m02, m03), (m01, v[1], m12, m13), (m02, m12, v[2], m23),
                (m03, m13, m23, v[3]), (m01, m02, m03, m13), (m01, m02, m12, m13),
                (m02, m03, m13, m23), (m02, m12, m13, m23)]
    return np.stack([np.stack(k, axis=1) for k in kids], axis=1).reshape(-1, d + 1, d)


def triangulate(vertices: NDArray[Any]) -> NDArray[Any]:
    """Simplices (S, d+1, d) covering the convex hull of ``vertices``: a fan from the
    vertex centroid (interior for a convex cell) over the hull's boundary facets."""
    verts = np.asarray(vertices, dtype=float)
    hull = scipy.spatial.ConvexHull(verts)
    c = verts.mean(axis=0)
    facets = verts[hull.simplices]  # (F, d, d)
    return np.concatenate([np.broadcast_to(c, (len(facets), 1, verts.shape[1])), facets],
                          axis=1)


def cell_moments_quadrature(vertices: NDArray[Any], rho: GaussianMixture, *, rtol: float = 1e-10,
                            n: int = 6, max_depth: int = 12, min_depth: int = 0) -> Moments:
    """Mass, first and second moment of ``rho`` over the convex cell with ``vertices``, by
    adaptive volume quadrature (the reference, and the fallback of ``cell_moments``).

    Adaptive: a simplex is accepted when its children's sum agrees with its own value within
    ``rtol`` of the whole cell's integral (per component, with the mass as scale for the
    moments), else its children are refined in turn, down to ``max_depth`` levels or until
    the active simplices would hold more than ``_MAX_POINTS`` nodes. The first ``min_depth``
    levels are refined everywhere, so that a narrow peak both rules miss is not taken for
    convergence (for references). The cell is integrated
    about its vertex mean c (rho shifted by -c, the moments shifted back), so that rounding
    in the vertices is relative to the cell's size, not to its distance from the origin.
    """
    verts = np.asarray(vertices, dtype=float)
    c = verts.mean(axis=0)
    local = GaussianMixture(rho.weights, np.asarray(rho.means) - c, rho.covs, rho.uniform)
    simplices = triangulate(verts - c)
    d = simplices.shape[-1]
    points = len(simplex_rule(d, n)[1])
    values = _simplex_integrals(simplices, local, n)
    # Scales per component: the first and second moments are measured against the mass
    # times the cell's size, so a component that is zero by symmetry does not stall.
    size = 1.5 * float(np.ptp(verts, axis=0).max())
    comp_scale = np.concatenate([[1.0], np.full(d, size), np.full(d * d, size * size)])
    accepted = np.zeros(values.shape[1])
    for depth in range(max_depth):
        if len(simplices) * 2 ** d * points > _MAX_POINTS:
            break  # the finest values available
        kids = _children(simplices)
        kid_values = _simplex_integrals(kids, local, n).reshape(len(simplices), 2 ** d, -1)
        refined = kid_values.sum(axis=1)
        scale = np.abs(refined.sum(axis=0)[0]) + 1e-300
        err = np.abs(refined - values) / (scale * comp_scale)
        # ``err`` estimates the parent's error; the children's sum that is kept is far more
        # accurate (the rule's error falls as h^(2n)), which covers the sum over simplices.
        ok = np.all(err <= rtol, axis=1) & (depth >= min_depth)
        accepted += refined[ok].sum(axis=0)
        if ok.all():
            values = values[:0]
            break
        simplices = kids.reshape(len(simplices), 2 ** d, d + 1, d)[~ok].reshape(-1, d + 1, d)
        values = kid_values[~ok].reshape(-1, values.shape[1])
    accepted += values.sum(axis=0)  # depth or size exhausted: the finest values available
    mass, first, second = accepted[0], accepted[1:1 + d], accepted[1 + d:].reshape(d, d)
    return Moments(float(mass), first + c * mass,  # int rho (c + y) (c + y)^T
                   second + np.outer(c, first) + np.outer(first, c) + mass * np.outer(c, c))
