"""Simulated Crazyflies behind cflib's UDP link that fly as crazyflie-firmware flies: the
hardware in the loop of the bridge's tests.

Each vehicle is a rigid body with four lagged motors (tests/firmware/body.py, RK4 at 1 kHz)
flown by a model of the firmware (tests/firmware/, written from its documented behaviour and
constants at the release tags; no code of it copied): the gyro's 80 Hz filter, the PID
controller's attitude and rate loops at 500 Hz (or Mellinger's attitude law under
``stabilizer.controller`` 2), the legacy mixer, the battery compensation with the platform's
and release's thrust map, THRUST_MIN and the uniform cap, a battery that sags under load, the
supervisor (arming, the commander watchdog's level-out and lock, emergency stop), the
high-level commander's planner and priorities, and an on-board estimate fed by delayed, noisy
motion capture. The firmware's position controller is stood in for by the project's LQR with
integral action on height (tests/firmware/position.py) at 100 Hz. The stand-in never imports
the bridge: its thrust maps are its own.

Time: simulated, stepped in 2 ms chunks (two physics steps, one controller step) paced by
the wall clock; a late chunk is caught up at once, and beyond ``MAX_LAG_S`` simulated time
is dropped, counted (``slipped_s``). Latencies are in simulated time: a commander packet is
applied ``command_latency`` after it arrives; a motion-capture frame is the truth of
``pose_latency`` ago; a log sample is the estimate of ``log_latency`` ago (and stamped so).

CRTP served (FakeCrazyflie's link, its ``_answer`` / ``_command`` / ``_log_*`` hooks):

- platform 13/1: protocol version (the release's CRTP_PROTOCOL_VERSION: 12 at 2026.04 and
  2026.08, 10 at 2025.09 .. 2025.12.1, 9 before), firmware version (the release string, as
  V_STAG), device type name ("Crazyflie 2.1" / "Crazyflie 2.1 Brushless")
  (platformservice.c). Below protocol 12, arming is 13/0 command 1 [do_arm] (reply
  [1, success]) and the emergency stop the localization generic packet 6/1 type 3.
- supervisor 9 (protocol 12): 9/0 info requests (0x0C: the 16-bit bitfield; 0x01 .. 0x0B
  single bits), 9/1 commands: 0x01 arm [do_arm] -> [0x81, success, armed], 0x03 emergency
  stop, 0x04 its watchdog, 0x02 crash recovery (-> [0x82, 1, 1]) (crtp_supervisor.c).
- localization 6: extpos (6/0 '<fff') and extpose (6/1 type 8 '<Bfffffff'), counted; they do
  not feed the estimate, which has its own motion capture (the bridge's poses are the
  stand-in's own log).
- commander 3: RPYT '<fffH' (crtp_commander_rpyt.c): with ``flightmode.stabModeRoll`` /
  ``stabModePitch`` 0 (RATE) roll and pitch are rates [deg/s], 1 (ANGLE, the default)
  angles [deg]; yaw (``stabModeYaw`` 0, the default) a rate, inverted ("legacy rate input is
  inverted"); thrust under 1000 is 0, over 60000 capped, locked at 0 from boot until a
  setpoint of thrust 0. cflib's send_setpoint puts -pitch on the wire.
- generic setpoint 7/0 (crtp_commander_generic.c, the setpoint zeroed first): type 0 stop
  (null setpoint: motors off), 7 position '<Bffff' (x, y, z [m], yaw [deg]), 11 MANUAL
  '<BfffHB' (roll, pitch [deg or deg/s], yaw rate [deg/s, not inverted], raw 16-bit thrust,
  rate flag; releases from 2025.09; no thrust lock, no MIN_THRUST). cflib's
  send_setpoint_manual negates pitch on the wire. An unknown type is the null setpoint.
  7/1 notify-stop: the commander's priority is relaxed; the planner (idle since the first
  low-level setpoint) then turns the motors off until a high-level command.
- high-level commander 8/0: 3 stop, 7 take-off '<BBff?f', 8 land '<BBff?f', 12 go_to
  '<BBBBfffff' (refused while the supervisor cannot fly).
- Conventions the PID flies: in rate mode the body-rate setpoint is (roll, wire pitch, yaw
  rate as the commander decoded it) against (gyro.x, -gyro.y, gyro.z): a body rate
  w = (wx, wy, wz) [rad/s, x forward, y left, z up] is sent as roll = deg(wx), wire
  pitch = -deg(wy) (RPYT and MANUAL alike), RPYT yaw = -deg(wz), MANUAL yaw rate = deg(wz).
- parameters (uint8, as the firmware types them): system.selftestPassed,
  stabilizer.controller (0 auto = PID, 1 PID, 2 Mellinger; other values fly the PID,
  counted as unmodelled), stabilizer.stop (non-zero: emergency stop), flightmode.stabModeRoll,
  stabModePitch, stabModeYaw.
- log variables (float): stateEstimate.x/y/z [m], roll/pitch/yaw [deg, pitch inverted as the
  firmware logs it], pm.vbat [V, loaded], controller.cmd_thrust (the controller's 16-bit
  thrust), supervisor.info (the bitfield; a uint16 in the firmware, a float here).

Run alone::

    python -m tests.hil_crazyflie --vehicle PORT X Y Z [--vehicle ...] [--vbat 4.1]
        [--platform cf21] [--firmware 2026.08] [--motor-lag-ms 30] [--pose-latency-ms 5]
        [--command-latency-ms 2] [--log-latency-ms 3] [--mocap-noise-m 0.0005]
        [--controller 0] [--set PORT key=value ...] [--record FILE] [--trace FILE]

``--set`` keys: every VehicleConfig field (platform, firmware, mass_kg, motor_lag_ms,
pose_latency_ms, command_latency_ms, log_latency_ms, mocap_noise_m, controller, vbat,
battery_r_ohm, mocap_hz). ``--record`` writes, on SIGTERM, every received packet as JSON lines
``[port of the vehicle, t, crtp port, channel, payload hex]`` and then one object: ``t``,
``slipped_s``, ``cpu_s``, ``states`` {port: [x, y, z, vx, vy, vz, roll, pitch, yaw, wx, wy,
wz]} (true), and ``vehicles`` {port: config, supervisor state and transitions, info
bitfield, counters}. ``--trace`` writes ``{"t": s, "p": {port: [x, y, z]}}`` lines of the
true positions at 50 Hz of simulated time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import struct
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from feswarm.control.params import CRAZYFLIE_2
from tests.fake_crazyflie import PORT_COMMANDER_GENERIC, PORT_HL, PORT_PLATFORM, Air, FakeCrazyflie
from tests.firmware import estimator, planner
from tests.firmware import supervisor as sup
from tests.firmware.body import (
    GYRO_COEF,
    NX,
    P_ARM,
    P_BATLPF,
    P_CONTROLLER,
    P_IDLE,
    P_JX,
    P_JZ,
    P_KAPPA,
    P_MASS,
    P_PHYS,
    P_REINIT,
    P_ROHM,
    P_SIZE,
    P_TAU,
    P_TMAP,
    P_VOPEN,
    advance,
    euler,
)
from tests.firmware.constants import (
    MAX_THRUST_RPYT,
    MELLINGER_GAINS,
    MIN_THRUST_RPYT,
    Firmware,
    firmware,
)
from tests.firmware.pid import (
    MODE_ABS,
    MODE_DISABLE,
    MODE_VELOCITY,
    SP_MODE_PITCH,
    SP_MODE_ROLL,
    SP_MODE_X,
    SP_MODE_YAW,
    SP_MODE_Z,
    SP_PITCH,
    SP_RATE_PITCH,
    SP_RATE_ROLL,
    SP_RATE_YAW,
    SP_ROLL,
    SP_SIZE,
    SP_THRUST,
    SP_YAW,
)
from tests.firmware.position import PositionStandIn, newtons_per_command

PORT_COMMANDER, PORT_LOCALIZATION, PORT_SUPERVISOR = 3, 6, 9
CHUNK_STEPS = 2  # physics steps per chunk: one controller step (500 Hz)
CHUNK_S = 0.002
POSITION_EVERY = 5  # chunks: 100 Hz (the position controller, the planner, the mocap)
SUPERVISOR_EVERY = 20  # chunks: 25 Hz
TRACE_EVERY = 10  # chunks: 50 Hz
MAX_LAG_S = 0.2  # a starved physics thread drops simulated time beyond this, counted
MAX_CATCH_UP = 10  # chunks integrated in one go when late (20 ms)
HISTORY = 512  # chunks of estimate and truth kept (1 s) for the latencies
RATE, ANGLE = 0, 1
PRIO_DISABLE, PRIO_HL, PRIO_CRTP = 0, 1, 2  # commander.h (LOWEST = HIGHLEVEL = 1)


@dataclass
class VehicleConfig:
    """One vehicle's configuration (``--set PORT key=value`` names these fields)."""

    port: int
    start: tuple[float, float, float]
    platform: str = "cf21"
    firmware: str = "2026.08"
    mass_kg: float = 0.027  # the bridge's nominal vehicle, which the scenarios assume
    motor_lag_ms: float = 30.0
    pose_latency_ms: float = 5.0
    command_latency_ms: float = 2.0
    log_latency_ms: float = 3.0
    mocap_noise_m: float = 0.0005
    controller: int = 0
    vbat: float = 4.1  # open-circuit battery voltage
    battery_r_ohm: float = 0.1
    mocap_hz: float = 100.0
    #: On the radio instead of UDP (``--air``): its channel and 5-byte address in hex; the
    #: stand-in Crazyradios (tests/crazyradio_usb.py) reach it under cflib's radio driver.
    radio_channel: int = -1
    radio_address: str = ""
    #: The link stops at this simulated time [s] (it neither hears nor answers): the
    #: supervisor's watchdog takes the vehicle from there. Negative: never.
    cut_at_s: float = -1.0

    def check(self) -> Firmware:
        """The firmware; ValueError naming the bad field."""
        fw = firmware(self.platform, self.firmware)
        for name in ("mass_kg", "vbat", "mocap_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be positive, got {getattr(self, name)}")
        for name in ("motor_lag_ms", "pose_latency_ms", "command_latency_ms",
                     "log_latency_ms", "mocap_noise_m", "battery_r_ohm"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"{name}: must be finite and >= 0, got {v}")
        if max(self.pose_latency_ms, self.log_latency_ms) > 900:
            raise ValueError("pose_latency_ms/log_latency_ms: at most 900 ms")
        if not 0 <= self.controller <= 255:
            raise ValueError(f"controller: a uint8, got {self.controller}")
        return fw


