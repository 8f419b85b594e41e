"""The QP solvers that the MPC can use for its CFTOC (3.6), one workspace per vehicle.

``daqp`` (default) solves the condensed problem (``feswarm.control.mpc_condensed``) with DAQP,
a dual active-set method: it ends at the exact minimiser, to the arithmetic's precision, in a
finite number of iterations, and it is warm-started from the previous solve's active set.
``osqp`` is the sparse problem with OSQP, an ADMM method that stops at a tolerance: kept
for comparison; bench/bench_mpc_solvers.py measures both, and the others it tried.

``solve(x0)`` returns (v_0, x_J, ok): the first input, the predicted terminal state and
whether the solver returned a solution (otherwise v_0 is meaningless).
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from feswarm.control.lqr import NVO, NXO
from feswarm.control.mpc_condensed import CondensedMpc

SOLVERS = ("daqp", "osqp")

class DaqpProblem:
    """One vehicle's DAQP workspace on the condensed (3.6)."""

    def __init__(self, c: CondensedMpc, *, iter_limit: int = 2000) -> None:
        self.c = c
        self.model = daqp.Model()
        lo, hi = c.bounds(np.zeros(NXO))
        flag, _ = self.model.setup(c.h, c.cost_vector(np.zeros(NXO)), c.a, hi, lo)
        if flag < 0:
            raise ValueError(f"DAQP could not set up the MPC's QP (exit flag {flag}): the "
                             "condensed Hessian is not positive definite")
        settings = self.model.settings
        # A deterministic cap on the work (an active-set step is one rank update). No wall
        # clock: DAQP's wheels do not enforce their time_limit setting (a 1 us limit did
        # not stop a 17-step solve), so the cap is what bounds a solve.
        settings["iter_limit"] = iter_limit
        self.model.settings = settings
        self.iterations = 0
        self.z = np.zeros(c.h.shape[0])

    def solve(self, x0: NDArray) -> tuple[NDArray, NDArray, bool]:
        lo, hi = self.c.bounds(x0)
        self.model.update(f=self.c.cost_vector(x0), bupper=hi, blower=lo)
        z, _, flag, info = self.model.solve()
        self.iterations += int(info["iterations"])
        self.z = z  # the whole solution (inputs, slacks), for checks
        if flag < 0:
            return np.zeros(NVO), np.zeros(NXO), False
        return z[:NVO].copy(), self.c.terminal @ np.concatenate([x0, z]), True


@dataclass(frozen=True)
class SparseMpc:
    """(3.6) over z = (x_0..x_J, v_0..v_{J-1}, s): cost 1/2 z'Hz + q'z, l <= A z <= u; the
    first 9 rows of A are -x_0, so x(k) enters as l[:9] = u[:9] = -x(k)."""

    h: sp.csc_matrix
    q: NDArray
    a: sp.csc_matrix
    l: NDArray  # noqa: E741 - the bounds l <= A z <= u, as (3.6) and OSQP name them
    u: NDArray
    iv: int      # index of v_0 in z
    i_term: int  # index of x_J in z


def sparse_problem(d) -> SparseMpc:
    """The sparse (3.6) of the design ``d`` (a ``feswarm.control.mpc.MpcDesign``)."""
    jh, nx, nv = d.horizon, NXO, NVO
    ns = len(d.x_rows)
    nx_all, nv_all = nx * (jh + 1), nv * jh
    hess = sp.block_diag([d.q] * jh + [d.p] + [d.r] * jh + [sp.eye(ns) * d.slack_l2],
                         format="csc")
    q = np.concatenate([np.zeros(nx_all + nv_all), np.full(ns, d.slack_l1)])
    ad, bd = sp.csc_matrix(d.ad), sp.csc_matrix(d.bd)
    # Dynamics: -x_0 = -x(k); Ad x_j + Bd v_j - x_{j+1} = 0.
    dyn_x = sp.kron(sp.eye(jh + 1), -sp.eye(nx)) + sp.kron(sp.eye(jh + 1, k=-1), ad)
    dyn_v = sp.kron(sp.vstack([sp.csc_matrix((1, jh)), sp.eye(jh)]), bd)
    dyn = sp.hstack([dyn_x, dyn_v, sp.csc_matrix((nx_all, ns))])
    # Softened state box on stages 1..J: x_i - s <= x_max and x_i + s >= -x_max.
    sel = sp.csc_matrix((np.ones(ns), (np.arange(ns), d.x_rows)), shape=(ns, nx))
    st_x = sp.kron(sp.hstack([sp.csc_matrix((jh, 1)), sp.eye(jh)]), sel)
    st_s = sp.kron(np.ones((jh, 1)), sp.eye(ns))
    zero_v = sp.csc_matrix((ns * jh, nv_all))
    upper = sp.hstack([st_x, zero_v, -st_s])
    lower = sp.hstack([st_x, zero_v, st_s])
    inputs = sp.hstack([sp.csc_matrix((nv_all, nx_all)), sp.eye(nv_all),
                        sp.csc_matrix((nv_all, ns))])
    slack_pos = sp.hstack([sp.csc_matrix((ns, nx_all + nv_all)), sp.eye(ns)])
    a_mat = sp.vstack([dyn, upper, lower, inputs, slack_pos], format="csc")
    xm = np.tile(d.x_max, jh)
    lo = np.concatenate([np.zeros(nx_all), np.full(ns * jh, -np.inf), -xm,
                         np.tile(d.v_lo, jh), np.zeros(ns)])
    hi = np.concatenate([np.zeros(nx_all), xm, np.full(ns * jh, np.inf),
                         np.tile(d.v_hi, jh), np.full(ns, np.inf)])
    return SparseMpc(hess, q, a_mat, lo, hi, nx_all, nx_all - nx)


class OsqpProblem:
    """One vehicle's OSQP workspace on the sparse (3.6): set up once, then each solve
    updates only the initial-state bounds and warm-starts from the previous solution."""

    def __init__(self, d, *, time_limit_s: float | None = None, eps: float = 1e-4,
                 polish: bool = False, max_iter: int = 4000) -> None:
        self.qp = qp = sparse_problem(d)
        self.l, self.u = qp.l.copy(), qp.u.copy()
        self.solver = osqp.OSQP()
        # A termination check every 5 iterations: 4x faster than OSQP's default of 25.
        self.solver.setup(qp.h, qp.q, qp.a, self.l, self.u, verbose=False, warm_starting=True,
                          eps_abs=eps, eps_rel=eps, check_termination=5, polishing=polish,
                          time_limit=1e10 if time_limit_s is None else time_limit_s,
                          max_iter=max_iter)
        self.iterations = 0

    def solve(self, x0: NDArray) -> tuple[NDArray, NDArray, bool]:
        self.l[:NXO] = -x0  # the first dynamics rows read -x_0 = -x(k)
        self.u[:NXO] = -x0
        self.solver.update(l=self.l, u=self.u)
        res = self.solver.solve(raise_error=False)
        self.iterations += int(res.info.iter)
        if res.info.status_val != 1:  # anything but OSQP_SOLVED
            return np.zeros(NVO), np.zeros(NXO), False
        return (np.asarray(res.x[self.qp.iv:self.qp.iv + NVO]),
                np.asarray(res.x[self.qp.i_term:self.qp.i_term + NXO]), True)
