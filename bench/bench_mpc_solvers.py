"""Benchmark: a bake-off of QP solvers on the MPC's own problems (issue 13).

    .venv/bin/python -m pip install proxsuite piqp     # the candidates beside daqp and osqp
    .venv/bin/python bench/bench_mpc_solvers.py

The QPs are the CFTOC (3.6) of the seed's MPC (horizon 20, 200 Hz, the scenario's weights and
limits), captured along three closed-loop flights (bench/mpc_captures.py): the seed
formation, 1.5 m setpoint steps and a hover under 1 cm measurement noise. Each candidate
replays every vehicle's sequence in flight order, one workspace per vehicle, so that warm
starts see the successive problems they see in flight. For each it prints

- the first-input error against an exact reference solve, as a fraction of the input range
  (the largest over the four inputs), median and max, over all QPs and over those with an
  active constraint;
- the solve time, median and p99, and the fallbacks at the 3 ms limit (solves slower than
  3 ms or without a solution);
- the seed formation flown closed loop with it: final error and settle time.

The reference is DAQP from a cold start on the condensed problem; on every QP with an active
constraint it is replaced by the solution certified by the KKT conditions of the sparse
problem (mpc_captures.certified_first_input), and the gaps to it, and to PIQP (an
interior-point method) at 1e-10, are printed. Budget (issue 13): error <= 1e-3 on every QP,
median <= 0.1 ms, p99 <= 1 ms, no fallback.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import daqp  # noqa: E402
import mpc_captures as mc  # noqa: E402
import osqp  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from feswarm.control.controllers import build_controllers  # noqa: E402
from feswarm.control.lqr import NVO, heading_error, saturate_position_error  # noqa: E402
from feswarm.control.mpc import MpcController  # noqa: E402
from feswarm.control.mpc_condensed import INF  # noqa: E402
from feswarm.control.mpc_solvers import DaqpProblem, OsqpProblem, sparse_problem  # noqa: E402
from feswarm.control.params import CRAZYFLIE_2 as P  # noqa: E402

LIMIT_MS = 3.0
BIG = 1e20  # proxsuite's dense solver reports no solution with inf bounds


def finite(b, big=np.inf):
    """DAQP's 1e30 as another solver's infinity."""
    return np.where(b >= INF, big, np.where(b <= -INF, -big, b))


# -- candidates: make(design) -> solve(x0) -> v_0 or None ------------------------------------

def feswarm_default(d):
    ctrl = MpcController(P, d, 1, fallback=None)

    def solve(x0):
        v, ok = ctrl.first_inputs(x0[None, :])
        return v[0] if ok[0] else None
    return solve


def daqp_condensed(d):
    prob = DaqpProblem(d.condensed)
    return lambda x0: (lambda v, _, ok: v if ok else None)(*prob.solve(x0))


def osqp_sparse(eps, polish, check=5):
    def make(d):
        prob = OsqpProblem(d, eps=eps, polish=polish, max_iter=4000 if eps >= 1e-4 else 20000)
        if check != 5:
            prob.solver.update_settings(check_termination=check)
        return lambda x0: (lambda v, _, ok: v if ok else None)(*prob.solve(x0))
    return make


def osqp_condensed(d):
    c = d.condensed
    a = sp.csc_matrix(np.vstack([np.eye(c.h.shape[0]), c.a]))
    lo, hi = c.bounds(np.zeros(9))
    s = osqp.OSQP()
    s.setup(sp.csc_matrix(np.triu(c.h)), c.cost_vector(np.zeros(9)), a, finite(lo), finite(hi),
            verbose=False, warm_starting=True, eps_abs=1e-6, eps_rel=1e-6, polishing=True,
            check_termination=5, max_iter=20000)

    def solve(x0):
        lo, hi = c.bounds(x0)
        s.update(q=c.cost_vector(x0), l=finite(lo), u=finite(hi))
        r = s.solve(raise_error=False)
        return r.x[:NVO].copy() if r.info.status_val == 1 else None
    return solve


def proxsuite_dense(d):
    import proxsuite
    c = d.condensed
    nz, nin = c.h.shape[0], c.a.shape[0]
    qp = proxsuite.proxqp.dense.QP(nz, 0, nin, True)
    lo, hi = c.bounds(np.zeros(9))
    qp.settings.eps_abs = 1e-7
    qp.settings.eps_rel = 0.0
    qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    qp.init(c.h, c.cost_vector(np.zeros(9)), None, None, c.a, finite(lo[nz:], BIG),
            finite(hi[nz:], BIG), finite(lo[:nz], BIG), finite(hi[:nz], BIG))
    qp.solve()  # a first result to warm-start from: without one the first solve fails

    def solve(x0):
        lo, hi = c.bounds(x0)
        qp.update(g=c.cost_vector(x0), l=finite(lo[nz:], BIG), u=finite(hi[nz:], BIG))
        qp.solve()
        ok = qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        return qp.results.x[:NVO].copy() if ok else None
    return solve


def proxsuite_sparse(d):
    import proxsuite
    q = sparse_problem(d)
    n = q.h.shape[0]
    eq = np.flatnonzero(q.l == q.u)
    ineq = np.flatnonzero(q.l != q.u)
    a_eq, c_in = q.a[eq], q.a[ineq]
    qp = proxsuite.proxqp.sparse.QP(n, eq.size, ineq.size)
    qp.settings.eps_abs = 1e-7
    qp.settings.eps_rel = 0.0
    qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    b = q.l[eq].copy()
    qp.init(sp.triu(q.h).tocsc(), q.q, a_eq.tocsc(), b, c_in.tocsc(), finite(q.l[ineq]),
            finite(q.u[ineq]))
    qp.solve()
    first = eq[:9]
    assert np.array_equal(first, np.arange(9))

    def solve(x0):
        b[:9] = -x0
        qp.update(b=b)
        qp.solve()
        ok = qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        return qp.results.x[q.iv:q.iv + NVO].copy() if ok else None
    return solve


def piqp_dense(d):
    import piqp
    c = d.condensed
    nz = c.h.shape[0]
    s = piqp.DenseSolver()
    s.settings.eps_abs = 1e-7
    s.settings.eps_rel = 1e-9
    lo, hi = c.bounds(np.zeros(9))
    s.setup(np.asfortranarray(c.h), c.cost_vector(np.zeros(9)), None, None,
            np.asfortranarray(c.a), finite(lo[nz:]), finite(hi[nz:]), finite(lo[:nz]),
            finite(hi[:nz]))

    def solve(x0):
        lo, hi = c.bounds(x0)
        s.update(c=c.cost_vector(x0), h_l=finite(lo[nz:]), h_u=finite(hi[nz:]))
        status = s.solve()
        return s.result.x[:NVO].copy() if status == piqp.PIQP_SOLVED else None
    return solve


def piqp_sparse(eps):
    def make(d):
        import piqp
        q = sparse_problem(d)
        eq, ineq = np.flatnonzero(q.l == q.u), np.flatnonzero(q.l != q.u)
        s = piqp.SparseSolver()
        s.settings.eps_abs = eps
        s.settings.eps_rel = eps
        b = q.l[eq].copy()
        # The input box as rows of G: given as PIQP's own variable bounds instead, PIQP 0.7
        # reported these (feasible) problems primal infeasible whenever a bound was active.
        s.setup(sp.triu(q.h).tocsc(), q.q, q.a[eq].tocsc(), b, q.a[ineq].tocsc(), q.l[ineq],
                q.u[ineq])

        def solve(x0):
            b[:9] = -x0
            s.update(b=b)
            status = s.solve()
            return s.result.x[q.iv:q.iv + NVO].copy() if status == piqp.PIQP_SOLVED else None
        return solve
    return make


def tinympc_box(d):
    """TinyMPC: ADMM with a cached Riccati factor. Its own problem: hard state bounds (no
    slack), its own terminal cost (the rho-augmented Riccati), float32 in places."""
    import tinympc
    t = tinympc.TinyMPC()
    x_lo = np.full(9, -1e17)
    x_hi = np.full(9, 1e17)
    x_lo[d.x_rows], x_hi[d.x_rows] = -d.x_max, d.x_max
    t.setup(d.ad, d.bd, d.q, d.r, d.horizon + 1, rho=1.0, x_min=x_lo, x_max=x_hi,
            u_min=d.v_lo, u_max=d.v_hi, max_iter=100, abs_pri_tol=1e-4, abs_dua_tol=1e-4)

    def solve(x0):
        t.set_x0(np.array(x0, dtype=float))
        return np.array(t.solve()["controls"], dtype=float)
    return solve


CANDIDATES = [
    ("feswarm: K_J check + DAQP (default)", feswarm_default, "condensed"),
    ("DAQP alone", daqp_condensed, "condensed"),
    ("OSQP as before (eps 1e-4, no polish)", osqp_sparse(1e-4, False), "sparse"),
    ("OSQP tuned (eps 1e-6, polish)", osqp_sparse(1e-6, True), "sparse"),
    ("OSQP tuned", osqp_condensed, "condensed"),
    ("proxsuite (eps 1e-7)", proxsuite_dense, "condensed"),
    ("proxsuite (eps 1e-7)", proxsuite_sparse, "sparse"),
    ("PIQP (eps 1e-7)", piqp_dense, "condensed"),
    ("PIQP (eps 1e-7)", piqp_sparse(1e-7), "sparse"),
    ("TinyMPC (hard state box)", tinympc_box, "Riccati"),
]


# -- the measurement -------------------------------------------------------------------------

def references(d, states, active):
    """Exact first inputs of every QP: DAQP from a cold start, and on the QPs with an active
    constraint the KKT-certified solution (mpc_captures.certified_first_input); the largest
    gap between the two, and between DAQP and PIQP at 1e-10 (None without PIQP)."""
    c, q = d.condensed, sparse_problem(d)
    try:
        ipm = piqp_sparse(1e-10)(d)
    except ImportError:
        ipm = None
    rng = d.v_hi - d.v_lo
    exact, gap_kkt, gap_ipm = [], 0.0, 0.0
    for x0, act in zip(states, active):
        lo, hi = c.bounds(x0)
        z, _, flag, _ = daqp.solve(c.h, c.cost_vector(x0), c.a, hi, lo)
        assert flag >= 0, flag
        v = z[:NVO]
        if act:
            cert = mc.certified_first_input(d, x0, q)
            gap_kkt = max(gap_kkt, float(np.max(np.abs(v - cert) / rng)))
            v = cert
        if ipm is not None:
            gap_ipm = max(gap_ipm, float(np.max(np.abs(v - ipm(x0)) / rng)))
        exact.append(v)
    return np.array(exact), gap_kkt, (gap_ipm if ipm is not None else None)


@contextlib.contextmanager
def quiet_stdout():
    """TinyMPC's C++ prints a line per solve to fd 1, whatever its ``verbose``."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


