"""Benchmark: rates mode's error against the total pose-to-motor latency, for two or three
motor lags, beside the delay margin the certificate predicts (issue 23 item 2).

One vehicle is flown in process (no processes, no radio) by the bridge's rates-mode chain:
feswarm.bridge.rates.RatesPilot (the scenario's LQR or MPC, feswarm.control, with the
bridge's height integral and its thrust, rate and tilt limits, on the bridge's thrust map
for a Crazyflie 2.1 at 2026.08) at the pose rate, on the bridge's velocity estimate
(feswarm.bridge.rates.filtered_velocity), each command reaching the vehicle ``latency``
seconds after the pose it was computed from (exactly: each period is flown in two pieces,
the older command and then the newer one). The vehicle hovers at its setpoint, takes a 0.1
m step in x and a 0.05 m step in z at t = 1 s, and holds the new setpoint; the measure is
the position error over the last ``--window`` seconds: its mean norm ("final") and its
largest peak-to-peak per axis ("p2p"), or "div" when the vehicle left (error over 1 m or
tilt over 60 degrees).

The vehicle (``--backend``, ``BACKENDS``):

- ``firmware`` (default): the firmware stand-in of tests/firmware, stepped directly (its
  gyro filter, the PID's rate loop at 500 Hz, the mixer, the battery compensation and cap,
  the motors' own thrust curve behind a first-order lag, a sagging battery; 1 kHz), as
  ``FirmwareVehicle`` says;
- ``plant``: the project's nonlinear model (feswarm.plant.dynamics: the EoMs (2.1)-(2.2),
  the rate loop of bandwidth ``QuadParams.rate_loop_bandwidth_rps``, per-motor saturation)
  with the motor lag added on the rotors' wrench, RK4 at ``--physics-hz``: the loop the
  certificate models, flown nonlinearly, with limits.

    .venv/bin/python bench/bench_latency.py [--backend firmware] [--lags 20 30 50]
        [--latencies 0 80 5] [--controller lqr] [--figure docs/latency.png]

Prints the table (motor lag x latency) and, per lag, the certificate's predicted margin
(feswarm.control.delay_margin, with the bridge's velocity filter and without) beside the
flown one: the smallest latency at which the hold's oscillation stops decaying from one
window to the next (``Flight.stable``), found on the grid and narrowed by bisection in
flight to ``--resolution``.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from feswarm.bridge.platforms import CF21, Platform, thrust_map_for  # noqa: E402
from feswarm.bridge.rates import RatesPilot, filtered_velocity  # noqa: E402
from feswarm.plant.dynamics import hover_state, quadcopter_rhs, rate_loop_torque, saturate_wrench  # noqa: E402

from feswarm.control.delay_margin import BRIDGE_VELOCITY_TAU_S, delay_margin_s  # noqa: E402
from feswarm.control.params import CRAZYFLIE_2, QuadParams  # noqa: E402
from feswarm.kernel.scenario import Scenario, load_scenario, resolve_scenario  # noqa: E402

STEP_M = np.array([0.1, 0.0, 0.05])  # the setpoint step at STEP_AT_S [m]
STEP_AT_S = 1.0
HOVER_AT = np.array([0.0, 0.0, 1.0])
OSCILLATING_M = 0.005  # a hold whose peak-to-peak exceeds this is not settled
LOST_M = 1.0
LOST_TILT_RAD = math.radians(60.0)


class Vehicle(Protocol):
    """One simulated vehicle flown in rates mode."""

    def pose(self) -> tuple[NDArray, NDArray]:
        """(position (3,) [m], roll-pitch-yaw (3,) [rad]): what the bridge measures."""
        ...

    def step(self, thrust_n: float, rates: NDArray, dt: float) -> None:
        """Fly ``dt`` seconds with the motors commanded (collective thrust [N], body rates
        [rad/s]) by what reached them now."""
        ...


class PlantVehicle:
    """feswarm.plant.dynamics' vehicle, its rate loop, and a first-order motor lag on the
    wrench the rotors produce (saturated per motor before the lag)."""

    def __init__(self, p: QuadParams, motor_lag_s: float, pos: NDArray) -> None:
        self.p, self.lag = p, motor_lag_s
        self.x = hover_state(pos)[0]
        self.wrench = np.array([p.hover_thrust_n, 0.0, 0.0, 0.0])  # produced (f, tau)

    def pose(self) -> tuple[NDArray, NDArray]:
        return self.x[0:3].copy(), self.x[6:9].copy()

    def _rhs(self, s: NDArray, thrust_n: float, rates: NDArray) -> NDArray:
        x, w = s[None, :12], s[12:]
        f_cmd, tau_cmd = saturate_wrench(np.array([thrust_n]),
                                         rate_loop_torque(x, rates[None], self.p), self.p)
        cmd = np.concatenate([f_cmd, tau_cmd[0]])
        if self.lag <= 0.0:
            return np.concatenate([quadcopter_rhs(x, f_cmd, tau_cmd, self.p)[0], np.zeros(4)])
        dx = quadcopter_rhs(x, w[:1], w[None, 1:], self.p)[0]
        return np.concatenate([dx, (cmd - w) / self.lag])

    def step(self, thrust_n: float, rates: NDArray, dt: float) -> None:
        s = np.concatenate([self.x, self.wrench])
        k1 = self._rhs(s, thrust_n, rates)
        k2 = self._rhs(s + 0.5 * dt * k1, thrust_n, rates)
        k3 = self._rhs(s + 0.5 * dt * k2, thrust_n, rates)
        k4 = self._rhs(s + dt * k3, thrust_n, rates)
        s = s + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        self.x, self.wrench = s[:12], s[12:]


class FirmwareVehicle:
    """The firmware stand-in (tests/firmware: the 80 Hz gyro filter, the PID's rate loop at
    500 Hz with its gains and integrators, the legacy mixer, the battery compensation of the
    platform's thrust map and the cap, lagged motors of the platform's own thrust curve, a
    sagging battery; rigid body RK4 at 1 kHz), stepped directly, motors allowed (no
    supervisor: the bench flies, it does not take off). The rates arrive as the bridge sends
    them, the generic MANUAL setpoint with its rate flag: roll = deg(w_x), pitch = -deg(w_y),
    yaw rate = deg(w_z), the thrust the 16-bit command of the bridge's map. The firmware
    reads its setpoint on its own 1 ms steps: a command that arrives within one acts from
    the next."""

    def __init__(self, p: QuadParams, motor_lag_s: float, pos: NDArray, *,
                 platform: str = "cf21", release: str = "2026.08") -> None:
        from tests.firmware import body
        from tests.firmware.constants import MELLINGER_GAINS, firmware
        from tests.firmware.pid import (
            MODE_VELOCITY,
            SP_MODE_PITCH,
            SP_MODE_ROLL,
            SP_MODE_YAW,
            SP_SIZE,
        )

        self.body = body
        fw = firmware(platform, release)
        self.map = _bridge_map(release)
        n = 1
        z = lambda *shape: np.zeros(shape)  # noqa: E731
        self.x = z(n, body.NX)
        self.x[0, 0:3], self.x[0, 6] = pos, 1.0
        self.f = np.full((n, 4), p.hover_thrust_n / 4)
        par = self.par = z(n, body.P_SIZE)
        par[0, body.P_MASS] = p.mass_kg
        par[0, body.P_JX:body.P_JZ + 1] = p.inertia_kgm2
        par[0, body.P_ARM], par[0, body.P_KAPPA] = fw.arm_m, fw.thrust_to_torque_m
        par[0, body.P_TAU] = motor_lag_s
        par[0, body.P_VOPEN], par[0, body.P_ROHM] = 4.1, 0.1
        par[0, body.P_IDLE] = fw.idle_thrust
        par[0, body.P_CONTROLLER] = 1.0  # the PID: what the bridge sets in rates mode
        par[0, body.P_REINIT] = float(fw.reinit_on_mode_change)
        par[0, body.P_BATLPF] = float(fw.battery_lpf)
        par[0, body.P_TMAP:body.P_TMAP + 7] = fw.thrust_map.as_array()
        par[0, body.P_PHYS:body.P_PHYS + 4] = fw.motor_cubic
        self.gains = fw.gains_array()[None]
        self.mel_gains = np.array(MELLINGER_GAINS)
        self.sp = z(n, SP_SIZE)
        self.sp[0, SP_MODE_ROLL] = self.sp[0, SP_MODE_PITCH] = MODE_VELOCITY
        self.sp[0, SP_MODE_YAW] = MODE_VELOCITY
        self.arrays = (self.x, self.f, self.par, self.gains, self.mel_gains, self.sp, z(n, 4),
                       np.ones(n), z(n, 6, 2), z(n, 3), z(n, 5), z(n, 8), z(n, 4),
                       z(n, 3, 2), z(n, 3), np.full(n, 4.1), np.full(n, 4.1), z(n, 4),
                       z(n, 6), z(n), z(n), body.GYRO_COEF)
        self.k, self.t, self.t_flown = 0, 0.0, 0.0

    def pose(self) -> tuple[NDArray, NDArray]:
        return self.x[0, 0:3].copy(), np.array(self.body.euler(self.x[0, 6:10]))

    def step(self, thrust_n: float, rates: NDArray, dt: float) -> None:
        from feswarm.bridge.thrust import thrust_command

        from tests.firmware.pid import SP_RATE_PITCH, SP_RATE_ROLL, SP_RATE_YAW, SP_THRUST

        sp = self.sp[0]
        sp[SP_RATE_ROLL], sp[SP_RATE_PITCH] = math.degrees(rates[0]), -math.degrees(rates[1])
        sp[SP_RATE_YAW] = math.degrees(rates[2])
        sp[SP_THRUST] = thrust_command(thrust_n, self.map)
        self.t += dt
        due = int(math.floor((self.t - self.t_flown) / self.body.DT_S + 1e-9))
        if due > 0:
            self.body.advance(due, self.k, *self.arrays)
            self.k += due
            self.t_flown += due * self.body.DT_S


def _bridge_map(release: str):
    """The bridge's thrust map for a Crazyflie 2.1 with 2.1+ propellers at ``release``."""
    m = thrust_map_for(Platform(CF21, release, 12), "2.1+")
    if isinstance(m, str):
        raise ValueError(m)
    return m


