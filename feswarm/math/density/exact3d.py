"""The standard normal over polyhedra, exactly up to one-dimensional integrals.

The mass is the flux of a radial field whose divergence is phi (``radial``); the first and
second moments are, by the divergence theorem (``exact2d``), sums over the facets of
phi_1(h) times the in-plane standard normal's mass and first moment over each facet, which
are the polygons' closed forms.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .exact2d import PhiMoments, abs_terms, dPhi, near_distance, phi1, polygon_mass
from .geometry import Geometry
from .radial import REGULAR_3D, TAIL_3D_SPLIT, TAIL_3D_WHOLE, TAU_MAX, edge_integrals


def phi_moments_3d(geo: Geometry, mean: NDArray[Any], chol: NDArray[Any],
                   inv: NDArray[Any]) -> PhiMoments:
    # A 3D geometry carries its planes and edges (geometry.geometry_3d); a 2D one does not.
    assert (geo.normals is not None and geo.offsets is not None and geo.centroids is not None
            and geo.ea is not None and geo.eb is not None and geo.eg is not None)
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
    de = near_distance(h1, sa, sb)
    foot_out = np.bincount(g, h1 < 0, minlength=n_groups) > 0
    din = np.full(n_groups, np.inf)
    np.minimum.at(din, g, de)
    din = np.where(foot_out, din, 0.0)  # in-plane distance from the foot to the facet
    dist_g = np.hypot(hg, din)
    outside = bool((hg < 0).any())
    dist = float(dist_g.min()) if outside else 0.0
    keep = dist_g ** 2 - dist ** 2 <= 2 * TAU_MAX  # the others weigh < e^-46 of the mass
    ke = keep[g]
    # The mass: flux of the radial field, regular near the origin, tail field far from it.
    if outside and dist >= 1.0:
        whole = (din < 0.5)[g] & ke
        split = ~(din < 0.5)[g] & ke & (hg[g] ** 2 + de ** 2 - dist ** 2 <= 2 * TAU_MAX)
        terms = np.zeros(len(g))
        if whole.any():
            terms[whole] = edge_integrals(TAIL_3D_WHOLE, h1[whole], sa[whole], sb[whole],
                                          hg[g][whole])
        if split.any():
            terms[split] = edge_integrals(TAIL_3D_SPLIT, h1[split], sa[split], sb[split],
                                          hg[g][split])
    else:
        terms = edge_integrals(REGULAR_3D, h1, sa, sb, hg[g])
    m0 = float(terms.sum())
    # Facet moments of the in-plane standard normal about the foot: M0_2(F), E M1_2(F).
    m0f, m0f_abs = polygon_mass(h1[ke], sa[ke], sb[ke], g[ke], n_groups)
    we = np.where(ke, phi1(h1) * dPhi(sa, sb), 0.0)  # int_e phi_2 dl
    em1 = np.zeros((n_groups, 3))
    np.add.at(em1, g, -mv * we[:, None])
    ph = phi1(hg)
    wf = ph * m0f  # int_F phi_3 dS
    m1 = -nu.T @ wf
    jx = (hg * wf)[:, None] * nu + ph[:, None] * em1  # int_F x phi_3 dS
    m2 = m0 * np.eye(3) - nu.T @ jx
    wabs = ph * (m0f_abs + np.bincount(g, np.abs(we), minlength=n_groups))
    return PhiMoments(m0, m1, 0.5 * (m2 + m2.T),
                      abs_terms(float(np.abs(terms).sum()), m0, m1, m2, wabs,
                                wabs * (np.abs(hg) + 1.0)))
