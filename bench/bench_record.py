"""Benchmark: what recording costs a lockstep run (issue 15's budget: recording 64 vehicles
at 200 Hz slows the run by at most 5 %).

A 64-vehicle formation chain (bench/scale_scenarios.py: 2 masters, 62 followers, 200 Hz) is
run with ``feswarm run``, alternately without and with ``--record``, ``--repeats`` times
each; the measure is the plant's lockstep loop (its status' ``wall_ms``: start-up left out,
when every process is alive and the recorder subscribed). It prints every run, the medians
and their ratio, and the recording's size and message count.

    .venv/bin/python bench/bench_record.py [--vehicles 64] [--duration 2] [--repeats 2]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from mcap.reader import make_reader  # noqa: E402

import scale_scenarios  # noqa: E402
from feswarm.kernel.results import read_summary  # noqa: E402


def one_run(scenario: Path, out: Path, record: Path | None) -> tuple[float, float]:
    """(the plant's lockstep loop [s], the whole command [s])."""
    cmd = [sys.executable, "-m", "feswarm", "run", str(scenario), "--out", str(out),
           "--no-progress"]
    if record is not None:
        cmd += ["--record", str(record)]
    t0 = time.monotonic()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    whole = time.monotonic() - t0
    s = read_summary(out)
    return s.processes["plant/plant"].host.wall_ms / 1e3, whole


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=64)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scenario = tmp / "chain.toml"
        scenario.write_text(scale_scenarios.formation_chain(args.vehicles, args.duration,
                                                            "recbench"))
        plain, recorded = [], []
        for k in range(args.repeats):
            loop, whole = one_run(scenario, tmp / f"plain{k}", None)
            plain.append(loop)
            print(f"run {k + 1} without recording: lockstep loop {loop:.2f} s "
                  f"(whole command {whole:.1f} s)", flush=True)
            mcap = tmp / f"run{k}.mcap"
            loop, whole = one_run(scenario, tmp / f"rec{k}", mcap)
            recorded.append(loop)
            with open(mcap, "rb") as fh:
                stats = make_reader(fh).get_summary().statistics
            print(f"run {k + 1} with recording:    lockstep loop {loop:.2f} s "
                  f"(whole command {whole:.1f} s); {stats.message_count} messages, "
                  f"{mcap.stat().st_size / 1e6:.1f} MB", flush=True)
        a, b = statistics.median(plain), statistics.median(recorded)
        ticks = round(args.duration / scale_scenarios.TAU_S)
        print(f"{args.vehicles} vehicles, {ticks} ticks: median lockstep loop {a:.2f} s "
              f"without, {b:.2f} s with recording: {100 * (b / a - 1):+.1f} % (budget +5 %)")


if __name__ == "__main__":
    main()
