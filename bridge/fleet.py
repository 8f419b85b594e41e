"""Real Crazyflies behind the bridge's vehicle host (feswarm.host.backend.Fleet).

Two modes. **Position** (the default): each Crazyflie flies its position setpoints with its
firmware's own cascaded PID position controller (the commander's ``send_position_setpoint``).
**Rates**: the thesis' chain (Sec. 2.2, 5.1): the bridge runs the scenario's LQR or MPC per
vehicle off-board (feswarm.bridge.rates, the same feswarm.control as the plant's) from the
measured pose at every pose tick, and sends collective thrust and body rates to the
firmware's rate loop as MANUAL setpoints with the rate flag. Before take-off each vehicle's
platform and firmware release are read and its thrust map chosen (feswarm.bridge.platforms:
an unknown combination is refused, named), and its controller set to the PID and confirmed
(the only one that flies rate setpoints as rates; a robot whose crazyflies.yaml insists on
another is refused, naming the field), put back at close. After the take-off the firmware's
PID hovers for HOVER_SETTLE_S and its thrust command gives the vehicle's hover thrust, which
the off-board controller then flies with. A pose older than the latency limit (half the
certified delay margin, or ``POSE_LATE_PERIODS`` ticks), a command latency whose recent
median passes it, a lost link or a planner setpoint the safety layer holds hands the vehicle
back to the firmware's position hold (a position setpoint: the last pose, or the held point)
until all are fine again; the safety layer's leases then land it as in position mode.

Both modes arm the vehicles that need it (a 2.1 Brushless, a Bolt) just before take-off (one
that does not arm stays on the ground, reported, the others fly) and disarm them at close,
and take off and land with the firmware's high-level commander. Streamed commands go out on
each dongle's sender (feswarm.bridge.senders), so that a congested radio never stalls the
tick or the motion-capture forwarding.

Connects to every robot in parallel (an unreachable one is reported and left out), checks
each before take-off (pose updating, battery), and measures each by cflib's logging of the
on-board estimate or by a motion-capture system (whose poses then also go to the vehicles as
external pose).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from feswarm.bridge.crazyflies import CONTROLLERS, Robot
from feswarm.bridge.link import VBAT_LOG_MS
from feswarm.bridge.mocap import MocapSource
from feswarm.bridge.platforms import DEFAULT_PROPELLERS, Platform, thrust_map_for
from feswarm.bridge.radio import FlightLog, LatencyLog
from feswarm.bridge.rates import PID_CONTROLLER, RatesPilot, filtered_velocity, manual_rate_setpoint
from feswarm.bridge.senders import DongleSenders
from feswarm.bridge.thrust import thrust_of_command
from numpy.typing import NDArray

from feswarm.host.backend import Measurement
from feswarm.kernel.clock import FrameTicker, WallTicker
from feswarm.kernel.results import vehicle_key
from feswarm.kernel.scenario import Scenario

log = logging.getLogger("bridge")

PREFLIGHT_S = 2.0  # to see the pose updating and read the battery
POSE_STALE_S = 0.5  # a vehicle whose pose is older is lost: it lands
POSE_SAMPLES_NEEDED = 5
LANDED_Z_M = 0.1  # a landing vehicle this close to the floor is down
LOCAL_CONTROLLER = "crazyflie-firmware-pid"
RATES_CONTROLLER = "{}+crazyflie-rate-loop"  # the off-board LQR or MPC, the firmware's rate loop
POSE_LATE_PERIODS = 5  # rates mode: a pose this many ticks old hands back to position hold
TIMESTAMP_WRAP = 1 << 24  # cflib's log timestamps: 24-bit milliseconds
#: Rates mode: after the take-off the firmware's PID hovers this long, and the hover command
#: is the mean of its ``controller.cmd_thrust`` over the last HOVER_WINDOW_S of it.
HOVER_SETTLE_S, HOVER_WINDOW_S = 1.5, 0.6
LATENCY_WINDOW = 20  # sends: the command latency's median over these is held to the limit
PLATFORM_POSITION_S = 0.5  # position mode: how long the platform service is waited for
TAKEOFF_TOLERANCE_M = 0.15  # after the take-off, this far from its height: not up


@dataclass
class Measured:
    """The newest pose of each robot, written by cflib's (or the mocap's) thread."""

    pos: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    yaw: dict[str, float] = field(default_factory=dict)
    vbat: dict[str, float] = field(default_factory=dict)
    samples: dict[str, int] = field(default_factory=dict)
    updated: dict[str, float] = field(default_factory=dict)  # monotonic time of the last
    #: Rates mode: the attitude and the velocity estimate (feswarm.bridge.rates).
    roll_pitch: dict[str, tuple[float, float]] = field(default_factory=dict)
    vel: dict[str, NDArray] = field(default_factory=dict)
    stamp_ms: dict[str, float] = field(default_factory=dict)
    attitude_at: dict[str, float] = field(default_factory=dict)  # monotonic, its arrival
    #: Rates mode: the firmware controller's thrust command, (monotonic time, value).
    cmd_thrust: dict[str, list[tuple[float, float]]] = field(default_factory=dict)

    def on_cmd_thrust(self, ident: str, value: float) -> None:
        if math.isfinite(value):
            self.cmd_thrust.setdefault(ident, []).append((time.monotonic(), value))
            del self.cmd_thrust[ident][:-200]

    def on_pose(self, ident: str, t_ms: float, pos, yaw_rad: float, vbat: float | None) -> None:
        pos = tuple(float(c) for c in pos)
        if not all(math.isfinite(c) for c in (*pos, yaw_rad)):
            return  # not a measurement
        if ident in self.pos:
            dt = ((t_ms - self.stamp_ms[ident]) % TIMESTAMP_WRAP) / 1e3
            v = filtered_velocity(self.vel.get(ident), np.array(self.pos[ident]), dt,
                                  np.array(pos))
            if v is not None:
                self.vel[ident] = v
        self.stamp_ms[ident] = t_ms
        self.pos[ident] = pos
        self.yaw[ident] = yaw_rad
        self.updated[ident] = time.monotonic()
        if vbat is not None:
            self.vbat[ident] = vbat
        self.samples[ident] = self.samples.get(ident, 0) + 1

    def on_vbat(self, ident: str, t_ms: float, pos, yaw_rad: float, vbat: float | None) -> None:
        if vbat is not None:
            self.vbat[ident] = vbat

    def on_attitude(self, ident: str, roll_rad: float, pitch_rad: float) -> None:
        if math.isfinite(roll_rad) and math.isfinite(pitch_rad):
            self.roll_pitch[ident] = (roll_rad, pitch_rad)
            self.attitude_at[ident] = time.monotonic()


@dataclass(frozen=True)
class LinkOptions:
    """How the bridge reaches and flies its robots (its command line)."""

    dry_run: bool = False
    connect_timeout_s: float = 10.0
    pose_hz: float = 100.0
    takeoff_s: float = 2.0
    min_vbat: float = 3.6
    mocap: str | None = None
    mocap_host: str | None = None
    mode: str = "position"  # or "rates"
    cache_dir: str = ""  # cflib's TOC cache (feswarm.bridge.connect); "" for its default
    answer_timeout_s: float = 1.0  # the start waits no longer for a robot that never answered
    #: Rates mode: fly a firmware whose version is no release tag as this release
    #: (feswarm.bridge.platforms.release_of).
    assume_firmware: str | None = None
    #: Rates mode: the most command latency a vehicle may fly with (None: POSE_LATE_PERIODS
    #: ticks); the bridge sets half the certified delay margin.
    latency_limit_s: float | None = None


def each_in_parallel(fn, items: list[tuple], name: str) -> None:
    """``fn(*item)`` for every item, each on a thread of its own (named ``name-<first>``),
    all done on return: each vehicle waits on its own radio, not on the others'."""
    threads = [threading.Thread(target=fn, args=item, name=f"{name}-{item[0]}")
               for item in items]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def preflight_failure(samples: int, vbat: float | None, min_vbat: float) -> str | None:
    """Why a vehicle may not take off, or None."""
    if samples < POSE_SAMPLES_NEEDED:
        return f"pose not updating ({samples} samples in {PREFLIGHT_S:.0f} s)"
    if vbat is None:
        return "no battery reading"
    if vbat < min_vbat:
        return f"battery low: {vbat:.2f} V < {min_vbat:.2f} V"
    return None


