"""Voronoi cells inside the convex flying region (Sec. 1.4.3), in 2D and 3D.

The cell of agent i is the region's box intersected with the bisector half-spaces (1.9)

    H_i^j = { q : (p_j - p_i) . (2 q - p_i - p_j) <= 0 },

written with unit normals so that nearly coincident agents stay well conditioned, and
intersected with scipy's HalfspaceIntersection from the Chebyshev centre of the cell (the
centre of its largest inscribed ball, a strictly interior point even for agents on the
region's boundary). Pure functions; no I/O.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize
import scipy.spatial
from numpy.typing import NDArray


class CoincidentAgents(ValueError):
    """Two agents closer than the tolerance: their bisector, and so their cells, are
    undefined. Raised instead of returning a wrong or empty cell."""


def cell_halfspaces(p_i: NDArray, others: NDArray, lo: NDArray, hi: NDArray, *,
                    tol: float = 1e-9) -> NDArray:
    """Half-spaces ``A q + b <= 0`` (rows [A, b], scipy's convention) of the cell of p_i:
    the 2 d faces of the box, then one unit-normal bisector (1.9) per other agent."""
    p_i = np.asarray(p_i, dtype=float)
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    d = p_i.shape[0]
    eye = np.eye(d)
    rows = [np.hstack([eye, -hi[:, None]]), np.hstack([-eye, lo[:, None]])]
    others = np.asarray(others, dtype=float).reshape(-1, d)
    if len(others):
        diff = others - p_i
        dist = np.linalg.norm(diff, axis=1)
        scale = float(np.linalg.norm(hi - lo))
        close = dist <= tol * scale
        if close.any():
            raise CoincidentAgents(f"agent at {p_i.tolist()} coincides with "
                                   f"{others[close].tolist()} (within {tol * scale:.1e} m)")
        n = diff / dist[:, None]  # unit normals: exact for nearly coincident agents
        mid = (p_i + others) / 2
        rows.append(np.hstack([n, -np.einsum("ij,ij->i", n, mid)[:, None]]))
    return np.vstack(rows)


def chebyshev_centre(halfspaces: NDArray) -> tuple[NDArray, float]:
    """Centre and radius of the largest ball inside ``{q : A q + b <= 0}`` (an LP)."""
    a, b = halfspaces[:, :-1], halfspaces[:, -1]
    norms = np.linalg.norm(a, axis=1)
    d = a.shape[1]
    c = np.zeros(d + 1)
    c[-1] = -1.0  # maximise the radius
    res = scipy.optimize.linprog(c, A_ub=np.hstack([a, norms[:, None]]), b_ub=-b,
                                 bounds=[(None, None)] * d + [(0, None)], method="highs")
    if res.status != 0:
        raise ValueError(f"cell LP failed: {res.message}")
    return res.x[:d], float(res.x[-1])


def voronoi_cell(p_i: NDArray, others: NDArray, lo: NDArray, hi: NDArray) -> NDArray:
    """Vertices (k, d) of the Voronoi cell of ``p_i`` among ``others`` (m, d), m >= 0, inside
    the box [lo, hi]; in 2D ordered counter-clockwise. ``p_i`` lies in its own cell, so the
    cell is never empty; a cell of zero volume means coincident agents (CoincidentAgents)."""
    hs = cell_halfspaces(p_i, others, lo, hi)
    centre, radius = chebyshev_centre(hs)
    scale = float(np.linalg.norm(np.asarray(hi) - np.asarray(lo)))
    if radius <= 1e-12 * scale:
        raise CoincidentAgents(f"the cell of {np.asarray(p_i).tolist()} has no interior")
    pts = scipy.spatial.HalfspaceIntersection(hs, centre).intersections
    hull = scipy.spatial.ConvexHull(pts)
    verts = pts[hull.vertices]  # in 2D, ConvexHull orders them counter-clockwise
    return verts
