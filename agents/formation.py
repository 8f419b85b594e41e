"""Projected pseudo-gradient descent on the formation game (Sec. 4.1.2, Algorithm 1).

Pure functions, no I/O: ``ppgd_step`` over numpy arrays (the reference), and
``ppgd_step_floats``, the same step on plain floats, which the agent runs: for one 3-vector
and two or three neighbours numpy's per-call overhead is nearly all of a step's cost.
``formation_target`` is one vehicle's setpoint of a tick, master or follower: what the
distributed agent and the in-process flights (feswarm.tools.sampled_data) both run.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from feswarm.kernel.scenario import Scenario
from feswarm.math.projection import project_box_ball, project_box_ball_floats
from feswarm.math.trajectory import trajectory_point_floats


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


def ppgd_step_floats(y_i: Sequence[float], y_nbr: Sequence[Sequence[float]], *, mu: float,
                     nu: float, lo: Sequence[float], hi: Sequence[float]) -> tuple[float, ...]:
    r"""``ppgd_step`` on plain floats: Algorithm 1 with gradient (4.5),

    .. math:: z_i^{k+1} = \Pi_{\mathcal{U}_i \cap \mathcal{Q}(y_i^k, \nu)}
                          \left(y_i^k - \mu \sum_{j \in N_i} (y_i^k - y_j^k)\right)

    at the measured outputs, for the agent's own 3-vector and its neighbours' (masters
    included). The same operations in the same order as the numpy reference; the two agree
    to round-off (see ``project_box_ball_floats``).
    """
    # A noisy y_i may poke out of FR: clipped by comparisons, as np.clip does.
    centre = [lk if v < lk else hk if v > hk else v for v, lk, hk in zip(y_i, lo, hi)]
    grad = None
    for y_j in y_nbr:  # (4.5): L_i y, summed over the neighbours in order, as numpy does
        diff = [ck - v for ck, v in zip(centre, y_j)]
        grad = diff if grad is None else [g + e for g, e in zip(grad, diff)]
    if grad is None:
        grad = [0.0] * len(centre)  # no neighbours: no gradient
    z_hat = [ck - mu * g for ck, g in zip(centre, grad)]  # Algorithm 1, gradient step
    return project_box_ball_floats(z_hat, lo, hi, centre, nu)  # exact onto U_i ∩ Q


class Master(NamedTuple):
    """A master j (an exogenous disturbance w_j, Sec. 4.1): its trajectory w_j(t) as
    (t, x, y, z) waypoints, or none (it holds ``initial``)."""

    waypoints: tuple[tuple[float, ...], ...]
    smooth: bool
    initial: tuple[float, ...]


class Follower(NamedTuple):
    """A follower i: Algorithm 1's step size, step radius and flying region U_i = FR."""

    mu: float
    nu: float
    lo: tuple[float, ...]
    hi: tuple[float, ...]


def formation_role(sc: Scenario, uav: str) -> Master | Follower:
    """What ``formation_target`` needs of ``uav``, as plain floats once (not every 5 ms)."""
    v = sc.vehicle(uav)
    if v.role == "master":
        return Master(tuple(tuple(map(float, w)) for w in v.trajectory or ()),
                      v.interp == "smooth", tuple(map(float, v.initial)))
    return Follower(sc.planner.mu, sc.planner.nu, tuple(map(float, sc.region.lo)),
                    tuple(map(float, sc.region.hi)))


def formation_target(role: Master | Follower, y_i: Sequence[float],
                     y_nbr: Sequence[Sequence[float]], t: float) -> tuple[float, ...]:
    r"""One vehicle's setpoint u_i^{k+1} of the formation (Sec. 4.1) at plant time ``t``.

    A master follows its trajectory, u_j^{k+1} = w_j(t) (it holds its initial position
    without one): the masters are the game's exogenous disturbances w (4.6). A follower
    takes one projected pseudo-gradient step at the measured outputs (Algorithm 1 with the
    partial gradient (4.5), ``ppgd_step_floats``):

    .. math:: u_i^{k+1} = \Pi_{\mathcal{U}_i \cap \mathcal{Q}(y_i^k, \nu)}
                          \left(y_i^k - \mu \sum_{j \in N_i} (y_i^k - y_j^k)\right)

    whose fixed point is the optimal formation (4.6). ``y_nbr``: the graph neighbours'
    measured positions in the scenario's order (a master needs none).
    """
    if isinstance(role, Master):
        if not role.waypoints:
            return role.initial
        return trajectory_point_floats(role.waypoints, t, smooth=role.smooth)
    return ppgd_step_floats(y_i, y_nbr, mu=role.mu, nu=role.nu, lo=role.lo, hi=role.hi)
