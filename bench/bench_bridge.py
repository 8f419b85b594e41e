"""Benchmark: how many Crazyflies one bridge process serves (issue 14, item 3).

For each N and mode, one bridge flies N simulated Crazyflies (tests/hil_crazyflie.py, one
process for all, on cflib's UDP link) held at their initial points by stand-in agents
(tests/stand_in_agents.py, in this process), without a monitor, for ``--duration`` seconds.
The measure is the bridge's own per-vehicle report (its final status' ``vehicle.*``
counters, feswarm.kernel.results.VehicleLink): the achieved setpoint and pose rates of
each vehicle over its flight, and the bridge's overruns and CPU. Position mode streams
setpoints at 50 Hz and poses at 100 Hz; rates mode runs the LQR and sends thrust and body
rates at every pose, 100 Hz (``--rates-hz``).

    .venv/bin/python bench/bench_bridge.py [--vehicles 5 10 20 30 40] [--duration 6]
        [--modes position rates]

A vehicle is served when its achieved rates are at least 95 % of the asked ones; the table
says, per N, the slowest vehicle's rates and the median's. The stand-ins, the router and
this process share the machine with the bridge: on a 2-core machine the figures are a
floor for a bridge with a core of its own.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from feswarm.kernel import wire  # noqa: E402
from feswarm.kernel.scenario import load_scenario  # noqa: E402
from tests.conftest import client_session, free_port, wait_for_port  # noqa: E402
from tests.stand_in_agents import StandInAgents  # noqa: E402
from tests.test_bridge import udp_port, write_yaml  # noqa: E402

SERVED = 0.95


def scenario_text(n: int, duration_s: float) -> str:
    """A 2D coverage scenario of ``n`` vehicles on a grid 0.7 m apart (radio20.toml's)."""
    text = (ROOT / "tests" / "scenarios" / "radio20.toml").read_text()
    head = text[:text.index("[[vehicles]]")].replace('name = "radio20"', f'name = "radio{n}"')
    head = head.replace("duration_s = 4.0", f"duration_s = {duration_s}")
    side = int(n ** 0.5 + 0.999)
    rows = []
    for k in range(n):
        x, y = -3.5 + 0.7 * (k % side), -3.5 + 0.7 * (k // side)
        rows.append(f'[[vehicles]]\nid = "r{k + 1:03d}"\ninitial = [{x:.2f}, {y:.2f}, 0.5]\n')
    return head + "\n".join(rows)


def spawn(cmd: list[str], log: Path) -> subprocess.Popen:
    with open(log, "w") as fh:
        return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def one_run(n: int, mode: str, duration: float, rates_hz: float, tmp: Path) -> dict:
    path = tmp / f"radio{n}.toml"
    path.write_text(scenario_text(n, duration))
    sc = load_scenario(str(path))
    robots, args = [], []
    for v in sc.vehicles:
        port, start = udp_port(), (v.initial[0], v.initial[1], 0.0)
        robots.append((v.id, port, start))
        args += ["--vehicle", str(port), *(str(c) for c in start)]
    write_yaml(tmp / "cf.yaml", robots)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs = [spawn([sys.executable, "-m", "feswarm", "router", "--listen", endpoint, "--open"],
                   tmp / "router.log")]
    try:
        wait_for_port(port, 30)
        procs.append(spawn([sys.executable, "-m", "tests.hil_crazyflie", *args],
                           tmp / "hil.log"))
        deadline = time.monotonic() + 120
        while "ready" not in (tmp / "hil.log").read_text():
            assert procs[-1].poll() is None and time.monotonic() < deadline, \
                (tmp / "hil.log").read_text()
            time.sleep(0.1)  # polling the stand-ins' ready line, with a deadline
        hz = ["--pose-hz", str(rates_hz)] if mode == "rates" else [
            "--pose-hz", "100", "--setpoint-hz", "50"]
        with client_session(endpoint) as session, StandInAgents(session, sc, sc.ids):
            last: dict = {}
            rejects = wire.Rejects(logging.getLogger("bench"))

            def on_status(sample):
                st = wire.decode(wire.Status, sample.payload.to_bytes(), "", rejects)
                if st is not None:
                    last["status"] = st
                    if st.state == "running":
                        last.setdefault("running", st)  # at take-off's end

            sub = session.declare_subscriber(wire.key_status(sc.name, "bridge", "*"),
                                             on_status)
            bridge = spawn([sys.executable, "-m", "feswarm", "bridge", "--scenario", str(path),
                            "--crazyflies", str(tmp / "cf.yaml"), "--no-wait-monitor",
                            "--cache-dir", str(tmp / "cache"), "--mode", mode, *hz,
                            "--connect", endpoint], tmp / f"bridge-{mode}-{n}.log")
            procs.append(bridge)
            bridge.wait(duration + 120)
            sub.undeclare()
        st = last.get("status")
        assert st is not None and st.state == "done", (tmp / f"bridge-{mode}-{n}.log").read_text()
    finally:
        for p in reversed(procs):
            stop(p)
    links = st.links  # wire.Status.links: one typed VehicleLink per vehicle
    c, c0 = st.host_counters, last["running"].host_counters
    assert c is not None and c0 is not None, "the bridge's status carries its HostCounters"
    sp = sorted(lk.setpoint_hz for lk in links.values())
    po = sorted(lk.pose_hz for lk in links.values())
    want_sp = rates_hz if mode == "rates" else 50.0
    want_po = rates_hz if mode == "rates" else 100.0
    return dict(mode=mode, n=n, flying=c.flying, sp_min=sp[0],
                sp_med=statistics.median(sp), po_min=po[0], po_med=statistics.median(po),
                served=sum(1 for lk in links.values() if lk.setpoint_hz >= SERVED * want_sp
                           and lk.pose_hz >= SERVED * want_po),
                overruns=c.overruns,
                # The bridge's CPU from the flight's first status to its last, per second.
                cpu_per_s=(c.cpu_ms - c0.cpu_ms) / 1e3
                / max(st.t - last["running"].t, 1e-9),
                latency=statistics.median(lk.latency_ms or 0.0 for lk in links.values()),
                want=(want_sp, want_po))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[5, 10, 20, 30, 40])
    ap.add_argument("--modes", nargs="+", default=["position", "rates"],
                    choices=["position", "rates"])
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--rates-hz", type=float, default=100.0)
    args = ap.parse_args()
    print(f"{'mode':8} {'N':>3} {'flying':>6} {'setpoint Hz min/med':>20} "
          f"{'pose Hz min/med':>16} {'served':>6} {'overruns':>8} {'CPU s/s':>7} "
          f"{'ping p95 ms':>11}", flush=True)
    for mode in args.modes:
        for n in args.vehicles:
            with tempfile.TemporaryDirectory(prefix="bench-bridge-") as tmp:
                r = one_run(n, mode, args.duration, args.rates_hz, Path(tmp))
            print(f"{r['mode']:8} {r['n']:>3} {r['flying']:>6} "
                  f"{r['sp_min']:>9.1f}/{r['sp_med']:<5.1f} of {r['want'][0]:<3.0f} "
                  f"{r['po_min']:>6.1f}/{r['po_med']:<5.1f}    {r['served']:>3}/{r['n']:<3}"
                  f"{r['overruns']:>7} {r['cpu_per_s']:>7.2f} {r['latency']:>11.1f}",
                  flush=True)


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    main()
