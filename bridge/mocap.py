"""Poses from a motion-capture system through the ``motioncapture`` package (Vicon,
OptiTrack, Qualisys, VRPN), one rigid body per robot, named as the robot.

Each frame's position is reported as the measurement and forwarded to the vehicle as external
pose (position and orientation quaternion), which its on-board estimator fuses: with the
orientation the Kalman filter observes the yaw too, which rates mode's controller needs for its
heading frame (a frame whose orientation is not finite goes as external position only).
``motioncapture`` is imported only when used (``pip install motioncapture``): it is the edge
to the cameras.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable

log = logging.getLogger("bridge")


def yaw_of_quaternion(w: float, x: float, y: float, z: float) -> float:
    """Heading (rad) of a unit quaternion, ZYX convention."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class MocapSource:
    def __init__(self, kind: str, host: str, names: list[str],
                 on_pose: Callable[[str, float, tuple, float, float | None], None], *,
                 forward: dict[str, Callable[[tuple, tuple | None], None]],
                 connect=None, on_frame: Callable[[], None] | None = None) -> None:
        self.kind, self.host, self.names = kind, host, set(names)
        self.on_frame = on_frame  # after each frame's bodies are in: the bridge's tick
        self.on_pose, self.forward = on_pose, forward
        self._connect = connect  # tests pass a stand-in for motioncapture.connect
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="mocap")

    def start(self) -> None:
        if self._connect is None:
            try:
                import motioncapture
            except ImportError:
                raise RuntimeError("--mocap needs the motioncapture package: "
                                   "pip install motioncapture") from None
            self._connect = motioncapture.connect
        self.mc = self._connect(self.kind, {"hostname": self.host})
        self._thread.start()

    def drop(self, name: str) -> None:
        """Stop reporting and forwarding ``name`` (a robot left out after pre-flight)."""
        self.names.discard(name)
        self.forward.pop(name, None)

    def _run(self) -> None:
        frame = 0
        failed: set[str] = set()
        self.frame_errors = 0
        while not self._stop.is_set():
            try:
                self.mc.waitForNextFrame()
                bodies = list(self.mc.rigidBodies.items())
            except Exception as e:  # noqa: BLE001 - a camera hiccup must not end the feed
                self.frame_errors += 1
                if self.frame_errors == 1:
                    log.error("motion capture: %s (further errors counted, not logged)", e)
                continue
            frame += 1
            self._bodies(frame, bodies, failed)
            if self.on_frame is not None:
                self.on_frame()

    def _bodies(self, frame: int, bodies, failed: set[str]) -> None:
        for name, body in bodies:
            if name not in self.names:
                continue
            try:
                pos = tuple(float(c) for c in body.position)
                if not all(math.isfinite(c) for c in pos):
                    continue  # an occluded body: no measurement this frame
                q = body.rotation
                self.on_pose(name, frame, pos, yaw_of_quaternion(q.w, q.x, q.y, q.z), None)
                forward = self.forward.get(name)
                if forward is not None:
                    quat = tuple(float(c) for c in (q.x, q.y, q.z, q.w))
                    forward(pos, quat if all(map(math.isfinite, quat)) else None)
            except Exception as e:  # noqa: BLE001 - one body's error spares the others
                if name not in failed:
                    failed.add(name)
                    log.error("motion capture, %s: %s", name, e)

    def stop(self) -> None:
        self._stop.set()
