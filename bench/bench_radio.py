"""Benchmark: vehicles per Crazyradio at 100 Hz, through cflib's real radio driver.

cflib 0.1.34's radio driver (cflib/crtp/radiodriver.py, cflib/drivers/crazyradio.py) runs
unmodified over the stand-in Crazyradio at the USB boundary (tests/crazyradio_usb.py: a vendor
setup 2.5 ms, a bulk transfer 0.7 ms, from bitcraze/crazyradio2-firmware #9), to stand-in
Crazyflies on the air in a process of their own (tests/fake_crazyflie.py ``Air``: ACK payloads
one queued packet each, safelink, as the nRF51 firmware does). The setpoints go out as the
bridge will send them: one sender thread per dongle with latest-wins slots
(bridge/senders.py), fed by a 100 Hz tick.

For N = 1, 2, 3, 4, 6, 8, 10 vehicles on one dongle, all on one channel with their own
addresses ("same channel": one address setup per switch between links) or each on its own
channel and address ("own channels": two setups per switch), in two modes:

- **position**: a position setpoint (7/0 type 7) per vehicle at 100 Hz and a 5-float pose log
  block (x, y, z, yaw, vbat) at 100 Hz;
- **rates**: a generic MANUAL setpoint (7/0 type 11, ``'<BfffHB'``, cflib's
  ``send_setpoint_manual`` with rates) at 100 Hz, a 6-float state log block (x, y, z, roll,
  pitch, yaw) at 100 Hz and pm.vbat at 10 Hz.

Measured per vehicle over the window (after a warm-up): the setpoints the vehicle received
per second, the log samples cflib delivered per second, the setpoint's latency from the tick's
submit to its arrival at the vehicle (the vehicles' process and this one read the same
CLOCK_MONOTONIC: the submit time travels in the setpoint), and the time inside cflib's
blocking ``send_packet``. The table gives the median over vehicles (and the slowest), and the
dongle's measured setup and transfer times (the constants of bridge/radio_plan.py's cost
model, which ``feswarm radio-plan`` uses: the fake is paced by them, and they are measured
here). A dongle carries N vehicles when the slowest one's setpoint and log rates are both at
least 95 Hz.

    .venv/bin/python bench/bench_radio.py [--vehicles 1 2 3 4 6 8 10] [--duration 3]
        [--modes position rates] [--layouts same own] [--senders dongle|link]

``--senders link`` gives every link its own sender thread instead of one per dongle: cflib's
``send_packet`` waits for the link's one-packet queue, and a dongle's single sender waits
for each of its links in turn.

The figures are those of cflib's Python driver over a dongle with the documented USB timings,
on this machine (loaded: other work shares its 2 cores); a real Crazyradio adds the air's
losses and retransmissions (none here unless ``--loss``).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

#: What Bitcraze and Crazyswarm publish, beside the table.
PUBLISHED = [
    ("Crazyswarm (v1)", "49 Crazyflies on 3 Crazyradios (~16 per radio), with on-board "
     "control, uploaded trajectories and the motion capture broadcast to all at once",
     "Preiss, Hönig, Sukhatme, Ayanian, 'Crazyswarm: A Large Nano-Quadcopter Swarm', ICRA "
     "2017; USC-ACTLab/crazyswarm docs/index.rst ('We successfully flew 49 Crazyflies using "
     "three Crazyradios')"),
    ("Crazyswarm (v1)", "streaming setpoints: 'we have not validated anything larger than 7 "
     "robots on 3 radios'", "USC-ACTLab/crazyswarm docs/howto/streaming_setpoint.rst"),
    ("Crazyswarm (v1)", "'Each radio can control about 15 Crazyflies'",
     "USC-ACTLab/crazyswarm docs/configuration.rst"),
    ("Crazyradio 2.0 (user measurement)", "USB setup ~2.5 ms + bulk ~0.7 ms = ~3.3 ms per "
     "packet to several Crazyflies, ~300 packets/s per radio; >1000/s with the address in "
     "the bulk packet", "bitcraze/crazyradio2-firmware #9 (2025-07)"),
    ("Bitcraze", "in-line settings prototype: 1274 packets/s for 1 Crazyflie, 685 each for 2, "
     "456 each for 3", "bitcraze/crazyradio2-firmware #23 (ataffanel, 2025-11); released as "
     "Crazyradio 2.0 firmware 5.1 'inline mode' (Bitcraze blog, Dec 2025)"),
    ("Bitcraze", "Crazyswarm/the ROS driver shown to handle at least 15 Crazyflies per radio; "
     "cflib suspected for latency with several on one radio",
     "bitcraze/crazyflie-firmware #434 (2019); crazyflie-lib-python #118 (>5 per radio "
     "in their ICRA demo)"),
]

HZ = 100.0
SAME, OWN = "same", "own"
BASE_CHANNEL = 10


def placement(n: int, layout: str) -> list[tuple[int, str]]:
    """(channel, address) of each of ``n`` vehicles: one channel, or one each."""
    return [(BASE_CHANNEL if layout == SAME else BASE_CHANNEL + 5 * i, f"E7E7E7E7{i + 1:02X}")
            for i in range(n)]


# -- the vehicles' process --------------------------------------------------------------------
def serve(n: int, layout: str) -> None:
    """The stand-in vehicles on an air; stdin: ``mark`` starts the window, ``stop`` ends it
    and prints each vehicle's counts as one JSON line, ``exit`` ends the process."""
    from tests.fake_crazyflie import Air, FakeCrazyflie

    class BenchVehicle(FakeCrazyflie):
        log_vars = [("stateEstimate", v) for v in ("x", "y", "z", "roll", "pitch", "yaw")] + [
            ("pm", "vbat")]
        log_crc = 0x0BE4C400

        def __init__(self) -> None:
            super().__init__(None)
            self.window: list[float] | None = None  # setpoint ages [s] in the window

        def _command(self, port: int, channel: int, payload: bytes) -> None:
            if port == 7 and channel == 0 and payload[:1] in (b"\x07", b"\x0b"):
                sent = struct.unpack("<f", payload[1:5])[0]  # the submit time, mod 100 s
                age = (time.monotonic() % 100.0 - sent) % 100.0
                if self.window is not None:
                    self.window.append(age)

        def _log_values(self) -> list[float]:
            return [0.0, 0.0, 0.5, 0.0, 0.0, 0.0, self.vbat]

    air = Air().__enter__()
    vehicles = []
    for channel, address in placement(n, layout):
        v = BenchVehicle()
        air.add(v, channel, address)
        vehicles.append(v.__enter__())
    print(f"AIR {air.port}", flush=True)
    t_mark = t_stop = 0.0
    for line in sys.stdin:
        if line.strip() == "mark":
            t_mark = time.monotonic()
            for v in vehicles:
                v.window = []
        elif line.strip() == "stop":
            t_stop = time.monotonic()
            break
    span = max(1e-9, t_stop - t_mark)
    out = [{"setpoints": len(v.window or []), "span_s": span,
            "age_p50_ms": 1e3 * pct(v.window or [], 0.5),
            "age_p95_ms": 1e3 * pct(v.window or [], 0.95),
            "tx_dropped": v.radio.tx_dropped} for v in vehicles]
    print(json.dumps(out), flush=True)
    sys.stdin.readline()  # "exit": once the links are closed (else cflib sees them lost)
    for v in vehicles:
        v.__exit__(None, None, None)
    air.__exit__(None, None, None)