BACKENDS = {"plant": PlantVehicle, "firmware": FirmwareVehicle}


@dataclass(frozen=True)
class Flight:
    motor_lag_s: float
    latency_s: float
    final_m: float  # mean error norm over the last window (nan: diverged)
    p2p_m: float  # largest peak-to-peak of one axis' error over the last window
    p2p_before_m: float  # the same over the window before it
    diverged: bool

    @property
    def stable(self) -> bool:
        """The oscillation decays: its peak-to-peak shrank by a tenth from one window to the
        next (at the margin it holds or grows), or it is below a micrometre."""
        return not self.diverged and (self.p2p_m < 1e-6 or self.p2p_m < 0.9 * self.p2p_before_m)

    @property
    def settled(self) -> bool:
        return self.stable and self.p2p_m <= OSCILLATING_M


def fly(sc: Scenario, *, backend: str, controller: str, motor_lag_s: float, latency_s: float,
        period_s: float, physics_hz: float, t_end_s: float, window_s: float,
        p: QuadParams = CRAZYFLIE_2) -> Flight:
    """One vehicle through the step and the hold (module docstring). The command computed
    from the pose at kT reaches the motors at kT + latency exactly: each period is flown in
    two pieces, the older command until kT + (latency mod T) and the newer one after, each
    in RK4 steps of at most 1 / ``physics_hz``."""
    sc = _with_controller(sc, controller)
    uid = sc.vehicles[0].id  # the flown vehicle takes the scenario's first vehicle's row
    pilot = RatesPilot(sc, [uid], period_s, p)
    pilot.maps[uid] = _bridge_map("2026.08")
    d = int(math.floor(latency_s / period_s + 1e-9))
    delta = max(0.0, latency_s - d * period_s)
    vehicle: Vehicle = BACKENDS[backend](p, motor_lag_s, HOVER_AT)
    hover = np.array([p.hover_thrust_n, 0.0, 0.0, 0.0])
    sent = [hover] * (d + 1)  # u_{k-d-1} .. u_{k-1}: the commands still on their way
    v_est, p_prev = None, None
    errors = []
    for k in range(round(t_end_s / period_s)):
        t = k * period_s
        pos, rpy = vehicle.pose()
        sp = HOVER_AT + (STEP_M if t >= STEP_AT_S else 0.0)
        err = pos - sp
        if (not np.all(np.isfinite(err)) or np.linalg.norm(err) > LOST_M
                or np.max(np.abs(rpy[:2])) > LOST_TILT_RAD):
            return Flight(motor_lag_s, latency_s, math.nan, math.nan, math.nan, True)
        errors.append((t, err))
        v_est = filtered_velocity(v_est, p_prev, period_s, pos)
        p_prev = pos
        vel = np.zeros(3) if v_est is None else v_est
        thrust, rates = pilot.command(pos[None], vel[None], rpy[None], sp[None],
                                      np.zeros(1), [None])
        sent.append(np.concatenate([thrust, rates[0]]))  # u_k
        older, newer = sent[0], sent[1]  # u_{k-d-1}, u_{k-d}
        for u, length in ((older, delta), (newer, period_s - delta)):
            pieces = math.ceil(length * physics_hz - 1e-9)
            for _ in range(pieces):
                vehicle.step(float(u[0]), u[1:], length / pieces)
        sent.pop(0)
    late = np.array([e for t, e in errors if t >= t_end_s - window_s])
    before = np.array([e for t, e in errors if t_end_s - 2 * window_s <= t < t_end_s - window_s])
    return Flight(motor_lag_s, latency_s, float(np.mean(np.linalg.norm(late, axis=1))),
                  float(np.max(np.ptp(late, axis=0))), float(np.max(np.ptp(before, axis=0))),
                  False)


