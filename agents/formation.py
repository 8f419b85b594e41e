"""Projected pseudo-gradient descent on the formation game (Sec. 4.1.2, Algorithm 1).

Pure functions over numpy arrays; no I/O.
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


def formation_gradient(y_i: NDArray, y_nbr: NDArray) -> NDArray:
    r"""Partial gradient (4.5) of J_i (4.4) at the measurements: L_i y = sum_j (y_i - y_j).

    ``y_nbr`` (m, 3) holds every neighbour in the graph, followers and masters alike.
    """
    y_i = np.asarray(y_i, dtype=float)
    y_nbr = np.asarray(y_nbr, dtype=float).reshape(-1, y_i.shape[-1])  # m = 0: no neighbours
    return (y_i - y_nbr).sum(axis=0)


def ppgd_step(y_i: NDArray, y_nbr: NDArray, *, mu: float, nu: float, lo: NDArray,
              hi: NDArray) -> NDArray:
    r"""One projected pseudo-gradient step of follower i: Algorithm 1 with gradient (4.5).

    .. math:: z_i^{k+1} = \Pi_{\mathcal{U}_i \cap \mathcal{Q}(y_i^k, \nu)}
                          \left(y_i^k - \mu \nabla_{z_i} \mathbb{J}_i(y^k, w^k)\right)

    Feedback equilibrium seeking evaluates the gradient at the *measured* outputs y (1.5a),
    not at the planner's previous iterate.

    Parameters
    ----------
    y_i : (3,) ndarray      Own measured position [m, world].
    y_nbr : (m, 3) ndarray  Measured positions of the neighbours in the graph, masters included.
    mu : float              Step size; Lemma 9 bounds it by the spectrum of L^II.
    nu : float              Radius of the ball around y_i that limits one step [m].
    lo, hi : (3,) ndarray   The flying region FR = U_i.

    References
    ----------
    .. [Thesis] Sec. 4.1.2, Algorithm 1; Lemma 9.
    """
    centre = np.clip(np.asarray(y_i, dtype=float), lo, hi)  # a noisy y_i may poke out of FR
    z_hat = centre - mu * formation_gradient(centre, y_nbr)  # Algorithm 1, gradient step
    return project_box_ball(z_hat, lo, hi, centre, nu)  # exact projection onto U_i ∩ Q
