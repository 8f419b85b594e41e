"""Benchmark: what authentication costs (issue 25, item 1). The seed formation (25 s
simulated, 200 Hz, 5 agents, lockstep) run by ``feswarm run`` authenticated (the default:
fresh credentials, the router's access control checking every message) and ``--open``,
alternately in one invocation, and the medians of

- the whole command's wall time (start-up of 7 processes, the run, results and plots),
- the lockstep loop's wall time as the plant measures it (first tick to last),
- an agent's CPU per planning step (its ``loop_cpu_ms / steps``, median over the agents),
- the router's process: ``feswarm run`` hosts it, so its CPU (user + system of the run
  tool's process) is where the ACL's checks land.

    .venv/bin/python bench/bench_auth.py [--runs 3]

Both kinds give byte-identical timeseries.csv (checked): credentials change who may send,
not what is sent. On a shared 2-core machine the spread between runs of one kind can be as
large as the difference; the runs alternate so that load drifts hit both alike.
"""

from __future__ import annotations

import argparse
import hashlib
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from feswarm.kernel.results import read_summary  # noqa: E402 - after the path set-up

KINDS = {"authenticated": [], "open": ["--open"]}


def one_run(out: Path, flags: list[str]) -> dict[str, float | str]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "feswarm", "run", "formation", "--out",
                          str(out), "--no-progress", *flags], cwd=ROOT, capture_output=True,
                         text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise SystemExit(f"run failed:\n{res.stdout}\n{res.stderr}")
    s = read_summary(out)
    plant = s.processes["plant/plant"].host
    per_step = [p.agent.loop_cpu_ms / p.agent.steps for n, p in s.processes.items()
                if n.startswith("agent/") and p.agent is not None and p.agent.steps]
    return {"total_s": wall, "loop_s": plant.wall_ms / 1e3,
            "agent_cpu_ms_per_step": statistics.median(per_step),
            # Every process of the run, the router's host (this command) included [s].
            "all_cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
            "router": s.router,
            "digest": hashlib.sha256((out / "timeseries.csv").read_bytes()).hexdigest()[:16]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3, help="runs of each kind (default 3)")
    args = p.parse_args()
    got: dict[str, list[dict[str, float | str]]] = {k: [] for k in KINDS}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            for kind, flags in KINDS.items():
                r = one_run(Path(tmp) / f"{kind}-{i}", flags)
                assert r["router"] == kind, r
                got[kind].append(r)
                print(f"run {i + 1} {kind:13s} total {r['total_s']:6.1f} s, loop "
                      f"{r['loop_s']:6.1f} s, agent {r['agent_cpu_ms_per_step']:.3f} ms CPU "
                      f"per step, all processes {r['all_cpu_s']:6.1f} s CPU, timeseries "
                      f"{r['digest']}", flush=True)
    digests = {r["digest"] for rs in got.values() for r in rs}
    print(f"\nmedians of {args.runs} runs each (seed formation, lockstep); timeseries.csv "
          f"{'identical in every run: ' + digests.pop() if len(digests) == 1 else 'DIFFER'}")
    print(f"{'':15s}{'total [s]':>11s}{'loop [s]':>10s}{'agent CPU/step [ms]':>21s}"
          f"{'CPU, all [s]':>14s}")
    med = {k: {m: statistics.median(float(r[m]) for r in rs)
               for m in ("total_s", "loop_s", "agent_cpu_ms_per_step", "all_cpu_s")}
           for k, rs in got.items()}
    for kind, m in med.items():
        print(f"{kind:15s}{m['total_s']:11.1f}{m['loop_s']:10.1f}"
              f"{m['agent_cpu_ms_per_step']:21.3f}{m['all_cpu_s']:14.1f}")
    a, o = med["authenticated"], med["open"]
    print(f"{'cost':15s}{(a['total_s'] / o['total_s'] - 1) * 100:+10.1f}%"
          f"{(a['loop_s'] / o['loop_s'] - 1) * 100:+9.1f}%"
          f"{(a['agent_cpu_ms_per_step'] / o['agent_cpu_ms_per_step'] - 1) * 100:+20.1f}%"
          f"{(a['all_cpu_s'] / o['all_cpu_s'] - 1) * 100:+13.1f}%")
    # Each run beside the other kind's run of its pair: load drifts over minutes on a shared
    # machine, so the median of the pairs' ratios is the steadier figure.
    paired = {m: statistics.median(float(a[m]) / float(o[m]) - 1 for a, o in
                                   zip(got["authenticated"], got["open"]))
              for m in ("total_s", "loop_s", "agent_cpu_ms_per_step", "all_cpu_s")}
    print(f"{'paired cost':15s}{paired['total_s'] * 100:+10.1f}%{paired['loop_s'] * 100:+9.1f}%"
          f"{paired['agent_cpu_ms_per_step'] * 100:+20.1f}%{paired['all_cpu_s'] * 100:+13.1f}%"
          f"   (median over the {args.runs} pairs of authenticated/open - 1)")
    return 0 if len({r["digest"] for rs in got.values() for r in rs}) == 1 else 1


if __name__ == "__main__":
    sys.exit(main())
