"""How far a vehicle flies beyond its commanded point (issue 12, item 7).

The safety layer keeps every commanded point inside the region minus ``safety.margin_m``,
and moves it at most ``safety.max_speed_mps`` (and a planner moves its setpoint at most
``planner.nu`` per period ``planner.tau_s``). A vehicle that tracks a point moving that
fast, which then stops at the margin's face, overshoots it: the margin must hold the
overshoot, or the vehicle leaves the region. Each limit alone looked safe; three of them at
their bounds flew vehicles 103 m outside the region.

The overshoot is measured, not bounded on paper: the vehicle's own closed loop (its local
controller with the saturation of the position error it sees, ``plant.lqr.max_error_m``, on
the nonlinear EoMs (3.1)-(3.2), sampled as the plant samples it) flies after a point that
runs at the fastest speed allowed, then stops: after a short run (the vehicle still
accelerating, far behind) and after a long one (tracking it), in every direction of a
lattice (the saturation bounds the error's norm, so a diagonal brakes differently from an
axis, and a descent differently from a climb). ``worst_excursion_m`` is the farthest the
vehicle gets past the stop point along any axis: ahead of it along the axes the point moved
on, to either side along the others.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from feswarm.plant.dynamics import hover_state
from feswarm.plant.fleet import advance
from numpy.typing import NDArray

from feswarm.control.lqr import Controller
from feswarm.control.params import QuadParams
from feswarm.kernel.scenario import Scenario, ScenarioError, physics_steps

#: One plant sample: feswarm.plant.fleet.advance's signature.
Sample = Callable[..., NDArray]

def lattice_directions(n: int) -> NDArray:
    """Unit vectors toward every point of {-n..n}^3 but 0, each direction once."""
    r = np.arange(-n, n + 1)
    g = np.array(np.meshgrid(r, r, r, indexing="ij")).reshape(3, -1).T
    g = g[np.abs(g).sum(1) > 0]
    u = g / np.linalg.norm(g, axis=1, keepdims=True)
    return np.unique(np.round(u, 12), axis=0)


DIRECTIONS = lattice_directions(1)
#: The point runs this long [s] (every stable weighting here tracks it within ~1 s) ...
RUNS_S = (0.1, 0.3, 1.0)
#: ... then stands this long [s]: the overshoot peaks within it.
STAND_S = 1.0


def worst_excursion_m(controller: Controller, p: QuadParams, *, speed_mps: float,
                      period: float, steps: int, ideal_inner: bool,
                      sample: Sample = advance) -> float:
    """The farthest [m] a vehicle flown by ``controller`` gets beyond a commanded point that
    moved at ``speed_mps`` and stopped (inf if the loop diverges); the plant's tick is
    ``period`` seconds of ``steps`` RK4 steps of ``sample`` (feswarm.plant.fleet.advance,
    or its compiled twin). One vehicle per direction, flown side by side."""
    runs = np.repeat([math.ceil(r / period) for r in RUNS_S], len(DIRECTIONS))
    d = np.tile(DIRECTIONS, (len(RUNS_S), 1))
    n = len(d)
    x = hover_state(np.zeros((n, 3)))
    yaw = np.zeros(n)
    point = np.zeros((n, 3))
    worst = 0.0
    for k in range(int(runs.max()) + math.ceil(STAND_S / period)):
        moving = (k < runs)[:, None]
        point = point + np.where(moving, d * (speed_mps * period), 0.0)
        x = sample(x, point, yaw, duration=period, steps=steps, controller=controller, p=p,
                   ideal_inner=ideal_inner)
        if not np.isfinite(x).all():
            return math.inf
        stopped = k >= runs - 1
        if stopped.any():
            off = (x[:, 0:3] - point)[stopped]
            dd = d[stopped]
            past = np.where(dd != 0, off * np.sign(dd), np.abs(off))
            worst = max(worst, float(past.max()))
    return worst


def command_speed_mps(sc: Scenario) -> float:
    """The fastest a commanded point moves: the safety layer's limit, or the planner's step
    bound per period if that is slower."""
    return min(sc.safety.max_speed_mps, sc.planner.nu / sc.planner.tau_s)


def check_excursion(sc: Scenario, p: QuadParams, period: float, lqr: Controller,
                    sample: Sample = advance) -> float:
    """The worst overshoot under ``lqr``; a ScenarioError naming the fields if it does not
    fit inside ``safety.margin_m``. Every vehicle has the LQR: as its controller, or as the
    MPC's fallback. The MPC itself is not flown here (seconds of solves at every start):
    its own overshoot is not checked yet."""
    speed = command_speed_mps(sc)
    worst = worst_excursion_m(lqr, p, speed_mps=speed, period=period,
                              steps=physics_steps(sc, period),
                              ideal_inner=sc.plant.inner_loop == "ideal", sample=sample)
    margin = sc.safety.margin_m
    if not worst <= margin:
        raise ScenarioError(
            f"`safety.margin_m`: {margin} m cannot hold the overshoot of a vehicle under the "
            f"LQR ({worst:.3g} m past a commanded point that moved at {speed:.3g} m/s and "
            f"stopped at the margin's face): it would leave the region. Raise "
            f"`safety.margin_m`, or lower `safety.max_speed_mps` (or `planner.nu`), or make "
            f"`plant.lqr` less aggressive (`max_error_m`, `q_pos` against `q_vel`)")
    return worst
