"""The boundary of a convex cell as the exact formulas need it, from its vertices (the
polygon in 2D; the facets, merged across Qhull's triangles, and their edges in 3D), and the
cell's simplex fan from its vertex mean."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import scipy.spatial
from numpy.typing import NDArray


class Geometry(NamedTuple):
    """A convex cell's boundary, computed once for all components. In 2D ``poly`` holds the
    vertices counter-clockwise; in 3D the facets (G) are planes n . q + c = 0 (outward unit
    n) with their vertex centroids, and the edges their boundary edges (ea, eb, eg)."""

    verts: NDArray[Any]  # (V, d)
    facets: NDArray[Any]  # (S, d) vertex indices of the boundary simplices (edges, triangles)
    poly: NDArray[Any] | None = None
    normals: NDArray[Any] | None = None
    offsets: NDArray[Any] | None = None
    centroids: NDArray[Any] | None = None
    ea: NDArray[Any] | None = None
    eb: NDArray[Any] | None = None
    eg: NDArray[Any] | None = None


def fan(verts: NDArray[Any], facets: NDArray[Any]) -> NDArray[Any]:
    """Simplices (S, d+1, d): the vertex mean joined to each boundary facet (S, d)."""
    c = verts.mean(axis=0)
    return np.concatenate([np.broadcast_to(c, (len(facets), 1, verts.shape[1])),
                           verts[facets]], axis=1)


def cell_geometry(verts: NDArray[Any]) -> Geometry:
    d = verts.shape[1]
    if d == 2 and len(verts) >= 3:  # already a counter-clockwise convex polygon?
        e = np.concatenate([verts[1:], verts[:1]]) - verts
        e1 = np.concatenate([e[1:], e[:1]])
        turn = np.arctan2(e[:, 0] * e1[:, 1] - e[:, 1] * e1[:, 0], np.einsum("ij,ij->i", e, e1))
        if np.all(turn > 0) and abs(turn.sum() - 2 * np.pi) < 1e-9:  # convex, once around
            k = np.arange(len(verts))
            return Geometry(verts, np.column_stack([k, np.roll(k, -1)]), poly=verts)
    hull = scipy.spatial.ConvexHull(verts)
    if d == 2:
        return Geometry(verts, hull.simplices, poly=verts[hull.vertices])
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
    return Geometry(verts, tri, normals=eq[:, :3], offsets=eq[:, 3], centroids=cen,
                    ea=ea, eb=eb, eg=g)
