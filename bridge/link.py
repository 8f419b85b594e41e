"""One Crazyflie behind cflib, with the verbs the bridge needs and units in their names.

Connect in ``open``, never in the constructor. Every command is non-blocking (cflib queues the
packet and returns). Positions are metres in the world frame, yaw is radians here and degrees
on the wire, as cflib's ``send_position_setpoint`` wants.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

log = logging.getLogger("bridge")

#: Variables of the pose log block: the on-board estimate (fed by extpos when a motion-capture
#: system is used) and the battery voltage.
POSE_LOG = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.yaw",
            "pm.vbat")

PoseCallback = Callable[[str, float, tuple[float, float, float], float, float], None]


class CrazyflieLink:
    """cflib's Crazyflie for one robot."""

    def __init__(self, ident: str, uri: str, cache_dir: str) -> None:
        self.ident, self.uri, self.cache_dir = ident, uri, cache_dir
        self.cf = None
        self._connected = threading.Event()
        self._failed: str | None = None
        self._log_config = None

    def open(self, timeout_s: float) -> None:
        """Connect; raises ConnectionError naming the robot and its URI on failure or timeout.

        cflib's UDP link has no timeouts of its own (a lost reply hangs the connect), hence
        the wait here."""
        from cflib.crazyflie import Crazyflie

        self.cf = Crazyflie(rw_cache=self.cache_dir)
        self.cf.connected.add_callback(lambda uri: self._connected.set())
        self.cf.connection_failed.add_callback(self._on_failed)
        self.cf.open_link(self.uri)
        if not self._connected.wait(timeout_s) or self._failed:
            why = self._failed or f"no answer within {timeout_s:.0f} s"
            self.close()
            raise ConnectionError(f"{self.ident} at {self.uri}: {why}")

    def _on_failed(self, uri: str, msg: str) -> None:
        self._failed = msg
        self._connected.set()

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

        lc.data_received_cb.add_callback(cb)
        self.cf.log.add_config(lc)
        lc.start()
        self._log_config = lc

    def takeoff(self, height_m: float, duration_s: float) -> None:
        """High-level take-off to ``height_m`` in ``duration_s``. Non-blocking."""
        self.cf.high_level_commander.takeoff(height_m, duration_s)

    def send_position(self, pos: tuple[float, float, float], yaw_rad: float) -> None:
        """Stream one position setpoint (low-level commander). Non-blocking."""
        self.cf.commander.send_position_setpoint(pos[0], pos[1], pos[2], math.degrees(yaw_rad))

    def send_extpos(self, pos: tuple[float, float, float]) -> None:
        """External position from a motion-capture system, fused by the on-board estimator."""
        self.cf.extpos.send_extpos(*pos)

    def hand_back_and_land(self, duration_s: float) -> None:
        """Stop streaming (notify-stop, so the firmware hands control back to the high-level
        commander), then land in ``duration_s``. Non-blocking."""
        self.cf.commander.send_notify_setpoint_stop()
        self.cf.high_level_commander.land(0.0, duration_s)

    def stop_motors(self) -> None:
        """Emergency: motors off now (the vehicle falls). Non-blocking."""
        self.cf.commander.send_stop_setpoint()
        self.cf.supervisor.send_emergency_stop()  # legacy firmware: the localization port

    def close(self) -> None:
        cf, self.cf = self.cf, None
        if cf is not None:
            try:
                if self._log_config is not None:
                    self._log_config.stop()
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

    def open(self, timeout_s: float) -> None:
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

    def send_extpos(self, pos) -> None:
        self._say(f"extpos ({pos[0]:.3f}, {pos[1]:.3f}, {pos[2]:.3f}) m")

    def hand_back_and_land(self, duration_s: float) -> None:
        self._say(f"notify setpoint stop; high-level land in {duration_s:.1f} s")
        self.pos = (self.pos[0], self.pos[1], 0.0)

    def stop_motors(self) -> None:
        self._say("stop motors (emergency)")

    def close(self) -> None:
        if not self._stop.is_set():
            self._stop.set()
            self._say("disconnect")
