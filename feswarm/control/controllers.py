"""The fleet's local controllers as the scenario chooses them, per vehicle (Sec. 3.1)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import msgspec
import numpy as np
from numpy.typing import NDArray

from feswarm.control.lqr import Controller, LqrController
from feswarm.control.params import QuadParams
from feswarm.kernel.scenario import Scenario, ScenarioError

if TYPE_CHECKING:
    from feswarm.control.mpc import MpcController


def solve_time_limit_s(sc: Scenario) -> float | None:
    """The MPC's wall-clock budget per solve: the scenario's in realtime; none in lockstep,
    where a solve runs to its end or the solver's iteration cap, so that a lockstep run never
    depends on the machine's load."""
    return sc.plant.mpc.time_limit_ms / 1e3 if sc.clock == "realtime" else None


def build_lqr(sc: Scenario, p: QuadParams) -> LqrController:
    """The scenario's LQR (3.3)-(3.4); a ScenarioError naming the field if its weights give
    no stabilizing one."""
    try:
        return LqrController.from_weights(p, **msgspec.structs.asdict(sc.plant.lqr))
    except (ValueError, np.linalg.LinAlgError) as e:
        raise ScenarioError(f"`plant.lqr`: no stabilizing LQR for these weights "
                            f"({type(e).__name__}: {e})") from None


def build_controllers(sc: Scenario, p: QuadParams, period: float
                      ) -> tuple[Controller, LqrController, MpcController | None]:
    """(fleet controller, the LQR, the MPC or None). The LQR is built in every case: it is
    the MPC's fallback when a solve does not finish in time. Weights or limits the
    controllers cannot be built from are a ScenarioError naming the fields, not a
    traceback from the solver."""
    lqr = build_lqr(sc, p)
    mpc_rows = np.array([k for k, v in enumerate(sc.vehicles) if sc.controller_of(v) == "mpc"],
                        dtype=int)
    if mpc_rows.size == 0:
        return lqr, lqr, None
    mpc = build_mpc(sc, p, period, lqr, int(mpc_rows.size), solve_time_limit_s(sc))
    lqr_rows = np.setdiff1d(np.arange(len(sc.vehicles)), mpc_rows)
    if lqr_rows.size == 0:
        return mpc, lqr, mpc
    return MixedController([(lqr_rows, lqr), (mpc_rows, mpc)]), lqr, mpc


def build_mpc(sc: Scenario, p: QuadParams, period: float, lqr: LqrController, n: int,
              time_limit_s: float | None) -> MpcController:
    """The scenario's MPC for ``n`` vehicles, the LQR its fallback; a ScenarioError if it
    cannot be built."""
    # The MPC's solvers (osqp, daqp, scipy.sparse) are half a second of every plant's start:
    # imported only by a plant that flies one.
    import osqp

    from feswarm.control.mpc import MpcController

    m = sc.plant.mpc
    if m.thrust_min_n >= p.hover_thrust_n:
        raise ScenarioError(f"`plant.mpc.thrust_min_n`: {m.thrust_min_n} N is not below the "
                            f"hover thrust of the vehicle, {p.hover_thrust_n:.3f} N: the MPC "
                            "could not even hover")
    weights = msgspec.structs.asdict(sc.plant.lqr)
    w = {k: v for k, v in weights.items() if k != "max_error_m"}
    try:
        return MpcController.from_weights(p, n, lqr, tau=period, horizon=m.horizon,
                                          discretization=m.discretization, limits=m,
                                          time_limit_s=time_limit_s, solver=m.solver,
                                          max_error_m=weights["max_error_m"],
                                          slack_l1=m.slack_l1, slack_l2=m.slack_l2, **w)
    except (ValueError, np.linalg.LinAlgError, osqp.OSQPException) as e:
        raise ScenarioError(f"`plant.mpc`, `plant.lqr`: no MPC for these weights and limits "
                            f"({type(e).__name__}: {e})") from None


class MixedController:
    """Each vehicle with its own controller: rows of the fleet dispatched by index."""

    def __init__(self, parts: list[tuple[NDArray, Controller]]) -> None:
        self.parts = [(np.asarray(idx), c) for idx, c in parts if len(idx)]

    def command(self, x: NDArray, sp_pos: NDArray, sp_yaw: NDArray) -> tuple[NDArray, NDArray]:
        thrust = np.empty(x.shape[0])
        rates = np.empty((x.shape[0], 3))
        for idx, c in self.parts:
            thrust[idx], rates[idx] = c.command(x[idx], sp_pos[idx], sp_yaw[idx])
        return thrust, rates
