"""Closed-loop flights that capture the MPC's QPs, for bench/bench_mpc_solvers.py and
tests/test_mpc.py, and an exact first input certified by the KKT conditions.

The QP (3.6) of one solve is the design (weights, limits, horizon: the scenario's) and the
deviation state x_0 it is solved from; a capture is, per vehicle, the sequence of x_0 in the
order the controller met them, so that a solver replaying it sees the same successive
problems (and warm starts) as in flight. Four flights:

- ``formation``: the seed formation (deploy/scenarios/formation.toml) with every vehicle on
  the MPC, its planners run in process: the masters' trajectories and the followers' PPGD
  steps (Algorithm 1) on the measured positions, one tick per planner period as in lockstep;
- ``steps``: one vehicle, setpoint steps of 1.5 m every 2 s, so that the tilt, speed and
  rate constraints keep switching on and off;
- ``corners``: one vehicle, steps of 1.5 m to 2.1 m sideways, diagonal, down and up;
- ``hover``: one vehicle holding its setpoint under 1 cm of position noise on its
  measurement (the motion-capture noise of the seed's noisy scenario is 0 to 2 cm).
"""

from __future__ import annotations

from collections.abc import Callable

import msgspec
import numpy as np
from feswarm.plant.dynamics import hover_state
from feswarm.plant.fleet import advance
from numpy.typing import NDArray

from feswarm.control.controllers import build_controllers
from feswarm.control.lqr import Controller, heading_error, saturate_position_error
from feswarm.control.mpc_condensed import prediction
from feswarm.control.mpc_solvers import DaqpProblem
from feswarm.control.params import CRAZYFLIE_2 as P
from feswarm.kernel.scenario import Scenario, load_scenario, resolve_scenario, with_overrides
from feswarm.monitor.evaluation import formation_summary
from feswarm.tools import sampled_data


class Recording:
    """A controller that records every deviation state x_0 the MPC sees, then lets the
    wrapped controller fly."""

    def __init__(self, inner: Controller, max_error_m: float) -> None:
        self.inner, self.max_error_m = inner, max_error_m
        self.states: list[NDArray] = []

    def command(self, x: NDArray, sp_pos: NDArray, sp_yaw: NDArray):
        dx = saturate_position_error(heading_error(x, sp_pos, sp_yaw), self.max_error_m)
        self.states.append(dx.copy())
        return self.inner.command(x, sp_pos, sp_yaw)

    def captured(self) -> list[NDArray]:
        """Per vehicle, its (T, 9) sequence of x_0."""
        s = np.array(self.states)
        return [s[:, i] for i in range(s.shape[1])]


def seed_formation_mpc() -> Scenario:
    return with_overrides(load_scenario(resolve_scenario("formation")), controller="mpc")


def fly_formation(sc: Scenario, controller: Controller | None = None, *,
                  duration_s: float | None = None) -> tuple[dict, Recording]:
    """The formation scenario closed loop in process (feswarm.tools.sampled_data's flight):
    (formation summary of the monitor's evaluation, the recording of the MPC's states).
    ``controller`` replaces the scenario's (it is then wrapped for the recording)."""
    if duration_s is not None:
        sc = msgspec.structs.replace(sc, duration_s=duration_s)
    fleet, _, _ = build_controllers(sc, P, sc.planner.tau_s)
    rec = Recording(controller if controller is not None else fleet, sc.plant.lqr.max_error_m)
    t, y = sampled_data.fly_formation(sc, rec)
    summary, _ = formation_summary(sc, t, y)
    return summary, rec


def fly_single(controller: Controller, setpoint: Callable[[int], NDArray], ticks: int, *,
               tau: float = 0.005, noise_m: float = 0.0, seed: int = 0,
               max_error_m: float = 0.3) -> Recording:
    """One vehicle from hover at (0, 0, 1) flying ``setpoint(k)``; its measured position
    carries Gaussian noise of ``noise_m``."""
    rng = np.random.default_rng(seed)
    rec = Recording(controller, max_error_m)
    x = hover_state(np.array([[0.0, 0.0, 1.0]]))
    for k in range(ticks):
        sp = setpoint(k)[None, :]
        measured = x.copy()
        measured[:, :3] += rng.normal(0.0, noise_m, size=3) if noise_m else 0.0
        thrust, rates = rec.command(measured, sp, np.zeros(1))
        x = advance(x, sp, np.zeros(1), duration=tau, steps=3,
                    controller=_Held(thrust, rates), p=P, ideal_inner=False)
    return rec