class Solver:
    """A candidate as a fleet controller (the LQR law where a solve gives no solution)."""

    def __init__(self, make, d, n, lqr):
        self.solvers = [make(d) for _ in range(n)]
        self.d, self.lqr, self.fallbacks = d, lqr, 0

    def command(self, x, sp_pos, sp_yaw):
        dx = saturate_position_error(heading_error(x, sp_pos, sp_yaw), self.d.max_error_m)
        thrust, rates = self.lqr.command(x, sp_pos, sp_yaw)
        v = np.column_stack([thrust - P.hover_thrust_n, rates])
        for i, s in enumerate(self.solvers):
            vi = s(dx[i])
            if vi is None:
                self.fallbacks += 1
            else:
                v[i] = vi
        v = np.clip(v, self.d.v_lo, self.d.v_hi)
        return P.hover_thrust_n + v[:, 0], v[:, 1:]


def main() -> None:
    sc = mc.seed_formation_mpc()
    _, lqr, mpc = build_controllers(sc, P, sc.planner.tau_s)
    d = mpc.design
    captures = mc.capture_all(lambda n: MpcController(P, d, n, lqr))
    flat = np.concatenate([s for seqs in captures.values() for s in seqs])
    _, active = d.condensed.unconstrained_is_optimal(flat)
    active = ~active
    t0 = time.perf_counter()
    exact, gap_kkt, gap_ipm = references(d, flat, active)
    counts = ", ".join(f"{k} {sum(len(s) for s in v)}" for k, v in captures.items())
    print(f"captured QPs: {counts}; {active.sum()} with an active constraint")
    print(f"reference: DAQP from a cold start; on the active ones KKT-certified, DAQP within "
          f"{gap_kkt:.1e} of it; PIQP at 1e-10 within "
          + ("(not installed)" if gap_ipm is None else f"{gap_ipm:.1e}")
          + f" (of the input range; {time.perf_counter() - t0:.0f} s)")
    print(f"{'solver':40} {'form':10} {'err med':>8} {'err max':>8} {'max act.':>8} "
          f"{'med ms':>7} {'p99 ms':>7} {'fb@3ms':>6} {'final mm':>9} {'settle s':>8}")
    for name, make, form in CANDIDATES:
        try:
            make(d)
        except ImportError as e:
            print(f"{name:40} {form:10} not installed ({e.name})")
            continue
        with quiet_stdout():
            errs, times, fails, summary, ctrl = measure(make, d, captures, exact, sc, lqr)
        errs, times = np.array(errs), np.array(times) * 1e3
        fb = fails + int(np.sum(times > LIMIT_MS))
        settle = summary["settle_time_s"]
        print(f"{name:40} {form:10} {np.nanmedian(errs):8.1e} {np.nanmax(errs):8.1e} "
              f"{np.nanmax(errs[active]):8.1e} {np.median(times):7.3f} "
              f"{np.percentile(times, 99):7.3f} {fb:6d} {summary['final_error_m'] * 1e3:9.2e} "
              f"{'-' if settle is None else f'{settle:.2f}':>8}"
              + (f"  (+{ctrl.fallbacks} LQR)" if ctrl.fallbacks else ""), flush=True)


def measure(make, d, captures, exact, sc, lqr):
    """One candidate: first-input errors and solve times over the captures, fails, and the
    seed formation flown with it."""
    rng = d.v_hi - d.v_lo
    errs, times, fails = [], [], 0
    for seqs in captures.values():
        for seq in seqs:
            solve = make(d)
            for x0 in seq:
                t = time.perf_counter()
                v = solve(x0)
                times.append(time.perf_counter() - t)
                fails += v is None
                errs.append(np.nan if v is None else np.max(np.abs(v - exact[len(errs)]) / rng))
    ctrl = Solver(make, d, len(sc.vehicles), lqr)
    summary, _ = mc.fly_formation(sc, ctrl)
    return errs, times, fails, summary, ctrl


if __name__ == "__main__":
    main()
