"""Nominal linear MPC of the outer loop (Sec. 3.1.2): the CFTOC (3.6) solved by OSQP.

The model is the hover linearization (2.5) discretized with the sampling period tau (3.5);
the state x = (p, v, rpy) is the deviation from hover at the setpoint, expressed in the heading
frame as for the LQR. Pure math (matrices, sets, checks) lives in functions; ``MpcProblem``
holds one OSQP workspace, set up once and then only updated, warm-started.

Formulation (sparse, variables z = (x_0..x_J, v_0..v_{J-1}, s (5))):

    min  sum_j x_j'Q x_j + v_j'R v_j + x_J'P x_J + rho_1 sum s + rho_2 s's
    s.t. x_0 = x(k)                                   initial state: an equality, always feasible
         x_{j+1} = Ad x_j + Bd v_j                    (3.5)
         |roll|, |pitch| <= tilt_max + s,  |v_i| <= v_max + s        softened state box, j >= 1
         f_min - mg <= delta f <= f_max - mg,  |w| <= w_max           hard input box

with Q, R the LQR's weights times tau and P the DARE solution, so that without active
constraints the first input is the discrete LQR's, K_J x (a test checks it). The terminal set of
Assumption 5 (iv), the largest sub-level set {x'Px <= alpha} on which K_J meets every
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
import osqp
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import NDArray

from feswarm.kernel.scenario import Mpc
from feswarm.plant.lqr import (NVO, NXO, heading_error, hover_linearization, lqr_weights,
                       saturate_position_error)
from feswarm.plant.fleet import Controller
from feswarm.plant.params import QuadParams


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
                 limits: Mpc = Mpc(), discretization: str = "zoh",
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

    def in_terminal_set(self, x: NDArray) -> bool:
        return float(x @ self.p @ x) <= self.alpha


class MpcProblem:
    """One vehicle's OSQP workspace for (3.6): set up once, then ``solve(x0)`` updates only the
    initial-state bounds and warm-starts from the previous solution."""

    def __init__(self, d: MpcDesign, *, time_limit_s: float = 3e-3, eps: float = 1e-4) -> None:
        self.d = d
        jh, nx, nv = d.horizon, NXO, NVO
        ns = len(d.x_rows)
        self.nx_all = nx * (jh + 1)
        self.nv_all = nv * jh
        self.iv = self.nx_all  # index of v_0
        # One slack per constrained state component bounds its violation over the whole
        # horizon (an exact penalty with rho_1 large enough): 5 slacks, not 5 J.
        hess = sp.block_diag([d.q] * jh + [d.p] + [d.r] * jh + [sp.eye(ns) * d.slack_l2],
                             format="csc")
        q = np.concatenate([np.zeros(self.nx_all + self.nv_all), np.full(ns, d.slack_l1)])
        ad, bd = sp.csc_matrix(d.ad), sp.csc_matrix(d.bd)
        # Dynamics: -x_0 = -x(k); Ad x_j + Bd v_j - x_{j+1} = 0.
        dyn_x = sp.kron(sp.eye(jh + 1), -sp.eye(nx)) + sp.kron(sp.eye(jh + 1, k=-1), ad)
        dyn_v = sp.kron(sp.vstack([sp.csc_matrix((1, jh)), sp.eye(jh)]), bd)
        dyn = sp.hstack([dyn_x, dyn_v, sp.csc_matrix((self.nx_all, ns))])
        # Softened state box on stages 1..J: x_i - s <= x_max and x_i + s >= -x_max.
        sel = sp.csc_matrix((np.ones(ns), (np.arange(ns), d.x_rows)), shape=(ns, nx))
        st_x = sp.kron(sp.hstack([sp.csc_matrix((jh, 1)), sp.eye(jh)]), sel)
        st_s = sp.kron(np.ones((jh, 1)), sp.eye(ns))
        zero_v = sp.csc_matrix((ns * jh, self.nv_all))
        upper = sp.hstack([st_x, zero_v, -st_s])
        lower = sp.hstack([st_x, zero_v, st_s])
        inputs = sp.hstack([sp.csc_matrix((self.nv_all, self.nx_all)), sp.eye(self.nv_all),
                            sp.csc_matrix((self.nv_all, ns))])
        slack_pos = sp.hstack([sp.csc_matrix((ns, self.nx_all + self.nv_all)), sp.eye(ns)])
        a_mat = sp.vstack([dyn, upper, lower, inputs, slack_pos], format="csc")
        xm = np.tile(d.x_max, jh)
        self.l = np.concatenate([np.zeros(self.nx_all), np.full(ns * jh, -np.inf), -xm,
                                 np.tile(d.v_lo, jh), np.zeros(ns)])
        self.u = np.concatenate([np.zeros(self.nx_all), xm, np.full(ns * jh, np.inf),
                                 np.tile(d.v_hi, jh), np.full(ns, np.inf)])
        self.solver = osqp.OSQP()
        # eps 1e-4 and a termination check every 5 iterations: measured 4x faster than
        # OSQP's defaults (1e-3 / 25 would stop early; 1e-5 is finer than any actuator).
        self.solver.setup(hess, q, a_mat, self.l, self.u, verbose=False, warm_starting=True,
                          eps_abs=eps, eps_rel=eps, check_termination=5, polishing=False,
                          time_limit=time_limit_s, max_iter=4000)
        self.solves = 0
        self.terminal_outside = 0

    def solve(self, x0: NDArray) -> tuple[NDArray, bool]:
        """First input v_0 for the deviation state ``x0`` (9,), and whether OSQP returned
        "solved" within its time limit (otherwise v_0 is meaningless)."""
        self.l[:NXO] = -x0  # the first dynamics rows read -x_0 = -x(k)
        self.u[:NXO] = -x0
        self.solver.update(l=self.l, u=self.u)
        res = self.solver.solve(raise_error=False)
        self.solves += 1
        if res.info.status_val != 1:  # anything but OSQP_SOLVED
            return np.zeros(NVO), False
        x_terminal = res.x[self.nx_all - NXO:self.nx_all]
        if not self.d.in_terminal_set(x_terminal):
            self.terminal_outside += 1
        return np.asarray(res.x[self.iv:self.iv + NVO]), True


class MpcController:
    """The MPC as a fleet controller: one warm-started problem per vehicle; a solve that does
    not return "solved" in time falls back to the LQR law, saturated, and is counted."""

    def __init__(self, p: QuadParams, design: MpcDesign, n_vehicles: int, fallback: Controller,
                 *, time_limit_s: float = 3e-3) -> None:
        self.params = p
        self.design = design
        self.problems = [MpcProblem(design, time_limit_s=time_limit_s) for _ in
                         range(n_vehicles)]
        self.fallback = fallback
        self.fallbacks = 0

    @classmethod
    def from_weights(cls, p: QuadParams, n_vehicles: int, fallback: Controller, *, tau: float,
                     horizon: int = 20, discretization: str = "zoh",
                     limits: Mpc = Mpc(), time_limit_s: float = 3e-3,
                     max_error_m: float = 0.3, slack_l1: float = 1e3, slack_l2: float = 1e3,
                     **weights: float) -> "MpcController":
        q, r = lqr_weights(**weights)
        design = MpcDesign(p, q, r, tau=tau, horizon=horizon, limits=limits,
                           discretization=discretization, max_error_m=max_error_m,
                           slack_l1=slack_l1, slack_l2=slack_l2)
        return cls(p, design, n_vehicles, fallback, time_limit_s=time_limit_s)

    @property
    def terminal_outside(self) -> int:
        return sum(p.terminal_outside for p in self.problems)

    def command(self, x: NDArray, sp_pos: NDArray, sp_yaw: NDArray) -> tuple[NDArray, NDArray]:
        d = self.design
        # The linear model is local, as for the LQR: a far setpoint is seen max_error_m away.
        dx = saturate_position_error(heading_error(x, sp_pos, sp_yaw), d.max_error_m)
        v = np.empty((x.shape[0], NVO))
        failed = []
        for i, prob in enumerate(self.problems):
            v[i], ok = prob.solve(dx[i])
            if not ok:
                failed.append(i)
        if failed:
            self.fallbacks += len(failed)
            thrust, rates = self.fallback.command(x[failed], sp_pos[failed], sp_yaw[failed])
            v[failed, 0] = thrust - self.params.hover_thrust_n
            v[failed, 1:] = rates
            v[failed] = np.clip(v[failed], d.v_lo, d.v_hi)
        return self.params.hover_thrust_n + v[:, 0], v[:, 1:]
