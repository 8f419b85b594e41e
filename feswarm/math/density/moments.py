"""The density's mass, first and second moment over a convex cell, assembled: the constant
part exactly (``uniform``), each Gaussian component from the standard normal's moments over
the whitened cell (``exact2d``, ``exact3d``), and a component whose boundary terms still
cancel (cond * eps above ``rtol``: thin slivers, or cells where the decomposition is
ill-conditioned) by ``cell_moments_quadrature`` instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .exact2d import phi_moments_2d
from .exact3d import phi_moments_3d
from .geometry import cell_geometry, fan
from .mixture import GaussianMixture, Moments
from .quadrature import cell_moments_quadrature
from .uniform import uniform_moments


def cell_moments(vertices: NDArray[Any], rho: GaussianMixture, *, rtol: float = 1e-10,
                 n: int = 6, max_depth: int = 12) -> Moments:
    r"""Mass, first and second moment of ``rho`` over the convex cell with ``vertices``.

    Per Gaussian component (w, m, S = L L^T) the standard normal moments M0, M1, M2 over the
    whitened cell (``exact2d``, ``exact3d``) give

    .. math:: \int \rho = w M_0, \quad \int \rho q = w (m M_0 + L M_1), \quad
              \int \rho q q^T = w (M_0 m m^T + m (L M_1)^T + L M_1 m^T + L M_2 L^T).

    A component whose boundary sums lose more than ``rtol`` of the cell's mass to
    cancellation (or are not finite) is integrated by ``cell_moments_quadrature`` instead,
    with ``rtol``, ``n`` and ``max_depth``.
    """
    verts = np.asarray(vertices, dtype=float)
    d = verts.shape[1]
    geo = cell_geometry(verts)
    chol, inv, _ = rho.cholesky()
    parts = []  # (w, mean, cov, L, phi moments)
    for w, m, cov, lk, lik in zip(rho.weights, rho.means, rho.covs, chol, inv):
        if w == 0:
            continue
        pm = (phi_moments_2d(geo, m, lik) if d == 2 else phi_moments_3d(geo, m, lk, lik))
        parts.append((float(w), np.asarray(m, dtype=float), cov, lk, pm))
    mass, first, second = 0.0, np.zeros(d), np.zeros((d, d))
    if rho.uniform:
        vol, f, s = uniform_moments(fan(verts, geo.facets))  # the mean is inside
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
