"""No radio: a link that prints every command it would send and reports the commanded
position as the measured pose (``feswarm bridge --dry-run``)."""

from __future__ import annotations

import math
import struct
import threading
import time

from feswarm.bridge.link import ARM_S, PLATFORM_S, AttitudeCallback, PoseCallback
from feswarm.bridge.platforms import Platform
from feswarm.bridge.radio import LinkStats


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

    def rename(self, ident: str) -> None:
        self.ident = ident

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
