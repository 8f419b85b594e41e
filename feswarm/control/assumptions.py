"""The local controllers' assumptions for one scenario, as certificate checks
(feswarm.kernel.certificate): what Lemmas 5 and 7 need of the LQR and of the MPC.

The LQR (Sec. 3.1.1): (A, B) of the hover linearization (2.5) stabilizable (PBH) and the
closed-loop spectrum of A - BK. The MPC (Sec. 3.1.2), for the scenario's weights, limits and
period: Assumption 5 (i)-(iv), with (iv)'s decrease condition as the largest eigenvalue of
(A + BK_J)'P(A + BK_J) - P + Q + K_J'RK_J and the terminal set's level alpha.

Rates mode (``rates_checks``): the same laws flown off-board, sampled, behind a delay and a
motor lag, on the firmware's rate loop, where Assumption 4 holds only approximately: the
sampled, delayed loop stable at the declared latency, and the declared latency at most half
the delay margin (feswarm.control.delay_margin).
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

from feswarm.control.controllers import build_controllers
from feswarm.control.delay_margin import (
    BRIDGE_VELOCITY_TAU_S,
    FORMATION_SAFETY,
    RESOLUTION_S,
    ControllerKind,
    controllers_flown,
    first_unstable_latency,
    formation_loop,
    latency_limit_s,
    rates_loop,
)
from feswarm.control.lqr import hover_linearization
from feswarm.control.params import CRAZYFLIE_2, QuadParams
from feswarm.kernel.certificate import Check
from feswarm.kernel.scenario import Scenario, ScenarioError

__all__ = ["controller_checks", "latency_limit_s", "pbh_margin", "rates_checks"]

#: Assumption 5 (iv)'s decrease may exceed 0 by round-off: this much of P's largest eigenvalue.
DECREASE_TOL = 1e-9


def pbh_margin(a: NDArray, b: NDArray, *, discrete: bool) -> float:
    """The PBH test as a number: the smallest singular value of [A - lambda I, B] over the
    eigenvalues lambda of A that are not strictly stable (inf when there are none). It is
    zero exactly where the pair is not stabilizable."""
    n = a.shape[0]
    worst = np.inf
    for lam in np.linalg.eigvals(a):
        if (abs(lam) >= 1 - 1e-9) if discrete else (lam.real >= -1e-9):
            sv = np.linalg.svd(np.hstack([a - lam * np.eye(n), b]), compute_uv=False)
            worst = min(worst, float(sv[-1]) if len(sv) >= n else 0.0)
    return worst


def controller_checks(sc: Scenario, p: QuadParams = CRAZYFLIE_2) -> list[Check]:
    part: Final = "plant"
    a, b = hover_linearization(p)
    out = [Check(part=part, assumption="Lemma 5", relation=">", limit=1e-9,
                 what="(A, B) of the hover linearization stabilizable: the PBH margin",
                 value=pbh_margin(a, b, discrete=False))]
    try:
        _, lqr, mpc = build_controllers(sc, p, sc.planner.tau_s)
    except ScenarioError as e:
        out.append(Check(part=part, assumption="Lemma 5", relation=">", limit=0.0,
                         what="the controllers can be built", value=float("nan"),
                         detail=str(e)))
        return out
    eig = lqr.closed_loop_eig
    slowest = float(np.max(eig.real))
    out.append(Check(part=part, assumption="Lemma 5", relation="<", limit=0.0, unit="1/s",
                     what="the LQR's closed loop A - BK stable: its largest real part",
                     value=slowest, detail=f"slowest time constant {-1 / slowest:.3g} s; "
                     f"fastest pole {float(np.min(eig.real)):.3g} 1/s"))
    if mpc is None:
        return out
    d = mpc.design
    out.append(Check(part=part, assumption="Assumption 5 (i)", relation=">", limit=1e-9,
                     what="(Ad, Bd) stabilizable: the PBH margin",
                     value=pbh_margin(d.ad, d.bd, discrete=True)))
    interior = float(min(np.min(d.v_hi), np.min(-d.v_lo), np.min(d.x_max)))
    out.append(Check(part=part, assumption="Assumption 5 (ii)", relation=">", limit=0.0,
                     what="the origin inside the state and input sets: the closest bound",
                     value=interior))
    out.append(Check(part=part, assumption="Assumption 5 (iii)", relation=">", limit=0.0,
                     what="Q and R positive definite: their smallest eigenvalue",
                     value=float(min(np.linalg.eigvalsh(d.q).min(),
                                     np.linalg.eigvalsh(d.r).min()))))
    tol = DECREASE_TOL * float(np.linalg.eigvalsh(d.p).max())
    out.append(Check(part=part, assumption="Assumption 5 (iv)", relation="<=", limit=tol,
                     what="l_J(x+) - l_J(x) <= -l(x, K_J x): the largest eigenvalue of "
                     "(A+BK_J)'P(A+BK_J) - P + Q + K_J'RK_J", value=d.decrease_margin,
                     detail=f"terminal cost `{sc.plant.mpc.terminal_cost}`"))
    out.append(Check(part=part, assumption="Assumption 5 (iv)", relation=">", limit=0.0,
                     what="the terminal set {x'Px <= alpha} inside the constraints under K_J: "
                     "its level alpha", value=float(d.alpha)))
    return out


def rates_checks(sc: Scenario, period_s: float = 0.01, p: QuadParams = CRAZYFLIE_2, *,
                 velocity_tau_s: float | None = BRIDGE_VELOCITY_TAU_S,
                 planner_delay_ticks: int = 1) -> list[Check]:
    """Rates mode's checks (part "rates"), per local controller the scenario flies, at the
    bridge's pose period ``period_s`` with the scenario's ``rates.motor_lag_s``: the sampled,
    delayed loop about hover stable at the declared ``rates.latency_s`` (its spectral radius
    below 1), and that latency at most half the loop's delay margin (the bridge's in-flight
    limit, ``latency_limit_s``). ``velocity_tau_s``: the bridge's velocity filter (the loop
    the bridge flies; None: the velocity measured, as the thesis' law has it); the margin of
    the other is reported beside it for information.

    A formation's followers close a second loop through their vehicles: PPGD (Algorithm 1)
    steps once per pose on poses ``planner_delay_ticks`` old, and its linear iteration's
    modes (the eigenvalues of I - mu L^II) feed the vehicles' setpoint-to-position response
    back (feswarm.control.delay_margin.formation_loop). For it: the worst mode stable at the
    declared latency, and the latency at most ``FORMATION_SAFETY`` of that loop's margin.
    Coverage: Lloyd's step (Algorithm 2) closes the same kind of loop, but its map (the
    centroids of cells that move with the agents, under a demand that moves) has no
    linearization here; an "info" check says that loop is not certified."""
    part: Final = "rates"
    r = sc.rates
    lag_ms, hz = r.motor_lag_s * 1e3, 1.0 / period_s
    velocity = ("velocity measured" if velocity_tau_s is None
                else f"velocity filtered, tau {velocity_tau_s * 1e3:.3g} ms")
    out: list[Check] = []
    for kind in controllers_flown(sc):
        name = kind.upper()
        law = "Lemma 5" if kind == "lqr" else "Lemma 7"
        try:
            loop = rates_loop(sc, controller=kind, motor_lag_s=r.motor_lag_s, period_s=period_s,
                              p=p, velocity_tau_s=velocity_tau_s)
            other_tau = None if velocity_tau_s is not None else BRIDGE_VELOCITY_TAU_S
            other = rates_loop(sc, controller=kind, motor_lag_s=r.motor_lag_s,
                               period_s=period_s, p=p, velocity_tau_s=other_tau)
        except ScenarioError as e:
            out.append(Check(part=part, assumption=f"{law}, Assumption 4", relation="<",
                             limit=1.0, what=f"the {name} can be built for rates mode",
                             value=float("nan"), detail=str(e)))
            continue
        rho = loop.spectral_radius(r.latency_s)
        margin = first_unstable_latency(loop)
        where = (f"{name} sampled at {hz:.4g} Hz, motor lag {lag_ms:.3g} ms, {velocity}, "
                 f"rate loop {p.rate_loop_bandwidth_rps:.3g} 1/s")
        out.append(Check(part=part, assumption=f"{law}, Assumption 4", relation="<", limit=1.0,
                         what=f"the {name}'s sampled loop with its delay stable at the declared "
                         "latency `rates.latency_s`: its spectral radius", value=rho,
                         detail=f"{where}; latency {r.latency_s * 1e3:.3g} ms"))
        out.append(Check(part=part, assumption="delay margin", relation="<=", limit=margin / 2,
                         unit="s", what=f"the declared latency `rates.latency_s` at most half "
                         f"the {name}'s delay margin", value=r.latency_s,
                         detail=f"delay margin {margin * 1e3:.4g} ms (to "
                         f"{RESOLUTION_S * 1e3:.2g} ms): the loop's spectral radius reaches 1 "
                         f"there; {where}"))
        out.append(Check(part=part, assumption="delay margin", relation="info", unit="s",
                         what=f"the {name}'s delay margin " + (
                             "with the velocity measured" if other_tau is None else
                             f"behind the bridge's velocity filter (tau {other_tau * 1e3:.3g} "
                             "ms)"), value=first_unstable_latency(other)))
        if sc.kind == "formation":
            out += _formation_checks(sc, kind, period_s, p, velocity_tau_s,
                                     planner_delay_ticks, where, margin)
    if sc.kind == "coverage":
        out.append(Check(part=part, assumption="delay margin", relation="info",
                         value=float("nan"), what="the coverage loop through the vehicles "
                         "(Lloyd's step, Algorithm 2, on poses that are already old): not "
                         "certified",
                         detail="only the single vehicle's margin is: the Lloyd map's "
                         "Jacobian (the cells move with the agents and the demand moves) is "
                         "not linearized here, so the latency at which the agents' loop "
                         "through their vehicles leaves stability is not known"))
    return out


def _formation_checks(sc: Scenario, kind: ControllerKind, period_s: float, p: QuadParams,
                      velocity_tau_s: float | None, planner_delay_ticks: int, where: str,
                      vehicle_margin: float) -> list[Check]:
    part: Final = "rates"
    r, name = sc.rates, kind.upper()
    fl = formation_loop(sc, controller=kind, motor_lag_s=r.motor_lag_s,
                        period_s=period_s, planner_delay_ticks=planner_delay_ticks,
                        velocity_tau_s=velocity_tau_s, p=p)
    radii = fl.mode_radii(r.latency_s)
    margin = first_unstable_latency(fl)
    worst = fl.gains[int(np.argmax(fl.mode_radii(min(margin, 0.2) + 2 * RESOLUTION_S)))] \
        if np.isfinite(margin) else fl.gains[int(np.argmax(radii))]
    modes = ", ".join(f"{g:.3g}" for g in fl.gains)
    loop = (f"PPGD (mu {sc.planner.mu:g}) closed through the followers' {name} loops: one "
            f"step per pose on poses {planner_delay_ticks} tick(s) old, modes I - mu L^II = "
            f"({modes})")
    return [
        Check(part=part, assumption="Lemma 9, delay margin", relation="<", limit=1.0,
              what=f"the formation's loop (PPGD through the vehicles' {name}) stable at the "
              "declared latency `rates.latency_s`: its worst mode's spectral radius",
              value=max(radii), detail=f"{loop}; {where}; latency {r.latency_s * 1e3:.3g} ms"),
        Check(part=part, assumption="Lemma 9, delay margin", relation="<=",
              limit=FORMATION_SAFETY * margin, unit="s",
              what=f"the declared latency `rates.latency_s` at most {FORMATION_SAFETY:g} of the "
              f"formation's delay margin (PPGD through the vehicles' {name})",
              value=r.latency_s,
              detail=f"formation delay margin {margin * 1e3:.4g} ms (the mode of gain "
              f"{worst:.3g} reaches radius 1 there; the vehicle alone: "
              f"{vehicle_margin * 1e3:.4g} ms); {loop}; {where}"),
    ]