SETTABLE = {f.name: f.type for f in dataclasses.fields(VehicleConfig)
            if f.name not in ("port", "start")}


def apply_setting(cfg: VehicleConfig, text: str) -> None:
    """``key=value`` onto ``cfg``; ValueError naming the key."""
    key, sep, value = text.partition("=")
    if not sep:
        raise ValueError(f"--set: {text!r} is not key=value")
    if key not in SETTABLE:
        raise ValueError(f"--set: unknown key {key!r} (keys: {', '.join(SETTABLE)})")
    kind = SETTABLE[key]
    try:
        setattr(cfg, key, int(value) if kind == "int" else float(value) if kind == "float"
                else value)
    except ValueError:
        raise ValueError(f"--set {key}: {value!r} is not a {kind}") from None


@dataclass
class Commander:
    """commander.c's state for one vehicle: the setpoint it holds, its priority and time."""

    sp: np.ndarray = field(default_factory=lambda: np.zeros(SP_SIZE))
    sp_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))  # position setpoint
    sp_yaw_rad: float = 0.0
    priority: int = PRIO_DISABLE
    timestamp: float = 0.0
    thrust_locked: bool = True
    plan: planner.Plan = field(default_factory=planner.Plan)


class SimulatedCrazyflie(FakeCrazyflie):
    """One vehicle of a ``World``: the link is FakeCrazyflie's, the flight the world's."""

    log_vars = [("stateEstimate", n) for n in ("x", "y", "z", "roll", "pitch", "yaw")] + [
        ("pm", "vbat"), ("controller", "cmd_thrust"), ("supervisor", "info")]
    log_crc = 0x51A1C0DF

    def __init__(self, cfg: VehicleConfig, fw: Firmware, world: World, row: int) -> None:
        params = [("system", "selftestPassed", 1), ("stabilizer", "controller", cfg.controller),
                  ("stabilizer", "stop", 0), ("flightmode", "stabModeRoll", ANGLE),
                  ("flightmode", "stabModePitch", ANGLE), ("flightmode", "stabModeYaw", RATE)]
        # On the air the vehicle has no socket of its own; ``cfg.port`` stays its name.
        super().__init__(None if cfg.radio_channel >= 0 else cfg.port, cfg.start,
                         vbat=cfg.vbat, params=params)
        self.port = cfg.port
        self.cfg, self.fw, self.world, self.row = cfg, fw, world, row
        self.lock = world.lock  # one lock: the physics reads every vehicle's state
        self.threads = self.threads[:1]  # the world flies; this thread only serves
        self.cmd = Commander()
        self.sv = sup.Supervisor(auto_arming=not fw.requires_arming,
                                 arming_state=fw.arming_state)
        self.pending: list[tuple[float, int, int, bytes]] = []  # (t apply, port, ch, data)
        self.counts: dict[str, int] = {}

    def count(self, what: str) -> None:
        self.counts[what] = self.counts.get(what, 0) + 1

    def param_value(self, name: str) -> int:
        return self.param_values[[n for _, n, _ in self.params].index(name)]

    # -- the link ------------------------------------------------------------------------
    def _answer(self, port: int, channel: int, payload: bytes) -> None:
        try:
            if port == PORT_PLATFORM and channel == 1 and payload:
                self._version(payload[0])
            elif port == PORT_PLATFORM and channel == 0 and payload[:1] == b"\x01":
                self._legacy_arming(payload)
            elif port == PORT_SUPERVISOR and self.fw.supervisor_port:
                self._supervisor(channel, payload)
            elif port == PORT_LOCALIZATION:
                self._localization(channel, payload)
            else:
                super()._answer(port, channel, payload)
        except (struct.error, IndexError, ValueError):
            with self.lock:
                self.count("malformed")  # bad input never crashes the stand-in

    def _version(self, cmd: int) -> None:
        if cmd == 0:
            self._send(PORT_PLATFORM, 1, bytes([0]) + struct.pack("<i",
                                                                   self.fw.protocol_version))
        elif cmd == 1:
            self._send(PORT_PLATFORM, 1, bytes([1]) + self.fw.release.encode()[:29])
        elif cmd == 2:
            self._send(PORT_PLATFORM, 1, bytes([2]) + self.fw.device_type_name.encode()[:29])

    def _legacy_arming(self, payload: bytes) -> None:
        if self.fw.supervisor_port:
            return  # not this release's way (cflib uses port 9 at protocol 12)
        with self.lock:
            self.sv, ok = sup.request_arming(self.sv, bool(payload[1]))
            self.count("arm_requests")
        self._send(PORT_PLATFORM, 0, bytes([1, int(ok)]))

    def _supervisor(self, channel: int, payload: bytes) -> None:
        cmd = payload[0]
        with self.lock:
            bits = self.world.info(self)
            if channel == 0 and cmd == 0x0C:
                reply = bytes([0x80 | cmd]) + struct.pack("<H", bits)
            elif channel == 0 and 0x01 <= cmd <= 0x0B:
                reply = bytes([0x80 | cmd, (bits >> (cmd - 1)) & 1])
            elif channel == 1 and cmd == 0x01:
                self.sv, ok = sup.request_arming(self.sv, bool(payload[1]))
                self.count("arm_requests")
                reply = bytes([0x81, int(ok), int(self.sv.armed)])
            elif channel == 1 and cmd == 0x02:
                reply = bytes([0x82, 1, 1])  # not crashed (crash detection not modelled)
            elif channel == 1 and cmd == 0x03:
                self.sv = sup.request_emergency_stop(self.sv)
                self.count("emergency_stops")
                reply = None
            elif channel == 1 and cmd == 0x04:
                self.sv = sup.notify_emergency_watchdog(self.sv, self.world.t)
                reply = None
            else:
                reply = None
        if reply is not None:
            self._send(PORT_SUPERVISOR, channel, reply)

    def _localization(self, channel: int, payload: bytes) -> None:
        with self.lock:
            if channel == 0 and len(payload) >= 12:
                struct.unpack("<fff", payload[:12])
                self.count("extpos")
            elif channel == 1 and payload[:1] == b"\x08" and len(payload) >= 29:
                struct.unpack("<Bfffffff", payload[:29])
                self.count("extpose")
            elif channel == 1 and payload[:1] == b"\x03" and not self.fw.supervisor_port:
                self.sv = sup.request_emergency_stop(self.sv)
                self.count("emergency_stops")
            elif channel == 1 and payload[:1] == b"\x04" and not self.fw.supervisor_port:
                self.sv = sup.notify_emergency_watchdog(self.sv, self.world.t)
            else:
                self.count("localization_other")

    def _command(self, port: int, channel: int, payload: bytes) -> None:
        """A commander packet: applied ``command_latency`` later, by the physics thread."""
        if port not in (PORT_COMMANDER, PORT_COMMANDER_GENERIC, PORT_HL) or not payload:
            return
        with self.lock:
            self.pending.append((self.world.t + self.cfg.command_latency_ms * 1e-3, port,
                                 channel, bytes(payload)))

    def _log_ms(self, t0: float) -> int:
        return int(max(0.0, self.world.t - self.cfg.log_latency_ms * 1e-3) * 1e3)

    def _log_values(self) -> list[float]:
        return self.world.logged(self)

    # -- the commander (physics thread, under the lock) ------------------------------------
    def apply(self, t: float, port: int, channel: int, payload: bytes) -> None:
        c = self.cmd
        if port == PORT_COMMANDER and len(payload) >= 14:
            roll, pitch, yaw, raw = struct.unpack("<fffH", payload[:14])
            self.count("rpyt")
            if c.priority == PRIO_DISABLE:
                c.thrust_locked = True
            if raw == 0:
                c.thrust_locked = False
            sp = np.zeros(SP_SIZE)
            sp[SP_THRUST] = 0.0 if c.thrust_locked or raw < MIN_THRUST_RPYT else min(
                raw, MAX_THRUST_RPYT)
            for axis, mode_i, att_i, rate_i, value in (
                    ("stabModeRoll", SP_MODE_ROLL, SP_ROLL, SP_RATE_ROLL, roll),
                    ("stabModePitch", SP_MODE_PITCH, SP_PITCH, SP_RATE_PITCH, pitch)):
                if self.param_value(axis) == RATE:
                    sp[mode_i], sp[rate_i] = MODE_VELOCITY, value
                else:
                    sp[mode_i], sp[att_i] = MODE_ABS, value
            if self.param_value("stabModeYaw") == RATE:
                sp[SP_MODE_YAW], sp[SP_RATE_YAW] = MODE_VELOCITY, -yaw
            else:
                sp[SP_MODE_YAW], sp[SP_YAW] = MODE_ABS, yaw
            self.set_setpoint(t, sp, PRIO_CRTP)
        elif port == PORT_COMMANDER_GENERIC and channel == 0:
            self.generic(t, payload)
        elif port == PORT_COMMANDER_GENERIC and channel == 1 and payload[0] == 0:
            self.count("notify_stop")
            c.priority = PRIO_HL  # commanderRelaxPriority (LOWEST == HIGHLEVEL)
        elif port == PORT_HL and channel == 0:
            self.high_level(t, payload)

    def generic(self, t: float, payload: bytes) -> None:
        kind = payload[0]
        sp = np.zeros(SP_SIZE)  # the decoder zeroes the setpoint first
        if kind == 7 and len(payload) >= 17:
            _, x, y, z, yaw_deg = struct.unpack("<Bffff", payload[:17])
            sp[SP_MODE_X] = sp[SP_MODE_Z] = sp[SP_MODE_YAW] = MODE_ABS
            sp[SP_YAW] = yaw_deg
            self.cmd.sp_pos, self.cmd.sp_yaw_rad = np.array([x, y, z]), math.radians(yaw_deg)
            self.count("position")
        elif kind == 11 and self.fw.manual_setpoint and len(payload) == 16:
            _, roll, pitch, yaw_rate, raw, rate = struct.unpack("<BfffHB", payload)
            if rate:
                sp[SP_MODE_ROLL] = sp[SP_MODE_PITCH] = MODE_VELOCITY
                sp[SP_RATE_ROLL], sp[SP_RATE_PITCH] = roll, pitch
            else:
                sp[SP_MODE_ROLL] = sp[SP_MODE_PITCH] = MODE_ABS
                sp[SP_ROLL], sp[SP_PITCH] = roll, pitch
            sp[SP_MODE_YAW], sp[SP_RATE_YAW], sp[SP_THRUST] = MODE_VELOCITY, yaw_rate, raw
            self.count("manual")
        elif kind == 0:
            self.count("stop")
        else:
            self.count(f"generic_type_{kind}_null")  # unknown here: the null setpoint
        self.set_setpoint(t, sp, PRIO_CRTP)

    def set_setpoint(self, t: float, sp: np.ndarray, priority: int) -> None:
        """commanderSetSetpoint: taken at or above the present priority; a low-level one
        stops the planner."""
        c = self.cmd
        if priority < c.priority:
            return
        c.sp, c.priority, c.timestamp = sp, priority, t
        if priority > PRIO_HL:
            c.plan = planner.stop(c.plan)

    def high_level(self, t: float, payload: bytes) -> None:
        c, kind = self.cmd, payload[0]
        if not self.sv.can_fly:
            self.count("hl_refused")  # crtpCommanderBlock: EBUSY
            return
        here = self.world.est[self.row, 0:3]
        ok = True
        if kind in (7, 8) and len(payload) >= 15:
            _, _, height, _, _, duration = struct.unpack("<BBff?f", payload[:15])
            fn = planner.takeoff if kind == 7 else planner.land
            c.plan, ok = fn(c.plan, t, here, height, duration)
        elif kind == 12 and len(payload) >= 24:
            _, _, relative, _, x, y, z, yaw, duration = struct.unpack("<BBBBfffff",
                                                                      payload[:24])
            c.plan, ok = planner.go_to(c.plan, t, here, np.array([x, y, z]), bool(relative),
                                       yaw, duration)
        elif kind == 3:
            c.plan = planner.stop(c.plan)
        else:
            self.count(f"hl_unknown_{kind}")
            return
        self.count(f"hl_{kind}" if ok else f"hl_{kind}_refused")

    def high_level_tick(self, t: float) -> None:
        """crtpCommanderHighLevelGetSetpoint at 100 Hz while the supervisor can fly."""
        c = self.cmd
        c.plan, p = planner.evaluate(c.plan, t)
        if c.plan.state == planner.DISABLED:
            return
        sp = np.zeros(SP_SIZE)
        if p is not None:
            sp[SP_MODE_X] = sp[SP_MODE_Z] = sp[SP_MODE_YAW] = MODE_ABS
            sp[SP_YAW] = math.degrees(c.plan.yaw)
            if c.priority <= PRIO_HL:
                c.sp_pos, c.sp_yaw_rad = p, c.plan.yaw
        self.set_setpoint(t, sp, PRIO_HL)


