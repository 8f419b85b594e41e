"""Benchmark: the simulated plant's physics per tick, compiled against its numpy reference,
and what numba costs at start-up (issue 11's budgets: physics <= 0.1 ms per tick for 5
vehicles; a 1000-vehicle plant at >= 1x real time with the 600 Hz RK4).

For N vehicles (formation chains of bench/scale_scenarios.py: LQR, 3 RK4 steps per 5 ms
tick) it times ``SimFleet.fly``, the plant's whole physics of one tick (LQR command, rate
loop, saturation, EoMs, RK4), in the process, with the setpoints 0.3 m away from the
vehicles, and prints the median CPU and wall time per tick over ``--ticks`` ticks, and the
real-time factor (the 5 ms tick over the CPU it costs). The numpy reference
(feswarm.plant.fleet.advance) runs the same ticks. Beside it, the safety layer's tick
(feswarm.kernel.safety.guard: clamp, speed limit and the separation rule, every vehicle
fresh and flying), which the plant adds to every tick. Then, in fresh interpreters, numba's first
compile of the kernel (an empty cache) and a later run's load of it.

    .venv/bin/python bench/bench_plant.py [--sizes 5,34,1000] [--ticks 200]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from feswarm.plant.fleet import advance  # noqa: E402
from feswarm.plant.sim_fleet import SimFleet  # noqa: E402
from scale_scenarios import formation_chain  # noqa: E402

from feswarm.kernel.clock import tick_period  # noqa: E402  (a script)
from feswarm.kernel.safety import guard, initial_guard  # noqa: E402
from feswarm.kernel.scenario import load_scenario  # noqa: E402

#: A fresh interpreter that loads (or compiles) the kernel; prints its wall and CPU [s].
LOAD = ("import time; t, c = time.perf_counter(), time.process_time(); "
        "from feswarm.plant import fused; from feswarm.control.params import CRAZYFLIE_2; "
        "fused.warm_up(CRAZYFLIE_2); "
        "print(time.perf_counter() - t, time.process_time() - c)")


def fleet_of(n: int, workdir: Path) -> SimFleet:
    path = workdir / f"chain{n}.toml"
    path.write_text(formation_chain(n, 2.0, f"chain{n}"))
    sc = load_scenario(path)
    return SimFleet(sc, tick_period(sc))


def time_ticks(fly, fleet: SimFleet, ticks: int) -> tuple[float, float]:
    """Median CPU and wall time of one tick [ms]."""
    cpu, wall = [], []
    target = fleet.x[:, 0:3] + 0.3
    yaw = np.zeros(len(fleet.ids))
    flying = np.ones(len(fleet.ids), dtype=bool)
    period = tick_period(fleet.sc)
    for _ in range(ticks):
        c, w = time.process_time(), time.perf_counter()
        fly(target, yaw, flying, period)
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return statistics.median(cpu) * 1e3, statistics.median(wall) * 1e3


def guard_ms(fleet: SimFleet, ticks: int) -> float:
    """Median CPU of the safety layer's tick [ms], the chain's own separation rule on."""
    sc = fleet.sc
    pos = fleet.x[:, 0:3].copy()
    state = initial_guard(pos, 0.0)
    fresh = np.ones(len(pos), dtype=bool)
    box = sc.box
    dt = tick_period(sc)
    cpu = []
    for k in range(ticks):
        c = time.process_time()
        state, _, _ = guard(state, t=k * dt, dt=dt, wanted=pos + 0.3, fresh=fresh,
                            measured=pos, lo=box.lo, hi=box.hi, limits=sc.safety)
        cpu.append(time.process_time() - c)
    return statistics.median(cpu) * 1e3


def numpy_fly(fleet: SimFleet):
    def fly(sp_pos, sp_yaw, flying, dt):
        fleet.x = advance(fleet.x, sp_pos, sp_yaw, duration=dt, steps=fleet.steps,
                          controller=fleet.controller, p=fleet.params,
                          ideal_inner=fleet.ideal_inner)
    return fly


def start_up(cache: str) -> tuple[float, float]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    out = subprocess.run([sys.executable, "-c", LOAD], env=env, cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.split()
    return float(out[0]), float(out[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="5,34,1000")
    ap.add_argument("--ticks", type=int, default=200)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}; median of {args.ticks} ticks of 5 ms "
          f"(3 RK4 steps each)")
    print("| N | compiled CPU per tick, ms | wall, ms | real time | numpy CPU per tick, ms "
          "| compiled / numpy | safety layer CPU per tick, ms |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(s) for s in args.sizes.split(",")):
            fleet = fleet_of(n, Path(tmp))
            fleet.ready()  # the compiled kernel, loaded before timing
            period_ms = tick_period(fleet.sc) * 1e3
            cpu, wall = time_ticks(fleet.fly, fleet, args.ticks)
            ref = fleet_of(n, Path(tmp))
            ref_cpu, _ = time_ticks(numpy_fly(ref), ref, max(10, args.ticks // 10))
            print(f"| {n} | {cpu:.3f} | {wall:.3f} | {period_ms / cpu:.1f}x | {ref_cpu:.2f} "
                  f"| {cpu / ref_cpu:.3f} | {guard_ms(fleet, args.ticks):.3f} |")
        cache = str(Path(tmp) / "numba-cache")
        first = start_up(cache)
        later = [start_up(cache) for _ in range(3)]
        print(f"numba start-up: first run (compile, empty cache) {first[0]:.1f} s wall, "
              f"{first[1]:.1f} s CPU; later runs (load) "
              f"{statistics.median(w for w, _ in later):.1f} s wall, "
              f"{statistics.median(c for _, c in later):.1f} s CPU (medians of 3)")


if __name__ == "__main__":
    main()