def pct(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


# -- this process: cflib, the dongle, the senders ----------------------------------------------
@dataclass
class Row:
    mode: str
    layout: str
    n: int
    sp_hz: float  # median over vehicles
    sp_min: float
    log_hz: float
    log_min: float
    vbat_hz: float | None
    age_p50_ms: float
    age_p95_ms: float
    send_p50_ms: float
    superseded_pct: float
    transfers_s: float
    setup_ms: float
    transfer_ms: float
    setups_per_transfer: float
    connected: int

    @property
    def carried(self) -> bool:
        return self.connected == self.n and min(self.sp_min, self.log_min) >= 0.95 * HZ


def measure(mode: str, layout: str, n: int, duration_s: float, warmup_s: float,
            cache: str, per: str = "dongle") -> Row:
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.log import LogConfig
    from feswarm.bridge.senders import DongleSenders, dongle_key, per_link

    from tests.crazyradio_usb import install

    child = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--serve", str(n),
                              "--layout", layout], cwd=ROOT, stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    try:
        line = child.stdout.readline()
        assert line.startswith("AIR "), line
        (dongle,) = install(("127.0.0.1", int(line.split()[1])), 1)
        cflib.crtp.init_drivers()
        cfs, logs, vbats = [], [0] * n, [0] * n
        counting = threading.Event()
        for i, (channel, address) in enumerate(placement(n, layout)):
            cf = Crazyflie(rw_cache=cache)
            ok = threading.Event()
            cf.fully_connected.add_callback(lambda uri, ok=ok: ok.set())
            cf.connection_failed.add_callback(lambda uri, msg, ok=ok: ok.set())
            cf.open_link(f"radio://0/{channel}/2M/{address}")
            if not ok.wait(60) or not cf.is_connected():
                cf.close_link()
                continue
            cfs.append((i, cf))
        for i, cf in cfs:
            lc = LogConfig("state" if mode == "rates" else "pose", 10)
            names = (["x", "y", "z", "roll", "pitch", "yaw"] if mode == "rates" else
                     ["x", "y", "z", "yaw"])
            for v in names:
                lc.add_variable(f"stateEstimate.{v}", "float")
            if mode == "position":
                lc.add_variable("pm.vbat", "float")

            def on_log(ts, data, conf, i=i):
                if counting.is_set():
                    logs[i] += 1

            lc.data_received_cb.add_callback(on_log)
            cf.log.add_config(lc)
            lc.start()
            if mode == "rates":
                lv = LogConfig("vbat", 100)
                lv.add_variable("pm.vbat", "float")

                def on_vbat(ts, data, conf, i=i):
                    if counting.is_set():
                        vbats[i] += 1

                lv.data_received_cb.add_callback(on_vbat)
                cf.log.add_config(lv)
                lv.start()

        senders = DongleSenders(key_of=per_link if per == "link" else dongle_key)
        for i, cf in cfs:
            senders.add(str(i), cf.link_uri)
        stop = threading.Event()

        def send(cf, t):
            if mode == "rates":
                cf.commander.send_setpoint_manual(t, 0.0, 0.0, 40.0, True)
            else:
                cf.commander.send_position_setpoint(t, 0.0, 0.5, 0.0)

        def tick():
            due = time.monotonic()
            while not stop.is_set():
                t = time.monotonic() % 100.0
                for i, cf in cfs:
                    senders.submit(str(i), "setpoint", lambda cf=cf, t=t: send(cf, t))
                due += 1.0 / HZ
                time.sleep(max(0.0, due - time.monotonic()))

        ticker = threading.Thread(target=tick, daemon=True)
        ticker.start()
        time.sleep(warmup_s)  # the benchmark's own pacing: streams settle before the window
        base = dict(transfers=dongle.counters.transfers, setups=dongle.counters.setup_count(),
                    setup_s=dongle.counters.setup_s, transfer_s=dongle.counters.transfer_s)
        sup0 = {i: senders.stats(str(i)) for i, _ in cfs}
        child.stdin.write("mark\n")
        child.stdin.flush()
        counting.set()
        t0 = time.monotonic()
        time.sleep(duration_s)
        child.stdin.write("stop\n")
        child.stdin.flush()
        counting.clear()
        window = time.monotonic() - t0
        c = dongle.counters
        transfers, setups = c.transfers - base["transfers"], c.setup_count() - base["setups"]
        setup_s, transfer_s = c.setup_s - base["setup_s"], c.transfer_s - base["transfer_s"]
        stats = {i: senders.stats(str(i)) for i, _ in cfs}
        stop.set()
        ticker.join(2)
        vehicles = json.loads(child.stdout.readline())
        senders.close()
        for _, cf in cfs:
            cf.close_link()
        child.stdin.write("exit\n")
        child.stdin.flush()
    finally:
        if child.poll() is None:
            child.kill()
        child.wait(10)
    got = [i for i, _ in cfs]
    sp = [vehicles[i]["setpoints"] / vehicles[i]["span_s"] for i in got] or [0.0]
    lg = [logs[i] / window for i in got] or [0.0]
    sent = sum(stats[i].sent - sup0[i].sent for i in got)
    sup = sum(stats[i].superseded - sup0[i].superseded for i in got)
    return Row(mode=mode, layout=layout, n=n, sp_hz=statistics.median(sp), sp_min=min(sp),
               log_hz=statistics.median(lg), log_min=min(lg),
               vbat_hz=statistics.median([vbats[i] / window for i in got]) if mode == "rates"
               else None,
               age_p50_ms=statistics.median([vehicles[i]["age_p50_ms"] for i in got]),
               age_p95_ms=statistics.median([vehicles[i]["age_p95_ms"] for i in got]),
               send_p50_ms=statistics.median([stats[i].send_p50_ms or math.nan for i in got]),
               superseded_pct=100.0 * sup / max(1, sent + sup),
               transfers_s=transfers / window,
               setup_ms=1e3 * setup_s / max(1, setups), transfer_ms=1e3 * transfer_s / max(
                   1, transfers), setups_per_transfer=setups / max(1, transfers),
               connected=len(got))


