"""The sampled-data margin of a formation scenario, found empirically: the closed loop of
Fig. 2.3 flown in process for other planner periods tau and step sizes mu.

A flight is what a lockstep ``feswarm run`` does, without the processes: every tick the
masters' agents read their trajectories, the followers take one PPGD step (Algorithm 1) on
the measured positions, and the plant holds the local controller's command over the tick
(the controllers are built for the period tau, as the plant builds them) while the compiled
physics integrates. The inner rate loop is ideal (Assumption 4), so that what the sweep
finds is the interplay of the planner's period and the outer loop, not the rate loop's lag.
Convergence is the thesis' measure: every follower within 1 cm of the optimum (4.6) at the
end of the run.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numpy.typing import NDArray

from feswarm.agents.formation import ppgd_step_floats
from feswarm.kernel.certificate import Check
from feswarm.kernel.scenario import Scenario, physics_steps, scenario_from_builtins
from feswarm.math.graph import laplacian_blocks
from feswarm.math.trajectory import trajectory_point_floats
from feswarm.monitor.evaluation import formation_summary
from feswarm.plant.controllers import build_controllers
from feswarm.plant.dynamics import hover_state
from feswarm.plant.fleet import Controller
from feswarm.plant.fused import advance_fused
from feswarm.plant.params import CRAZYFLIE_2 as P

#: Converged: every follower this close to the optimum at the end of the run [m].
CONVERGED_M = 0.01
#: A vehicle this far from the region has diverged: the flight stops there [m].
DIVERGED_M = 100.0
#: Periods tried, as multiples of the scenario's.
TAU_FACTORS = (1, 2, 4, 8, 16, 32, 64)
#: Step sizes tried, as fractions of Lemma 9's bound 2 / lambda_max(L^II).
MU_FRACTIONS = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0)


def variant(sc: Scenario, *, tau: float | None = None, mu: float | None = None,
            ideal_inner: bool = True) -> Scenario:
    """The scenario with another planner period or step size, on the ideal inner loop."""
    raw = msgspec.to_builtins(sc)
    if tau is not None:
        raw["planner"]["tau_s"] = tau
    if mu is not None:
        raw["planner"]["mu"] = mu
    if ideal_inner:
        raw["plant"]["inner_loop"] = "ideal"
    return scenario_from_builtins(raw, "sampled-data sweep", assumptions=False)


def fly_formation(sc: Scenario, controller: Controller | None = None) -> tuple[NDArray, NDArray]:
    """The formation closed loop in process: sample times (T,) and measured positions
    (T, N + M, 3) in the scenario's vehicle order; it stops early, its last sample far
    away, once a vehicle is DIVERGED_M out. ``controller`` replaces the scenario's."""
    tau = sc.planner.tau_s
    fleet = controller if controller is not None else build_controllers(sc, P, tau)[0]
    index = {v.id: k for k, v in enumerate(sc.vehicles)}
    yaw = np.array([v.yaw for v in sc.vehicles])
    x = hover_state(np.array([v.initial for v in sc.vehicles]), yaw)
    lo, hi = list(sc.region.lo), list(sc.region.hi)
    nbrs = {f: [index[j] for j in sc.neighbours(f)] for f in sc.followers}
    paths = {v.id: ([list(w) for w in v.trajectory], v.interp == "smooth")
             for v in sc.vehicles if v.role == "master" and v.trajectory}
    ticks, steps = int(round(sc.duration_s / tau)), physics_steps(sc, tau)
    ideal = sc.plant.inner_loop == "ideal"
    ts, ys = [], []
    for k in range(ticks + 1):
        y = x[:, :3].copy()
        ts.append(k * tau)
        ys.append(y)
        if k == ticks or not np.all(np.abs(y) < DIVERGED_M):
            break
        sp = y.copy()
        rows = y.tolist()  # the agents' own float arithmetic (agents/formation.py)
        for v in sc.vehicles:
            i = index[v.id]
            if v.id in paths:
                sp[i] = trajectory_point_floats(paths[v.id][0], k * tau, smooth=paths[v.id][1])
            elif v.role == "master":
                sp[i] = v.initial
            else:
                sp[i] = ppgd_step_floats(rows[i], [rows[j] for j in nbrs[v.id]],
                                         mu=sc.planner.mu, nu=sc.planner.nu, lo=lo, hi=hi)
        with np.errstate(all="ignore"):
            x = advance_fused(x, sp, yaw, duration=tau, steps=steps, controller=fleet, p=P,
                              ideal_inner=ideal)
    return np.array(ts), np.array(ys)


