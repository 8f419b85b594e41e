r"""Demand densities and their integrals over convex cells (Sec. 1.4.3, 4.2).

The density rho is a Gaussian mixture plus a constant (the thesis' N(mu(t), Sigma(t)) is one
component). ``cell_moments`` returns the mass, first and second moment of rho over a convex
polygon or polyhedron:

- the constant part exactly, from the simplex fan of the cell;
- each Gaussian component exactly up to one-dimensional integrals, by the divergence theorem
  in whitened coordinates x = L^{-1} (q - m), S = L L^T: with phi the standard normal density,

  .. math:: \int_P x \phi = -\oint n \phi, \qquad
            \int_P x x^T \phi = I \int_P \phi - \oint n x^T \phi,

  and on a facet at offset h, phi_d(x) = phi_1(h) phi_{d-1}(y), so the boundary terms are
  moments of a (d-1)-dimensional standard normal over the facet, which recurse to closed
  forms (Phi, Owen's T) in 2D. The mass in 3D is the flux of a radial field whose
  divergence is phi, a sum over the facets'
  edges of smooth one-dimensional integrals done with composite Gauss-Legendre rules.
  Far in the density's tail the field's regular part is split off analytically (its flux is
  the indicator of the origin), so the terms stay of the size of the result;
- a component whose boundary terms still cancel (cond * eps above ``rtol``: thin slivers, or
  cells where the decomposition is ill-conditioned) falls back to ``cell_moments_quadrature``:
  the cell split into simplices (a fan from its vertex centroid), each integrated with a
  collapsed Gauss-Legendre rule (Duffy's transform of a tensor rule) and refined adaptively
  into 2^d children (edge midpoints) until the children's sum agrees with the parent's value.
  The refinement keeps the relative error below ``rtol`` for any cell size; it is slow
  (milliseconds in 2D, up to seconds in 3D) and serves as the reference in the tests.

The thesis used Monte Carlo integration; both ways are deterministic and far more accurate.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
import scipy.spatial
from numpy.typing import NDArray
from scipy.special import erf, erfc, ndtr, owens_t


@lru_cache(maxsize=64)
def _cholesky_cached(key: bytes, shape: tuple[int, ...]) -> tuple[NDArray, NDArray, NDArray]:
    covs = np.frombuffer(key, dtype=float).reshape(shape)
    chol = np.linalg.cholesky(covs)  # (K, d, d), S = L L^T
    inv = np.linalg.inv(chol)
    logdet = np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(axis=-1)  # log det L
    for a in (chol, inv, logdet):
        a.setflags(write=False)
    return chol, inv, logdet


class GaussianMixture(NamedTuple):
    """rho(q) = sum_k w_k N(q; mean_k, cov_k) + uniform; shapes (K,), (K, d), (K, d, d).

    ``uniform`` is a constant density per unit volume [1/m^d] added everywhere (zero by
    default); the cell's integrals of it are its volume and polynomial moments.
    """

    weights: NDArray
    means: NDArray
    covs: NDArray
    uniform: float = 0.0

    @classmethod
    def single(cls, mean, cov, weight: float = 1.0, *,
               uniform: float = 0.0) -> GaussianMixture:
        mean = np.asarray(mean, dtype=float)
        return cls(np.array([weight], dtype=float), mean[None],
                   np.asarray(cov, dtype=float)[None], float(uniform))

    def cholesky(self) -> tuple[NDArray, NDArray, NDArray]:
        """(L, L^{-1}, log det L) per component, (K, d, d), (K, d, d), (K,); cached."""
        covs = np.ascontiguousarray(self.covs, dtype=float)
        return _cholesky_cached(covs.tobytes(), covs.shape)

    def pdf(self, q: NDArray) -> NDArray:
        """Density at points q (..., d)."""
        q = np.asarray(q, dtype=float)
        d = q.shape[-1]
        _, inv, logdet = self.cholesky()
        out = np.full(q.shape[:-1], float(self.uniform))
        for w, m, li, ld in zip(self.weights, self.means, inv, logdet):
            z = (q - m) @ li.T  # whitened
            out += w * np.exp(-0.5 * np.einsum("...i,...i->...", z, z)
                              - ld - 0.5 * d * np.log(2 * np.pi))
        return out


class Moments(NamedTuple):
    mass: float  # int rho
    first: NDArray  # (d,) int rho q
    second: NDArray  # (d, d) int rho q q^T (about the origin)

    @property
    def centroid(self) -> NDArray:
        return self.first / self.mass


_MAX_POINTS = 1 << 22  # nodes held at once by the volume quadrature (~100 MB in 3D)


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


def cell_moments_quadrature(vertices: NDArray, rho: GaussianMixture, *, rtol: float = 1e-10,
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


# ---------------------------------------------------------------------------------------
# Exact moments: the constant part, and the standard normal over polygons and polyhedra.

def _uniform_moments(simplices: NDArray) -> tuple[float, NDArray, NDArray]:
    """Volume, first and second moment of the union of simplices (S, d+1, d), exactly:
    int_T x x^T = vol / ((d+1)(d+2)) (sum_k v_k v_k^T + (sum_k v_k)(sum_k v_k)^T)."""
    d = simplices.shape[-1]
    vol = np.abs(np.linalg.det(simplices[:, 1:] - simplices[:, :1])) / (2.0 if d == 2 else 6.0)
    vsum = simplices.sum(axis=1)  # (S, d)
    outer = (np.einsum("ski,skj->sij", simplices, simplices)
             + np.einsum("si,sj->sij", vsum, vsum))
    return (float(vol.sum()), vol @ vsum / (d + 1),
            np.einsum("s,sij->ij", vol, outer) / ((d + 1) * (d + 2)))


_KAPPA = 1.0 / (4.0 * np.pi)  # int_0^inf s^2 phi_3(s) ds, phi_3 the radial 3D density
_SQRT2 = np.sqrt(2.0)
_TAU_MAX = 46.0  # e^-46 ~ 1e-20: a Gaussian factor below it relative to the scale is dropped
_S_FAR = np.sqrt(2 * _TAU_MAX)  # beyond |s| = 9.6 only algebraic parts remain
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_GL_X, _GL_W = (_GL_X + 1) / 2, _GL_W / 2  # on [0, 1]
# Breakpoints tau_j of the composite rule, at s_j = sqrt(alpha^2 + 2 tau_j) along a
# half-edge starting at |s| = alpha: the Gaussian factor falls by e^{-tau} over [alpha, s_j],
# so the pieces follow its decay whatever alpha. Kernels with a pole (distance >= 0.5 from the
# piece) start finer.
_TAU_ENTIRE = np.array([0, 1.1, 2.3, 3.6, 5.0, 6.6, 8.4, 10.5, 13, 16, 19.5, 24, 29.5, 36.5,
                        _TAU_MAX])
_TAU_POLE = np.array([0, 0.02, 0.06, 0.16, 0.38, 0.8, 1.6, 2.9, 4.4, 6.0, 7.9, 10, 12.5, 15.2,
                      18.5, 22.5, 27.5, 34, _TAU_MAX])
# Kernels k(u), u = h1^2 + s^2, of the edge integrals int h1 k(h1^2 + s^2) ds (see below).
_TAIL_2D, _REGULAR_3D, _TAIL_3D_WHOLE, _TAIL_3D_SPLIT = 1, 2, 3, 4


def _phi1(x: NDArray) -> NDArray:
    return np.exp(-0.5 * x * x) / np.sqrt(2 * np.pi)


def _dPhi(sa: NDArray, sb: NDArray) -> NDArray:
    """Phi(sb) - Phi(sa) for sa <= sb, from the nearer tail (relative-accurate)."""
    return np.where(sa >= 0, ndtr(-sa) - ndtr(-sb), ndtr(sb) - ndtr(sa))


def _erf_over(r: NDArray) -> NDArray:
    """erf(r / sqrt 2) / r, smooth and even; sqrt(2 / pi) at 0."""
    small = r < 1e-8
    return np.where(small, np.sqrt(2 / np.pi), erf(r / _SQRT2) / np.where(small, 1.0, r))


def _kernel(kind: int, h1: NDArray, hf: NDArray, s: NDArray) -> NDArray:
    r"""h1 k(h1^2 + s^2) at nodes s (H, P); h1, hf (H, 1).

    - _TAIL_2D: k = -e^{-u/2} / (2 pi u), the 2D radial field x (G_2(r) - 1/(2 pi)) / r^2
      with G_2(r) = int_0^r s phi_2(s) ds, whose flux is the mass minus the indicator of 0.
    - 3D, a facet at offset hf: F(R) = int_0^R hf g(hf^2 + rho^2) rho drho for the radial field
      x G(r) / r^3, G' = r^2 phi_3, gives k(u) = F(sqrt u) / u = hf (A(r) - A(|hf|)) / u,
      r = sqrt(hf^2 + u), A' = G / r^2:
        _REGULAR_3D, G = G_3 (G_3(0) = 0): A(r) = -kappa erf(r / sqrt 2) / r, entire in u;
        _TAIL_3D_WHOLE, G = G_3 - kappa: A(r) = kappa erfc(r / sqrt 2) / r;
        _TAIL_3D_SPLIT: the same without the A(|hf|) term, whose sum over a facet's edges
        is hf A(|hf|) times the angle the facet subtends at its foot: zero for a foot
        outside the facet.
    """
    u = h1 * h1 + s * s
    if kind == _TAIL_2D:
        return -h1 * np.exp(-0.5 * u) / (2 * np.pi * u)
    r = np.sqrt(hf * hf + u)
    ah = np.abs(hf)
    if kind == _REGULAR_3D:
        return -_KAPPA * h1 * hf * (_erf_over(r) - _erf_over(ah)) / u
    ec = erfc(r / _SQRT2) / r
    if kind == _TAIL_3D_WHOLE:  # hf erfc(|hf|/sqrt 2)/|hf| = sign(hf) erfc(|hf|/sqrt 2)
        return _KAPPA * h1 * (hf * ec - np.sign(hf) * erfc(ah / _SQRT2)) / u
    return _KAPPA * h1 * hf * ec / u


def _far_part(kind: int, h1: NDArray, hf: NDArray, a: NDArray, b: NDArray) -> NDArray:
    """int_a^b h1 k ds for S_FAR <= a <= b, where only the algebraic part of k is left:
    int h1 / u ds = atan(s / h1) and int h1 / (u r) ds = atan(hf s / (h1 r)) / hf."""
    ang = np.arctan2(b, h1) - np.arctan2(a, h1)
    if kind == _TAIL_3D_WHOLE:
        return -_KAPPA * np.sign(hf) * erfc(np.abs(hf) / _SQRT2) * ang
    ra, rb = np.sqrt(hf * hf + h1 * h1 + a * a), np.sqrt(hf * hf + h1 * h1 + b * b)
    solid = np.arctan2(hf * b, h1 * rb) - np.arctan2(hf * a, h1 * ra)
    return -_KAPPA * (solid - np.sign(hf) * erf(np.abs(hf) / _SQRT2) * ang)


def _edge_integrals(kind: int, h1: NDArray, sa: NDArray, sb: NDArray,
                    hf: NDArray | None = None) -> NDArray:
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
    decaying = kind in (_TAIL_2D, _TAIL_3D_SPLIT)
    if decaying:  # nothing beyond the Gaussian window
        end = np.minimum(beta, np.sqrt(alpha * alpha + 2 * _TAU_MAX))
    else:
        end = np.minimum(beta, _S_FAR)
    tau = _TAU_ENTIRE if kind == _REGULAR_3D else _TAU_POLE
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


def _owen_edges(h1: NDArray, sa: NDArray, sb: NDArray) -> NDArray:
    """Per edge, the standard bivariate normal mass of the signed triangle (0, a, b):
    sign(h1) (W(|h1|, sb) - W(|h1|, sa)), W(h, s) = atan2(s, h) / (2 pi) - T(h, s / h) the
    mass of the right triangle (0, foot, point at s), T Owen's T function."""
    ah = np.abs(h1)
    ok = ah > 1e-300
    ah = np.where(ok, ah, 1.0)

    def w(s):
        return np.arctan2(s, ah) / (2 * np.pi) - owens_t(ah, s / ah)

    return np.where(ok, np.sign(h1) * (w(sb) - w(sa)), 0.0)


