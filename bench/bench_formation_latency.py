"""Benchmark: the seed formation in rates mode against the total pose-to-motor latency, for
several motor lags, beside the formation's delay margin the certificate predicts (issue 23
item 2: feswarm.control.delay_margin.formation_delay_margin_s).

The single vehicle's margin (bench/bench_latency.py) does not protect a formation: the
followers' PPGD (Algorithm 1) closes a second loop through the vehicles' setpoint-to-
position response, and on the seed's path graph with mu = 0.5 its mode of gain -0.707
(f2 against f1 and f3, on z) leaves stability at a smaller latency than the vehicle alone.
This bench flies that loop in process, with no processes, sockets or radio:

- the vehicles: tests/hil_crazyflie.World, the firmware stand-in (tests/firmware: the 80 Hz
  gyro filter, the PID's rate loop at 500 Hz, the mixer, the battery compensation and cap,
  lagged motors, a sagging battery, the on-board estimate fed by delayed, noisy motion
  capture, the supervisor, the high-level commander), stepped by hand in its 2 ms chunks;
  each takes off with the high-level commander to its initial point, and its hover thrust
  is measured from ``controller.cmd_thrust`` as the bridge does;
- the bridge's rates chain: feswarm.bridge.rates.RatesPilot (the scenario's LQR, the
  measured hover thrust, the gated height integral, the limits) at the pose rate on the
  logged estimate, its velocity by feswarm.bridge.rates.filtered_velocity, sent as the
  generic MANUAL rate setpoint;
- the agents: the masters on their trajectories, each follower one ``ppgd_step_floats`` per
  pose on the logged poses of ``--planner-delay`` ticks before (a realtime agent answers
  the pose of tick k for tick k + 1).

The total latency L [ms] is split as the stand-in has it: motion capture (the truth of
``pose_latency`` ago into the estimate), log (the estimate of ``log_latency`` ago) and
command (``command_latency`` after sending); all are whole 2 ms chunks (the stand-in's
resolution), so L is flown exactly: log 2, command 2, motion capture L - 4 ms.

The measure is f2's z against f1's and f3's (the critical mode's coordinate, (z_f1 -
sqrt 2 z_f2 + z_f3) / 2, less its mean) over the last ``--window`` seconds after the
masters stop (t_max 12.5 s): its peak-to-peak, and whether it is still decaying.
"Unstable": the mode grew from the window before to the last (by 10 %) and its
peak-to-peak is over ``--floor`` (0.3 mm), or it is over ten times that (a limit cycle that
stopped growing), or a vehicle was lost. The motion capture is noiseless by default
(``--noise-mm``): with the stand-in's 0.5 mm the lightly damped mode, driven by the noise,
holds 3-5 mm of peak-to-peak just under the margin, which a growth test over 3 s windows
cannot tell from an onset. The flown onset per lag is bracketed by the grid's last stable
latency and its first unstable one.

    .venv/bin/python bench/bench_formation_latency.py [--lags 20 30 50]
        [--latencies 16 40 2] [--planner-delay 1] [--velocity-tau-ms 10]
        [--no-height-integral] [--duration 20]

Prints the table (latency x motor lag: the mode's peak-to-peak [mm], * unstable) and per
lag the predicted margins (the formation's, the single vehicle's) beside the flown onset.
``--velocity-tau-ms`` other than the bridge's changes feswarm.bridge.rates.VELOCITY_TAU_S
in this process (the prediction uses the same), to fly the diagnosis' 15 ms filter.
"""

from __future__ import annotations

import argparse
import math
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from feswarm.agents.formation import ppgd_step_floats  # noqa: E402
from feswarm.bridge import rates as R  # noqa: E402
from feswarm.bridge.platforms import CF21, Platform, thrust_map_for  # noqa: E402
from feswarm.bridge.thrust import thrust_of_command  # noqa: E402

from feswarm.control.delay_margin import (  # noqa: E402
    BRIDGE_VELOCITY_TAU_S,
    delay_margin_s,
    formation_delay_margin_s,
)
from feswarm.kernel.scenario import Scenario, load_scenario, resolve_scenario  # noqa: E402
from feswarm.math.trajectory import trajectory_point_floats  # noqa: E402
from tests import hil_crazyflie as H  # noqa: E402

PERIOD_S = 0.01  # the bridge's --pose-hz 100
LOG_MS = 2.0
COMMAND_MS = 2.0
TAKEOFF_S = 3.5  # the high-level take-off (2 s) and the settling the hover is measured in
LOST_M = 1.0
GROWTH = 1.1  # the last window's peak-to-peak over the one before: still growing


@dataclass(frozen=True)
class Flight:
    motor_lag_s: float
    latency_s: float
    mode_p2p_m: float  # the critical mode's peak-to-peak over the last window
    mode_p2p_before_m: float  # over the window before it
    final_error_m: float  # the followers' largest distance to the optimum at the end
    lost: bool

    def unstable(self, floor_m: float) -> bool:
        return self.lost or (self.mode_p2p_m > floor_m
                             and self.mode_p2p_m > GROWTH * self.mode_p2p_before_m) or (
            self.mode_p2p_m > 10 * floor_m)  # a limit cycle that stopped growing


