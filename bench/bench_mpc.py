"""Benchmark: the MPC's OSQP solve at horizon 20 for the Crazyflie model, and how many
vehicles one plant process can run with MPC at 200 Hz in real time.

    .venv/bin/python bench/bench_mpc.py

Solve times are taken along closed-loop flights (the warm start sees realistic successive
problems): a small setpoint step (constraints inactive, the usual case under PPGD) and a
large one (tilt and rate constraints active). Budget: median <= 0.5 ms, p99 <= 3 ms.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from feswarm.plant.dynamics import hover_state  # noqa: E402
from feswarm.plant.fleet import LqrController, advance  # noqa: E402
from feswarm.plant.lqr import heading_error, saturate_position_error  # noqa: E402
from feswarm.plant.mpc import MpcController  # noqa: E402
from feswarm.plant.params import CRAZYFLIE_2 as P  # noqa: E402

WEIGHTS = dict(q_pos=1000.0, q_vel=20.0, q_att=2.0, q_yaw=1.0, r_thrust=300.0, r_rate=1.0)
TAU = 0.005


def solve_times(step_m: float, ticks: int = 2000) -> np.ndarray:
    lqr = LqrController.from_weights(P, **WEIGHTS)
    mpc = MpcController.from_weights(P, 1, lqr, tau=TAU, time_limit_s=1.0, **WEIGHTS)
    prob = mpc.problems[0]
    x = hover_state(np.array([[0.0, 0.0, 1.0]]))
    times = []
    for k in range(ticks):
        # a new setpoint every 2 s, alternating, so the constraints keep switching
        sp = np.array([[step_m * (k // 400 % 2), 0.0, 1.0]])
        dx = saturate_position_error(heading_error(x, sp, np.zeros(1)), 0.3)[0]
        t0 = time.perf_counter()
        v, ok = prob.solve(dx)
        times.append(time.perf_counter() - t0)
        x = advance(x, sp, np.zeros(1), duration=TAU, steps=3,
                    controller=_Held(P.hover_thrust_n + v[0], v[1:]), p=P, ideal_inner=False)
    return np.array(times) * 1e3


class _Held:
    def __init__(self, thrust, rates):
        self.cmd = (np.array([thrust]), np.array([rates]))

    def command(self, x, sp_pos, sp_yaw):
        return self.cmd


def fleet_tick_ms(n: int, ticks: int = 400) -> tuple[float, int]:
    """Median wall time of one plant tick (MPC for n vehicles + their physics), fallbacks."""
    lqr = LqrController.from_weights(P, **WEIGHTS)
    mpc = MpcController.from_weights(P, n, lqr, tau=TAU, **WEIGHTS)
    rng = np.random.default_rng(0)
    x = hover_state(rng.uniform([-1, -1, 0.5], [1, 1, 1.5], size=(n, 3)))
    sp = x[:, :3] + rng.normal(0, 0.05, size=(n, 3))
    times = []
    for _ in range(ticks):
        t0 = time.perf_counter()
        x = advance(x, sp, np.zeros(n), duration=TAU, steps=3, controller=mpc, p=P,
                    ideal_inner=False)
        times.append(time.perf_counter() - t0)
        sp = sp + rng.normal(0, 0.002, size=(n, 3))  # a planner moving the setpoints
    return float(np.median(times) * 1e3), mpc.fallbacks


def main() -> None:
    for name, step in (("small steps (0.05 m)", 0.05), ("large steps (1.5 m)", 1.5)):
        t = solve_times(step)
        print(f"MPC solve, horizon 20, {name}: median {np.median(t):.3f} ms, "
              f"p99 {np.percentile(t, 99):.2f} ms, max {t.max():.2f} ms over {t.size} solves "
              f"(budget: median <= 0.5 ms, p99 <= 3 ms)")
    print("one plant process, MPC + physics per 5 ms tick (200 Hz real time needs < 5 ms):")
    best = 0
    for n in (1, 2, 4, 6, 8, 10, 12, 16):
        ms, fb = fleet_tick_ms(n)
        fits = ms < 5.0
        best = n if fits else best
        print(f"  {n:3d} vehicles: {ms:.2f} ms per tick ({'fits' if fits else 'too slow'}), "
              f"{fb} fallbacks")
        if not fits:
            break
    print(f"=> about {best} vehicles per plant process with MPC at 200 Hz on this machine")


if __name__ == "__main__":
    main()
