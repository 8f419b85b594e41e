"""Projected pseudo-gradient descent on the formation game (Sec. 4.1.2, Algorithm 1).

Pure functions over numpy arrays; no I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from feswarm.math.projection import project_box_ball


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
