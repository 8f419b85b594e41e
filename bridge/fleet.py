"""Real Crazyflies behind the bridge's vehicle host (feswarm.host.backend.Fleet).

The local controller here is NOT the thesis' LQR or MPC: each Crazyflie flies its position
setpoints with its firmware's own cascaded PID position controller (the commander's
``send_position_setpoint``), and takes off and lands with the firmware's high-level
commander. The thesis' off-board LQR/MPC on hardware is a separate piece of work (rates
mode); what this fleet promises is the same keys, the same safety layer and the same host.

Connects to every robot in parallel (an unreachable one is reported and left out), checks
each before take-off (pose updating, battery), and measures each by cflib's logging of the
on-board estimate or by a motion-capture system (whose poses then also go to the vehicles as
external position).
"""

from __future__ import annotations

import logging
import math
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from feswarm.bridge.crazyflies import Robot
from feswarm.bridge.link import CrazyflieLink, DryRunLink
from feswarm.bridge.mocap import MocapSource
from feswarm.host.backend import Measurement
from feswarm.kernel.scenario import Scenario

log = logging.getLogger("bridge")

PREFLIGHT_S = 2.0  # to see the pose updating and read the battery
POSE_STALE_S = 0.5  # a vehicle whose pose is older is lost: it lands
POSE_SAMPLES_NEEDED = 5
LOCAL_CONTROLLER = "crazyflie-firmware-pid"


@dataclass
class Measured:
    """The newest pose of each robot, written by cflib's (or the mocap's) thread."""

    pos: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    yaw: dict[str, float] = field(default_factory=dict)
    vbat: dict[str, float] = field(default_factory=dict)
    samples: dict[str, int] = field(default_factory=dict)
    updated: dict[str, float] = field(default_factory=dict)  # monotonic time of the last

    def on_pose(self, ident: str, t_ms: float, pos, yaw_rad: float, vbat: float | None) -> None:
        pos = tuple(float(c) for c in pos)
        if not all(math.isfinite(c) for c in (*pos, yaw_rad)):
            return  # not a measurement
        self.pos[ident] = pos
        self.yaw[ident] = yaw_rad
        self.updated[ident] = time.monotonic()
        if vbat is not None:
            self.vbat[ident] = vbat
        self.samples[ident] = self.samples.get(ident, 0) + 1

    def on_vbat(self, ident: str, t_ms: float, pos, yaw_rad: float, vbat: float | None) -> None:
        if vbat is not None:
            self.vbat[ident] = vbat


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


