"""The pre-stabilized fleet: every vehicle's EoMs in closed loop with its local controller.

This is the plant (1.1) of Fig. 2.3 as the planner sees it: position setpoints in, states out.
Pure: ``advance`` returns the new states and never mutates its arguments.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from feswarm.plant.dynamics import rk4_step
from feswarm.plant.lqr import hover_linearization, lqr_command, lqr_gain, lqr_weights
from feswarm.plant.params import QuadParams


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
                     **weights: float) -> "LqrController":
        return cls(p, *lqr_weights(**weights), max_error_m=max_error_m)

    def command(self, x: NDArray, sp_pos: NDArray, sp_yaw: NDArray) -> tuple[NDArray, NDArray]:
        return lqr_command(x, sp_pos, sp_yaw, self.gain, self.params,
                           max_error_m=self.max_error_m)


def advance(x: NDArray, sp_pos: NDArray, sp_yaw: NDArray, *, duration: float, steps: int,
            controller: Controller, p: QuadParams, ideal_inner: bool) -> NDArray:
    """One sample of the digital outer loop: integrate ``duration`` seconds in ``steps``
    fixed RK4 steps with the controller's command held (zero-order hold).

    The outer controller is evaluated once, at the measurement instant, as in the seed's lab
    where off-board computers ran it at the 200 Hz motion-capture rate (Sec. 5.1); the
    on-board rate loop inside the EoMs runs continuously. Setpoints are held too (the
    planner's sample-and-hold, Fig. 2.3). Call it once per measurement period.
    """
    dt = duration / steps
    thrust, rates = controller.command(x, sp_pos, sp_yaw)
    for _ in range(steps):
        x = rk4_step(x, dt, thrust, rates, p, ideal_inner=ideal_inner)
    return x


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
