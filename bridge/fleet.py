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

The fleet is a composition: one record per vehicle (feswarm.bridge.vehicle), the pre-flight
(.preflight), the measurement (.measurement) and the flight (.flight); a swap re-binds a
spare's record to a slot (``bring_in``).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from feswarm.bridge.crazyflies import CONTROLLERS, Robot
from feswarm.bridge.flight import POSE_LATE_PERIODS, Flight, Outbox
from feswarm.bridge.measurement import POSE_STALE_S, Measuring, measure
from feswarm.bridge.preflight import (
    POSE_SAMPLES_NEEDED,
    each_in_parallel,
    min_vbat,
    preflight_failure,
    prepare,
    ready_failure,
    wait_for_poses,
)
from feswarm.bridge.rates import RatesPilot
from feswarm.bridge.senders import DongleSenders
from feswarm.bridge.vehicle import Roster, Vehicle
from numpy.typing import NDArray

from feswarm.host.backend import Measurement
from feswarm.kernel.clock import FrameTicker, WallTicker
from feswarm.kernel.counters import HostCounters, VehicleLink, measured_link
from feswarm.kernel.scenario import Scenario

log = logging.getLogger("bridge")

LOCAL_CONTROLLER = "crazyflie-firmware-pid"
RATES_CONTROLLER = "{}+crazyflie-rate-loop"  # the off-board LQR or MPC, the firmware's rate loop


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