def cflib_version() -> str:
    from importlib.metadata import version

    return version("cflib")


def table(rows: list[Row]) -> str:
    head = ("| mode | channels | N | setpoint Hz median (min) | log Hz median (min) | vbat Hz | "
            "setpoint latency p50 / p95 ms | send p50 ms | superseded % | transfers/s | "
            "setups/transfer | setup ms | transfer ms |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        lines.append(
            f"| {r.mode} | {'one' if r.layout == SAME else 'own'} | {r.n} | "
            f"{r.sp_hz:.1f} ({r.sp_min:.1f}) | {r.log_hz:.1f} ({r.log_min:.1f}) | "
            f"{'-' if r.vbat_hz is None else f'{r.vbat_hz:.1f}'} | "
            f"{r.age_p50_ms:.1f} / {r.age_p95_ms:.1f} | {r.send_p50_ms:.2f} | "
            f"{r.superseded_pct:.0f} | {r.transfers_s:.0f} | {r.setups_per_transfer:.2f} | "
            f"{r.setup_ms:.2f} | {r.transfer_ms:.2f} |"
            + ("" if r.connected == r.n else f" ({r.connected} of {r.n} connected)"))
    return "\n".join(lines)


def verdicts(rows: list[Row]) -> list[str]:
    out = []
    for mode in dict.fromkeys(r.mode for r in rows):
        for layout in dict.fromkeys(r.layout for r in rows):
            rs = [r for r in rows if r.mode == mode and r.layout == layout]
            if not rs:
                continue
            ok = [r.n for r in rs if r.carried]
            best = max(ok) if ok else 0
            out.append(f"{mode} mode, {'one channel' if layout == SAME else 'own channels'}: "
                       f"one dongle carries {best} vehicle(s) at >= 95 Hz (setpoints and "
                       f"log, slowest vehicle)")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", type=int, nargs="+", default=[1, 2, 3, 4, 6, 8, 10])
    ap.add_argument("--modes", nargs="+", choices=["position", "rates"],
                    default=["position", "rates"])
    ap.add_argument("--layouts", nargs="+", choices=[SAME, OWN], default=[SAME, OWN])
    ap.add_argument("--duration", type=float, default=3.0, help="window per row, s")
    ap.add_argument("--warmup", type=float, default=1.0, help="before each window, s")
    ap.add_argument("--senders", choices=["dongle", "link"], default="dongle",
                    help="a sender thread per dongle (default, as the bridge) or per link")
    ap.add_argument("--serve", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--layout", default=SAME, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve is not None:
        serve(args.serve, args.layout)
        return 0
    cache = tempfile.mkdtemp(prefix="bench-radio-")
    rows = []
    for mode in args.modes:
        for layout in args.layouts:
            for n in args.vehicles:
                r = measure(mode, layout, n, args.duration, args.warmup, cache, args.senders)
                print(f"  {mode} {layout} N={n}: setpoints {r.sp_hz:.1f} Hz "
                      f"(min {r.sp_min:.1f}), log {r.log_hz:.1f} Hz (min {r.log_min:.1f})",
                      file=sys.stderr, flush=True)
                rows.append(r)
    print(f"cflib {cflib_version()} radio driver over tests/crazyradio_usb.py; "
          f"{'one sender thread per dongle' if args.senders == 'dongle' else 'one sender per link'}"
          f", {args.duration:g} s windows")
    print()
    print(table(rows))
    print()
    for v in verdicts(rows):
        print(v)
    print()
    print("Published figures:")
    for who, what, src in PUBLISHED:
        print(f"- {who}: {what}. [{src}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
