"""The fleet behind a vehicle host: the one thing a simulated plant and a Crazyflie bridge
do differently.

The host (feswarm.host.host) measures the fleet, publishes the poses, runs the safety layer
on the planners' setpoints and hands the guarded setpoints to the fleet; the fleet is where
the local controller of Fig. 2.3 lives, and says which one flies each vehicle. Three fleets
implement this protocol: ``feswarm.plant.sim_fleet.SimFleet`` (the nonlinear EoMs behind LQR or
MPC), ``feswarm.plant.sim_fleet.IdealFleet`` (every vehicle at its setpoint one tick later) and
``feswarm.bridge.fleet.CrazyflieFleet`` (cflib; the firmware's own position controller, or in
rates mode the LQR or MPC off-board and the firmware's rate loop).

``Fleet`` is the core every fleet has. What only real vehicles do (take off, land by their
own means, cut motors, keep spares, measure their radio links, tick on a camera's frames)
are capabilities of their own, each a runtime-checkable protocol the host tests a fleet
against once (``isinstance``); a fleet without one is handled as a simulation is: it starts
in the air, the safety layer's descending setpoints land it, and it has no spares.
"""

from __future__ import annotations

import threading
from typing import NamedTuple, Protocol, runtime_checkable

from numpy.typing import NDArray

from feswarm.kernel.counters import HostCounters, VehicleLink


class Ticker(Protocol):
    """What paces a realtime run: ``wait`` returns at the next tick; ``overruns`` counts
    the ticks that started late (feswarm.kernel.clock's WallTicker and FrameTicker)."""

    overruns: int

    def wait(self) -> None: ...


class Measurement(NamedTuple):
    """The fleet's newest measurement, one row per vehicle of ``Fleet.ids``."""

    pos: NDArray  # (N, 3) m, world frame: the state the safety layer guards
    vel: NDArray  # (N, 3) m/s (zeros where the fleet does not measure it)
    rpy: NDArray  # (N, 3) rad, roll, pitch, yaw
    fresh: NDArray  # (N,) bool: measured recently; a stale pose is not published as new
    age_s: NDArray  # (N,) s since each row was measured
    #: (N, 3) m: the positions as the sensor reports them, published to the planners (a
    #: simulated sensor's: ``pos`` and its noise); None: ``pos`` is the sensor's (a real
    #: fleet's measurements are what they are).
    sensed: NDArray | None = None

    @property
    def published(self) -> NDArray:
        """The positions the planners are told: ``sensed``, else ``pos``."""
        return self.pos if self.sensed is None else self.sensed


class Fleet(Protocol):
    """A fleet of vehicles, each pre-stabilized by a local controller to a position
    setpoint: what every fleet has."""

    #: The vehicles flown, in row order.
    ids: list[str]
    #: The process' one counter Struct (the host's too): the fleet writes its own fields.
    counters: HostCounters
    #: Whether the run's end lands the vehicles (real ones) or leaves them be (simulated).
    lands_at_end: bool

    def local_controller(self, uav: str) -> str:
        """Which local controller flies ``uav``: ``lqr``, ``mpc``, ``ideal`` or the
        Crazyflie firmware's."""
        ...

    def measure(self) -> Measurement:
        """The state as it is (a simulator's truth and its sensor's reading; a real fleet's
        newest estimate)."""
        ...

    def fly(self, sp_pos: NDArray, sp_yaw: NDArray, flying: NDArray, dt: float,
            holding: NDArray | None = None, arriving: NDArray | None = None) -> None:
        """Fly the guarded setpoints for ``dt`` seconds: rows where ``flying`` is False are
        landing (a fleet may hand those to its own landing, as the Crazyflie's high-level
        commander does); rows where ``holding`` is True hold a setpoint whose planner is
        late (a fleet may hand those to a position hold of its own, as the bridge's rates
        mode does; a simulated vehicle flies the held point); rows where ``arriving`` is
        True have a spare taking off into their slot (feswarm.host.realtime): neither flown
        nor landed, its take-off is the fleet's."""
        ...


@runtime_checkable
class TakesOff(Protocol):
    """Vehicles that start on the ground (a simulation starts at hover)."""

    def take_off(self, estop: threading.Event) -> bool:
        """Bring every vehicle to its start; False if ``estop`` was set meanwhile."""
        ...


@runtime_checkable
class Lands(Protocol):
    """Vehicles with a landing of their own (a simulator has none: the safety layer's
    descending setpoints land it)."""

    def land(self, rows: list[int]) -> list[int]:
        """Land these vehicles by the fleet's own means, once: the rows it started landing
        now."""
        ...

    def landed(self) -> bool:
        """Whether every vehicle is down (or handed to a landing that is)."""
        ...

    def finish(self) -> None:
        """Wait for landings in progress; close nothing a vehicle in the air still needs."""
        ...


@runtime_checkable
class Kills(Protocol):
    """Vehicles whose motors can be cut (an emergency stop with ``kill``)."""

    def kill(self, rows: list[int] | None = None) -> bool:
        """Stop the motors of ``rows`` (default every vehicle) now: whether it did."""
        ...


@runtime_checkable
class HasSpares(Protocol):
    """Spare vehicles to take a slot in flight (a bridge's ``--spare`` robots)."""

    def spares(self) -> list[str]:
        """The spare vehicles ready to take a slot (``bring_in``): on the ground, checked."""
        ...

    def down(self, row: int) -> bool:
        """Whether the vehicle of ``row``, landing, is on the ground (its slot free)."""
        ...

    def bring_in(self, row: int, spare: str) -> float | str:
        """Retire the vehicle of ``row`` (down) and take off ``spare`` in its place: the
        seconds until it is up and flies the row's setpoints, or why it cannot."""
        ...


@runtime_checkable
class HasLinks(Protocol):
    """Vehicles on radio links whose figures the status carries (``wire.Status.links``)."""

    def links(self) -> dict[str, VehicleLink]:
        """Each vehicle's radio budget now, by id (a vehicle swapped out under its own)."""
        ...


@runtime_checkable
class TicksOnFrames(Protocol):
    """A fleet whose poses come from a frame source (motion capture): the run's tick
    starts on a frame's arrival, not on the wall clock's period."""

    def ticker(self, period: float) -> Ticker:
        """The run's ticker, for ticks of ``period`` seconds."""
        ...
