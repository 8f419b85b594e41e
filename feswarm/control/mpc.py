"""Nominal linear MPC of the outer loop (Sec. 3.1.2): the CFTOC (3.6), solved exactly.

The model is the hover linearization (2.5) discretized with the sampling period tau (3.5);
the state x = (p, v, rpy) is the deviation from hover at the setpoint, expressed in the heading
frame as for the LQR. Pure math (matrices, sets, checks) lives in functions; the solvers'
workspaces are in ``feswarm.control.mpc_solvers``, the condensed problem they mostly solve in
``feswarm.control.mpc_condensed``.

Formulation (variables x_0..x_J, v_0..v_{J-1} and five slacks s):

    min  1/2 (sum_{j<J} x_j'Q x_j + v_j'R v_j + x_J'P x_J + rho_2 s's) + rho_1 1's
    s.t. x_0 = x(k)                                   initial state
         x_{j+1} = Ad x_j + Bd v_j                    (3.5)
         |roll|, |pitch| <= tilt_max + s,  |v_i| <= v_max + s        softened state box, j >= 1
         f_min - mg <= delta f <= f_max - mg,  |w| <= w_max           hard input box
         s >= 0

with Q, R the LQR's weights times tau and P the DARE solution, so that without active
constraints the first input is the discrete LQR's, K_J x. The default solver meets this to
the arithmetic's precision: it applies K_J's rollout wherever that meets every constraint
(then it is the exact optimum) and solves the QP with DAQP's active-set method otherwise;
tests/test_mpc.py checks both against an independent high-precision solve. The terminal set
of Assumption 5 (iv), the largest sub-level set {x'Px <= alpha} on which K_J meets every
constraint, is computed (``MpcDesign.alpha``) and every solve reports whether the predicted
x_J lies in it; it is *not* imposed in the QP. With J = 20 at 200 Hz the horizon is 0.1 s,
shorter than the vehicle's time constants, so from most measured states x_J cannot reach
X_f: a hard terminal constraint would make (3.6) infeasible, and a softened one (a box
inscribed in X_f in P^1/2 coordinates, tried first) made the QP stiff for OSQP (15 of 500
closed-loop solves at the iteration limit, p99 42 ms instead of 1.9 ms) and the response
twice as aggressive. The count of solves whose x_J left X_f is in the plant's status.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from feswarm.control.lqr import (
    NVO,
    NXO,
    Controller,
    heading_error,
    hover_linearization,
    lqr_weights,
    saturate_position_error,
)
from feswarm.control.mpc_condensed import CondensedMpc, condense
from feswarm.control.mpc_solvers import SOLVERS, DaqpProblem, OsqpProblem
from feswarm.control.params import QuadParams
from feswarm.kernel.scenario import Mpc

#: The scenario schema's MPC defaults (a frozen Struct: one value serves every default).
DEFAULT_LIMITS = Mpc()


def discretize(a: NDArray, b: NDArray, tau: float, method: str = "zoh") -> tuple[NDArray, NDArray]:
    """(Ad, Bd) of the sampled model (3.5).

    ``"euler"`` is the thesis' forward Euler, Ad = I + tau A, Bd = tau B. ``"zoh"`` (default) is
    exact for an input held constant over each period, which is what the plant does with the
    controller's command: Ad = e^{A tau}, Bd = int_0^tau e^{A s} ds B.
    """
    n, m = b.shape
    if method == "euler":
        return np.eye(n) + tau * a, tau * b
    if method != "zoh":
        raise ValueError(f"discretization must be 'zoh' or 'euler', not {method!r}")
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:] = a, b
    e = scipy.linalg.expm(blk * tau)
    return e[:n, :n], e[:n, n:]


def is_stabilizable(a: NDArray, b: NDArray, *, discrete: bool, tol: float = 1e-9) -> bool:
    """Assumption 5 (i) by the PBH test: rank [A - lambda I, B] = n for every eigenvalue lambda
    of A that is not strictly stable."""
    n = a.shape[0]
    for lam in np.linalg.eigvals(a):
        unstable = abs(lam) >= 1 - tol if discrete else lam.real >= -tol
        if unstable and np.linalg.matrix_rank(np.hstack([a - lam * np.eye(n), b]), tol=1e-7) < n:
            return False
    return True


def dare_terminal(ad: NDArray, bd: NDArray, q: NDArray, r: NDArray) -> tuple[NDArray, NDArray]:
    """Terminal cost P (discrete ARE) and the terminal law K_J = -(B'PB + R)^-1 B'PA, so that
    v = K_J x (proof of Assumption 5 (iv))."""
    p = scipy.linalg.solve_discrete_are(ad, bd, q, r)
    k = -np.linalg.solve(bd.T @ p @ bd + r, bd.T @ p @ ad)
    return p, k


def terminal_decrease_margin(ad: NDArray, bd: NDArray, q: NDArray, r: NDArray, p: NDArray,
                             k: NDArray) -> float:
    """Largest eigenvalue of (A + BK)'P(A + BK) - P + Q + K'RK: Assumption 5 (iv) asks
    l_J(x+) - l_J(x) <= -l(x, K_J x) for all x, i.e. this is <= 0 (it is 0 for the DARE)."""
    acl = ad + bd @ k
    m = acl.T @ p @ acl - p + q + k.T @ r @ k
    return float(np.linalg.eigvalsh((m + m.T) / 2).max())


def terminal_level(p: NDArray, h: NDArray, g: NDArray) -> float:
    """alpha of the largest sub-level set {x'Px <= alpha} inside {h x <= g}: for each row,
    max over the ellipsoid of h_i x is sqrt(alpha h_i P^-1 h_i') (Assumption 5 (iv))."""
    pinv = np.linalg.inv(p)
    return float(np.min(g**2 / np.einsum("ij,jk,ik->i", h, pinv, h)))


class MpcDesign:
    """Everything about the MPC that does not change from one solve to the next."""

    def __init__(self, p: QuadParams, q: NDArray, r: NDArray, *, tau: float, horizon: int = 20,
                 limits: Mpc = DEFAULT_LIMITS, discretization: str = "zoh",
                 slack_l1: float = 1e3, slack_l2: float = 1e3, max_error_m: float = 0.3) -> None:
        a, b = hover_linearization(p)
        # Stage weights tau Q, tau R: the sampled version of the continuous cost the LQR
        # minimises, so costs (and the slack penalties against them) do not scale with 1/tau.
        q, r = tau * q, tau * r
        self.params, self.q, self.r, self.tau, self.horizon = p, q, r, tau, horizon
        self.limits = limits
        self.ad, self.bd = discretize(a, b, tau, discretization)
        self.stabilizable = is_stabilizable(self.ad, self.bd, discrete=True)
        if not self.stabilizable:
            raise ValueError("(Ad, Bd) is not stabilizable: Assumption 5 (i) fails")
        self.p, self.k_term = dare_terminal(self.ad, self.bd, q, r)
        if limits.terminal_cost == "stage":
            self.p = q.copy()
            self.k_term = -np.linalg.solve(self.bd.T @ q @ self.bd + r, self.bd.T @ q @ self.ad)
        self.decrease_margin = terminal_decrease_margin(self.ad, self.bd, q, r, self.p,
                                                        self.k_term)
        # The box constraints are the scenario's (feswarm.kernel.scenario.Mpc); thrust up to
        # the four motors' limit.
        thrust_max = 4 * p.motor_thrust_max_n
        self.tilt_max_rad = math.radians(limits.tilt_max_deg)
        hover = p.hover_thrust_n
        self.v_lo = np.array([limits.thrust_min_n - hover, *(-np.array(limits.rate_max_rps))])
        self.v_hi = np.array([thrust_max - hover, *limits.rate_max_rps])
        # State rows under constraint: roll, pitch, vx, vy, vz.
        self.x_rows = np.array([6, 7, 3, 4, 5])
        self.x_max = np.array([self.tilt_max_rad] * 2 + [limits.speed_max_mps] * 3)
        # Terminal set X_f: the largest x'Px <= alpha inside the state box and, under K_J,
        # the input box (Assumption 5 (iv)).
        hx = np.zeros((2 * len(self.x_rows), NXO))
        for i, row in enumerate(self.x_rows):
            hx[2 * i, row], hx[2 * i + 1, row] = 1.0, -1.0
        gx = np.repeat(self.x_max, 2)
        hv = np.vstack([self.k_term, -self.k_term])
        gv = np.concatenate([self.v_hi, -self.v_lo])
        self.alpha = terminal_level(self.p, np.vstack([hx, hv]), np.concatenate([gx, gv]))
        self.slack_l1, self.slack_l2 = slack_l1, slack_l2
        self.max_error_m = max_error_m
        self.condensed: CondensedMpc = condense(self.ad, self.bd, q, r, self.p, horizon,
                                                self.x_rows, self.x_max, self.v_lo, self.v_hi,
                                                slack_l1, slack_l2)
        c = self.condensed
        law_terminal = c.terminal[:, :NXO] + c.terminal[:, NXO:NXO + c.n_inputs] @ c.law
        self.law_terminal_cost = law_terminal.T @ self.p @ law_terminal

    def in_terminal_set(self, x: NDArray) -> bool:
        return float(x @ self.p @ x) <= self.alpha


class MpcController:
    """The MPC as a fleet controller: one solver workspace per vehicle.

    With ``daqp`` the whole fleet's unconstrained law is checked at once and only the
    vehicles whose constraints would be active reach the QP solver. A solve that returns no
    solution (DAQP's iteration cap; OSQP's, or its wall-clock budget ``time_limit_s``) falls
    back to the LQR law, saturated, and is counted. ``time_limit_s`` None means no wall-clock
    limit, as in lockstep: the result then never depends on the machine's load. DAQP has no
    wall-clock limit in either clock (feswarm.control.mpc_solvers.DaqpProblem)."""

    def __init__(self, p: QuadParams, design: MpcDesign, n_vehicles: int, fallback: Controller,
                 *, time_limit_s: float | None = None, solver: str = "daqp") -> None:
        if solver not in SOLVERS:
            raise ValueError(f"MPC solver must be one of {SOLVERS}, not {solver!r}")
        self.params = p
        self.design = design
        self.solver = solver
        if solver == "daqp":
            self.problems: list = [DaqpProblem(design.condensed) for _ in range(n_vehicles)]
        else:
            self.problems = [OsqpProblem(design, time_limit_s=time_limit_s)
                             for _ in range(n_vehicles)]
        self.fallback = fallback
        self.solves = 0
        self.qp_solves = 0  # solves that needed the QP solver (some constraint active)
        self.fallbacks = 0
        self.terminal_outside = 0

    @classmethod
    def from_weights(cls, p: QuadParams, n_vehicles: int, fallback: Controller, *, tau: float,
                     horizon: int = 20, discretization: str = "zoh",
                     limits: Mpc = DEFAULT_LIMITS, time_limit_s: float | None = None,
                     solver: str = "daqp", max_error_m: float = 0.3, slack_l1: float = 1e3,
                     slack_l2: float = 1e3, **weights: float) -> MpcController:
        q, r = lqr_weights(**weights)
        design = MpcDesign(p, q, r, tau=tau, horizon=horizon, limits=limits,
                           discretization=discretization, max_error_m=max_error_m,
                           slack_l1=slack_l1, slack_l2=slack_l2)
        return cls(p, design, n_vehicles, fallback, time_limit_s=time_limit_s, solver=solver)

    def first_inputs(self, dx: NDArray) -> tuple[NDArray, NDArray]:
        """v_0 (n, 4) for the deviation states ``dx`` (n, 9), and where it is valid (n,)."""
        d, n = self.design, dx.shape[0]
        self.solves += n
        if self.solver == "daqp":
            v, ok = d.condensed.unconstrained_is_optimal(dx)
            v = v.copy()
            free = dx[ok]
            # x_J'P x_J of the law's prediction, a quadratic form in x_0.
            self.terminal_outside += int(np.sum(np.einsum("ij,jk,ik->i", free,
                                                          d.law_terminal_cost, free)
                                                > d.alpha))
            todo = np.flatnonzero(~ok)
            self.qp_solves += todo.size
        else:
            v, ok, todo = np.zeros((n, NVO)), np.zeros(n, dtype=bool), np.arange(n)
        for i in todo:
            v[i], x_term, ok[i] = self.problems[i].solve(dx[i])
            if ok[i] and not d.in_terminal_set(x_term):
                self.terminal_outside += 1
        return v, ok

    def command(self, x: NDArray, sp_pos: NDArray, sp_yaw: NDArray) -> tuple[NDArray, NDArray]:
        d = self.design
        # The linear model is local, as for the LQR: a far setpoint is seen max_error_m away.
        dx = saturate_position_error(heading_error(x, sp_pos, sp_yaw), d.max_error_m)
        v, ok = self.first_inputs(dx)
        failed = np.flatnonzero(~ok)
        if failed.size:
            self.fallbacks += failed.size
            thrust, rates = self.fallback.command(x[failed], sp_pos[failed], sp_yaw[failed])
            v[failed, 0] = thrust - self.params.hover_thrust_n
            v[failed, 1:] = rates
            v[failed] = np.clip(v[failed], d.v_lo, d.v_hi)
        return self.params.hover_thrust_n + v[:, 0], v[:, 1:]