def step_setpoint(k: int, step_m: float = 1.5, every: int = 400) -> NDArray:
    """A new setpoint every ``every`` ticks (2 s at 200 Hz), alternating."""
    return np.array([step_m * (k // every % 2), 0.0, 1.0])


CORNERS = np.array([[0.0, 0.0, 1.0], [1.5, 0.0, 1.0], [1.5, 1.5, 0.4], [0.0, 0.0, 1.8]])


def corner_setpoint(k: int, every: int = 300) -> NDArray:
    """Steps of 1.5 m and more, sideways, diagonal and down, then up: the thrust bounds
    become active as well as the tilt, speed and rate ones."""
    return CORNERS[k // every % len(CORNERS)]


def hover_setpoint(k: int) -> NDArray:
    return np.array([0.0, 0.0, 1.0])


class _Held:
    """Replays one command, so that the recorded command is the one flown."""

    def __init__(self, thrust, rates):
        self.cmd = (thrust, rates)

    def command(self, x, sp_pos, sp_yaw):
        return self.cmd


def capture_all(mpc_factory: Callable[[int], Controller], formation_s: float | None = None,
                ticks: int = 2000) -> dict[str, list[NDArray]]:
    """The four captures, flown by the controllers ``mpc_factory(n_vehicles)`` makes."""
    sc = seed_formation_mpc()
    _, rec = fly_formation(sc, mpc_factory(len(sc.vehicles)), duration_s=formation_s)
    return {
        "formation": rec.captured(),
        "steps": fly_single(mpc_factory(1), step_setpoint, ticks).captured(),
        "corners": fly_single(mpc_factory(1), corner_setpoint, ticks).captured(),
        "hover": fly_single(mpc_factory(1), hover_setpoint, ticks, noise_m=0.01).captured(),
    }


def certified_first_input(d, x0, q):
    """The exact first input of (3.6) from ``x0``, certified independently of the solver
    (``q``: the sparse problem).

    DAQP's solution only names the active set. The sparse problem (states kept, as OSQP had
    it) is then solved with those rows as equalities, by numpy from its KKT system, and the
    result is accepted only if it is feasible and every multiplier has the sign of its bound:
    the KKT conditions, sufficient for this convex QP. A wrong active set fails one of the
    two, so the test cannot pass on the solver's word."""
    c = d.condensed
    prob = DaqpProblem(c)
    _, _, ok = prob.solve(x0)
    assert ok, "DAQP gave no solution"
    vs, s = prob.z[:c.n_inputs], prob.z[c.n_inputs:]
    phi, gamma = prediction(d.ad, d.bd, d.horizon)
    z = np.concatenate([x0, phi @ x0 + gamma @ vs, vs, s])
    lo, hi = q.l.copy(), q.u.copy()
    lo[:9] = hi[:9] = -x0
    a = q.a.toarray()
    az = a @ z
    # At or beyond a bound: DAQP holds the bounds to its primal tolerance (1e-6), so an
    # active row may be a little past it.
    at_lo, at_hi = az <= lo + 1e-8, az >= hi - 1e-8
    rows = np.flatnonzero(at_lo | at_hi)
    b = np.where(at_hi, hi, lo)[rows]
    n, m = q.h.shape[0], rows.size
    kkt = np.block([[q.h.toarray(), a[rows].T], [a[rows], np.zeros((m, m))]])
    sol = np.linalg.solve(kkt, np.concatenate([-q.q, b]))  # active rows are independent
    zk, lam = sol[:n], sol[n:]
    assert np.allclose(kkt @ sol, np.concatenate([-q.q, b]), atol=1e-9)
    azk = a @ zk
    assert np.all(azk >= lo - 1e-7) and np.all(azk <= hi + 1e-7), "not feasible"
    # L = 1/2 z'Hz + q'z + lam'(A z - b): a bound only holds back, so lam >= 0 on an upper
    # bound and <= 0 on a lower one (an equality either).
    upper_only = at_hi[rows] & ~at_lo[rows]
    lower_only = at_lo[rows] & ~at_hi[rows]
    scale = max(1.0, float(np.abs(lam).max()))
    assert np.all(lam[upper_only] >= -1e-7 * scale), "a multiplier of the wrong sign"
    assert np.all(lam[lower_only] <= 1e-7 * scale), "a multiplier of the wrong sign"
    return zk[q.iv:q.iv + 4]
