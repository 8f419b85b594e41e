"""The pre-stabilized fleet: every vehicle's EoMs in closed loop with its local controller.

This is the plant (1.1) of Fig. 2.3 as the planner sees it: position setpoints in, states out.
Pure: ``advance`` returns the new states and never mutates its arguments.
"""

from __future__ import annotations

from feswarm.plant.dynamics import rk4_step
from numpy.typing import NDArray

from feswarm.control.lqr import Controller
from feswarm.control.params import QuadParams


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