def _with_controller(sc: Scenario, controller: str) -> Scenario:
    import msgspec

    plant = msgspec.structs.replace(sc.plant, controller=controller)
    vehicles = [msgspec.structs.replace(v, controller=None) for v in sc.vehicles]
    return msgspec.structs.replace(sc, plant=plant, vehicles=vehicles)


def flown_margin(sc: Scenario, flights: list[Flight], resolution_s: float, **fly_kw) -> float:
    """The smallest latency at which the flown hold stops decaying (``Flight.stable``): the
    grid's first such latency, narrowed by bisection in flight between it and the grid's
    latency before it to ``resolution_s``; inf if every latency of the grid is stable.
    (Further out, a large limit cycle can shrink from one window to the next: only the
    first crossing counts.)"""
    by = sorted(flights, key=lambda f: f.latency_s)
    first = next((k for k, f in enumerate(by) if not f.stable), None)
    if first is None:
        return math.inf
    if first == 0:
        return by[0].latency_s
    lo, hi = by[first - 1].latency_s, by[first].latency_s
    while hi - lo > resolution_s:
        mid = 0.5 * (lo + hi)
        if fly(sc, latency_s=mid, motor_lag_s=by[0].motor_lag_s, **fly_kw).stable:
            lo = mid
        else:
            hi = mid
    return hi


