"""Inbound pose traffic of spatial sensing against all-to-all, measured over Zenoh.

For N = 4, 16, 36 agents in 2D (a square region that grows with N, so the agents' spacing
stays about 2 m, as a swarm spread over a larger area), runs ``feswarm run`` for a short
lockstep coverage run, one OS process per agent, and prints each agent's received
neighbour poses per simulated second (from its final status), against the (N - 1) x 200/s
that subscribing to every pose would deliver.

    .venv/bin/python bench/bench_coverage_traffic.py [--sizes 4,16,36] [--duration 1.0]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from feswarm.kernel.results import read_summary

ROOT = Path(__file__).resolve().parent.parent


def scenario(n: int, duration: float) -> str:
    side = int(round(np.sqrt(n)))
    half = side  # m: 2 m per agent along each axis
    rng = np.random.default_rng(n)
    lines = [f'name = "traffic{n}"', 'kind = "coverage"', f"duration_s = {duration}",
             'clock = "lockstep"', "[region]", f"lo = [{-half}.0, {-half}.0, 0.0]",
             f"hi = [{half}.0, {half}.0, 2.0]", "[coverage]", "dims = 2", "altitude_m = 1.0",
             "tile_m = 0.5", "eval_period_s = 0.5", "[timing]", "startup_timeout_s = 600.0",
             "[density]", "uniform = 0.01", "[[density.components]]",
             f"keyframes = [{{ t = 0.0, mean = [0.0, 0.0, 1.0], std = [{half * 0.6}, "
             f"{half * 0.5}, 1.0] }}]"]
    k = 0
    for i in range(side):
        for j in range(side):
            k += 1
            x = -half + 1 + 2 * i + rng.uniform(-0.3, 0.3)
            y = -half + 1 + 2 * j + rng.uniform(-0.3, 0.3)
            lines += ["[[vehicles]]", f'id = "u{k:02d}"', f"initial = [{x:.3f}, {y:.3f}, 1.0]"]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="4,16,36")
    ap.add_argument("--duration", type=float, default=1.0)
    args = ap.parse_args()
    print(f"{'N':>4}{'spatial [poses/s per agent]':>30}{'p90':>8}{'max':>8}"
          f"{'all-to-all':>12}{'ratio':>8}{'sensed':>8}{'wall [s]':>10}")
    for n in (int(s) for s in args.sizes.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"traffic{n}.toml"
            path.write_text(scenario(n, args.duration))
            out = Path(tmp) / "out"
            t0 = time.monotonic()
            subprocess.run([sys.executable, "-m", "feswarm", "run", str(path), "--out", str(out),
                            "--no-progress"], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
            wall = time.monotonic() - t0
            s = read_summary(out)
        rates = np.array(list(s.coverage.inbound_pose_msgs_per_s_by_agent.values()))
        sensed = np.mean([p.agent.sensed for k, p in s.processes.items()
                          if k.startswith("agent/")])
        a2a = s.coverage.all_to_all_pose_msgs_per_agent_per_s
        print(f"{n:>4}{np.median(rates):>30.0f}{np.percentile(rates, 90):>8.0f}"
              f"{rates.max():>8.0f}{a2a:>12.0f}{np.median(rates) / a2a:>8.2f}{sensed:>8.1f}"
              f"{wall:>10.1f}", flush=True)


if __name__ == "__main__":
    main()
