"""The exact Euclidean projection onto a box intersected with a ball: the step bound
U_i ∩ Q(y_i, nu) of the formation step (Algorithm 1) and of the Lloyd step (4.14).

Pure functions, no I/O: ``project_box_ball`` over numpy arrays (the reference), and
``project_box_ball_floats``, the same algorithm on plain floats for one agent's 2- or
3-vector, where numpy's per-call overhead is most of the cost of a step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray


def project_box_ball(z: NDArray[Any], lo: NDArray[Any], hi: NDArray[Any], centre: NDArray[Any],
                     radius: float) -> NDArray[Any]:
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
        return cast(NDArray[Any], x)  # the box projection already lies in the ball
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
    return cast(NDArray[Any], np.clip(c + min(s, 1.0) * d, lo, hi))


def project_box_ball_floats(z: Sequence[float], lo: Sequence[float], hi: Sequence[float],
                            centre: Sequence[float], radius: float) -> tuple[float, ...]:
    r"""``project_box_ball`` on plain floats: the exact Euclidean projection of ``z`` onto
    ``[lo, hi] ∩ Q(centre, radius)``, by the same KKT breakpoints, for short vectors.

    It agrees with the numpy reference to round-off (the tests compare them): numpy's dot
    product fuses its multiply-adds, plain floats round each product, so the two can differ
    in the last bit of a squared distance. Requires ``centre`` in the box.
    """
    # Clipping as comparisons, not min/max calls: a third of the cost on 3-vectors (and NaN
    # passes through, as in np.clip).
    x = [lk if v < lk else hk if v > hk else v for v, lk, hk in zip(z, lo, hi)]
    d = [v - ck for v, ck in zip(z, centre)]
    r2 = radius * radius
    gap_sq = 0.0
    for v, ck in zip(x, centre):
        gap_sq += (v - ck) * (v - ck)
    if gap_sq <= r2:
        return tuple(x)  # the box projection already lies in the ball
    face = [hk if dk > 0 else lk for dk, lk, hk in zip(d, lo, hi)]
    # Breakpoint of each coordinate: the s at which c_j + s d_j meets its face.
    s_hit = [max((fk - ck) / dk, 0.0) if dk != 0 else math.inf
             for fk, ck, dk in zip(face, centre, d)]
    free_sq = 0.0  # sum of d_j^2 over coordinates still moving
    for dk in d:
        free_sq += dk * dk
    clipped_sq = 0.0  # sum of (face_j - c_j)^2 over coordinates stopped at a face
    for j in sorted(range(len(d)), key=s_hit.__getitem__):
        sj = s_hit[j]
        if sj >= 1.0:
            break
        # On [s_prev, sj] the squared distance is s^2 free_sq + clipped_sq.
        if sj * sj * free_sq + clipped_sq >= r2:
            break
        free_sq -= d[j] * d[j]
        clipped_sq += (face[j] - centre[j]) * (face[j] - centre[j])
    s = min(math.sqrt(max(r2 - clipped_sq, 0.0) / free_sq), 1.0) if free_sq > 0 else 1.0
    out = [ck + s * dk for ck, dk in zip(centre, d)]
    return tuple(lk if v < lk else hk if v > hk else v for v, lk, hk in zip(out, lo, hi))
