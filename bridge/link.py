"""One Crazyflie behind cflib, with the verbs the bridge needs and units in their names.

Connect in ``open``, never in the constructor. A command is not non-blocking: over UDP cflib
queues the packet and returns, but its radio driver keeps a one-packet out queue per link and
``send_packet`` waits (up to 2 s) while the link is busy; the fleet therefore sends the
streamed commands (setpoints, external poses) from one sender per dongle
(feswarm.bridge.senders), never from the run's tick. Positions are metres in the world frame,
yaw is radians here and degrees on the wire, as cflib's ``send_position_setpoint`` wants.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Callable

from feswarm.bridge.platforms import Platform
from feswarm.bridge.radio import LinkStats

log = logging.getLogger("bridge")

#: Variables of the pose log block: the on-board estimate (fed by extpos when a motion-capture
#: system is used) and the battery voltage.
POSE_LOG = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.yaw",
            "pm.vbat")
#: Rates mode: the whole pose (24 bytes of a log block's 26), the battery in a slower block.
STATE_LOG = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.roll",
             "stateEstimate.pitch", "stateEstimate.yaw")
VBAT_LOG_MS = 100
#: Rates mode, beside the battery: the thrust the firmware's own controller commands (its
#: 16-bit units), which is the hover command while its PID hovers after take-off.
CMD_THRUST = "controller.cmd_thrust"
PARAM_CONFIRM_S = 2.0
PLATFORM_S = 2.0  # the platform service's answers
ARM_S = 1.0  # an arming request's confirmation (the supervisor's state bitfield)
#: crazyflie-firmware platformservice.c: port 13, channel 1 (version commands).
PORT_PLATFORM, VERSION_CHANNEL = 0x0D, 1
GET_FIRMWARE_VERSION, GET_DEVICE_TYPE_NAME = 1, 2
PORT_COMMANDER_GENERIC = 0x07

PoseCallback = Callable[[str, float, tuple[float, float, float], float, float], None]
AttitudeCallback = Callable[[str, float, float], None]


#: cflib's parameter struct types (ParamTocElement.types) by name, for messages.
PARAM_TYPES = {"<B": "uint8", "<H": "uint16", "<L": "uint32", "<Q": "uint64", "<b": "int8",
               "<h": "int16", "<i": "int32", "<q": "int64", "<e": "FP16", "<f": "float",
               "<d": "double"}


def held_value(pytype: str, value: float) -> str:
    """``value`` as a parameter of struct type ``pytype`` holds it, as cflib reports it
    (``str`` of the unpacked value: a float32 ``1e-3`` reads back 0.0010000000474974513)."""
    v = float(value) if pytype in ("<f", "<d", "<e") else int(value)
    return str(struct.unpack(pytype, struct.pack(pytype, v))[0])


def param_value_problem(pytype: str | None, read_only: bool, value: float) -> str | None:
    """Why ``value`` cannot be written to a parameter of struct type ``pytype`` (None: not
    in the TOC), or None."""
    if pytype is None:
        return "not in the vehicle's parameter TOC"
    if read_only:
        return "read-only on the vehicle"
    if pytype not in ("<f", "<d", "<e") and float(value) != int(value):
        return f"{value} is not an integer (the vehicle's type is {PARAM_TYPES[pytype]})"
    try:
        held_value(pytype, value)
    except (struct.error, OverflowError):
        return f"{value} is out of range of the vehicle's type ({PARAM_TYPES[pytype]})"
    return None


class CrazyflieLink:
    """cflib's Crazyflie for one robot."""

    def __init__(self, ident: str, uri: str, cache_dir: str) -> None:
        self.ident, self.uri, self.cache_dir = ident, uri, cache_dir
        self.cf = None
        self._connected = threading.Event()
        self._failed: str | None = None
        self._log_configs: list = []
        self.lost = False  # cflib saw the link go
        self.answered = threading.Event()  # its first packet came (cflib's link_established)
        self._values_read = threading.Event()  # every parameter's value read once
        self.stats = LinkStats()

    def open(self, timeout_s: float) -> None:
        """Connect; raises ConnectionError naming the robot and its URI on failure or timeout.

        cflib's UDP link has no timeouts of its own (a lost reply hangs the connect), hence
        the wait here."""
        from cflib.crazyflie import Crazyflie

        self.cf = Crazyflie(rw_cache=self.cache_dir)
        self.stats.attach(self.cf)
        self.cf.link_established.add_callback(lambda uri: self.answered.set())
        self.cf.connected.add_callback(lambda uri: self._connected.set())
        self.cf.fully_connected.add_callback(lambda uri: self._values_read.set())
        self.cf.connection_failed.add_callback(self._on_failed)
        self.cf.connection_lost.add_callback(self._on_lost)
        self.cf.open_link(self.uri)
        if not self._connected.wait(timeout_s) or self._failed:
            why = self._failed or f"no answer within {timeout_s:.0f} s"
            self.close()
            raise ConnectionError(f"{self.ident} at {self.uri}: {why}")

    def _on_failed(self, uri: str, msg: str) -> None:
        self._failed = msg
        self._connected.set()

    def _on_lost(self, uri: str, msg: str) -> None:
        self.lost = True
        log.error("%s: link lost: %s", self.ident, msg)

    def start_pose_log(self, period_ms: int, on_pose: PoseCallback) -> None:
        """Stream the on-board pose estimate and battery: ``on_pose(id, t_ms, pos, yaw_rad,
        vbat)`` on cflib's thread, every ``period_ms``."""
        from cflib.crazyflie.log import LogConfig

        lc = LogConfig(name="feswarm-pose", period_in_ms=period_ms)
        for var in POSE_LOG:
            lc.add_variable(var, "float")

        def cb(ts, data, conf):
            pos = (data["stateEstimate.x"], data["stateEstimate.y"], data["stateEstimate.z"])
            on_pose(self.ident, ts, pos, math.radians(data["stateEstimate.yaw"]),
                    data["pm.vbat"])

        self._start_log(lc, cb)

    def start_state_log(self, period_ms: int, on_pose: PoseCallback | None,
                        on_attitude: AttitudeCallback, on_vbat: PoseCallback,
                        on_cmd_thrust: Callable[[str, float], None] | None = None) -> None:
        """Rates mode: stream the on-board estimate's position (to ``on_pose``, unless None:
        a motion-capture system gives it) and attitude (``on_attitude(id, roll_rad,
        pitch_rad)``, pitch in the body frame: the firmware logs it inverted) every
        ``period_ms``, and the battery (``on_vbat``) and the firmware controller's thrust
        command (``on_cmd_thrust(id, command)``, where the TOC has it) every VBAT_LOG_MS."""
        from cflib.crazyflie.log import LogConfig

        lc = LogConfig(name="feswarm-state", period_in_ms=period_ms)
        for var in STATE_LOG:
            lc.add_variable(var, "float")

        def cb(ts, data, conf):
            on_attitude(self.ident, math.radians(data["stateEstimate.roll"]),
                        -math.radians(data["stateEstimate.pitch"]))
            if on_pose is not None:
                pos = (data["stateEstimate.x"], data["stateEstimate.y"],
                       data["stateEstimate.z"])
                on_pose(self.ident, ts, pos, math.radians(data["stateEstimate.yaw"]), None)

        self._start_log(lc, cb)
        vb = LogConfig(name="feswarm-vbat", period_in_ms=VBAT_LOG_MS)
        vb.add_variable("pm.vbat", "float")
        thrust = (on_cmd_thrust is not None
                  and self.cf.log.toc.get_element_by_complete_name(CMD_THRUST) is not None)
        if thrust:
            vb.add_variable(CMD_THRUST, "float")

        def slow(ts, data, conf):
            on_vbat(self.ident, ts, (0.0, 0.0, 0.0), 0.0, data["pm.vbat"])
            if thrust:
                on_cmd_thrust(self.ident, data[CMD_THRUST])

        self._start_log(vb, slow)

    def _start_log(self, lc, cb) -> None:
        lc.data_received_cb.add_callback(cb)
        self.cf.log.add_config(lc)
        lc.start()
        self._log_configs.append(lc)

    def param_problems(self, values: dict[str, float]) -> list[tuple[str, str]]:
        """Each of ``values`` that cannot be written to this vehicle (a name its parameter
        TOC lacks, a read-only one, a value its type cannot hold) and why: all of them, so
        that one look at the log mends the file. Needs the TOC: after ``open``."""
        problems = []
        for name, v in values.items():
            el = self.cf.param.toc.get_element_by_complete_name(name)
            why = param_value_problem(
                None if el is None else el.pytype,
                el is not None and el.access == el.RO_ACCESS, v)
            if why:
                problems.append((name, why))
        return problems

    def set_params(self, values: dict[str, float]) -> bool:
        """Write firmware parameters and wait (at most PARAM_CONFIRM_S) until the vehicle
        has confirmed every one, as the value its type holds: whether it did."""
        confirmed = threading.Event()
        # cflib reads every parameter's value after ``connected``, in the background; a
        # value read there that equals the one wanted (stabModeYaw is RATE by default) would
        # pass for a confirmation of a write still in the queue: the reads first.
        if not self._values_read.wait(PARAM_CONFIRM_S):
            log.warning("%s: the parameters' values were not all read within %.0f s",
                        self.ident, PARAM_CONFIRM_S)
        toc = self.cf.param.toc
        wanted = {name: held_value(toc.get_element_by_complete_name(name).pytype, v)
                  for name, v in values.items()}
        pending = dict(wanted)  # emptied by cflib's thread as the confirmations come

        def updated(name: str, value: str) -> None:
            if pending.get(name) == str(value).strip():
                pending.pop(name, None)
                if not pending:
                    confirmed.set()

        for name in values:
            group, var = name.split(".")
            self.cf.param.add_update_callback(group=group, name=var, cb=updated)
        for name, v in values.items():
            self.cf.param.set_value(name, wanted[name])
        ok = confirmed.wait(PARAM_CONFIRM_S)
        for name in values:
            group, var = name.split(".")
            self.cf.param.remove_update_callback(group=group, name=var, cb=updated)
        return ok

    def param_value(self, name: str) -> str | None:
        """A parameter's value as cflib read it after connect (None: no such parameter, or
        not read within PARAM_CONFIRM_S). cflib reads the values in the background after
        ``connected``: waited for, as ``set_params`` does."""
        self._values_read.wait(PARAM_CONFIRM_S)
        group, _, var = name.partition(".")
        return self.cf.param.values.get(group, {}).get(var)

    def read_platform(self, timeout_s: float = PLATFORM_S) -> Platform | str:
        """What the vehicle says it is: its platform service's device type name and firmware
        version (crazyflie-firmware platformservice.c, version commands 2 and 1; cflib asks
        only for the protocol version), or why it could not be read."""
        from cflib.crtp.crtpstack import CRTPPacket

        answers: dict[int, str] = {}
        done = threading.Event()

        def on_platform(pk) -> None:
            if pk.channel == VERSION_CHANNEL and pk.data and pk.data[0] in (
                    GET_FIRMWARE_VERSION, GET_DEVICE_TYPE_NAME):
                answers[pk.data[0]] = bytes(pk.data[1:]).split(b"\0")[0].decode(
                    "ascii", "replace")
                if len(answers) == 2:
                    done.set()

        self.cf.add_port_callback(PORT_PLATFORM, on_platform)
        try:
            for cmd in (GET_FIRMWARE_VERSION, GET_DEVICE_TYPE_NAME):
                pk = CRTPPacket()
                pk.set_header(PORT_PLATFORM, VERSION_CHANNEL)
                pk.data = bytes([cmd])
                self.cf.send_packet(pk)
            if not done.wait(timeout_s):
                missing = [n for c, n in ((GET_FIRMWARE_VERSION, "firmware version"),
                                          (GET_DEVICE_TYPE_NAME, "device type"))
                           if c not in answers]
                return f"no answer to the platform service's {' and '.join(missing)} " \
                       f"within {timeout_s:g} s"
        finally:
            self.cf.remove_port_callback(PORT_PLATFORM, on_platform)
        return Platform(answers[GET_DEVICE_TYPE_NAME], answers[GET_FIRMWARE_VERSION],
                        int(self.cf.platform.get_protocol_version()))

    def arm(self, do_arm: bool = True, timeout_s: float = ARM_S) -> bool:
        """Ask the supervisor to arm (or disarm) and wait for its state bitfield to say so,
        and, arming, that it can fly (cflib's supervisor; CRTP protocol >= 12, else cflib's
        legacy platform-port request): whether it did."""
        sup = self.cf.supervisor
        sup.send_arming_request(do_arm)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            # Blocking reads of the bitfield, at most 0.2 s each. Armed is not yet ready: a
            # platform that spins its motors up (the Arming state) refuses a take-off until
            # it can fly.
            if sup.is_armed == do_arm and (not do_arm or sup.can_fly):
                return True
        return False

    def can_fly(self, timeout_s: float = ARM_S) -> bool | None:
        """Wait until the supervisor says the vehicle can fly (a vehicle that arms itself is
        not ready for a moment after boot, and again when its supervisor disarms an idle
        vehicle and re-arms it): whether it did; None where the firmware has no supervisor
        port (CRTP protocol < 12) to ask."""
        if self.cf.platform.get_protocol_version() < 12:
            return None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.cf.supervisor.can_fly:  # a blocking read of the bitfield, at most 0.2 s
                return True
        return False

    def send_rates(self, payload: bytes) -> None:
        """One generic MANUAL setpoint, rate flag set (feswarm.bridge.rates
        .manual_rate_setpoint). May block while the radio link's one-packet queue is full:
        call it from the vehicle's sender (feswarm.bridge.senders)."""
        from cflib.crtp.crtpstack import CRTPPacket

        pk = CRTPPacket()
        pk.set_header(PORT_COMMANDER_GENERIC, 0)
        pk.data = payload
        self.cf.send_packet(pk)

    def takeoff(self, height_m: float, duration_s: float) -> None:
        """High-level take-off to ``height_m`` in ``duration_s``. May block (see above)."""
        self.cf.high_level_commander.takeoff(height_m, duration_s)

    def send_position(self, pos: tuple[float, float, float], yaw_rad: float) -> None:
        """Stream one position setpoint (low-level commander). May block (see above)."""
        self.cf.commander.send_position_setpoint(pos[0], pos[1], pos[2], math.degrees(yaw_rad))

    def send_extpos(self, pos: tuple[float, float, float],
                    quat: tuple[float, float, float, float] | None = None) -> None:
        """External position from a motion-capture system, fused by the on-board estimator;
        with its orientation (x, y, z, w) as external pose, so that the Kalman filter's yaw
        is observed too."""
        if quat is None:
            self.cf.extpos.send_extpos(*pos)
        else:
            self.cf.extpos.send_extpose(*pos, *quat)

    def hand_back_and_land(self, duration_s: float) -> None:
        """Stop streaming (notify-stop, so the firmware hands control back to the high-level
        commander), then land in ``duration_s``. May block (see above)."""
        self.cf.commander.send_notify_setpoint_stop()
        self.cf.high_level_commander.land(0.0, duration_s)

    def stop_motors(self) -> None:
        """Emergency: motors off now (the vehicle falls). May block (see above)."""
        self.cf.commander.send_stop_setpoint()
        self.cf.supervisor.send_emergency_stop()  # legacy firmware: the localization port

    def close(self) -> None:
        cf, self.cf = self.cf, None
        if cf is not None:
            try:
                for lc in self._log_configs:
                    lc.stop()
                cf.close_link()
            except Exception as e:  # noqa: BLE001 - closing must not mask the real error
                log.warning("%s: closing the link: %s", self.ident, e)