def _near_distance(h1: NDArray, sa: NDArray, sb: NDArray) -> NDArray:
    """Distance from the origin (foot) to each edge segment: hypot(h1, nearest |s|)."""
    return np.hypot(h1, np.maximum(np.maximum(sa, -sb), 0.0))


def _polygon_mass(h1: NDArray, sa: NDArray, sb: NDArray, group: NDArray,
                  n_groups: int) -> tuple[NDArray, NDArray]:
    """Standard bivariate normal mass of polygons about their own origin, (G,), and the sum
    of the magnitudes of its terms (G,), from their edges: outward offsets h1, positions
    sa < sb along the edge of its ends, polygon index ``group``.

    Near the origin (inside, or within 0.5) the exact Owen's T sum; farther, the flux of the
    tail field (the angles' sum, which is zero, dropped), so the terms stay of the size of
    the mass."""
    dist = _near_distance(h1, sa, sb)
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
        t = tail & (dist * dist - dmin[group] ** 2 <= 2 * _TAU_MAX)  # others ~ e^-46 of it
        terms[t] = _edge_integrals(_TAIL_2D, h1[t], sa[t], sb[t])
    return (np.bincount(group, terms, minlength=n_groups),
            np.bincount(group, np.abs(terms), minlength=n_groups))


class _Geometry(NamedTuple):
    """A convex cell's boundary, computed once for all components. In 2D ``poly`` holds the
    vertices counter-clockwise; in 3D the facets (G) are planes n . q + c = 0 (outward unit
    n) with their vertex centroids, and the edges their boundary edges (ea, eb, eg)."""

    verts: NDArray  # (V, d)
    facets: NDArray  # (S, d) vertex indices of the boundary simplices (edges, triangles)
    poly: NDArray | None = None
    normals: NDArray | None = None
    offsets: NDArray | None = None
    centroids: NDArray | None = None
    ea: NDArray | None = None
    eb: NDArray | None = None
    eg: NDArray | None = None


