"""Demand densities and their integrals over convex cells (Sec. 1.4.3, 4.2).

The density rho is a Gaussian mixture (the thesis' N(mu(t), Sigma(t)) is one component). The
mass, first and second moment of rho over a convex polygon or polyhedron are computed by
splitting it into simplices (a fan from its vertex centroid), integrating each with a
collapsed Gauss-Legendre rule (Duffy's transform of a tensor rule), and refining adaptively:
a simplex is split into 2^d children (edge midpoints) wherever the children's sum differs from
the parent's value by more than the tolerance. A fixed rule alone is accurate only while the
cell is small against the density's spread; the refinement keeps the relative error below
``rtol`` (default 1e-10) for any cell size. The thesis used Monte Carlo integration; this is
deterministic and orders of magnitude more accurate per evaluation.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
import scipy.spatial
from numpy.typing import NDArray


class GaussianMixture(NamedTuple):
    """rho(q) = sum_k w_k N(q; mean_k, cov_k); shapes (K,), (K, d), (K, d, d)."""

    weights: NDArray
    means: NDArray
    covs: NDArray

    @classmethod
    def single(cls, mean, cov, weight: float = 1.0) -> "GaussianMixture":
        mean = np.asarray(mean, dtype=float)
        return cls(np.array([weight]), mean[None], np.asarray(cov, dtype=float)[None])

    def pdf(self, q: NDArray) -> NDArray:
        """Density at points q (..., d)."""
        q = np.asarray(q, dtype=float)
        d = q.shape[-1]
        out = np.zeros(q.shape[:-1])
        for w, m, c in zip(self.weights, self.means, self.covs):
            ci = np.linalg.inv(c)
            diff = q - m
            expo = np.einsum("...i,ij,...j->...", diff, ci, diff)
            out += w * np.exp(-0.5 * expo) / np.sqrt((2 * np.pi) ** d * np.linalg.det(c))
        return out


class Moments(NamedTuple):
    mass: float  # int rho
    first: NDArray  # (d,) int rho q
    second: NDArray  # (d, d) int rho q q^T (about the origin)

    @property
    def centroid(self) -> NDArray:
        return self.first / self.mass


@lru_cache(maxsize=16)
def simplex_rule(d: int, n: int) -> tuple[NDArray, NDArray]:
    """Barycentric points (P, d + 1) and weights (P,) on the unit simplex, summing to its
    volume 1/d!: collapsed Gauss-Legendre with n points per direction."""
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = (x + 1) / 2, w / 2  # on [0, 1]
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


def _simplex_integrals(simplices: NDArray, rho: GaussianMixture, n: int) -> NDArray:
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


def _children(simplices: NDArray) -> NDArray:
    """Split every simplex at its edge midpoints: 4 triangles, or 8 tetrahedra (Bey)."""
    d = simplices.shape[-1]
    v = [simplices[:, k] for k in range(d + 1)]

    def mid(a, b):
        return (v[a] + v[b]) / 2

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


def triangulate(vertices: NDArray) -> NDArray:
    """Simplices (S, d+1, d) covering the convex hull of ``vertices``: a fan from the
    vertex centroid (interior for a convex cell) over the hull's boundary facets."""
    verts = np.asarray(vertices, dtype=float)
    hull = scipy.spatial.ConvexHull(verts)
    c = verts.mean(axis=0)
    facets = verts[hull.simplices]  # (F, d, d)
    return np.concatenate([np.broadcast_to(c, (len(facets), 1, verts.shape[1])), facets],
                          axis=1)


def cell_moments(vertices: NDArray, rho: GaussianMixture, *, rtol: float = 1e-10,
                 n: int = 6, max_depth: int = 12) -> Moments:
    """Mass, first and second moment of ``rho`` over the convex cell with ``vertices``.

    Adaptive: a simplex is accepted when its children's sum agrees with its own value within
    ``rtol`` of the whole cell's integral (per component, with the mass as scale for the
    moments), else its children are refined in turn, down to ``max_depth`` levels.
    """
    simplices = triangulate(vertices)
    d = simplices.shape[-1]
    values = _simplex_integrals(simplices, rho, n)
    # Scales per component: the first and second moments are measured against the mass
    # times the cell's size, so a component that is zero by symmetry does not stall.
    size = float(np.ptp(np.asarray(vertices), axis=0).max()) + float(
        np.abs(np.asarray(vertices)).max())
    accepted = np.zeros(values.shape[1])
    for _ in range(max_depth):
        kids = _children(simplices)
        kid_values = _simplex_integrals(kids, rho, n).reshape(len(simplices), 2 ** d, -1)
        refined = kid_values.sum(axis=1)
        scale = np.abs(refined.sum(axis=0)[0]) + 1e-300
        comp_scale = np.concatenate([[1.0], np.full(d, size), np.full(d * d, size * size)])
        err = np.abs(refined - values) / (scale * comp_scale)
        # ``err`` estimates the parent's error; the children's sum that is kept is far more
        # accurate (the rule's error falls as h^(2n)), which covers the sum over simplices.
        ok = np.all(err <= rtol, axis=1)
        accepted += refined[ok].sum(axis=0)
        if ok.all():
            break
        simplices = kids.reshape(len(simplices), 2 ** d, d + 1, d)[~ok].reshape(-1, d + 1, d)
        values = kid_values[~ok].reshape(-1, values.shape[1])
    else:
        accepted += values.sum(axis=0)  # depth exhausted: the finest values available
    return Moments(float(accepted[0]), accepted[1:1 + d], accepted[1 + d:].reshape(d, d))