class DryRunLink:
    """No radio: prints every command it would send, and reports the commanded position as
    the measured pose (a vehicle that tracks perfectly), so the whole chain runs."""

    def __init__(self, ident: str, start: tuple[float, float, float], out) -> None:
        self.ident, self.out = ident, out
        self.pos = start
        self.yaw = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._streamed = 0
        self._last_print = 0.0

    lost = False

    def open(self, timeout_s: float) -> None:
        self.answered = threading.Event()
        self.answered.set()
        self.stats = LinkStats()  # no packets: zeros
        self._say("connect (dry run, no radio)")

    def _say(self, what: str) -> None:
        print(f"[dry-run] {self.ident}: {what}", file=self.out, flush=True)

    def start_pose_log(self, period_ms: int, on_pose: PoseCallback) -> None:
        def run():
            t0 = time.monotonic()
            while not self._stop.wait(period_ms / 1e3):
                on_pose(self.ident, int((time.monotonic() - t0) * 1e3), self.pos, self.yaw, 4.2)

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def start_state_log(self, period_ms: int, on_pose: PoseCallback | None,
                        on_attitude: AttitudeCallback, on_vbat: PoseCallback,
                        on_cmd_thrust=None) -> None:
        """Rates mode: no vehicle flies the rates, so the pose stays where the last
        position command put it, level."""
        def pose(ident, t_ms, pos, yaw, vbat):
            on_attitude(ident, 0.0, 0.0)
            (on_pose or on_vbat)(ident, t_ms, pos, yaw, vbat)
            on_vbat(ident, t_ms, pos, yaw, vbat)

        self.start_pose_log(period_ms, pose)

    def param_problems(self, values: dict[str, float]) -> list[tuple[str, str]]:
        return []  # no vehicle, no TOC: every parameter is taken as it is

    def set_params(self, values: dict[str, float]) -> bool:
        self._say("set parameters " + ", ".join(f"{k} = {v}" for k, v in values.items()))
        return True

    def param_value(self, name: str) -> str | None:
        return None

    def read_platform(self, timeout_s: float = PLATFORM_S) -> Platform | str:
        """No vehicle: a Crazyflie 2.1 on the newest release the bridge knows."""
        from feswarm.bridge.platforms import CF21, NEW_RELEASES
        return Platform(CF21, NEW_RELEASES[-1], 12)

    def arm(self, do_arm: bool = True, timeout_s: float = ARM_S) -> bool:
        self._say("arm" if do_arm else "disarm")
        return True

    def can_fly(self, timeout_s: float = ARM_S) -> bool | None:
        return None

    def send_rates(self, payload: bytes) -> None:
        _, roll, pitch, yawrate, thrust, _ = struct.unpack("<BfffHB", payload)
        self._streamed += 1
        now = time.monotonic()
        if now - self._last_print >= 1.0:
            self._say(f"rates setpoint roll {roll:.1f} pitch {pitch:.1f} yawrate "
                      f"{yawrate:.1f} deg/s (wire), thrust {thrust} [{self._streamed} "
                      "streamed]")
            self._last_print = now

    def takeoff(self, height_m: float, duration_s: float) -> None:
        self._say(f"high-level takeoff to {height_m:.2f} m in {duration_s:.1f} s")
        self.pos = (self.pos[0], self.pos[1], height_m)

    def send_position(self, pos, yaw_rad: float) -> None:
        self.pos, self.yaw = tuple(pos), yaw_rad
        self._streamed += 1
        now = time.monotonic()
        if now - self._last_print >= 1.0:  # one line a second, not fifty
            self._say(f"position setpoint ({pos[0]:.3f}, {pos[1]:.3f}, {pos[2]:.3f}) m, "
                      f"yaw {math.degrees(yaw_rad):.1f} deg [{self._streamed} streamed]")
            self._last_print = now

    def send_extpos(self, pos, quat=None) -> None:
        self._say(f"ext{'pos' if quat is None else 'pose'} ({pos[0]:.3f}, {pos[1]:.3f}, "
                  f"{pos[2]:.3f}) m")

    def hand_back_and_land(self, duration_s: float) -> None:
        self._say(f"notify setpoint stop; high-level land in {duration_s:.1f} s")
        self.pos = (self.pos[0], self.pos[1], 0.0)

    def stop_motors(self) -> None:
        self._say("stop motors (emergency)")

    def close(self) -> None:
        if not self._stop.is_set():
            self._stop.set()
            self._say("disconnect")