def _fan(verts: NDArray, facets: NDArray) -> NDArray:
    """Simplices (S, d+1, d): the vertex mean joined to each boundary facet (S, d)."""
    c = verts.mean(axis=0)
    return np.concatenate([np.broadcast_to(c, (len(facets), 1, verts.shape[1])),
                           verts[facets]], axis=1)


def _geometry(verts: NDArray) -> _Geometry:
    d = verts.shape[1]
    if d == 2 and len(verts) >= 3:  # already a counter-clockwise convex polygon?
        e = np.concatenate([verts[1:], verts[:1]]) - verts
        e1 = np.concatenate([e[1:], e[:1]])
        turn = np.arctan2(e[:, 0] * e1[:, 1] - e[:, 1] * e1[:, 0], np.einsum("ij,ij->i", e, e1))
        if np.all(turn > 0) and abs(turn.sum() - 2 * np.pi) < 1e-9:  # convex, once around
            k = np.arange(len(verts))
            return _Geometry(verts, np.column_stack([k, np.roll(k, -1)]), poly=verts)
    hull = scipy.spatial.ConvexHull(verts)
    if d == 2:
        return _Geometry(verts, hull.simplices, poly=verts[hull.vertices])
    # Qhull triangulates merged (coplanar) facets; triangles of one plane are one facet.
    eq = hull.equations
    same = np.abs(eq[:, None] - eq[None]).max(axis=-1) <= 1e-12 * (1 + np.abs(eq).max())
    first, group = np.unique(same.argmax(axis=1), return_inverse=True)
    tri = hull.simplices
    nv = len(verts)
    pairs = np.sort(np.stack([tri, tri[:, [1, 2, 0]]], axis=-1), axis=-1)  # (T, 3, 2)
    keys = (np.repeat(group, 3) * nv + pairs[..., 0].ravel()) * nv + pairs[..., 1].ravel()
    uniq, count = np.unique(keys, return_counts=True)
    uniq = uniq[count == 1]  # interior diagonals of a facet appear twice
    edges = np.column_stack([uniq // (nv * nv), uniq // nv % nv, uniq % nv])
    g, ea, eb = edges[:, 0], edges[:, 1], edges[:, 2]
    n_groups = len(first)
    cen = np.zeros((n_groups, 3))
    np.add.at(cen, g, verts[ea] + verts[eb])
    cen /= 2 * np.bincount(g, minlength=n_groups)[:, None]
    eq = eq[first]
    return _Geometry(verts, tri, normals=eq[:, :3], offsets=eq[:, 3], centroids=cen,
                     ea=ea, eb=eb, eg=g)


class _PhiMoments(NamedTuple):
    """Standard normal moments over the whitened cell, and the sum of their terms'
    magnitudes (in units of M0's) for the conditioning test."""

    m0: float
    m1: NDArray
    m2: NDArray
    abs_terms: float


def _phi_moments_2d(geo: _Geometry, mean: NDArray, inv: NDArray) -> _PhiMoments:
    x = (geo.poly - mean) @ inv.T  # (V, 2), still counter-clockwise (det L^{-1} > 0)
    a, b = x, np.concatenate([x[1:], x[:1]])
    t = b - a
    t /= np.linalg.norm(t, axis=1)[:, None]
    nrm = np.column_stack([t[:, 1], -t[:, 0]])  # outward
    h = np.einsum("ij,ij->i", nrm, a)
    sa, sb = np.einsum("ij,ij->i", t, a), np.einsum("ij,ij->i", t, b)
    m0, m0_abs = _polygon_mass(h, sa, sb, np.zeros(len(h), dtype=int), 1)
    m0 = float(m0[0])
    w0 = _phi1(h) * _dPhi(sa, sb)  # int_e phi dl
    m1 = -nrm.T @ w0  # -sum_e n_e int_e phi
    jx = (h * w0)[:, None] * nrm + (_phi1(h) * (_phi1(sa) - _phi1(sb)))[:, None] * t
    m2 = m0 * np.eye(2) - nrm.T @ jx  # I M0 - sum_e n_e (int_e x phi)^T
    return _PhiMoments(m0, m1, 0.5 * (m2 + m2.T), _abs_terms(m0_abs[0], m0, m1, m2, w0, jx))


def _abs_terms(m0_abs, m0, m1, m2, w, jx) -> float:
    """Condition of the boundary sums, as the magnitude of their terms in units of the mass:
    the mass's own, and the first's and second's against |M1| + M0 and tr M2 + M0."""
    m0 = abs(m0)
    s1 = np.abs(w).sum() * m0 / (np.linalg.norm(m1) + m0 + 1e-300)
    s2 = np.abs(jx).sum() * m0 / (abs(np.trace(m2)) + m0 + 1e-300)
    return float(max(m0_abs, s1, s2))


def _phi_moments_3d(geo: _Geometry, mean: NDArray, chol: NDArray,
                    inv: NDArray) -> _PhiMoments:
    xw = (geo.verts - mean) @ inv.T  # (V, 3)
    nl = geo.normals @ chol  # rows L^T n: the whitened planes' normals
    nn = np.linalg.norm(nl, axis=1)
    nu = nl / nn[:, None]  # (G, 3) outward unit normals
    hg = -(geo.normals @ mean + geo.offsets) / nn  # (G,) offsets nu . x on the facets
    n_groups = len(hg)
    cen = (geo.centroids - mean) @ inv.T
    g = geo.eg
    xa, xb = xw[geo.ea], xw[geo.eb]
    t = xb - xa
    t /= np.linalg.norm(t, axis=1)[:, None]
    ng = nu[g]
    mv = np.column_stack([t[:, 1] * ng[:, 2] - t[:, 2] * ng[:, 1],  # t x nu: in-plane edge
                          t[:, 2] * ng[:, 0] - t[:, 0] * ng[:, 2],  # normal, made outward
                          t[:, 0] * ng[:, 1] - t[:, 1] * ng[:, 0]])
    mv *= np.where(np.einsum("ij,ij->i", mv, cen[g] - xa) > 0, -1.0, 1.0)[:, None]
    h1 = np.einsum("ij,ij->i", mv, xa)  # offset of the edge from the facet's foot hg nu
    sa, sb = np.einsum("ij,ij->i", t, xa), np.einsum("ij,ij->i", t, xb)
    # Distances from the origin to each facet, and to the cell.
    de = _near_distance(h1, sa, sb)
    foot_out = np.bincount(g, h1 < 0, minlength=n_groups) > 0
    din = np.full(n_groups, np.inf)
    np.minimum.at(din, g, de)
    din = np.where(foot_out, din, 0.0)  # in-plane distance from the foot to the facet
    dist_g = np.hypot(hg, din)
    outside = bool((hg < 0).any())
    dist = float(dist_g.min()) if outside else 0.0
    keep = dist_g ** 2 - dist ** 2 <= 2 * _TAU_MAX  # the others weigh < e^-46 of the mass
    ke = keep[g]
    # The mass: flux of the radial field, regular near the origin, tail field far from it.
    if outside and dist >= 1.0:
        whole = (din < 0.5)[g] & ke
        split = ~(din < 0.5)[g] & ke & (hg[g] ** 2 + de ** 2 - dist ** 2 <= 2 * _TAU_MAX)
        terms = np.zeros(len(g))
        if whole.any():
            terms[whole] = _edge_integrals(_TAIL_3D_WHOLE, h1[whole], sa[whole], sb[whole],
                                           hg[g][whole])
        if split.any():
            terms[split] = _edge_integrals(_TAIL_3D_SPLIT, h1[split], sa[split], sb[split],
                                           hg[g][split])
    else:
        terms = _edge_integrals(_REGULAR_3D, h1, sa, sb, hg[g])
    m0 = float(terms.sum())
    # Facet moments of the in-plane standard normal about the foot: M0_2(F), E M1_2(F).
    m0f, m0f_abs = _polygon_mass(h1[ke], sa[ke], sb[ke], g[ke], n_groups)
    we = np.where(ke, _phi1(h1) * _dPhi(sa, sb), 0.0)  # int_e phi_2 dl
    em1 = np.zeros((n_groups, 3))
    np.add.at(em1, g, -mv * we[:, None])
    ph = _phi1(hg)
    wf = ph * m0f  # int_F phi_3 dS
    m1 = -nu.T @ wf
    jx = (hg * wf)[:, None] * nu + ph[:, None] * em1  # int_F x phi_3 dS
    m2 = m0 * np.eye(3) - nu.T @ jx
    wabs = ph * (m0f_abs + np.bincount(g, np.abs(we), minlength=n_groups))
    return _PhiMoments(m0, m1, 0.5 * (m2 + m2.T),
                       _abs_terms(float(np.abs(terms).sum()), m0, m1, m2, wabs,
                                  wabs * (np.abs(hg) + 1.0)))


def cell_moments(vertices: NDArray, rho: GaussianMixture, *, rtol: float = 1e-10,
                 n: int = 6, max_depth: int = 12) -> Moments:
    r"""Mass, first and second moment of ``rho`` over the convex cell with ``vertices``.

    Per Gaussian component (w, m, S = L L^T) the standard normal moments M0, M1, M2 over the
    whitened cell (module docstring) give

    .. math:: \int \rho = w M_0, \quad \int \rho q = w (m M_0 + L M_1), \quad
              \int \rho q q^T = w (M_0 m m^T + m (L M_1)^T + L M_1 m^T + L M_2 L^T).

    A component whose boundary sums lose more than ``rtol`` of the cell's mass to
    cancellation (or are not finite) is integrated by ``cell_moments_quadrature`` instead,
    with ``rtol``, ``n`` and ``max_depth``.
    """
    verts = np.asarray(vertices, dtype=float)
    d = verts.shape[1]
    geo = _geometry(verts)
    chol, inv, _ = rho.cholesky()
    parts = []  # (w, mean, cov, L, phi moments)
    for w, m, cov, lk, lik in zip(rho.weights, rho.means, rho.covs, chol, inv):
        if w == 0:
            continue
        pm = (_phi_moments_2d(geo, m, lik) if d == 2 else _phi_moments_3d(geo, m, lk, lik))
        parts.append((float(w), np.asarray(m, dtype=float), cov, lk, pm))
    mass, first, second = 0.0, np.zeros(d), np.zeros((d, d))
    if rho.uniform:
        vol, f, s = _uniform_moments(_fan(verts, geo.facets))  # the mean is inside
        mass, first, second = rho.uniform * vol, rho.uniform * f, rho.uniform * s
    total = abs(mass) + sum(abs(w * pm.m0) for w, _, _, _, pm in parts if np.isfinite(pm.m0))
    for w, m, cov, lk, pm in parts:
        finite = np.isfinite(pm.m0 + pm.m1.sum() + pm.m2.sum() + pm.abs_terms)
        if not finite or 2.2e-16 * abs(w) * pm.abs_terms > rtol * total:
            one = GaussianMixture.single(m, cov, w)
            q = cell_moments_quadrature(verts, one, rtol=rtol, n=n, max_depth=max_depth)
            mass, first, second = mass + q.mass, first + q.first, second + q.second
            continue
        lm1 = lk @ pm.m1
        mass += w * pm.m0
        first = first + w * (m * pm.m0 + lm1)
        second = second + w * (pm.m0 * np.outer(m, m) + np.outer(m, lm1) + np.outer(lm1, m)
                               + lk @ pm.m2 @ lk.T)
    return Moments(float(mass), first, second)
