"""Benchmark: the coverage core of one agent's step, its Voronoi cell and the density's
moments over it (budget per 5 ms step: cell + moments <= 0.5 ms in 2D, <= 1.5 ms in 3D).

For d = 2, 3 and density sigma in (0.1, 0.5, 1.0) m, 200 random configurations: the agent and
10 neighbours uniform in [-2, 2]^2 or [-2, 2]^2 x [0, 2], one Gaussian N(mean, sigma^2 I) with
its mean uniform in the same box (so many cells lie far in its tail). Prints the median and
99th percentile of the wall time of ``voronoi_cell``, ``cell_moments`` and their sum [ms],
and how many cells fell back to the volume quadrature. The density's Cholesky factor is
computed before timing, as it is once per step for all agents. Each configuration is timed
``--repeat`` times and its fastest run kept, so that other load on the machine (preemption)
does not masquerade as a slow configuration.

    .venv/bin/python bench/bench_coverage_core.py [--configs 200] [--repeat 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from feswarm.math.density import GaussianMixture, cell_moments  # noqa: E402  (a script)
from feswarm.math.density import moments as assembly  # noqa: E402  (calls the fallback)
from feswarm.math.voronoi import voronoi_cell  # noqa: E402

BOXES = {2: (np.array([-2.0, -2.0]), np.array([2.0, 2.0])),
         3: (np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.0]))}
SIGMAS = (0.1, 0.5, 1.0)


def run(d: int, sigma: float, configs: int, repeat: int, rng: np.random.Generator) -> dict:
    lo, hi = BOXES[d]
    fallbacks = 0
    real = assembly.cell_moments_quadrature

    def counted(*args, **kwargs):
        nonlocal fallbacks
        fallbacks += 1
        return real(*args, **kwargs)

    assembly.cell_moments_quadrature = counted
    t_cell, t_mom = [], []
    try:
        for _ in range(configs):
            p = rng.uniform(lo, hi, size=(11, d))
            rho = GaussianMixture.single(rng.uniform(lo, hi), sigma**2 * np.eye(d))
            rho.cholesky()
            best = (np.inf, np.inf)
            for _ in range(repeat):
                t0 = time.perf_counter()
                cell = voronoi_cell(p[0], p[1:], lo, hi)
                t1 = time.perf_counter()
                cell_moments(cell, rho)
                t2 = time.perf_counter()
                best = (min(best[0], t1 - t0), min(best[1], t2 - t1))
            t_cell.append(best[0])
            t_mom.append(best[1])
    finally:
        assembly.cell_moments_quadrature = real
    t_cell, t_mom = 1e3 * np.array(t_cell), 1e3 * np.array(t_mom)
    return {"cell": t_cell, "moments": t_mom, "sum": t_cell + t_mom,
            "fallbacks": fallbacks // repeat}


def main(configs: int, repeat: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for d in BOXES:  # warm up imports and caches
        run(d, 0.5, 5, 1, rng)
    print(f"{configs} configurations per row, 10 neighbours, best of {repeat} runs each; "
          "times in ms (median / p99)")
    print(f"{'d':>2} {'sigma':>6} | {'voronoi_cell':>14} | {'cell_moments':>14} | "
          f"{'sum':>14} | fallbacks")
    for d in BOXES:
        for sigma in SIGMAS:
            r = run(d, sigma, configs, repeat, rng)
            cols = " | ".join(f"{np.median(r[k]):6.3f} /{np.percentile(r[k], 99):6.3f}"
                              for k in ("cell", "moments", "sum"))
            print(f"{d:>2} {sigma:>6.2f} | {cols} | {r['fallbacks']}/{configs}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.configs, args.repeat, args.seed)
