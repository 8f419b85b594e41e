"""One robot as the bridge flies it: its link, its measurement track, its flight's state.

A ``Vehicle`` is a record per robot, whether it flies a slot, waits on the ground as a spare
or was retired from its slot by a swap: a swap re-binds the spare's record to the slot
(``bind``) and renames the slot's former one (``retire``), so that everything measured and
set on a vehicle (its poses, its rigid body, its thrust map, what is put back at close)
follows it without a table to rename. The record is mutated only through its own methods;
cflib's (or the motion-capture) threads write its ``Track``.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from feswarm.bridge.crazyflies import Robot
from feswarm.bridge.platforms import Platform, ThrustMap
from feswarm.bridge.radio import CommandLatency, FlightWindow
from feswarm.bridge.rates import filtered_velocity
from numpy.typing import NDArray

TIMESTAMP_WRAP = 1 << 24  # cflib's log timestamps: 24-bit milliseconds
CMD_THRUST_KEEP = 200  # thrust commands kept (the hover's window needs far fewer)


class Track:
    """The newest measurement of one vehicle, written by cflib's (or the mocap's) thread.

    Its callbacks keep the link's signatures (``feswarm.bridge.link.PoseCallback``...); the
    id they are called with is the link's and is not needed: the track is the vehicle's."""

    def __init__(self) -> None:
        self.pos: tuple[float, float, float] | None = None
        self.yaw = 0.0
        self.vbat: float | None = None
        self.samples = 0
        self.updated = -math.inf  # monotonic time of the last pose
        #: Rates mode: the attitude and the velocity estimate (feswarm.bridge.rates).
        self.roll_pitch: tuple[float, float] | None = None
        self.vel: NDArray | None = None
        self.stamp_ms: float | None = None
        self.attitude_at: float | None = None  # monotonic, its arrival
        #: Rates mode: the firmware controller's thrust command, (monotonic time, value).
        self.cmd_thrust: list[tuple[float, float]] = []

    def on_pose(self, ident: str, t_ms: float, pos, yaw_rad: float,
                vbat: float | None) -> None:
        p = (float(pos[0]), float(pos[1]), float(pos[2]))
        if not all(math.isfinite(c) for c in (*p, yaw_rad)):
            return  # not a measurement
        if self.pos is not None and self.stamp_ms is not None:
            dt = ((t_ms - self.stamp_ms) % TIMESTAMP_WRAP) / 1e3
            v = filtered_velocity(self.vel, np.array(self.pos), dt, np.array(p))
            if v is not None:
                self.vel = v
        self.stamp_ms = t_ms
        self.pos = p
        self.yaw = yaw_rad
        self.updated = time.monotonic()
        if vbat is not None:
            self.vbat = vbat
        self.samples += 1

    def on_vbat(self, ident: str, t_ms: float, pos, yaw_rad: float,
                vbat: float | None) -> None:
        if vbat is not None:
            self.vbat = vbat

    def on_attitude(self, ident: str, roll_rad: float, pitch_rad: float) -> None:
        if math.isfinite(roll_rad) and math.isfinite(pitch_rad):
            self.roll_pitch = (roll_rad, pitch_rad)
            self.attitude_at = time.monotonic()

    def on_cmd_thrust(self, ident: str, value: float) -> None:
        if math.isfinite(value):
            self.cmd_thrust.append((time.monotonic(), value))
            del self.cmd_thrust[:-CMD_THRUST_KEEP]

    def age_s(self, now: float) -> float:
        return now - self.updated

    def thrust_since(self, t: float) -> list[float]:
        """The thrust commands logged since monotonic time ``t``."""
        return [v for at, v in list(self.cmd_thrust) if at >= t]


class Vehicle:
    """One robot behind the bridge: its link, its robot (crazyflies.yaml), its track, and
    its flight's state.

    ``ident`` is the slot's scenario id while it flies one, ``spare:<name>`` while it is a
    spare (feswarm.bridge.crazyflies.spare_id), ``<slot>~<name>`` once retired."""

    def __init__(self, ident: str, link, robot: Robot | None) -> None:
        self.ident, self.link, self.robot = ident, link, robot
        self.track = Track()
        self.window = FlightWindow()  # its streamed flight (feswarm.bridge.radio)
        self.latency = CommandLatency()  # rates mode
        self.platform: Platform | None = None  # what it said it is
        self.thrust_map: ThrustMap | None = None  # rates mode (feswarm.bridge.platforms)
        #: Rates mode: its controller at connect, put back at close.
        self.controller_before: str | None = None
        self.armed = False  # by the bridge: disarmed at close
        self.land_deadline: float | None = None  # monotonic time its landing is done by
        self.killed = False  # motors cut, or never run (grounded)
        self.grounded: str | None = None  # left on the ground at take-off, and why
        self.handed_back = False  # rates mode: in the firmware's position hold now
        self.latency_held = False  # rates mode: handed back for its command latency

    @property
    def name(self) -> str:
        """Its robot's name (crazyflies.yaml), else its id: also its rigid body's name."""
        r = self.robot
        return r.name if r is not None and r.name else self.ident

    @property
    def label(self) -> str:
        return self.robot.label if self.robot is not None else self.ident

    # -- set up ------------------------------------------------------------------------------
    def prepared(self, platform: Platform | None, thrust_map: ThrustMap | None = None,
                 controller_before: str | None = None) -> None:
        """What the pre-flight found (feswarm.bridge.preflight)."""
        self.platform = platform
        if thrust_map is not None:
            self.thrust_map = thrust_map
        if controller_before is not None:
            self.controller_before = controller_before

    def arming(self, armed: bool) -> None:
        self.armed = armed

    def ground(self, why: str) -> None:
        """Left on the ground (or landed at once): it flies no more; nothing to land."""
        self.grounded = why
        self.killed = True

    # -- in flight ---------------------------------------------------------------------------
    def landing(self, deadline: float) -> None:
        self.land_deadline = deadline

    def kill(self) -> None:
        self.killed = True

    def hand_back(self, back: bool) -> bool:
        """Rates mode: in (True) or out of the firmware's position hold: whether it changed."""
        changed = self.handed_back != back
        self.handed_back = back
        return changed

    def latency_slow(self, latency_s: float, limit_s: float, resume_s: float) -> bool:
        """Rates mode: whether its recent command latency ``latency_s`` keeps it out of rates
        mode: over ``limit_s``, or, once handed back for it, not yet below ``resume_s``."""
        self.latency_held = latency_s > (resume_s if self.latency_held else limit_s)
        return self.latency_held

    def flew(self, now: float) -> None:
        """One setpoint sent."""
        self.window.sent(now, self.track.samples)

    def ended(self, now: float) -> None:
        """Its streamed flight is over (landing, killed)."""
        self.window.ended(now, self.track.samples)

    # -- swaps -------------------------------------------------------------------------------
    def retire(self) -> str:
        """Out of its slot (down): its id becomes ``<slot>~<name>``, its own, never a
        slot's; it stays a record (its figures, its landing, its close)."""
        self.ident = f"{self.ident}~{self.name}"
        self.handed_back = self.latency_held = False
        rename = getattr(self.link, "rename", None)
        if rename is not None:
            rename(self.ident)
        return self.ident

    def bind(self, slot: str, robot: Robot) -> None:
        """A spare takes the slot ``slot`` (its robot now flies that id)."""
        self.ident, self.robot = slot, robot
        rename = getattr(self.link, "rename", None)
        if rename is not None:
            rename(slot)

    def closing(self) -> tuple[bool, str | None]:
        """At close: whether to disarm it, and the controller value to put back (each
        once)."""
        out = (self.armed, self.controller_before)
        self.armed, self.controller_before = False, None
        return out