class World:
    """Every vehicle of this process, integrated together on the wall clock."""

    def __init__(self, trace: str | None = None, air: Air | None = None) -> None:
        self.air = air
        self.lock = threading.Lock()
        self.vehicles: list[SimulatedCrazyflie] = []
        self.t = 0.0
        self.chunk = 0
        self.slipped_s = 0.0
        self.dropped_chunks = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True, name="physics")
        self.position = PositionStandIn(CRAZYFLIE_2)
        self.rng = np.random.default_rng(23)
        self.trace_path = trace
        self.trace_lines: list[str] = []
        self.cpu_s = 0.0

    def add(self, cfg: VehicleConfig) -> SimulatedCrazyflie:
        fw = cfg.check()
        v = SimulatedCrazyflie(cfg, fw, self, len(self.vehicles))
        if cfg.radio_channel >= 0:
            if self.air is None:
                raise ValueError(f"vehicle {cfg.port}: radio_channel needs --air")
            self.air.add(v, cfg.radio_channel, cfg.radio_address)
        self.vehicles.append(v)
        return v

    # -- set-up ---------------------------------------------------------------------------
    def _allocate(self) -> None:
        n = len(self.vehicles)
        self.x = np.zeros((n, NX))
        self.x[:, 6] = 1.0
        self.f = np.zeros((n, 4))
        self.par = np.zeros((n, P_SIZE))
        self.gains = np.zeros((n, 6, 4))
        self.mel_gains = np.array(MELLINGER_GAINS)
        self.sp = np.zeros((n, SP_SIZE))
        self.pos_out = np.zeros((n, 4))
        self.allowed = np.zeros(n)
        self.pids = np.zeros((n, 6, 2))
        self.desired = np.zeros((n, 3))
        self.prev_modes = np.zeros((n, 5))
        self.mel = np.zeros((n, 8))
        self.ctrl = np.zeros((n, 4))
        self.gyro_d = np.zeros((n, 3, 2))
        self.gyro_f = np.zeros((n, 3))
        self.vbat_f = np.zeros(n)
        self.vbat = np.zeros(n)
        self.pwm = np.zeros((n, 4))
        self.est = np.zeros((n, 6))
        self.flying_ratio = np.zeros(n)
        self.capped = np.zeros(n)
        self.integ = np.zeros(n)
        self.n_per_cmd = np.zeros(n)
        self.z_abs = np.zeros(n, dtype=bool)
        self.next_mocap = np.zeros(n)
        self.hist_t = np.full(HISTORY, -1.0)
        self.hist_log = np.zeros((HISTORY, n, 9))
        self.hist_true = np.zeros((HISTORY, n, 3))
        j0 = np.array(CRAZYFLIE_2.inertia_kgm2)
        for i, v in enumerate(self.vehicles):
            cfg, fw = v.cfg, v.fw
            self.x[i, 0:3] = cfg.start
            self.est[i, 0:3] = cfg.start
            p = self.par[i]
            p[P_MASS] = cfg.mass_kg
            # Inertia: the Crazyflie 2's (Foerster), scaled with mass and arm length squared
            # for another vehicle (a modelling choice).
            p[P_JX:P_JZ + 1] = j0 * cfg.mass_kg / CRAZYFLIE_2.mass_kg * (
                fw.arm_m / CRAZYFLIE_2.arm_m) ** 2
            p[P_ARM], p[P_KAPPA] = fw.arm_m, fw.thrust_to_torque_m
            p[P_TAU] = cfg.motor_lag_ms * 1e-3
            p[P_VOPEN], p[P_ROHM] = cfg.vbat, cfg.battery_r_ohm
            p[P_IDLE] = fw.idle_thrust
            p[P_CONTROLLER] = self._controller(v)
            p[P_REINIT] = float(fw.reinit_on_mode_change)
            p[P_BATLPF] = float(fw.battery_lpf)
            p[P_TMAP:P_TMAP + 7] = fw.thrust_map.as_array()
            p[P_PHYS:P_PHYS + 4] = fw.motor_cubic
            self.gains[i] = fw.gains_array()
            self.vbat[i] = self.vbat_f[i] = cfg.vbat
            self.n_per_cmd[i] = newtons_per_command(fw)

    @staticmethod
    def _controller(v: SimulatedCrazyflie) -> float:
        value = v.param_value("controller")
        if value in (0, 1):
            return 1.0  # auto: the PID on these platforms (controller.c)
        if value == 2:
            return 2.0
        v.count(f"controller_{value}_unmodelled")
        return 1.0

    def warm_up(self) -> None:
        """Compile the kernels before the clock starts (numba caches them on disk)."""
        n = 1
        z = lambda *s: np.zeros(s)  # noqa: E731
        par = z(n, P_SIZE)
        par[0, P_MASS], par[0, P_JX:P_JZ + 1], par[0, P_CONTROLLER] = 0.027, 1e-5, 1.0
        x = z(n, NX)
        x[0, 6] = 1.0
        advance(2, 0, x, z(n, 4), par, z(n, 6, 4), np.array(MELLINGER_GAINS), z(n, SP_SIZE),
                z(n, 4), np.ones(n), z(n, 6, 2), z(n, 3), z(n, 5), z(n, 8), z(n, 4),
                z(n, 3, 2), z(n, 3), z(n) + 4, z(n) + 4, z(n, 4), z(n, 6), z(n), z(n),
                GYRO_COEF)

    def __enter__(self) -> World:
        self._allocate()
        self.warm_up()
        if self.air is not None:
            self.air.__enter__()
        for v in self.vehicles:
            v.__enter__()
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(2)
        for v in self.vehicles:
            v.__exit__(None, None, None)
        if self.air is not None:
            self.air.__exit__(None, None, None)
        self._flush_trace()

    # -- what the link reads (under the lock) ----------------------------------------------
    def info(self, v: SimulatedCrazyflie) -> int:
        plan = v.cmd.plan
        return sup.info_bitfield(v.sv, plan.state in (planner.FLYING, planner.LANDING),
                                 plan.state == planner.IDLE, plan.state == planner.DISABLED)

    def logged(self, v: SimulatedCrazyflie) -> list[float]:
        """The log variables of ``log_latency`` ago."""
        want = self.t - v.cfg.log_latency_ms * 1e-3
        ok = np.nonzero((self.hist_t >= 0) & (self.hist_t <= want + 1e-9))[0]
        if len(ok) == 0:
            row = self.hist_log[(self.chunk - 1) % HISTORY, v.row] if self.chunk else None
            vals = list(row) if row is not None else [*v.cfg.start, 0, 0, 0, v.cfg.vbat, 0, 0]
        else:
            j = ok[np.argmax(self.hist_t[ok])]
            vals = list(self.hist_log[j, v.row])
        vals[8] = float(self.info(v))
        return vals

    # -- the flight -----------------------------------------------------------------------
    def _run(self) -> None:
        t0 = time.monotonic()
        c0 = time.process_time()
        while not self.stop.is_set():
            lag = time.monotonic() - t0 - self.slipped_s - self.chunk * CHUNK_S
            if lag < 0:
                time.sleep(-lag)
                continue
            if lag > MAX_LAG_S:  # starved: simulated time stops rather than races
                self.slipped_s += lag - MAX_LAG_S
                self.dropped_chunks += int((lag - MAX_LAG_S) / CHUNK_S)
                lag = MAX_LAG_S
            for _ in range(min(MAX_CATCH_UP, 1 + int(lag / CHUNK_S))):
                with self.lock:
                    self.step()
            self.cpu_s = time.process_time() - c0

    def step(self) -> None:
        """One 2 ms chunk (under the lock): due commands, the 100 Hz and 25 Hz work, the
        setpoints, two physics steps."""
        t, k = self.t, self.chunk
        dirty = False
        for v in self.vehicles:
            if 0.0 <= v.cfg.cut_at_s <= t and not v.silent.is_set():
                v.silent.set()  # the link is gone: nothing heard, nothing answered
                v.count("link_cut")
            if v.pending:
                due = [p for p in v.pending if p[0] <= t + 1e-9]
                if due:
                    v.pending = [p for p in v.pending if p[0] > t + 1e-9]
                    for _, port, ch, payload in due:
                        try:
                            v.apply(t, port, ch, payload)
                        except (struct.error, IndexError, ValueError):
                            v.count("malformed")
                    dirty = True
        if k % SUPERVISOR_EVERY == 0:
            self._supervise(t)
            dirty = True
        if k % POSITION_EVERY == 0:
            self._mocap(t)
            for v in self.vehicles:
                if v.sv.can_fly:
                    v.high_level_tick(t)
            dirty = True
        if dirty:
            self._setpoints()
        if k % POSITION_EVERY == 0:
            self._position_control()
        advance(CHUNK_STEPS, k * CHUNK_STEPS, self.x, self.f, self.par, self.gains,
                self.mel_gains, self.sp, self.pos_out, self.allowed, self.pids, self.desired,
                self.prev_modes, self.mel, self.ctrl, self.gyro_d, self.gyro_f, self.vbat_f,
                self.vbat, self.pwm, self.est, self.flying_ratio, self.capped, GYRO_COEF)
        self.chunk += 1
        self.t = self.chunk * CHUNK_S
        self._remember()

    def _supervise(self, t: float) -> None:
        for i, v in enumerate(self.vehicles):
            if v.param_value("stop"):
                v.sv = sup.request_emergency_stop(v.sv)
            over_idle = self.flying_ratio[i] > v.fw.idle_thrust
            self.flying_ratio[i] = 0.0
            before = v.sv.state
            v.sv = sup.supervisor_update(v.sv, t, t - v.cmd.timestamp, bool(over_idle))
            if v.sv.state != before:
                v.count(f"to_{v.sv.state}")
            self.par[i, P_CONTROLLER] = self._controller(v)

    def _mocap(self, t: float) -> None:
        for i, v in enumerate(self.vehicles):
            if t + 1e-9 < self.next_mocap[i]:
                continue
            self.next_mocap[i] += 1.0 / v.cfg.mocap_hz
            true = self._true_at(t - v.cfg.pose_latency_ms * 1e-3, i)
            z = estimator.measure(true[None, :], v.cfg.mocap_noise_m, self.rng)
            self.est[i:i + 1] = estimator.correct(self.est[i:i + 1], z, 1.0 / v.cfg.mocap_hz)

    def _true_at(self, when: float, i: int) -> np.ndarray:
        ok = np.nonzero((self.hist_t >= 0) & (self.hist_t <= when + 1e-9))[0]
        if len(ok) == 0:
            return self.x[i, 0:3].copy()
        return self.hist_true[ok[np.argmax(self.hist_t[ok])], i].copy()

    def _setpoints(self) -> None:
        """The stabilizer's setpoint per vehicle: the commander's, blanked when the supervisor
        cannot fly, then supervisorOverrideSetpoint."""
        for i, v in enumerate(self.vehicles):
            sp = v.cmd.sp.copy()
            state = v.sv.state
            if not v.sv.can_fly:
                sp[:] = 0.0
            if state == sup.LEVEL_OUT:
                sp[SP_MODE_X] = MODE_DISABLE
                sp[SP_MODE_ROLL] = sp[SP_MODE_PITCH] = MODE_ABS
                sp[SP_MODE_YAW] = MODE_VELOCITY
                sp[SP_ROLL] = sp[SP_PITCH] = sp[SP_RATE_YAW] = 0.0
            elif not v.sv.motors_allowed:
                sp[:] = 0.0
            self.sp[i] = sp
            self.allowed[i] = 1.0 if v.sv.motors_allowed else 0.0
            z_abs = sp[SP_MODE_Z] != MODE_DISABLE
            if z_abs and not self.z_abs[i]:
                self.integ[i] = 0.0  # the position PIDs start afresh with their mode
            self.z_abs[i] = z_abs

    def _position_control(self) -> None:
        rows = np.nonzero(self.z_abs)[0]
        self.pos_out[~self.z_abs] = 0.0
        if len(rows) == 0:
            return
        xs = np.zeros((len(rows), 12))
        for j, i in enumerate(rows):
            xs[j, 0:6] = self.est[i]
            xs[j, 6:9] = euler(self.x[i, 6:10])
            xs[j, 9:12] = self.x[i, 10:13]
        sp_pos = np.array([self.vehicles[i].cmd.sp_pos for i in rows])
        sp_yaw = np.array([self.vehicles[i].cmd.sp_yaw_rad for i in rows])
        cmd, rates, integ = self.position.command(xs, sp_pos, sp_yaw, self.integ[rows],
                                                  self.n_per_cmd[rows], POSITION_EVERY * CHUNK_S)
        motors_on = self.allowed[rows] != 0
        self.integ[rows] = np.where(motors_on, integ, 0.0)
        self.pos_out[rows, 0] = np.where(motors_on, cmd, 0.0)
        self.pos_out[rows, 1:4] = rates

    def _remember(self) -> None:
        j = (self.chunk - 1) % HISTORY
        self.hist_t[j] = self.t
        self.hist_true[j] = self.x[:, 0:3]
        for i in range(len(self.vehicles)):
            roll, pitch, yaw = euler(self.x[i, 6:10])
            self.hist_log[j, i] = (*self.est[i, 0:3], math.degrees(roll), -math.degrees(pitch),
                                   math.degrees(yaw), self.vbat[i], self.ctrl[i, 0], 0.0)
        if self.trace_path and self.chunk % TRACE_EVERY == 0:
            self.trace_lines.append(json.dumps({"t": round(self.t, 4), "p": {
                str(v.cfg.port): [round(c, 6) for c in self.x[v.row, 0:3]]
                for v in self.vehicles}}))
            if len(self.trace_lines) >= 50:
                self._flush_trace()

    def _flush_trace(self) -> None:
        if self.trace_path and self.trace_lines:
            with open(self.trace_path, "a") as fh:
                fh.write("\n".join(self.trace_lines) + "\n")
            self.trace_lines = []

    # -- what the record says --------------------------------------------------------------
    def state12(self, i: int) -> list[float]:
        """The project's 12-vector of the true state: p, v, roll, pitch, yaw, body rates."""
        return [*self.x[i, 0:6], *euler(self.x[i, 6:10]), *self.x[i, 10:13]]

    def report(self, v: SimulatedCrazyflie) -> dict:
        cfg = dataclasses.asdict(v.cfg)
        return {"config": cfg, "supervisor": v.sv.state, "armed": v.sv.armed,
                "locked": v.sv.locked, "info": self.info(v),
                "transitions": [list(tr) for tr in v.sv.transitions],
                "planner": v.cmd.plan.state, "capped_steps": int(self.capped[v.row]),
                "counts": dict(v.counts), "vbat": float(self.vbat[v.row]),
                "cmd_thrust": float(self.ctrl[v.row, 0])}


