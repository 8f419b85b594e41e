"""Benchmark: the seed formation (25 s simulated, 200 Hz planner, 5 vehicles) in lockstep.

Runs ``feswarm run formation`` several times as a user would and prints medians of
- the whole command's wall time (start-up of 7 processes, the run, results and plots),
- the lockstep loop's wall time as measured by the plant (first tick to last),
- where the loop's time goes in the plant: integrating, waiting for setpoints, publishing,
- the isolated cost of one plant tick's physics and of one agent's planning step.

    .venv/bin/python bench/bench_formation.py [--runs 3] [--delay 0|1]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from feswarm.kernel.results import read_summary  # noqa: E402 - after the path set-up


def one_run(out: Path, scenario: str) -> dict:
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "feswarm", "run", scenario, "--out", str(out),
                          "--no-progress"], cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"run failed:\n{res.stdout}\n{res.stderr}")
    s = read_summary(out)
    plant = s.processes["plant/plant"].host
    return {"total_s": wall, "loop_s": plant.wall_ms / 1e3,
            "physics_s": plant.physics_ms / 1e3, "wait_s": plant.wait_ms / 1e3,
            "publish_s": plant.publish_ms / 1e3, "final_error_m": s.formation.final_error_m,
            "settle_s": s.formation.settle_time_s}


def isolated_costs() -> dict:
    import msgspec
    from feswarm.agents.formation import ppgd_step
    from feswarm.plant.dynamics import hover_state
    from feswarm.plant.fleet import advance

    from feswarm.control.lqr import LqrController
    from feswarm.control.params import CRAZYFLIE_2
    from feswarm.kernel.scenario import load_scenario, physics_steps, resolve_scenario

    sc = load_scenario(resolve_scenario("formation"))
    ctrl = LqrController.from_weights(CRAZYFLIE_2, **msgspec.structs.asdict(sc.plant.lqr))
    x = hover_state(np.array([v.initial for v in sc.vehicles]))
    sp = x[:, :3] + 0.05
    yaw = np.zeros(len(sc.vehicles))
    steps = physics_steps(sc, sc.planner.tau_s)
    tick = min(timeit.repeat(lambda: advance(x, sp, yaw, duration=sc.planner.tau_s,
                                             steps=steps, controller=ctrl, p=CRAZYFLIE_2,
                                             ideal_inner=False), number=500, repeat=5)) / 500
    lo, hi = sc.box.lo, sc.box.hi
    y, nb = np.array([0.1, 0.2, 1.0]), np.array([[1.0, 1.0, 1.0], [-1.0, 0.5, 1.2]])
    step = min(timeit.repeat(lambda: ppgd_step(y, nb, mu=0.5, nu=0.1, lo=lo, hi=hi),
                             number=5000, repeat=5)) / 5000
    return {"physics_per_tick_ms": tick * 1e3, "rk4_steps_per_tick": steps,
            "ppgd_step_us": step * 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--scenario", default="formation")
    args = ap.parse_args()
    iso = isolated_costs()
    print(f"isolated: physics {iso['physics_per_tick_ms']:.3f} ms per tick "
          f"({iso['rk4_steps_per_tick']} RK4 steps, 5 vehicles), "
          f"one PPGD step {iso['ppgd_step_us']:.1f} us")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.runs):
            r = one_run(Path(tmp) / f"run{k}", args.scenario)
            rows.append(r)
            print(f"run {k + 1}: total {r['total_s']:.2f} s, lockstep loop {r['loop_s']:.2f} s "
                  f"(integrating {r['physics_s']:.2f}, waiting {r['wait_s']:.2f}, "
                  f"publishing {r['publish_s']:.2f}), final error {r['final_error_m']:.1e} m, "
                  f"settle {r['settle_s']:.2f} s", flush=True)
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    print(f"median of {args.runs}: total {med['total_s']:.2f} s, lockstep loop "
          f"{med['loop_s']:.2f} s = {med['loop_s'] / 5000 * 1e3:.2f} ms per tick "
          f"(integrating {med['physics_s'] / med['loop_s']:.0%}, waiting "
          f"{med['wait_s'] / med['loop_s']:.0%}, publishing {med['publish_s'] / med['loop_s']:.0%})"
          f"; budget 10 s")


if __name__ == "__main__":
    main()