def _map():
    m = thrust_map_for(Platform(CF21, "2026.08", 12), "2.1+")
    if isinstance(m, str):
        raise ValueError(m)
    return m


def fly(sc: Scenario, *, motor_lag_s: float, latency_s: float, planner_delay_ticks: int = 1,
        duration_s: float = 20.0, window_s: float = 3.0, height_integral: bool = True,
        noise_m: float = 0.0, seed: int = 23) -> Flight:
    """The seed formation flown as the module docstring says; ``latency_s`` whole 2 ms."""
    mocap_ms = latency_s * 1e3 - LOG_MS - COMMAND_MS
    if mocap_ms < 0 or abs(mocap_ms / 2 - round(mocap_ms / 2)) > 1e-6:
        raise ValueError(f"latency_s: {latency_s} is not a whole number of 2 ms >= 4 ms")
    m = _map()
    world = H.World()
    world.rng = np.random.default_rng(seed)
    for v in sc.vehicles:
        cfg = H.VehicleConfig(None, (v.initial[0], v.initial[1], 0.0))
        cfg.motor_lag_ms, cfg.pose_latency_ms = motor_lag_s * 1e3, mocap_ms
        cfg.command_latency_ms, cfg.log_latency_ms = COMMAND_MS, LOG_MS
        cfg.mocap_noise_m = noise_m
        world.add(cfg)
    world._allocate()
    world.warm_up()
    ids, vs = sc.ids, world.vehicles
    pilot = R.RatesPilot(sc, ids, PERIOD_S)
    if not height_integral:
        pilot.height_ki = 0.0
    for i in ids:
        pilot.maps[i] = m

    def steps(seconds: float) -> None:
        for _ in range(int(round(seconds / H.CHUNK_S))):
            world.step()

    steps(1.0)  # the supervisor's checks pass
    for v, sv in zip(vs, sc.vehicles):  # cflib's take-off: '<BBff?f' type 7, group 0
        v._command(H.PORT_HL, 0, struct.pack("<BBff?f", 7, 0, sv.initial[2], 0.0, True, 2.0))
    cmd = {i: [] for i in ids}
    for k in range(int(round(TAKEOFF_S / H.CHUNK_S))):
        world.step()
        if k % 5 == 0 and k * H.CHUNK_S > TAKEOFF_S - 0.6:
            for i, v in zip(ids, vs):
                cmd[i].append(world.logged(v)[7])
    for i in ids:
        pilot.set_hover(i, thrust_of_command(float(np.mean(cmd[i])), m))

    fol = [j for j, v in enumerate(sc.vehicles) if v.role == "follower"]
    mas = [j for j, v in enumerate(sc.vehicles) if v.role == "master"]
    nbrs = {j: [ids.index(n) for n in sc.neighbours(ids[j])] for j in fol}
    lo, hi = tuple(map(float, sc.region.lo)), tuple(map(float, sc.region.hi))
    yaw = np.array([v.yaw for v in sc.vehicles])
    sp = np.array([v.initial for v in sc.vehicles], dtype=float)
    vel: list = [None] * len(ids)
    prev: list = [None] * len(ids)
    hist, rec_t, rec_p = [], [], []
    for k in range(int(round(duration_s / PERIOD_S))):
        t_run = k * PERIOD_S
        logs = [world.logged(v) for v in vs]
        pos = np.array([lg[0:3] for lg in logs])
        if not np.all(np.isfinite(pos)) or np.max(np.abs(pos - world.x[:, 0:3])) > LOST_M \
                or np.min(world.x[:, 2]) < 0.05:
            return Flight(motor_lag_s, latency_s, math.nan, math.nan, math.nan, True)
        rpy = np.array([[math.radians(lg[3]), -math.radians(lg[4]), math.radians(lg[5])]
                        for lg in logs])
        for j in range(len(ids)):
            vel[j] = R.filtered_velocity(vel[j], prev[j], PERIOD_S, pos[j])
            prev[j] = pos[j]
        hist.append(pos.copy())
        for j in mas:
            v = sc.vehicles[j]
            sp[j] = trajectory_point_floats([tuple(map(float, w)) for w in v.trajectory], t_run,
                                            smooth=v.interp == "smooth")
        if k >= planner_delay_ticks:
            src = hist[-1 - planner_delay_ticks]
            for j in fol:
                sp[j] = ppgd_step_floats(tuple(src[j]), [tuple(src[n]) for n in nbrs[j]],
                                         mu=sc.planner.mu, nu=sc.planner.nu, lo=lo, hi=hi)
        v_now = np.array([np.zeros(3) if x is None else x for x in vel])
        thrust, rates = pilot.command(pos, v_now, rpy, sp, yaw, [lg[6] for lg in logs])
        for j, v in enumerate(vs):
            v._command(H.PORT_COMMANDER_GENERIC, 0,
                       R.manual_rate_setpoint(float(thrust[j]), rates[j], m))
        rec_t.append(t_run)
        rec_p.append(pos)
        steps(PERIOD_S)
    t, p = np.array(rec_t), np.array(rec_p)
    z = p[:, fol, 2]
    shape = np.array([1.0, -math.sqrt(2.0), 1.0]) / 2.0  # the -0.707 mode of the path
    q = z @ shape
    last = t >= t[-1] - window_s
    before = (t >= t[-1] - 2 * window_s) & ~last
    w = p[-1, mas]
    opt = np.stack([w[0] + (w[1] - w[0]) * s for s in (0.25, 0.5, 0.75)])
    return Flight(motor_lag_s, latency_s, float(np.ptp(q[last])), float(np.ptp(q[before])),
                  float(np.max(np.linalg.norm(p[-1, fol] - opt, axis=1))), False)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="formation")
    ap.add_argument("--lags", type=float, nargs="+", default=[20.0, 30.0, 50.0], metavar="MS")
    ap.add_argument("--latencies", type=float, nargs=3, default=[12.0, 40.0, 2.0],
                    metavar=("FROM", "TO", "STEP"), help="ms, whole 2 ms")
    ap.add_argument("--planner-delay", type=int, default=1, help="ticks")
    ap.add_argument("--velocity-tau-ms", type=float, default=BRIDGE_VELOCITY_TAU_S * 1e3)
    ap.add_argument("--no-height-integral", action="store_true")
    ap.add_argument("--noise-mm", type=float, default=0.0,
                    help="motion-capture noise per axis (the stand-in's default is 0.5)")
    ap.add_argument("--duration", type=float, default=20.0, help="s of flight in rates mode")
    ap.add_argument("--window", type=float, default=3.0, help="s at the end that are measured")
    ap.add_argument("--floor", type=float, default=3.0,
                    help="mm: a mode peak-to-peak under this is not called unstable")
    a = ap.parse_args(argv)
    sc = load_scenario(resolve_scenario(a.scenario))
    if sc.kind != "formation":
        print(f"bench_formation_latency: {a.scenario} is not a formation", file=sys.stderr)
        return 2
    tau = a.velocity_tau_ms * 1e-3
    R.VELOCITY_TAU_S = tau  # the bridge's filter in this process, and the prediction's
    lo, hi, step = a.latencies
    lats = [round(x, 6) for x in np.arange(lo, hi + 1e-9, step)]
    floor = a.floor * 1e-3
    table = {lag: [fly(sc, motor_lag_s=lag * 1e-3, latency_s=x * 1e-3,
                       planner_delay_ticks=a.planner_delay, duration_s=a.duration,
                       window_s=a.window, height_integral=not a.no_height_integral,
                       noise_m=a.noise_mm * 1e-3)
                   for x in lats] for lag in a.lags}
    print(f"# seed formation in rates mode on the firmware stand-in, {1 / PERIOD_S:g} Hz, "
          f"velocity filter {a.velocity_tau_ms:g} ms, planner delay {a.planner_delay} tick(s), "
          f"height integral {'off' if a.no_height_integral else 'on'}; {a.duration:g} s, "
          f"last {a.window:g} s: the -0.707 mode's peak-to-peak [mm] (its ratio to the "
          "window before; * unstable) / the followers' final error [mm]")
    print("latency [ms] | " + " | ".join(f"lag {lag:g} ms" for lag in table))
    print("---|" + "---|" * len(table))
    for k, x in enumerate(lats):
        cells = []
        for flights in table.values():
            f = flights[k]
            cells.append("lost" if f.lost else f"{f.mode_p2p_m * 1e3:.2f} "
                         f"(x{f.mode_p2p_m / max(f.mode_p2p_before_m, 1e-12):.2f})"
                         f"{'*' if f.unstable(floor) else ''} / {f.final_error_m * 1e3:.1f}")
        print(f"{x:g} | " + " | ".join(cells))
    print()
    print("motor lag [ms] | predicted formation margin [ms] | single-vehicle margin [ms] | "
          "flown onset [ms]")
    print("---|---|---|---")
    for lag, flights in table.items():
        pf = formation_delay_margin_s(sc, controller="lqr", motor_lag_s=lag * 1e-3,
                                      period_s=PERIOD_S, planner_delay_ticks=a.planner_delay,
                                      velocity_tau_s=tau)
        ps = delay_margin_s(sc, controller="lqr", motor_lag_s=lag * 1e-3, period_s=PERIOD_S,
                            velocity_tau_s=tau)
        first = next((k for k, f in enumerate(flights) if f.unstable(floor)), None)
        onset = ("> " + f"{lats[-1]:g}" if first is None else f"<= {lats[0]:g}" if first == 0
                 else f"{lats[first - 1]:g}-{lats[first]:g}")
        print(f"{lag:g} | {pf * 1e3:.1f} | {ps * 1e3:.1f} | {onset}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
