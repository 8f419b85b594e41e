"""The acceptance of issue 26, item 0: lockstep is the same run at any N and any load.
Runs one scenario (default: the 64-agent cov64) ``--runs`` times through ``feswarm run``,
the last ``--loaded`` of them beside two busy loops, and prints per run the first 16 hex of
sha256 of its timeseries.csv, its wall time, and the counters that say how the run went
(ticks sent again, space queries the plant answered, step timeouts); then whether every
timeseries.csv is byte-identical (exit 1 if not).

    .venv/bin/python bench/bench_repro.py [SCENARIO] [--runs 5] [--loaded 2] [--keep DIR]

Each 64-agent run is 1-2 min of wall time on a quiet 2-core machine, several beside the
busy loops.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from feswarm.kernel.results import read_summary  # noqa: E402 - after the path set-up

#: The busy loops' own bound [s]: they end by themselves if this script is killed.
HOG_MAX_S = 1800
HOG = ("import time\nend = time.monotonic() + float(__import__('sys').argv[1])\n"
       "while time.monotonic() < end:\n    pass\n")
RUN_TIMEOUT_S = 1800


def one_run(scenario: str, out: Path, loaded: bool) -> dict[str, object]:
    """One ``feswarm run`` (beside two busy loops if ``loaded``): its hash and counters."""
    hogs = ([subprocess.Popen([sys.executable, "-c", HOG, str(HOG_MAX_S)]) for _ in range(2)]
            if loaded else [])
    t0 = time.monotonic()
    try:
        res = subprocess.run([sys.executable, "-m", "feswarm", "run", scenario, "--no-plots",
                              "--no-progress", "--out", str(out)], cwd=ROOT,
                             capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    wall = time.monotonic() - t0
    if res.returncode != 0:
        raise SystemExit(f"feswarm run failed ({res.returncode}):\n{res.stdout}{res.stderr}")
    plant = read_summary(out).processes["plant/plant"].host
    return {"sha": hashlib.sha256((out / "timeseries.csv").read_bytes()).hexdigest()[:16],
            "wall_s": wall, "loaded": loaded, "sent_again": plant.ticks_sent_again,
            "queries": plant.space_queries, "timeouts": plant.step_timeouts,
            "reproducible": "NOT REPRODUCIBLE" not in res.stdout}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("scenario", nargs="?", default=str(ROOT / "tests/scenarios/cov64.toml"))
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--loaded", type=int, default=2, help="the last N runs beside busy loops")
    p.add_argument("--keep", type=Path, help="keep the runs' results under this directory")
    a = p.parse_args()
    base = a.keep or Path(tempfile.mkdtemp(prefix="bench_repro-"))
    print(f"{a.scenario}: {a.runs} runs, the last {a.loaded} beside two busy loops "
          f"(load average {os.getloadavg()[0]:.1f} at the start)")
    rows = []
    for n in range(a.runs):
        row = one_run(a.scenario, base / f"run{n + 1}", loaded=n >= a.runs - a.loaded)
        rows.append(row)
        print(f"run {n + 1} {'loaded' if row['loaded'] else 'quiet '}  {row['sha']}  "
              f"wall {row['wall_s']:6.1f} s  ticks sent again {row['sent_again']}  "
              f"space queries {row['queries']}  step timeouts {row['timeouts']}", flush=True)
    same = len({r["sha"] for r in rows}) == 1
    print(f"timeseries.csv byte-identical over the {a.runs} runs: {'yes' if same else 'NO'}"
          f" (load average {os.getloadavg()[0]:.1f} at the end)")
    return 0 if same and all(r["reproducible"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