class Roster:
    """The vehicles of one bridge: the slots it flies (in row order, by scenario id), the
    spares on the ground (by spare id) and the vehicles retired from a slot by a swap."""

    def __init__(self) -> None:
        self.slots: dict[str, Vehicle] = {}
        self.spares: dict[str, Vehicle] = {}
        self.retired: list[Vehicle] = []

    def add(self, v: Vehicle) -> None:
        spare = v.robot is not None and v.robot.spare
        (self.spares if spare else self.slots)[v.ident] = v

    def remove(self, v: Vehicle) -> None:
        """Left out (refused, unreachable): no slot's, no spare."""
        self.slots.pop(v.ident, None)
        self.spares.pop(v.ident, None)

    @property
    def ids(self) -> list[str]:
        return list(self.slots)

    def flown(self) -> list[Vehicle]:
        return list(self.slots.values())

    def waiting(self) -> list[Vehicle]:
        return list(self.spares.values())

    def every(self) -> list[Vehicle]:
        """Every vehicle with a link to close: flown, spare and retired."""
        return [*self.slots.values(), *self.spares.values(), *self.retired]

    def reported(self) -> list[Vehicle]:
        """The vehicles whose figures the bridge reports: flown and retired."""
        return [*self.slots.values(), *self.retired]

    def spare_named(self, name: str) -> Vehicle | None:
        return next((v for v in self.spares.values() if v.name == name), None)

    def swap(self, slot: str, spare: Vehicle) -> Vehicle:
        """``spare`` takes ``slot``; the slot's former vehicle is retired and returned."""
        old = self.slots[slot]
        old.retire()
        self.retired.append(old)
        del self.spares[spare.ident]
        robot = spare.robot
        assert robot is not None  # a spare is a robot of crazyflies.yaml
        spare.bind(slot, dataclasses.replace(robot, id=slot, spare=False))
        self.slots[slot] = spare  # the slot keeps its row
        return old