class CrazyflieFleet:
    """The connected Crazyflies that passed their pre-flight check."""

    lands_at_end = True

    def __init__(self, sc: Scenario, links: dict, opts: LinkOptions,
                 robots: list[Robot] | None = None) -> None:
        self.sc, self.links, self.opts = sc, dict(links), opts
        # crazyflies.yaml's per-robot settings: name, firmware parameters, battery bounds.
        self.robots = {r.id: r for r in robots or []}
        self.measured = Measured()
        self.mocap: MocapSource | None = None
        self.land_deadline: dict[str, float] = {}  # monotonic time each landing is done by
        self.killed = False
        self.ids: list[str] = list(self.links)
        self.rates = opts.mode == "rates"
        # Built before any vehicle flies: a scenario whose controllers cannot be built is a
        # ScenarioError naming the field, not a failure in the air.
        self.pilot = (RatesPilot(sc, self.ids, 1.0 / opts.pose_hz) if self.rates else None)
        self.pose_stale_s = POSE_LATE_PERIODS / opts.pose_hz
        self.latency_limit_s = (opts.latency_limit_s if opts.latency_limit_s is not None
                                else self.pose_stale_s)
        self.sent = self.handbacks = self.latency_handbacks = 0
        self.handed_back: set[str] = set()  # rates mode: in the firmware's position hold now
        #: Rates mode: the controller value each vehicle had at connect, put back at close.
        self.controller_before: dict[str, str] = {}
        self.platforms: dict[str, Platform] = {}  # what each vehicle said it is
        self.armed: set[str] = set()  # armed by the bridge: disarmed at close
        self.arming_failed = 0
        #: Vehicles left on the ground at take-off, and why (the bridge reports them).
        self.grounded: dict[str, str] = {}
        self.latency = LatencyLog()
        self.senders = DongleSenders()
        #: The run's ticker when a motion-capture system gives the poses (``ticker``).
        self.frame_ticker: FrameTicker | None = None
        self.mocap_connect = None  # tests: a stand-in for motioncapture.connect
        self.flight = FlightLog()  # each vehicle's achieved rates (feswarm.bridge.radio)
        #: Called on every setpoint tick (the run's thread): the bridge reports stragglers.
        self.on_tick = None
        # Spares (``--spare``, by their spare id): on the ground until ``bring_in``; then a
        # slot's former vehicle, landing or down, is retired (closed at the end).
        self.spare_links: dict[str, object] = {}
        self.retired: list[tuple[str, object]] = []
        self.arriving: set[str] = set()  # a spare taking off into this slot
        self.killed_rows: set[str] = set()  # motors cut by a one-vehicle command
        self.retired_deadline: dict[str, float] = {}  # a retired vehicle's landing, done by
        self.swaps = self.spares_refused = 0
        self._ident_of: dict[str, str] = {}  # mocap: rigid body -> the id its poses go to

    def add_links(self, links: dict) -> None:
        for i, link in links.items():
            r = self.robots.get(i)
            (self.spare_links if r is not None and r.spare else self.links)[i] = link
        self.ids = list(self.links)
        if self.pilot is not None:
            self.pilot.fly_only(self.ids)

    def set_mode(self) -> dict[str, str]:
        """crazyflies.yaml's firmware parameters on every vehicle, confirmed; then in rates
        mode the firmware's rate-mode parameters, confirmed, and its thrust unlocked, on the
        ground; the refused ones (left out, links closed) and why. The spares alike: a spare
        refused is said in the log and is no spare."""
        refused = self._prepare(self.links)
        for i, why in self._prepare(self.spare_links).items():
            log.warning("%s: not a spare: %s", self.robots[i].label, why)
            self.spares_refused += 1
        self.ids = list(self.links)
        return refused

    def _prepare(self, links: dict) -> dict[str, str]:
        """Each vehicle's platform read; then crazyflies.yaml's firmware parameters; in rates
        mode its thrust map chosen and the PID controller set (feswarm.bridge.platforms,
        .rates). In parallel: each waits on its own vehicle's answers."""
        refused: dict[str, str] = {}

        def prepare_one(i: str, link) -> None:
            try:
                why = self._prepare_one(i, link)
            except Exception as e:  # noqa: BLE001 - one vehicle's failure spares the others
                why = f"preparing it failed: {type(e).__name__}: {e}"
            if why is not None:
                refused[i] = why

        each_in_parallel(prepare_one, list(links.items()), "prepare")
        for i in refused:
            links.pop(i).close()
        return refused

    def _prepare_one(self, i: str, link) -> str | None:
        """Why vehicle ``i`` may not fly in this mode, or None (it is prepared)."""
        robot = self.robots.get(i)
        label = robot.label if robot is not None else i
        platform = link.read_platform() if self.rates else link.read_platform(
            PLATFORM_POSITION_S)
        if isinstance(platform, str):
            if self.rates:
                return f"platform unknown: {platform}"
            log.warning("%s: %s; taken as a vehicle that needs no arming", label, platform)
        else:
            self.platforms[i] = platform
            log.info("%s: %s, firmware %s, CRTP protocol %d", label, platform.device_type,
                     platform.firmware, platform.protocol)
        if self.rates:
            props = robot.propellers if robot is not None else DEFAULT_PROPELLERS
            m = thrust_map_for(platform, props, self.opts.assume_firmware)
            if isinstance(m, str):
                return m
            self.pilot.maps[i] = m
            ctl = robot.firmware_params.get("stabilizer.controller") if robot else None
            if ctl is not None and int(ctl.value) != 1 and not ctl.source.startswith("all."):
                return (f"{ctl.source}: stabilizer.controller = {ctl.value:g} "
                        f"({CONTROLLERS.get(int(ctl.value), 'unknown')}): rates mode flies "
                        "only under the PID (1), whose rate loop flies rate setpoints as "
                        "rates; drop the key for this robot or fly position mode")
            if ctl is not None and int(ctl.value) != 1:
                log.warning("%s: rates mode sets stabilizer.controller = 1 (PID) over %s's "
                            "%g (%s)", label, ctl.source, ctl.value,
                            CONTROLLERS.get(int(ctl.value), "unknown"))
        why = self._set_firmware_params(i, link)
        if why is not None or not self.rates:
            return why
        problems = link.param_problems(PID_CONTROLLER)
        if problems:
            return "; ".join(f"parameter `{name}`: {why}" for name, why in problems)
        before = link.param_value("stabilizer.controller")
        if not link.set_params(PID_CONTROLLER):
            return "stabilizer.controller = 1 (PID) not confirmed"
        if before is not None:
            self.controller_before[i] = before
        log.info("%s: rates mode: thrust map %s (%.4f N per motor at full scale, floor "
                 "%.4f N); stabilizer.controller = 1 (PID) confirmed (was %s)", label,
                 self.pilot.maps[i].label, self.pilot.maps[i].thrust_max_n,
                 self.pilot.maps[i].thrust_min_n, before)
        return None

    def _set_firmware_params(self, i: str, link) -> str | None:
        """The robot's ``firmware_params`` (crazyflies.yaml), each value logged once the
        vehicle confirmed it; a name its TOC lacks, or no confirmation, refuses it. In rates
        mode ``stabilizer.controller`` is the rates mode's to set (``_prepare_one``)."""
        params = dict(self.robots[i].firmware_params) if i in self.robots else {}
        if self.rates:
            params.pop("stabilizer.controller", None)
        if not params:
            return None
        values = {k: p.value for k, p in params.items()}
        problems = link.param_problems(values)
        if problems:
            return "; ".join(f"firmware parameter `{name}` ({params[name].source}): {why}"
                             for name, why in problems)
        if not link.set_params(values):
            return "firmware parameters not confirmed"
        for k, p in params.items():
            log.info("%s: firmware parameter %s = %s set (%s), confirmed",
                     self.robots[i].label, k, f"{p.value:g}", p.source)
        return None

    def start_measuring(self) -> None:
        """Pose source: the on-board estimate by cflib logging, or the motion-capture
        system (whose poses also go to the vehicles as external position). Rates mode logs
        the on-board attitude as well, whatever gives the position."""
        m = self.measured
        period_ms = max(10, int(round(1000 / self.opts.pose_hz)))
        every = {**self.links, **self.spare_links}
        for i, link in every.items():
            self._add_sender(i, link)
        if self.opts.mocap:
            # Rigid bodies are named as the robots in crazyflies.yaml, not the scenario ids;
            # a swap changes which id a body's poses go to (bring_in).
            ident_of = self._ident_of
            ident_of.update({self.body(i): i for i in every})

            def on_frame(body, frame, pos, yaw, vbat):  # frames: stamped at arrival
                m.on_pose(ident_of[body], time.monotonic() * 1e3, pos, yaw, vbat)

            self.mocap = MocapSource(self.opts.mocap, self.opts.mocap_host, list(ident_of),
                                     on_frame, forward={self.body(i): self._forwarder(i, link)
                                                        for i, link in every.items()},
                                     connect=self.mocap_connect, on_frame=self._frame)
            self.mocap.start()
        for link in every.values():
            if self.rates:
                link.start_state_log(period_ms, None if self.mocap else m.on_pose,
                                     m.on_attitude, m.on_vbat, m.on_cmd_thrust)
            elif self.mocap is None:
                link.start_pose_log(period_ms, m.on_pose)
            else:  # the battery only: the radio's downlink is not spent on a pose unused
                link.start_pose_log(VBAT_LOG_MS, m.on_vbat)

    def ticker(self, period: float):
        """The run's ticker (feswarm.host.realtime): with motion capture a tick starts on a
        frame's arrival (feswarm.kernel.clock.FrameTicker), so no command waits for the next
        tick of a free-running clock with its pose in hand; else the wall clock's."""
        if self.mocap is None:
            return WallTicker(period)
        self.frame_ticker = FrameTicker(period)
        return self.frame_ticker

    def _frame(self) -> None:
        t = self.frame_ticker
        if t is not None:
            t.frame()

    def _forwarder(self, uav: str, link):
        """A motion-capture frame to the vehicle as external pose, sent by its dongle's
        sender: the camera thread never waits on a radio."""
        def forward(pos, quat) -> None:
            self._submit(uav, "extpos", lambda: link.send_extpos(pos, quat))
        return forward

    def _submit(self, uav: str, kind: str, send) -> None:
        """``send`` on ``uav``'s dongle's sender (latest wins per kind), which is added on
        first use."""
        if not self.senders.submit(uav, kind, send):
            self._add_sender(uav, self.links.get(uav) or self.spare_links.get(uav))
            self.senders.submit(uav, kind, send)

    def _add_sender(self, uav: str, link) -> None:
        try:
            self.senders.add(uav, getattr(link, "uri", f"dry://{uav}"))
        except ValueError:  # added already (by another thread, first)
            pass

    def body(self, uav: str) -> str:
        """The motion-capture rigid body of a vehicle: its robot's name."""
        r = self.robots.get(uav)
        return r.name if r is not None and r.name else uav

    def min_vbat(self, uav: str) -> float:
        """The pre-flight battery bound: ``--min-vbat``, raised to the robot type's
        ``battery.voltage_critical``."""
        r = self.robots.get(uav)
        return max(self.opts.min_vbat, (r.vbat_critical if r is not None else None) or 0.0)

    def preflight(self) -> dict[str, str]:
        """Every vehicle's pose must be updating and its battery charged: the refused ones
        and why; they are left out of the fleet and their links closed."""
        m = self.measured
        deadline = time.monotonic() + PREFLIGHT_S
        while time.monotonic() < deadline and any(
                m.samples.get(i, 0) < POSE_SAMPLES_NEEDED
                for i in (*self.links, *self.spare_links)):
            time.sleep(0.05)  # polling cflib's log callbacks, bounded by the deadline
        for i in list(self.spare_links):
            why = preflight_failure(m.samples.get(i, 0), m.vbat.get(i), self.min_vbat(i))
            if why:
                log.warning("%s: not a spare: %s", self.robots[i].label, why)
                self.spares_refused += 1
                if self.mocap is not None:
                    self.mocap.drop(self.body(i))
                self.spare_links.pop(i).close()
            else:
                log.info("%s: ready on the ground (battery %.2f V)", self.robots[i].label,
                         m.vbat[i])
        refused = {}
        for i in list(self.links):
            why = preflight_failure(m.samples.get(i, 0), m.vbat.get(i), self.min_vbat(i))
            if why:
                refused[i] = why
                if self.mocap is not None:
                    self.mocap.drop(self.body(i))
                self.links.pop(i).close()
                continue
            warn = self.robots[i].vbat_warning if i in self.robots else None
            if warn is not None and m.vbat[i] < warn:
                log.warning("%s: battery %.2f V below its type's voltage_warning %.2f V",
                            self.robots[i].label, m.vbat[i], warn)
        self.ids = list(self.links)
        self.start = np.array([self.sc.vehicle(i).initial for i in self.ids]).reshape(-1, 3)
        if self.pilot is not None:
            self.pilot.fly_only(self.ids)
        return refused

    def local_controller(self, uav: str) -> str:
        """Rates mode: the off-board LQR or MPC; position mode: the firmware's controller,
        the PID unless crazyflies.yaml's ``stabilizer.controller`` chose another."""
        if self.pilot is not None:
            return RATES_CONTROLLER.format(self.pilot.kind(uav))
        r = self.robots.get(uav)
        ctl = r.firmware_params.get("stabilizer.controller") if r is not None else None
        if ctl is not None and int(ctl.value) not in (0, 1):
            name = CONTROLLERS.get(int(ctl.value), f"controller-{int(ctl.value)}")
            return f"crazyflie-firmware-{name.lower()}"
        return LOCAL_CONTROLLER

    def measure(self) -> Measurement:
        m, now = self.measured, time.monotonic()
        pos = np.array([m.pos.get(i, tuple(self.start[j])) for j, i in enumerate(self.ids)],
                       dtype=float).reshape(-1, 3)
        rpy = np.zeros_like(pos)
        rpy[:, 2] = [m.yaw.get(i, 0.0) for i in self.ids]
        vel = np.zeros_like(pos)
        if self.rates:
            rpy[:, 0:2] = [m.roll_pitch.get(i, (0.0, 0.0)) for i in self.ids]
            vel[:] = [m.vel.get(i, (0.0, 0.0, 0.0)) for i in self.ids]
        age = np.array([now - m.updated.get(i, -np.inf) for i in self.ids])
        fresh = (age <= POSE_STALE_S) & np.array([not self.links[i].lost for i in self.ids],
                                                 dtype=bool)
        return Measurement(pos, vel, rpy, fresh, age)

    def noise(self, shape: tuple[int, ...]) -> NDArray:
        return np.zeros(shape)

    def take_off(self, estop: threading.Event) -> bool:
        """Arm the vehicles that need it and wait until each can fly (one that does not stays
        down, the others fly: ``grounded``), take off with the high-level commander; in rates mode let the
        firmware's PID hover and measure each vehicle's hover thrust (``calibrate``)."""
        self._arm(list(self.ids))
        up = [i for i in self.ids if i not in self.grounded]
        for i in up:
            self.links[i].takeoff(float(self.sc.vehicle(i).initial[2]), self.opts.takeoff_s)
        log.info("taking off %s in %.1f s", up, self.opts.takeoff_s)
        # The high-level commander's take-off; an emergency stop is heard meanwhile.
        settle = HOVER_SETTLE_S if self.rates else 0.5
        if estop.wait(self.opts.takeoff_s + settle):
            return False
        self._check_up(up)
        if self.rates:
            self.calibrate([i for i in up if i not in self.grounded])
        return True

    def _check_up(self, ids: list[str]) -> None:
        """A vehicle not near its take-off height when the take-off is over did not take off
        (a take-off its firmware refused, a motor that did not spin): it is landed and left
        out, never handed to rates mode's controller on the ground."""
        m = self.measured
        for i in ids:
            z = m.pos.get(i, (0.0, 0.0, 0.0))[2]
            want = float(self.sc.vehicle(i).initial[2])
            if abs(z - want) <= TAKEOFF_TOLERANCE_M:
                continue
            self.grounded[i] = (f"did not take off: at z = {z:.2f} m when its take-off to "
                                f"{want:.2f} m was over")
            log.error("%s: %s; landed and left out", i, self.grounded[i])
            self.land([self.ids.index(i)])
            self.killed_rows.add(i)

    def _arm(self, ids: list[str]) -> None:
        """Arm ``ids`` where the platform needs it, and wait until each can fly (the
        supervisor refuses a take-off before; in parallel). The firmware disarms a vehicle
        armed and not flown within its timeout, so this is done just before the take-off.
        A vehicle that does not get there stays on the ground, ``grounded``."""
        why: dict[str, str | None] = {}

        def ready(i: str) -> None:
            try:
                p = self.platforms.get(i)
                if p is not None and p.needs_arming:
                    why[i] = None if self.links[i].arm(True) else (
                        f"not armed: the {p.device_type} needs an arming request, and its "
                        "supervisor did not confirm it")
                    if why[i] is None:
                        self.armed.add(i)
                        log.info("%s: armed (%s)", i, p.device_type)
                else:
                    why[i] = None if self.links[i].can_fly() is not False else (
                        "its supervisor did not say it can fly within 1 s")
            except Exception as e:  # noqa: BLE001 - one vehicle's failure spares the others
                why[i] = f"arming failed: {type(e).__name__}: {e}"

        each_in_parallel(ready, [(i,) for i in ids], "arm")
        for i in ids:
            if why[i] is None:
                continue
            self.arming_failed += 1
            self.grounded[i] = why[i]
            self.killed_rows.add(i)  # its motors never ran: nothing to land
            log.error("%s: %s; it stays on the ground", i, why[i])

    def calibrate(self, ids: list[str]) -> None:
        """Each vehicle's hover thrust: the mean of its firmware PID's ``cmd_thrust`` over the
        last HOVER_WINDOW_S of the hover after take-off, read through its thrust map (the
        PID's integrator has taken up a heavier or lighter vehicle by then)."""
        now = time.monotonic()
        for i in ids:
            samples = [v for t, v in self.measured.cmd_thrust.get(i, [])
                       if t >= now - HOVER_WINDOW_S]
            if not samples:
                log.warning("%s: no controller.cmd_thrust after take-off: flying with the "
                            "nominal hover thrust %.3f N", i, self.pilot.params.hover_thrust_n)
                continue
            thrust = thrust_of_command(float(np.mean(samples)), self.pilot.maps[i])
            why = self.pilot.set_hover(i, thrust)
            if why is not None:
                log.warning("%s: %s: flying with the nominal hover thrust", i, why)
            else:
                log.info("%s: hover thrust %.4f N measured (%.0f %% of the nominal %.4f N, "
                         "%d samples)", i, thrust, 100 * thrust / self.pilot.params.hover_thrust_n,
                         self.pilot.params.hover_thrust_n, len(samples))

    def fly(self, sp_pos: NDArray, sp_yaw: NDArray, flying: NDArray, dt: float,
            holding: NDArray | None = None) -> None:
        if self.on_tick is not None:
            self.on_tick()
        now, samples = time.monotonic(), self.measured.samples
        if self.rates:
            self._fly_rates(sp_pos, sp_yaw, flying, holding)
            return
        for j, i in enumerate(self.ids):
            if i in self.grounded:
                continue
            if flying[j]:
                self.arriving.discard(i)
                self._send_position(i, tuple(sp_pos[j]), float(sp_yaw[j]))
                self.flight.sent(i, now, samples.get(i, 0))
            elif i not in self.arriving:  # a spare taking off is the commander's
                self.land([j])  # the high-level commander lands at the same speed

    def _send_position(self, i: str, pos: tuple, yaw: float) -> None:
        link = self.links[i]
        self._submit(i, "setpoint", lambda: link.send_position(pos, yaw))

    def _fly_rates(self, sp_pos: NDArray, sp_yaw: NDArray, flying: NDArray,
                   holding: NDArray | None) -> None:
        """Rates mode: the off-board controller's thrust and body rates to every flying
        vehicle whose pose is on time, whose command latency is within its limit and whose
        setpoint is not held; the others to the firmware's position hold."""
        m = self.measure()
        now, samples, measured = time.monotonic(), self.measured.samples, self.measured
        # One pose late is one command from an older state (counted in the latency); a pose
        # that stopped is a hand-back, as is a latency whose recent median passes the limit.
        late = m.age_s > self.pose_stale_s
        recent = [self.latency.recent(i, LATENCY_WINDOW) or 0.0 for i in self.ids]
        slow = np.array(recent) > self.latency_limit_s
        held = np.zeros(len(self.ids), bool) if holding is None else np.asarray(holding, bool)
        lost = np.array([self.links[i].lost for i in self.ids], dtype=bool)
        grounded = np.array([i in self.grounded for i in self.ids], dtype=bool)
        active = flying & ~late & ~slow & ~held & ~lost & ~grounded
        thrust, rates = self.pilot.command(m.pos, m.vel, m.rpy, sp_pos, sp_yaw,
                                           [measured.vbat.get(i) for i in self.ids], active)
        for j, i in enumerate(self.ids):
            if grounded[j]:
                continue
            if not flying[j]:
                if i not in self.arriving:
                    self.land([j])
                continue
            self.arriving.discard(i)
            if not active[j]:
                if i not in self.handed_back:
                    self.handed_back.add(i)
                    if slow[j] and not late[j]:
                        self.latency_handbacks += 1
                    log.warning("%s: %s: handed back to the firmware's position hold", i,
                                f"pose {m.age_s[j] * 1e3:.0f} ms old ({POSE_LATE_PERIODS} "
                                "ticks)" if late[j]
                                else f"command latency {recent[j] * 1e3:.0f} "
                                f"ms over its limit {self.latency_limit_s * 1e3:.0f} ms (the "
                                f"median of the last {LATENCY_WINDOW}; half the certified "
                                "delay margin)" if slow[j]
                                else "link lost" if lost[j]
                                else "setpoint held by the safety layer")
                # Where the vehicle was last seen (a late pose), or the held point.
                hold = m.pos[j] if late[j] else sp_pos[j]
                self._send_position(i, tuple(hold), float(sp_yaw[j]))
                self.flight.sent(i, now, samples.get(i, 0))
                self.handbacks += 1
                continue
            if i in self.handed_back:
                self.handed_back.discard(i)
                log.info("%s: pose, latency and setpoint fine again: rates mode", i)
            self._send_rates(i, manual_rate_setpoint(float(thrust[j]), rates[j],
                                                     self.pilot.maps[i]),
                             measured.updated.get(i, now), measured.attitude_at.get(i, now))
            self.flight.sent(i, now, samples.get(i, 0))
            self.sent += 1

    def _send_rates(self, i: str, payload: bytes, pose_at: float, attitude_at: float) -> None:
        """The rate setpoint on the vehicle's dongle's sender; its latency measured when it
        has left cflib's radio driver."""
        link, latency = self.links[i], self.latency

        def send() -> None:
            link.send_rates(payload)
            latency.sent(link.ident, time.monotonic(), pose_at, attitude_at)

        self._submit(i, "setpoint", send)

    def land(self, rows: list[int]) -> list[int]:
        """Hand vehicles back to the high-level commander to land, each once."""
        started = []
        for j in rows:
            i = self.ids[j]
            self.arriving.discard(i)  # a spare taking off lands too
            if i in self.land_deadline or self.killed or i in self.killed_rows:
                continue
            z = max(float(self.measured.pos.get(i, self.start[j])[2]), 0.0)
            duration = max(z / self.sc.safety.land_speed_mps, 1.0)
            link = self.links[i]
            # On the setpoint's slot: it replaces a setpoint not yet sent, and no setpoint
            # queued before it can follow the notify-stop and take the vehicle back.
            self._submit(i, "setpoint", lambda link=link, d=duration: link.hand_back_and_land(d))
            self.flight.ended(i, time.monotonic(), self.measured.samples.get(i, 0))
            self.land_deadline[i] = time.monotonic() + duration + 0.5
            started.append(j)
        return started

    def kill(self, rows: list[int] | None = None) -> bool:
        """Cut the motors of ``rows`` (default: every vehicle, the retired ones landing
        too)."""
        every = rows is None
        for j in range(len(self.ids)) if every else rows:
            i = self.ids[j]
            link = self.links[i]
            self._submit(i, "setpoint", link.stop_motors)
            self.arriving.discard(i)
            self.killed_rows.add(i)
            self.flight.ended(i, time.monotonic(), self.measured.samples.get(i, 0))
        if every:
            for _, link in self.retired:
                link.stop_motors()
            self.killed = True
        return True

    def landed(self) -> bool:
        return all(i in self.land_deadline or i in self.killed_rows for i in self.ids)

    def finish(self) -> None:
        """Close no link before its vehicle is down: cflib's close sends a zero-thrust
        setpoint, which would stop the motors mid-air. A second Ctrl-C cuts this short."""
        deadlines = [*self.land_deadline.values(), *self.retired_deadline.values()]
        if deadlines and not self.killed:
            time.sleep(max(0.0, max(deadlines) - time.monotonic()))

    # -- spares (feswarm.host.commands: ``feswarm swap``) -----------------------------------
    def spares(self) -> list[str]:
        return [self.robots[i].name for i in self.spare_links
                if not self.spare_links[i].lost]

    def down(self, row: int) -> bool:
        """Killed, or its landing's time is over and its newest pose is on the floor (a
        link lost: its firmware's watchdog has it; a pose gone stale: the time alone)."""
        i = self.ids[row]
        if i in self.killed_rows or self.links[i].lost:
            return True
        if self.land_deadline.get(i, math.inf) > time.monotonic():
            return False
        m, floor = self.measured, float(self.sc.region.lo[2])
        fresh = time.monotonic() - m.updated.get(i, -math.inf) <= POSE_STALE_S
        return not fresh or m.pos[i][2] <= floor + LANDED_Z_M

    def bring_in(self, row: int, spare: str) -> float | str:
        """The slot's vehicle (down) is retired, and the spare, renamed to the slot's id
        (its poses, its rigid body, its per-vehicle report), takes off to the slot's
        height where it stands; the run then leads it in with the speed limit."""
        uav = self.ids[row]
        sid = next((i for i in self.spare_links if self.robots[i].name == spare), None)
        if sid is None:
            return "no such spare"
        m = self.measured
        if self.spare_links[sid].lost:
            why = "its link is lost"
        elif time.monotonic() - m.updated.get(sid, -math.inf) > POSE_STALE_S:
            why = "its pose is not updating"
        else:  # its battery again: it has waited on the ground since the pre-flight
            why = preflight_failure(POSE_SAMPLES_NEEDED, m.vbat.get(sid), self.min_vbat(sid))
        if why is not None:
            log.error("%s: spare %s not brought in: %s", uav, spare, why)
            return why
        old, new = self.links[uav], self.spare_links.pop(sid)
        old_robot = self.robots.get(uav)
        old_name = old_robot.name if old_robot is not None and old_robot.name else uav
        gone = f"{uav}~{old_name}"  # the retired vehicle's id: its own, never a slot's
        old.ident = gone
        self.retired.append((gone, old))
        if uav in self.land_deadline:
            self.retired_deadline[gone] = self.land_deadline.pop(uav)
        if uav not in self.killed_rows and not old.lost:
            old.stop_motors()  # down: its motors off, not idling on the commander's floor
        self.killed_rows.discard(uav)
        self.flight.rename(uav, gone)
        m = self.measured
        for table in (m.pos, m.yaw, m.vbat, m.samples, m.updated, m.roll_pitch, m.vel,
                      m.stamp_ms, m.attitude_at, m.cmd_thrust):
            table.pop(uav, None)
            if sid in table:
                table[uav] = table.pop(sid)
        if self._ident_of:
            self._ident_of[self.body(uav)] = gone
        self.robots[uav] = dataclasses.replace(self.robots[sid], id=uav, spare=False)
        if self._ident_of:
            self._ident_of[self.body(uav)] = uav
        new.ident = uav
        # What is put back at close (the controller, the arming) follows each vehicle.
        for table in (self.controller_before, self.platforms):
            if uav in table:
                table[gone] = table.pop(uav)
            if sid in table:
                table[uav] = table.pop(sid)
        for group in (self.armed,):
            if uav in group:
                group.discard(uav)
                group.add(gone)
            if sid in group:
                group.discard(sid)
                group.add(uav)
        if self.pilot is not None and sid in self.pilot.maps:
            self.pilot.maps[uav] = self.pilot.maps.pop(sid)
            self.pilot.hover_n.pop(uav, None)
            self.pilot.height_i.pop(uav, None)
        self.latency.rename(uav, gone)
        self.handed_back.discard(uav)
        # The slot's packets go to the spare's dongle from now on.
        self.senders.remove(uav)
        self.senders.remove(sid)
        self.links[uav] = new
        self.arriving.add(uav)
        self.swaps += 1
        z = float(self.sc.vehicle(uav).initial[2])
        new.takeoff(z, self.opts.takeoff_s)
        log.warning("%s: spare %s takes off into the slot (%s retired)", uav, spare, old_name)
        return self.opts.takeoff_s + 0.5

    def close(self) -> None:
        """Close every link; first disarm the vehicles the bridge armed and, in rates mode,
        put back the controller each had at connect (the vehicles are down: ``finish`` waited
        for them). In parallel: cflib's close takes about a second per link (its receive
        thread polls once a second)."""
        if self.senders is not None:
            # What they still hold (a landing, a motor stop) goes out first.
            if not self.senders.wait_idle(2.5):
                log.warning("a dongle's sender still had packets after 2.5 s")
            for key in self.senders.close():
                log.warning("%s: its sender was still inside a send at close", key)

        def close_one(i: str, link) -> None:
            if not link.lost:
                try:
                    if i in self.armed:
                        self.armed.discard(i)
                        if not link.arm(False):
                            log.warning("%s: disarming not confirmed", i)
                    before = self.controller_before.pop(i, None)
                    if before is not None and not link.set_params(
                            {"stabilizer.controller": float(before)}):
                        log.warning("%s: stabilizer.controller = %s not confirmed", i, before)
                except Exception as e:  # noqa: BLE001 - every link must still close
                    log.warning("%s: putting the vehicle back as it was: %s", i, e)
            link.close()

        each_in_parallel(close_one,
                         [*self.links.items(), *self.spare_links.items(), *self.retired],
                         "close")

    def counters(self) -> dict[str, int]:
        out = {"flying": len(self.ids), "swaps": self.swaps,
               "spares_refused": self.spares_refused}
        # Each vehicle's radio budget, as vehicle.<id>.<name> (feswarm.kernel.results); a
        # vehicle swapped out as <slot>~<its robot name>.
        links = {**self.links, **dict(self.retired)}
        out.update(self.flight.counters(
            list(links), dict(self.measured.samples),
            {i: link.stats.counters() for i, link in links.items()}, time.monotonic()))
        out["arming_failed"] = self.arming_failed
        if self.frame_ticker is not None:
            out.update(frame_ticks=self.frame_ticker.frame_ticks,
                       frames_missed=self.frame_ticker.frames_missed)
        if self.pilot is not None:
            out.update(rates_sent=self.sent, rates_handbacks=self.handbacks,
                       rates_latency_handbacks=self.latency_handbacks,
                       **self.pilot.counters())
            out.update(self.latency.counters(list(links)))
            out.update({vehicle_key(i, "hover_thrust_un"): round(t * 1e6)
                        for i, t in self.pilot.hover_n.items() if i in links})
        if self.senders is not None:
            for i in links:
                try:
                    out[vehicle_key(i, "superseded")] = self.senders.stats(i).superseded
                except KeyError:  # never sent to
                    pass
        return out
