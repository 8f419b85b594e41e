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
import threading
import time
from collections.abc import Callable
from typing import Any

from feswarm.bridge.params import held_value, param_value_problem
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


def crtp_header(port: int, channel: int) -> int:
    """A CRTP packet's header byte of ``port`` and ``channel``, for cflib's CRTPPacket
    constructor (which sets the two legacy bits itself, as its ``set_header`` does)."""
    return (port & 0x0F) << 4 | (channel & 0x03)


def log_block(name: str, period_ms: int, variables: tuple[str, ...]):
    """A cflib log block of float ``variables`` every ``period_ms``."""
    from cflib.crazyflie.log import LogConfig

    lc = LogConfig(name=name, period_in_ms=period_ms)
    for var in variables:
        lc.add_variable(var, "float")
    return lc


class CrazyflieLink:
    """cflib's Crazyflie for one robot."""

    def __init__(self, ident: str, uri: str, cache_dir: str) -> None:
        self.ident, self.uri, self.cache_dir = ident, uri, cache_dir
        self.cf: Any = None  # cflib's Crazyflie, from ``open`` to ``close``
        self._connected = threading.Event()
        self._failed: str | None = None
        self._log_configs: list = []
        self.lost = False  # cflib saw the link go
        self.answered = threading.Event()  # its first packet came (cflib's link_established)
        self._values_read = threading.Event()  # every parameter's value read once
        self.stats = LinkStats(f"{ident} ({uri})")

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

    def rename(self, ident: str) -> None:
        """The vehicle's id from now on (feswarm.bridge.vehicle: a swap), for its log."""
        self.ident = ident

    def _on_failed(self, uri: str, msg: str) -> None:
        self._failed = msg
        self._connected.set()

    def _on_lost(self, uri: str, msg: str) -> None:
        self.lost = True
        log.error("%s: link lost: %s", self.ident, msg)

    def start_pose_log(self, period_ms: int, on_pose: PoseCallback) -> None:
        """Stream the on-board pose estimate and battery: ``on_pose(id, t_ms, pos, yaw_rad,
        vbat)`` on cflib's thread, every ``period_ms``."""
        lc = log_block("feswarm-pose", period_ms, POSE_LOG)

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
        lc = log_block("feswarm-state", period_ms, STATE_LOG)

        def cb(ts, data, conf):
            on_attitude(self.ident, math.radians(data["stateEstimate.roll"]),
                        -math.radians(data["stateEstimate.pitch"]))
            if on_pose is not None:
                pos = (data["stateEstimate.x"], data["stateEstimate.y"],
                       data["stateEstimate.z"])
                on_pose(self.ident, ts, pos, math.radians(data["stateEstimate.yaw"]), None)

        self._start_log(lc, cb)
        thrust = (on_cmd_thrust is not None
                  and self.cf.log.toc.get_element_by_complete_name(CMD_THRUST) is not None)
        vb = log_block("feswarm-vbat", VBAT_LOG_MS,
                       ("pm.vbat", CMD_THRUST) if thrust else ("pm.vbat",))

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
        for name in values:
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
                self.cf.send_packet(CRTPPacket(crtp_header(PORT_PLATFORM, VERSION_CHANNEL),
                                               bytes([cmd])))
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

        self.cf.send_packet(CRTPPacket(crtp_header(PORT_COMMANDER_GENERIC, 0), payload))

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


def __getattr__(name: str):
    """``DryRunLink`` moved to feswarm.bridge.dry_run; an import from here still finds it."""
    if name == "DryRunLink":
        from feswarm.bridge.dry_run import DryRunLink
        return DryRunLink
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
