"""Outer-loop LQR of the cascade (Sec. 2.2, 3.1.1), designed on the linearization (2.3)/(2.5).

The outer model has state x = (p, v, rpy) in R^9 and input v = (f_z, w) in R^4: the inner
rate loop is taken as ideal (Assumption 4), so body rates are inputs. Pure functions, and
``LqrController``, the law as a fleet controller (the ``Controller`` protocol every local
controller meets: the plant's and the bridge's rates mode run it alike).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from feswarm.control.params import QuadParams

NXO, NVO = 9, 4  # outer-loop state and input sizes


def hover_linearization(p: QuadParams, yaw: float = 0.0) -> tuple[NDArray, NDArray]:
    r"""(A, B) of (2.5a): the Jacobians of the outer model (2.1)-(2.2) with body rates as
    inputs (feswarm.plant.dynamics.outer_rhs) at hover (A.1) with heading ``yaw``.

    At hover, thrust mg along z: d(p_ddot)/d(roll, pitch) = g [[s_a, c_a], [-c_a, s_a]],
    d(p_ddot_z)/d(f_z) = 1/m, and the Euler rates equal the body rates.
    """
    g, ca, sa = p.gravity_mps2, np.cos(yaw), np.sin(yaw)
    a = np.zeros((NXO, NXO))
    a[0:3, 3:6] = np.eye(3)
    a[3, 6], a[3, 7] = g * sa, g * ca
    a[4, 6], a[4, 7] = -g * ca, g * sa
    b = np.zeros((NXO, NVO))
    b[5, 0] = 1.0 / p.mass_kg
    b[6:9, 1:4] = np.eye(3)
    return a, b


def lqr_gain(a: NDArray, b: NDArray, q: NDArray, r: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    r"""Continuous-time infinite-horizon LQR, (3.3)-(3.4).

    .. math:: K = R^{-1} B^\top P, \qquad Q + A^\top P + P A - P B R^{-1} B^\top P = 0

    Returns ``(K, P, eig)``: the gain (u = -K x), the stabilizing Riccati solution, and the
    closed-loop eigenvalues of A - B K (all with negative real part when (A, B) is
    stabilizable and (Q^{1/2}, A) detectable, Lemma 13).
    """
    pmat = scipy.linalg.solve_continuous_are(a, b, q, r)
    k = np.linalg.solve(r, b.T @ pmat)
    return k, pmat, np.linalg.eigvals(a - b @ k)


def lqr_weights(q_pos: float, q_vel: float, q_att: float, q_yaw: float, r_thrust: float,
                r_rate: float) -> tuple[NDArray, NDArray]:
    """Diagonal Q (9x9) and R (4x4) from per-group weights."""
    q = np.diag([q_pos] * 3 + [q_vel] * 3 + [q_att, q_att, q_yaw])
    r = np.diag([r_thrust] + [r_rate] * 3)
    return q, r


def wrap_angle(a: NDArray) -> NDArray:
    """Angle in [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def heading_error(x: NDArray, sp_pos: NDArray, sp_yaw: NDArray) -> NDArray:
    """Deviation (N, 9) of the outer state from hover at the setpoint, in the heading frame.

    The linear model is designed at yaw 0; at any other heading the position and velocity
    errors are expressed in the heading frame R_z(yaw)^T, where the linearization (2.3) at that
    heading coincides with the yaw-0 one, and the yaw error is wrapped so a vehicle never
    turns the long way round.
    """
    yaw = x[:, 8]
    c, s = np.cos(yaw), np.sin(yaw)
    ep = x[:, 0:3] - sp_pos
    v = x[:, 3:6]
    dx = np.empty((x.shape[0], NXO))
    dx[:, 0] = c * ep[:, 0] + s * ep[:, 1]  # R_z(yaw)^T (p - u)
    dx[:, 1] = -s * ep[:, 0] + c * ep[:, 1]
    dx[:, 2] = ep[:, 2]
    dx[:, 3] = c * v[:, 0] + s * v[:, 1]  # R_z(yaw)^T v
    dx[:, 4] = -s * v[:, 0] + c * v[:, 1]
    dx[:, 5] = v[:, 2]
    dx[:, 6:8] = x[:, 6:8]
    dx[:, 8] = wrap_angle(yaw - sp_yaw)
    return dx


def saturate_position_error(dx: NDArray, max_error_m: float) -> NDArray:
    """``dx`` with its position part scaled down to at most ``max_error_m`` in norm."""
    ep = dx[:, 0:3]
    norm = np.sqrt(np.einsum("ij,ij->i", ep, ep))
    out = dx.copy()
    out[:, 0:3] = ep * (max_error_m / np.maximum(norm, max_error_m))[:, None]
    return out


def lqr_command(x: NDArray, sp_pos: NDArray, sp_yaw: NDArray, k: NDArray,
                p: QuadParams, *, max_error_m: float = 0.3) -> tuple[NDArray, NDArray]:
    r"""Outer LQR law (3.2a) for setpoints u = p_ref: (thrust, body-rate reference).

    The state deviation is ``heading_error``'s. Its position part is saturated to
    ``max_error_m`` in norm: the LQR is a local law (Lemma 5 is local), and a setpoint metres
    away would command a tilt that flips the vehicle. Within the ball the law is exactly
    (3.2a); the planner's steps (bounded by nu) stay inside it.

    Parameters
    ----------
    x : (N, 12) ndarray       States.
    sp_pos : (N, 3) ndarray   Position setpoints u_i [m].
    sp_yaw : (N,) ndarray     Heading setpoints [rad].
    k : (4, 9) ndarray        Gain from ``lqr_gain`` at yaw 0.
    """
    dx = saturate_position_error(heading_error(x, sp_pos, sp_yaw), max_error_m)
    dv = -dx @ k.T  # (3.2a): delta v = -K delta x
    return p.hover_thrust_n + dv[:, 0], dv[:, 1:4]


class Controller(Protocol):
    """An outer controller: states and setpoints to (total thrust, body-rate reference)."""

    def command(self, x: NDArray, sp_pos: NDArray, sp_yaw: NDArray) -> tuple[NDArray, NDArray]:
        ...


class LqrController:
    """The LQR of Sec. 3.1.1 on the hover linearization, shared by all vehicles."""

    def __init__(self, p: QuadParams, q: NDArray, r: NDArray, *, max_error_m: float = 0.3) -> None:
        a, b = hover_linearization(p)
        self.params = p
        self.max_error_m = max_error_m
        self.gain, self.riccati, self.closed_loop_eig = lqr_gain(a, b, q, r)

    @classmethod
    def from_weights(cls, p: QuadParams, *, max_error_m: float = 0.3,
                     **weights: float) -> LqrController:
        return cls(p, *lqr_weights(**weights), max_error_m=max_error_m)

    def command(self, x: NDArray, sp_pos: NDArray, sp_yaw: NDArray) -> tuple[NDArray, NDArray]:
        return lqr_command(x, sp_pos, sp_yaw, self.gain, self.params,
                           max_error_m=self.max_error_m)