def connect_all(robots: list[Robot], sc: Scenario, opts: LinkOptions) -> dict[str, object]:
    """Open every link in parallel; the unreachable are logged and left out."""
    cache = tempfile.mkdtemp(prefix="feswarm-cflib-")
    if not opts.dry_run:
        import cflib.crtp

        cflib.crtp.init_drivers()

    def open_one(r: Robot):
        if opts.dry_run:
            start = r.initial_position or tuple(sc.vehicle(r.id).initial[:2]) + (0.0,)
            link = DryRunLink(r.id, start, sys.stdout)
        else:
            link = CrazyflieLink(r.id, r.uri, cache)
        link.open(opts.connect_timeout_s)
        return link

    links = {}
    with ThreadPoolExecutor(max_workers=len(robots)) as pool:
        futures = {r.id: pool.submit(open_one, r) for r in robots}
        for ident, fut in futures.items():
            try:
                links[ident] = fut.result()
                log.info("%s connected", ident)
            except Exception as e:  # noqa: BLE001 - one bad robot must not stop the others
                log.error("%s left out: %s", ident, e)
    return links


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

    def __init__(self, sc: Scenario, links: dict, opts: LinkOptions) -> None:
        self.sc, self.links, self.opts = sc, dict(links), opts
        self.measured = Measured()
        self.mocap: MocapSource | None = None
        self.land_deadline: dict[str, float] = {}  # monotonic time each landing is done by
        self.killed = False
        self.ids: list[str] = list(self.links)

    def start_measuring(self) -> None:
        """Pose source: the on-board estimate by cflib logging, or the motion-capture
        system (whose poses also go to the vehicles as external position)."""
        m = self.measured
        period_ms = max(10, int(round(1000 / self.opts.pose_hz)))
        if self.opts.mocap:
            self.mocap = MocapSource(self.opts.mocap, self.opts.mocap_host, list(self.links),
                                     m.on_pose, forward={i: link.send_extpos
                                                         for i, link in self.links.items()})
            self.mocap.start()
        for link in self.links.values():
            link.start_pose_log(period_ms, m.on_pose if self.mocap is None else m.on_vbat)

    def preflight(self) -> dict[str, str]:
        """Every vehicle's pose must be updating and its battery charged: the refused ones
        and why; they are left out of the fleet and their links closed."""
        m = self.measured
        deadline = time.monotonic() + PREFLIGHT_S
        while time.monotonic() < deadline and any(
                m.samples.get(i, 0) < POSE_SAMPLES_NEEDED for i in self.links):
            time.sleep(0.05)  # polling cflib's log callbacks, bounded by the deadline
        refused = {}
        for i in list(self.links):
            why = preflight_failure(m.samples.get(i, 0), m.vbat.get(i), self.opts.min_vbat)
            if why:
                refused[i] = why
                if self.mocap is not None:
                    self.mocap.drop(i)
                self.links.pop(i).close()
        self.ids = list(self.links)
        self.start = np.array([self.sc.vehicle(i).initial for i in self.ids]).reshape(-1, 3)
        return refused

    def local_controller(self, uav: str) -> str:
        return LOCAL_CONTROLLER

    def measure(self) -> Measurement:
        m, now = self.measured, time.monotonic()
        pos = np.array([m.pos.get(i, tuple(self.start[j])) for j, i in enumerate(self.ids)],
                       dtype=float).reshape(-1, 3)
        rpy = np.zeros_like(pos)
        rpy[:, 2] = [m.yaw.get(i, 0.0) for i in self.ids]
        age = np.array([now - m.updated.get(i, -np.inf) for i in self.ids])
        return Measurement(pos, np.zeros_like(pos), rpy, age <= POSE_STALE_S, age)

    def noise(self, shape: tuple[int, ...]) -> NDArray:
        return np.zeros(shape)

    def take_off(self, estop: threading.Event) -> bool:
        for i in self.ids:
            self.links[i].takeoff(float(self.sc.vehicle(i).initial[2]), self.opts.takeoff_s)
        log.info("taking off %s in %.1f s", self.ids, self.opts.takeoff_s)
        # The high-level commander's take-off; an emergency stop is heard meanwhile.
        return not estop.wait(self.opts.takeoff_s + 0.5)

    def fly(self, sp_pos: NDArray, sp_yaw: NDArray, flying: NDArray, dt: float) -> None:
        for j, i in enumerate(self.ids):
            if flying[j]:
                self.links[i].send_position(tuple(sp_pos[j]), float(sp_yaw[j]))
            else:
                self.land([j])  # the high-level commander lands at the same speed

    def land(self, rows: list[int]) -> list[int]:
        """Hand vehicles back to the high-level commander to land, each once."""
        started = []
        for j in rows:
            i = self.ids[j]
            if i in self.land_deadline or self.killed:
                continue
            z = max(float(self.measured.pos.get(i, self.start[j])[2]), 0.0)
            duration = max(z / self.sc.safety.land_speed_mps, 1.0)
            self.links[i].hand_back_and_land(duration)
            self.land_deadline[i] = time.monotonic() + duration + 0.5
            started.append(j)
        return started

    def kill(self) -> bool:
        for i in self.ids:
            self.links[i].stop_motors()
        self.killed = True
        return True

    def landed(self) -> bool:
        return len(self.land_deadline) == len(self.ids)

    def finish(self) -> None:
        """Close no link before its vehicle is down: cflib's close sends a zero-thrust
        setpoint, which would stop the motors mid-air. A second Ctrl-C cuts this short."""
        if self.land_deadline and not self.killed:
            time.sleep(max(0.0, max(self.land_deadline.values()) - time.monotonic()))

    def close(self) -> None:
        for link in self.links.values():
            link.close()

    def counters(self) -> dict[str, int]:
        return {"flying": len(self.ids)}
