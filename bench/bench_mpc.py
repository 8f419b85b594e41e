"""Benchmark: the MPC (horizon 20, the Crazyflie model) as the plant runs it, and how many
vehicles one plant process can fly with MPC at 200 Hz in real time.

    .venv/bin/python bench/bench_mpc.py

Solve times are taken along closed-loop flights (warm starts see realistic successive
problems): small setpoint steps (constraints inactive, the usual case under PPGD) and large
ones (tilt, speed and rate constraints active). A plant tick is what the plant process does
every 5 ms: the MPC's command for the whole fleet, then the compiled RK4 integration
(feswarm.plant.fused). Budget (issue 13): median <= 0.1 ms and p99 <= 1 ms per solve; 34
vehicles in one plant at 200 Hz, i.e. a tick under 5 ms. bench/bench_mpc_solvers.py compares
the solvers.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import mpc_captures as mc  # noqa: E402
from feswarm.plant.dynamics import hover_state  # noqa: E402
from feswarm.plant.fused import advance_fused, warm_up  # noqa: E402

from feswarm.control.lqr import LqrController  # noqa: E402
from feswarm.control.mpc import MpcController  # noqa: E402
from feswarm.control.params import CRAZYFLIE_2 as P  # noqa: E402

WEIGHTS = dict(q_pos=1000.0, q_vel=20.0, q_att=2.0, q_yaw=1.0, r_thrust=300.0, r_rate=1.0)
TAU = 0.005


class Timed:
    """The controller, its command timed."""

    def __init__(self, inner):
        self.inner, self.times = inner, []

    def command(self, x, sp_pos, sp_yaw):
        t0 = time.perf_counter()
        out = self.inner.command(x, sp_pos, sp_yaw)
        self.times.append(time.perf_counter() - t0)
        return out


def solve_times(step_m: float, ticks: int = 2000) -> tuple[np.ndarray, MpcController]:
    """One vehicle's MPC command times [ms] along setpoint steps of ``step_m``."""
    lqr = LqrController.from_weights(P, **WEIGHTS)
    mpc = MpcController.from_weights(P, 1, lqr, tau=TAU, **WEIGHTS)
    timed = Timed(mpc)
    mc.fly_single(timed, lambda k: mc.step_setpoint(k, step_m), ticks)
    return np.array(timed.times) * 1e3, mpc


def fleet_tick_ms(n: int, step_m: float, ticks: int = 400, controller: str = "mpc"
                  ) -> tuple[float, float, int, int]:
    """Median and p99 wall time of one plant tick for ``n`` MPC vehicles, fallbacks, QP
    solves. ``step_m`` 0: a planner moving the setpoints by ~2 mm a tick; else every
    vehicle's setpoint jumps by ``step_m`` every second, so all of them hit constraints."""
    lqr = LqrController.from_weights(P, **WEIGHTS)
    mpc = MpcController.from_weights(P, n, lqr, tau=TAU, **WEIGHTS)
    ctrl = mpc if controller == "mpc" else lqr
    rng = np.random.default_rng(0)
    x = hover_state(rng.uniform([-1, -1, 0.5], [1, 1, 1.5], size=(n, 3)))
    home = x[:, :3].copy()
    sp = home + rng.normal(0, 0.05, size=(n, 3))
    times = []
    for k in range(ticks):
        if step_m:
            sp = home + np.array([step_m * (k // 200 % 2), 0.0, 0.0])
        t0 = time.perf_counter()
        x = advance_fused(x, sp, np.zeros(n), duration=TAU, steps=3, controller=ctrl, p=P,
                          ideal_inner=False)
        times.append(time.perf_counter() - t0)
        if not step_m:
            sp = sp + rng.normal(0, 0.002, size=(n, 3))
    t = np.array(times) * 1e3
    return float(np.median(t)), float(np.percentile(t, 99)), mpc.fallbacks, mpc.qp_solves


def paced_run(n: int, step_m: float, seconds: float = 10.0) -> tuple[int, int, float, int]:
    """``n`` MPC vehicles flown at 200 Hz against the wall clock, as the realtime plant's loop
    paces its ticks: (ticks, ticks whose MPC + physics ended past their 5 ms deadline, the
    worst tick [ms], fallbacks)."""
    lqr = LqrController.from_weights(P, **WEIGHTS)
    mpc = MpcController.from_weights(P, n, lqr, tau=TAU, **WEIGHTS)
    rng = np.random.default_rng(1)
    x = hover_state(rng.uniform([-1, -1, 0.5], [1, 1, 1.5], size=(n, 3)))
    home = x[:, :3].copy()
    sp = home.copy()
    ticks, late, worst = int(seconds / TAU), 0, 0.0
    start = time.perf_counter()
    for k in range(ticks):
        deadline = start + (k + 1) * TAU
        t0 = time.perf_counter()
        if step_m:
            sp = home + np.array([step_m * (k // 200 % 2), 0.0, 0.0])
        else:
            sp = sp + rng.normal(0, 0.002, size=(n, 3))
        x = advance_fused(x, sp, np.zeros(n), duration=TAU, steps=3, controller=mpc, p=P,
                          ideal_inner=False)
        done = time.perf_counter()
        worst = max(worst, done - t0)
        if done > deadline:
            late += 1
            start += done - deadline  # as the plant does: a late tick does not queue others
        else:
            time.sleep(deadline - done)
    return ticks, late, worst * 1e3, mpc.fallbacks


def main() -> None:
    warm_up(P)
    for name, step in (("small steps (0.05 m)", 0.05), ("large steps (1.5 m)", 1.5)):
        t, mpc = solve_times(step)
        print(f"MPC command, one vehicle, {name}: median {np.median(t):.3f} ms, "
              f"p99 {np.percentile(t, 99):.3f} ms, max {t.max():.2f} ms over {t.size} solves, "
              f"{mpc.qp_solves} with a constraint active, {mpc.fallbacks} fallbacks "
              "(budget: median <= 0.1 ms, p99 <= 1 ms)")
    print("one plant process, MPC + physics per 5 ms tick (200 Hz real time needs < 5 ms):")
    for n in (1, 8, 16, 34, 48, 64):
        for label, step, ctrl in (("LQR (floor)", 0.0, "lqr"), ("planner moving", 0.0, "mpc"),
                                  ("1.5 m steps", 1.5, "mpc")):
            med, p99, fb, qp = fleet_tick_ms(n, step, controller=ctrl)
            print(f"  {n:3d} vehicles, {label:14}: median {med:.2f} ms, p99 {p99:.2f} ms per "
                  f"tick ({'fits' if p99 < 5.0 else 'too slow'}), {qp} QP solves, {fb} "
                  "fallbacks")
    print("34 MPC vehicles paced at 200 Hz by the wall clock for 10 s:")
    for label, step in (("planner moving", 0.0), ("1.5 m steps every second", 1.5)):
        ticks, late, worst, fb = paced_run(34, step)
        print(f"  {label}: {late} of {ticks} ticks past their deadline, worst tick "
              f"{worst:.2f} ms, {fb} fallbacks")


if __name__ == "__main__":
    main()