def figure(path: Path, table: dict[float, list[Flight]], predicted: dict[float, float],
           predicted_v: dict[float, float], flown: dict[float, float], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for c, (lag, flights) in zip(colours, table.items()):
        lat = np.array([f.latency_s for f in flights]) * 1e3
        err = np.array([np.nan if f.diverged else max(f.final_m, 1e-6) for f in flights])
        ax.semilogy(lat, err * 1e3, "o-", color=c, label=f"motor lag {lag * 1e3:.0f} ms")
        div = [f.latency_s * 1e3 for f in flights if f.diverged]
        if div:
            ax.plot(div, [LOST_M * 1e3] * len(div), "x", color=c)
        ax.axvline(predicted_v[lag] * 1e3, color=c, ls="--", lw=1)
        ax.axvline(predicted[lag] * 1e3, color=c, ls=":", lw=1)
        if math.isfinite(flown[lag]):
            ax.plot([flown[lag] * 1e3], [1.0], "v", color=c, ms=8,
                    transform=ax.get_xaxis_transform(), clip_on=False)
    ax.set_xlabel("total pose-to-motor latency [ms]")
    ax.set_ylabel("final position error [mm] (floor 1 um; x: diverged)")
    ax.set_title(title, fontsize=9)
    ax.plot([], [], "k--", lw=1, label="predicted margin (bridge's velocity filter)")
    ax.plot([], [], "k:", lw=1, label="predicted margin (velocity measured)")
    ax.plot([], [], "kv", ms=6, label="flown margin (the hold stops decaying)")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="formation")
    ap.add_argument("--backend", choices=sorted(BACKENDS), default="firmware")
    ap.add_argument("--controller", choices=["lqr", "mpc"], default="lqr")
    ap.add_argument("--lags", type=float, nargs="+", default=[20.0, 30.0, 50.0],
                    metavar="MS")
    ap.add_argument("--latencies", type=float, nargs=3, default=[0.0, 80.0, 5.0],
                    metavar=("FROM", "TO", "STEP"), help="ms")
    ap.add_argument("--pose-hz", type=float, default=100.0)
    ap.add_argument("--physics-hz", type=float, default=1000.0)
    ap.add_argument("--duration", type=float, default=9.0, help="s of flight")
    ap.add_argument("--window", type=float, default=2.0, help="s at the end that are measured")
    ap.add_argument("--resolution", type=float, default=0.5,
                    help="ms: the flown margin's bisection stops here")
    ap.add_argument("--figure", type=Path, default=ROOT / "docs" / "latency.png")
    args = ap.parse_args(argv)
    sc = load_scenario(resolve_scenario(args.scenario))
    period = 1.0 / args.pose_hz
    lo, hi, step = args.latencies
    latencies = np.arange(lo, hi + 1e-9, step) / 1e3
    table: dict[float, list[Flight]] = {}
    fly_kw = dict(backend=args.backend, controller=args.controller, period_s=period,
                  physics_hz=args.physics_hz, t_end_s=args.duration, window_s=args.window)
    predicted, predicted_v = {}, {}
    for lag_ms in args.lags:
        lag = lag_ms / 1e3
        predicted[lag] = delay_margin_s(sc, controller=args.controller, motor_lag_s=lag,
                                        period_s=period)
        predicted_v[lag] = delay_margin_s(sc, controller=args.controller, motor_lag_s=lag,
                                          period_s=period, velocity_tau_s=BRIDGE_VELOCITY_TAU_S)
        table[lag] = [fly(sc, motor_lag_s=lag, latency_s=float(lat), **fly_kw)
                      for lat in latencies]
    print(f"# {args.backend} backend, {args.controller.upper()}, {args.pose_hz:g} Hz, "
          f"step {STEP_M.tolist()} m at {STEP_AT_S} s, last {args.window} s of "
          f"{args.duration} s: final mean error / peak-to-peak [mm]")
    print("latency [ms] | " + " | ".join(f"lag {lag * 1e3:.0f} ms" for lag in table))
    print("---|" + "---|" * len(table))
    for k, lat in enumerate(latencies):
        cells = []
        for flights in table.values():
            f = flights[k]
            cells.append("div" if f.diverged else f"{f.final_m * 1e3:.2f} / {f.p2p_m * 1e3:.2f}")
        print(f"{lat * 1e3:.0f} | " + " | ".join(cells))
    print()
    print("motor lag [ms] | predicted margin, velocity filtered [ms] | predicted, velocity "
          "measured [ms] | flown: the hold stops decaying [ms]")
    print("---|---|---|---")
    flown = {lag: flown_margin(sc, flights, args.resolution / 1e3, **fly_kw)
             for lag, flights in table.items()}
    for lag in table:
        print(f"{lag * 1e3:.0f} | {predicted_v[lag] * 1e3:.1f} | {predicted[lag] * 1e3:.1f} | "
              f"{flown[lag] * 1e3:.1f}")
    figure(args.figure, table, predicted, predicted_v, flown,
           f"{args.backend} backend, {args.controller.upper()} at {args.pose_hz:g} Hz: error "
           f"after a step, against latency")
    print(f"\nfigure: {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