class CrazyflieFleet:
    """The connected Crazyflies that passed their pre-flight check (feswarm.host.backend:
    the Fleet core and every optional capability).

    Parameters
    ----------
    sc : the scenario.
    links : open links by scenario id (more come with ``add_links``).
    opts : the command line's options.
    robots : crazyflies.yaml's robots (name, firmware parameters, battery bounds, spares).
    counters : the bridge's counters (one object, the process'), written as events happen.
    on_tick : called on every setpoint tick (the run's thread), first: the bridge reports
        its stragglers (an event hook, as cflib's ``Caller``s are).
    mocap_connect : tests: a stand-in for motioncapture.connect.
    """

    lands_at_end = True

    def __init__(self, sc: Scenario, links: dict, opts: LinkOptions,
                 robots: list[Robot] | None = None, *, counters: HostCounters | None = None,
                 on_tick: Callable[[], None] | None = None, mocap_connect=None) -> None:
        self.sc, self.opts = sc, opts
        self.counters = counters if counters is not None else HostCounters()
        self.on_tick = on_tick
        self.robots = {r.id: r for r in robots or []}
        self.roster = Roster()
        self.rates = opts.mode == "rates"
        self.ids: list[str] = []
        # Built before any vehicle flies: a scenario whose controllers cannot be built is a
        # ScenarioError naming the field, not a failure in the air.
        self.pilot = RatesPilot(sc, [], 1.0 / opts.pose_hz) if self.rates else None
        pose_late_s = POSE_LATE_PERIODS / opts.pose_hz
        self.senders = DongleSenders()
        self.outbox = Outbox(self.senders)
        self.measuring = Measuring(pose_hz=opts.pose_hz, rates=self.rates,
                                   counters=self.counters, mocap=opts.mocap,
                                   mocap_host=opts.mocap_host, mocap_connect=mocap_connect)
        self.flight = Flight(sc, self.roster, self.outbox, self.counters, pilot=self.pilot,
                             takeoff_s=opts.takeoff_s, pose_late_s=pose_late_s,
                             latency_limit_s=(opts.latency_limit_s
                                              if opts.latency_limit_s is not None
                                              else pose_late_s))
        self.start = np.zeros((0, 3))
        self.add_links(links)

    def _flown_changed(self) -> None:
        self.ids = self.roster.ids
        self.counters.flying = len(self.ids)
        self.start = np.array([self.sc.vehicle(i).initial for i in self.ids],
                              dtype=float).reshape(-1, 3)
        if self.pilot is not None:
            self.pilot.fly_only(self.ids)

    def add_links(self, links: dict) -> None:
        for i, link in links.items():
            self.roster.add(Vehicle(i, link, self.robots.get(i)))
        self._flown_changed()

    @property
    def links_open(self) -> int:
        """Vehicles connected to fly a slot (the spares are not counted)."""
        return len(self.roster.slots)

    @property
    def grounded(self) -> dict[str, str]:
        """The vehicles left on the ground at take-off, and why (the bridge reports them)."""
        return {v.ident: v.grounded for v in self.roster.flown() if v.grounded is not None}

    def _leave_out(self, v: Vehicle) -> None:
        self.measuring.drop(v)
        self.roster.remove(v)
        v.link.close()

    def set_mode(self) -> dict[str, str]:
        """crazyflies.yaml's firmware parameters on every vehicle, confirmed; then in rates
        mode the firmware's rate-mode parameters, confirmed, and its thrust unlocked, on the
        ground; the refused ones (left out, links closed) and why. The spares alike: a spare
        refused is said in the log and is no spare (feswarm.bridge.preflight)."""
        every = {v.ident: v for v in self.roster.every()}
        why = prepare(list(every.values()), rates=self.rates,
                      assume_firmware=self.opts.assume_firmware)
        refused = {}
        for i, w in why.items():
            v = every[i]
            if i in self.roster.spares:
                log.warning("%s: not a spare: %s", v.label, w)
                self.counters.spares_refused += 1
            else:
                refused[i] = w
            self._leave_out(v)
        for v in self.roster.every():
            if self.pilot is not None and v.thrust_map is not None:
                self.pilot.bind(v.ident, v.thrust_map)
        self._flown_changed()
        return refused

    def start_measuring(self) -> None:
        """Every vehicle's pose source (feswarm.bridge.measurement), its sender first."""
        vehicles = self.roster.every()
        for v in vehicles:
            self.outbox.add(v)
        self.measuring.start(vehicles, self.outbox.submit)

    @property
    def mocap(self):
        return self.measuring.mocap

    def ticker(self, period: float) -> WallTicker | FrameTicker:
        return self.measuring.ticker(period)

    def preflight(self) -> dict[str, str]:
        """Every vehicle's pose must be updating and its battery charged: the refused ones
        and why; they are left out of the fleet and their links closed."""
        wait_for_poses(self.roster.every())
        for v in self.roster.waiting():
            why = ready_failure(v, self.opts.min_vbat)
            if why:
                log.warning("%s: not a spare: %s", v.label, why)
                self.counters.spares_refused += 1
                self._leave_out(v)
            else:
                log.info("%s: ready on the ground (battery %.2f V)", v.label, v.track.vbat)
        refused = {}
        for v in self.roster.flown():
            why = ready_failure(v, self.opts.min_vbat)
            if why:
                refused[v.ident] = why
                self._leave_out(v)
                continue
            warn = v.robot.vbat_warning if v.robot is not None else None
            if warn is not None and v.track.vbat is not None and v.track.vbat < warn:
                log.warning("%s: battery %.2f V below its type's voltage_warning %.2f V",
                            v.label, v.track.vbat, warn)
        self._flown_changed()
        return refused

    def local_controller(self, uav: str) -> str:
        """Rates mode: the off-board LQR or MPC; position mode: the firmware's controller,
        the PID unless crazyflies.yaml's ``stabilizer.controller`` chose another."""
        if self.pilot is not None:
            return RATES_CONTROLLER.format(self.pilot.kind(uav))
        # The slot's vehicle now (a spare brought in flies its own robot's settings).
        v = self.roster.slots.get(uav)
        r = v.robot if v is not None else self.robots.get(uav)
        ctl = r.firmware_params.get("stabilizer.controller") if r is not None else None
        if ctl is not None and int(ctl.value) not in (0, 1):
            name = CONTROLLERS.get(int(ctl.value), f"controller-{int(ctl.value)}")
            return f"crazyflie-firmware-{name.lower()}"
        return LOCAL_CONTROLLER

    def measure(self) -> Measurement:
        return measure(self.roster.flown(), self.start, rates=self.rates)

    # -- flight (feswarm.bridge.flight) ------------------------------------------------------
    def take_off(self, estop: threading.Event) -> bool:
        return self.flight.take_off(estop)

    def fly(self, sp_pos: NDArray, sp_yaw: NDArray, flying: NDArray, dt: float,
            holding: NDArray | None = None, arriving: NDArray | None = None) -> None:
        if self.on_tick is not None:
            self.on_tick()
        m = self.measure() if self.rates else None
        self.flight.fly(m, sp_pos, sp_yaw, flying, holding, arriving)

    def land(self, rows: list[int]) -> list[int]:
        return self.flight.land(rows)

    def kill(self, rows: list[int] | None = None) -> bool:
        return self.flight.kill(rows)

    def landed(self) -> bool:
        return self.flight.landed()

    def finish(self) -> None:
        self.flight.finish()

    def down(self, row: int) -> bool:
        return self.flight.down(row)

    # -- spares (feswarm.host.commands: ``feswarm swap``) -----------------------------------
    def spares(self) -> list[str]:
        return [v.name for v in self.roster.waiting() if not v.link.lost]

    def spare_refusal(self, v: Vehicle) -> str | None:
        """Why spare ``v`` may not take a slot now, or None."""
        if v.link.lost:
            return "its link is lost"
        if v.track.age_s(time.monotonic()) > POSE_STALE_S:
            return "its pose is not updating"
        # Its battery again: it has waited on the ground since the pre-flight.
        return preflight_failure(POSE_SAMPLES_NEEDED, v.track.vbat,
                                 min_vbat(v.robot, self.opts.min_vbat))

    def bring_in(self, row: int, spare: str) -> float | str:
        """The slot's vehicle (down) is retired, and the spare's record is bound to the
        slot (its poses, its rigid body, its thrust map, its figures go with it); it takes
        off to the slot's height where it stands, and the run then leads it in with the
        speed limit."""
        uav = self.ids[row]
        new = self.roster.spare_named(spare)
        if new is None:
            return "no such spare"
        why = self.spare_refusal(new)
        if why is not None:
            log.error("%s: spare %s not brought in: %s", uav, spare, why)
            return why
        spare_ident = new.ident
        old = self.roster.swap(uav, new)
        if not old.killed and not old.link.lost:
            old.link.stop_motors()  # down: its motors off, not idling on the commander's floor
        if self.pilot is not None and new.thrust_map is not None:
            self.pilot.bind(uav, new.thrust_map, former=spare_ident)
        # The slot's packets go to the spare's dongle from now on.
        self.outbox.forget(uav)
        self.outbox.forget(spare_ident)
        self.counters.swaps += 1
        new.link.takeoff(float(self.sc.vehicle(uav).initial[2]), self.opts.takeoff_s)
        log.warning("%s: spare %s takes off into the slot (%s retired)", uav, spare, old.ident)
        return self.opts.takeoff_s + 0.5

    # -- the end -----------------------------------------------------------------------------
    def close(self) -> None:
        """Close every link; first disarm the vehicles the bridge armed and, in rates mode,
        put back the controller each had at connect (the vehicles are down: ``finish`` waited
        for them). In parallel: cflib's close takes about a second per link (its receive
        thread polls once a second)."""
        # What the senders still hold (a landing, a motor stop) goes out first.
        if not self.senders.wait_idle(2.5):
            log.warning("a dongle's sender still had packets after 2.5 s")
        for key in self.senders.close():
            log.warning("%s: its sender was still inside a send at close", key)
        each_in_parallel(close_one, [(v.ident, v) for v in self.roster.every()], "close")

    def links(self) -> dict[str, VehicleLink]:
        """Each vehicle's radio budget (feswarm.kernel.counters.VehicleLink, for
        ``wire.Status.links``): the flown ones and those swapped out, as
        ``<slot>~<robot name>``."""
        now = time.monotonic()
        out = {}
        for v in self.roster.reported():
            fields = {**v.link.stats.figures(), **v.window.figures(v.track.samples, now)}
            if self.pilot is not None:
                fields.update(v.latency.figures(), hover_thrust_n=self.pilot.hover_n.get(
                    v.ident))
            with contextlib.suppress(KeyError):  # KeyError: never sent to
                fields["superseded"] = self.senders.stats(v.ident).superseded
            out[v.ident] = measured_link(fields)
        return out


def close_one(ident: str, v: Vehicle) -> None:
    """Put the vehicle back as it was (disarmed, its controller), then close its link."""
    link = v.link
    if not link.lost:
        try:
            disarm, before = v.closing()
            if disarm and not link.arm(False):
                log.warning("%s: disarming not confirmed", ident)
            if before is not None and not link.set_params(
                    {"stabilizer.controller": float(before)}):
                log.warning("%s: stabilizer.controller = %s not confirmed", ident, before)
        except Exception as e:  # noqa: BLE001 - every link must still close
            log.warning("%s: putting the vehicle back as it was: %s", ident, e)
    link.close()