def diverged(sc: Scenario, t: NDArray, y: NDArray) -> bool:
    """Whether ``fly_formation`` stopped early, or its last sample is not finite."""
    return len(t) < int(round(sc.duration_s / sc.planner.tau_s)) + 1 or not np.all(
        np.isfinite(y[-1]))


def flight_summary(sc: Scenario) -> dict | None:
    """The monitor's formation numbers of one flight (feswarm.monitor.evaluation), None if
    it diverged."""
    t, y = fly_formation(sc)
    return None if diverged(sc, t, y) else formation_summary(sc, t, y)[0]


def final_error(sc: Scenario) -> float:
    """The worst follower's distance to the optimum at the end [m]; inf if it diverged."""
    summary = flight_summary(sc)
    return math.inf if summary is None else summary["final_error_m"]


def tau_margin(sc: Scenario) -> tuple[float, list[tuple[float, float]]]:
    """The largest period on the TAU_FACTORS grid up to which every period converges (nan
    when the scenario's own does not), and every (tau, final error) tried. Periods that leave
    fewer than 4 ticks after the masters stop are not tried."""
    tried: list[tuple[float, float]] = []
    best = math.nan
    for f in TAU_FACTORS:
        tau = sc.planner.tau_s * f
        if (sc.duration_s - sc.t_max_s) / tau < 4:
            break
        err = final_error(variant(sc, tau=tau))
        tried.append((tau, err))
        if not err < CONVERGED_M:
            break
        best = tau
    return best, tried


def mu_margin(sc: Scenario, bound: float) -> tuple[float, list[tuple[float, float]]]:
    """The largest step size on the MU_FRACTIONS grid of Lemma 9's ``bound`` that converges
    at the scenario's period, and every (mu, final error) tried."""
    tried = [(bound * f, final_error(variant(sc, mu=bound * f))) for f in MU_FRACTIONS]
    ok = [mu for mu, err in tried if err < CONVERGED_M]
    return (max(ok) if ok else math.nan), tried


def _listing(tried: list[tuple[float, float]], name: str) -> str:
    return ", ".join(f"{name} {a:.4g}: {'diverged' if math.isinf(e) else f'{e * 1e3:.3g} mm'}"
                     for a, e in tried)


def sampled_data_checks(sc: Scenario) -> list[Check]:
    """The certificate's sampled-data part. Formation only: coverage's sweep is not built."""
    part = "sampled-data"
    if sc.kind != "formation":
        return [Check(part=part, assumption="Sec. 2.3", relation="info", value=math.nan,
                      what="the empirical margin of tau", detail="not computed for coverage "
                      "scenarios yet; the static checks above still apply")]
    tau = sc.planner.tau_s
    best, tried = tau_margin(sc)
    out = [Check(part=part, assumption="Sec. 2.3, sampled-data loop", relation="<=",
                 limit=best, unit="s", value=tau,
                 what=f"the planner period tau within the largest period that converges to "
                 f"{CONVERGED_M * 100:g} cm (ideal inner loop)",
                 detail=_listing(tried, "tau") + ("; the largest period tried converged"
                                                 if best == tried[-1][0] and len(tried) ==
                                                 len(TAU_FACTORS) else ""))]
    l_ii, _ = laplacian_blocks(sc.followers, sc.masters, [tuple(e) for e in sc.graph.edges])
    eig = np.linalg.eigvalsh(l_ii)
    if eig[0] > 1e-9:
        bound = 2.0 / float(eig[-1])
        mu_best, mu_tried = mu_margin(sc, bound)
        out.append(Check(part=part, assumption="Lemma 9, empirically", relation="info",
                         value=mu_best, what="the largest step size that converges at this "
                         f"tau (Lemma 9's bound {bound:.4g}; the scenario's {sc.planner.mu})",
                         detail=_listing(mu_tried, "mu")))
    lqr = build_controllers(sc, P, tau)[1]
    slowest = float(-np.max(lqr.closed_loop_eig.real))
    fastest = float(-np.min(lqr.closed_loop_eig.real))
    out.append(Check(part=part, assumption="Sec. 2.3, time scales", relation="info",
                     value=tau * fastest, what="tau times the local loop's fastest pole "
                     "(the held command's phase lag per period)",
                     detail=f"poles from {slowest:.3g} to {fastest:.3g} 1/s: the slowest "
                     f"time constant {1 / slowest:.3g} s is {1 / (slowest * tau):.3g} "
                     "planner periods"))
    return out
