"""The exact Euclidean projection onto a box intersected with a ball: the step bound
U_i ∩ Q(y_i, nu) of the formation step (Algorithm 1) and of the Lloyd step (4.14).

Pure function over numpy arrays; no I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def project_box_ball(z: NDArray, lo: NDArray, hi: NDArray, centre: NDArray,
                     radius: float) -> NDArray:
    r"""Exact Euclidean projection of ``z`` onto ``[lo, hi] ∩ Q(centre, radius)``.

    With a multiplier for the ball constraint, the KKT conditions give
    x(s) = clip(c + s (z - c), lo, hi) for some s in (0, 1] (s = 1/(1 + lambda)), because the
    box is separable. ||x(s) - c||^2 is continuous, non-decreasing and piecewise quadratic in s,
    with breakpoints where a coordinate reaches a face; the smallest s on the sphere is found
    exactly on the right piece. Requires ``centre`` in the box (then the set is non-empty).

    Parameters
    ----------
    z : (n,) ndarray        Point to project [m].
    lo, hi : (n,) ndarray   Box corners, lo < hi.
    centre : (n,) ndarray   Ball centre, inside the box.
    radius : float          Ball radius > 0 [m].
    """
    z = np.asarray(z, dtype=float)
    c = np.asarray(centre, dtype=float)
    x = np.clip(z, lo, hi)
    d = z - c
    if np.dot(x - c, x - c) <= radius * radius:
        return x  # the box projection already lies in the ball
    # Breakpoint of each coordinate: the s at which c_j + s d_j meets its face.
    with np.errstate(divide="ignore", invalid="ignore"):
        face = np.where(d > 0, hi, lo)
        s_hit = np.where(d != 0, (face - c) / d, np.inf)
    s_hit = np.clip(s_hit, 0.0, np.inf)
    order = np.argsort(s_hit)
    free_sq = float(np.dot(d, d))  # sum of d_j^2 over coordinates still moving
    clipped_sq = 0.0  # sum of (face_j - c_j)^2 over coordinates stopped at a face
    r2 = radius * radius
    for j in order:
        sj = s_hit[j]
        if sj >= 1.0:
            break
        # On [s_prev, sj] the squared distance is s^2 free_sq + clipped_sq.
        if sj * sj * free_sq + clipped_sq >= r2:
            break
        free_sq -= d[j] * d[j]
        clipped_sq += (face[j] - c[j]) ** 2
    s = np.sqrt(max(r2 - clipped_sq, 0.0) / free_sq) if free_sq > 0 else 1.0
    return np.clip(c + min(s, 1.0) * d, lo, hi)
