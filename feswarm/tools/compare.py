"""``feswarm compare SCENARIO --controllers lqr,mpc``: the same experiment once per local
controller, then one figure in the style of the thesis' Fig. 5.4 and a table.

Each run is a complete ``feswarm run`` (its own router and processes) into DIR/<controller>/;
this command only reads their results.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from feswarm.monitor.plots import plot_comparison
from feswarm.kernel.procargs import add_scenario_arguments, override_flags, scenario_from_args
from feswarm.kernel.scenario import ScenarioError

CONTROLLERS = ("lqr", "mpc")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p, positional=True)
    p.add_argument("--controllers", default="lqr,mpc",
                   help="comma-separated local controllers to compare (default: lqr,mpc)")
    p.add_argument("--out", default=None, help="results folder (default: results/compare)")


def read_errors(run_dir: Path, followers: list[str]) -> tuple[np.ndarray, np.ndarray]:
    with open(run_dir / "timeseries.csv") as fh:
        rows = csv.DictReader(fh)
        data = [(float(r["t_s"]), [float(r[f"{f}_error_m"]) for f in followers]) for r in rows]
    return np.array([d[0] for d in data]), np.array([d[1] for d in data])


def table(rows: list[dict]) -> str:
    def num(v, scale=1.0, fmt=".2f"):
        return "—" if v is None else format(v * scale, fmt)

    out = [f"{'controller':<12}{'settle time [s]':>17}{'peak error while moving [mm]':>30}"
           f"{'final error [mm]':>18}{'MPC fallbacks':>15}"]
    for r in rows:
        out.append(f"{r['controller']:<12}{num(r['settle_time_s']):>17}"
                   f"{num(r['peak_tracking_error_m'], 1e3, '.1f'):>30}"
                   f"{num(r['final_error_m'], 1e3, '.3f'):>18}{r['mpc_fallbacks']:>15}")
    return "\n".join(out)


def main(args: argparse.Namespace) -> int:
    if args.controller is not None:
        raise ScenarioError("`--controller` does not apply to compare; use `--controllers`")
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        raise ScenarioError(f"`--controllers`: unknown {bad or 'empty list'}; "
                            f"choose from {', '.join(CONTROLLERS)}")
    sc = scenario_from_args(args)
    out = Path(args.out or Path("results") / "compare")
    runs, rows = {}, []
    for c in controllers:
        print(f"running {sc.name} with {c.upper()} ...", flush=True)
        res = subprocess.run([sys.executable, "-m", "feswarm", "run", args.scenario,
                              "--controller", c, "--out", str(out / c), "--no-progress",
                              *override_flags(args)], stdin=subprocess.DEVNULL)
        if res.returncode != 0:
            print(f"error: the {c} run failed (exit {res.returncode}); see {out / c}/logs/",
                  file=sys.stderr)
            return 1
        s = json.loads((out / c / "summary.json").read_text())
        runs[c] = read_errors(out / c, sc.followers)
        peaks = [d["peak_tracking_error_m"] for d in s["per_follower"].values()]
        rows.append({"controller": c, "settle_time_s": s["settle_time_s"],
                     "peak_tracking_error_m": max(peaks) if None not in peaks else None,
                     "final_error_m": s["final_error_m"],
                     "mpc_fallbacks": s["mpc_fallbacks"]})
    plot_comparison(sc, runs, out / "comparison.png")
    (out / "comparison.json").write_text(json.dumps(rows, indent=2) + "\n")
    print()
    print(table(rows))
    print(f"(peak error while moving: max over followers in the second half of the masters' "
          f"motion, t in [{sc.t_max_s / 2:g}, {sc.t_max_s:g}] s, past the start-up transient)")
    print(f"\nfigure: {out / 'comparison.png'}; table: {out / 'comparison.json'}")
    return 0