def build_configs(args: argparse.Namespace) -> list[VehicleConfig]:
    """The vehicles' configurations from the command line; ValueError naming the field."""
    cfgs = []
    for port, *start in args.vehicle:
        try:
            cfg = VehicleConfig(int(port), tuple(float(c) for c in start))
        except ValueError:
            raise ValueError(f"--vehicle: {port} {' '.join(start)} is not PORT X Y Z") from None
        for name in ("platform", "firmware", "mass_kg", "motor_lag_ms", "pose_latency_ms",
                     "command_latency_ms", "log_latency_ms", "mocap_noise_m", "controller",
                     "vbat", "battery_r_ohm"):
            value = getattr(args, name)
            if value is not None:
                setattr(cfg, name, value)
        cfgs.append(cfg)
    by_port = {c.port: c for c in cfgs}
    if len(by_port) != len(cfgs):
        raise ValueError("--vehicle: two vehicles on one port")
    for port, setting in args.set or []:
        try:
            cfg = by_port[int(port)]
        except (ValueError, KeyError):
            raise ValueError(f"--set: {port} is not a --vehicle port") from None
        apply_setting(cfg, setting)
    for cfg in cfgs:
        try:
            cfg.check()
        except ValueError as e:
            raise ValueError(f"vehicle {cfg.port}: {e}") from None
    return cfgs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicle", nargs=4, action="append", required=True,
                    metavar=("PORT", "X", "Y", "Z"))
    ap.add_argument("--vbat", type=float, help="open-circuit battery voltage (4.1)")
    ap.add_argument("--platform", help="cf21 | cf21kit | cf21bl (cf21)")
    ap.add_argument("--firmware", help="release, e.g. 2026.08 (2026.08)")
    ap.add_argument("--mass-kg", dest="mass_kg", type=float, help="0.027")
    ap.add_argument("--motor-lag-ms", dest="motor_lag_ms", type=float, help="30")
    ap.add_argument("--pose-latency-ms", dest="pose_latency_ms", type=float, help="5")
    ap.add_argument("--command-latency-ms", dest="command_latency_ms", type=float, help="2")
    ap.add_argument("--log-latency-ms", dest="log_latency_ms", type=float, help="3")
    ap.add_argument("--mocap-noise-m", dest="mocap_noise_m", type=float, help="0.0005")
    ap.add_argument("--controller", type=int, help="stabilizer.controller at boot (0)")
    ap.add_argument("--battery-r-ohm", dest="battery_r_ohm", type=float, help="0.1")
    ap.add_argument("--set", nargs=2, action="append", metavar=("PORT", "KEY=VALUE"),
                    help="one vehicle's setting (repeatable)")
    ap.add_argument("--record", help="on exit, the received packets and final states here")
    ap.add_argument("--trace", help="true positions at 50 Hz of simulated time (JSON lines)")
    ap.add_argument("--air", type=int, metavar="PORT",
                    help="the radio's air on this UDP port (0: any), for the vehicles given "
                         "--set PORT radio_channel=C --set PORT radio_address=HEX")
    args = ap.parse_args()
    try:
        cfgs = build_configs(args)
    except ValueError as e:
        ap.error(str(e))
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    if args.trace:
        open(args.trace, "w").close()
    world = World(trace=args.trace, air=None if args.air is None else Air(args.air))
    try:
        for cfg in cfgs:
            world.add(cfg)
    except ValueError as e:
        ap.error(str(e))
    with world:
        air = f", the air on udp port {world.air.port}" if world.air is not None else ""
        print(f"simulated crazyflies on udp ports {[v.port for v in world.vehicles]}{air}: "
              "ready", flush=True)
        done.wait()
    if args.record:
        with open(args.record, "w") as fh:
            for v in world.vehicles:
                for t, port, ch, payload in v.packets:
                    fh.write(json.dumps([v.port, t, port, ch, payload.hex()]) + "\n")
            fh.write(json.dumps({
                "t": world.t, "slipped_s": world.slipped_s, "cpu_s": world.cpu_s,
                "states": {v.port: world.state12(v.row) for v in world.vehicles},
                "vehicles": {v.port: world.report(v) for v in world.vehicles}}) + "\n")
    print(f"simulated {world.t:.2f} s ({world.slipped_s:.3f} s dropped while starved), "
          f"cpu {world.cpu_s:.2f} s ({world.cpu_s / max(world.t, 1e-9):.3f} s per simulated s)",
          file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
