"""The bridge's vehicles in the air: take-off, the streamed setpoints of both modes, the
hand-backs of rates mode, landing, the motor cut, and when a vehicle is down.

**Position** mode streams each vehicle's guarded setpoint to its firmware's position
controller. **Rates** mode flies the scenario's LQR or MPC here (feswarm.bridge.rates) from
the measured pose at every tick and streams thrust and body rates; a pose older than the
latency limit, a command latency whose recent median passes it, a lost link or a setpoint
the safety layer holds hands the vehicle back to the firmware's position hold (the last pose,
or the held point) until all are fine again (the latency: its median below
``LATENCY_RESUME_FRACTION`` of the limit). Every packet goes out on its vehicle's dongle's
sender (``Outbox``), so that a congested radio never stalls the tick.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np
from feswarm.bridge.measurement import POSE_STALE_S
from feswarm.bridge.preflight import arm
from feswarm.bridge.rates import RatesPilot, manual_rate_setpoint
from feswarm.bridge.senders import DongleSenders
from feswarm.bridge.thrust import thrust_of_command
from feswarm.bridge.vehicle import Roster, Vehicle
from numpy.typing import NDArray

from feswarm.host.backend import Measurement
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.scenario import Scenario

log = logging.getLogger("bridge")

LANDED_Z_M = 0.1  # a landing vehicle this close to the floor is down
POSE_LATE_PERIODS = 5  # rates mode: a pose this many ticks old hands back to position hold
#: Rates mode: after the take-off the firmware's PID hovers this long, and the hover command
#: is the mean of its ``controller.cmd_thrust`` over the last HOVER_WINDOW_S of it.
HOVER_SETTLE_S, HOVER_WINDOW_S = 1.5, 0.6
LATENCY_WINDOW = 20  # sends: the command latency's median over these is held to the limit
#: Rates mode: a vehicle handed back for its command latency comes back to rates mode once
#: the median is below this fraction of the limit. Hysteresis: a median hovering at the limit
#: (a busy machine) flipped vehicles between the two controllers every few sends.
LATENCY_RESUME_FRACTION = 0.75
TAKEOFF_TOLERANCE_M = 0.15  # after the take-off, this far from its height: not up


class Outbox:
    """Each vehicle's packets on its dongle's sender (latest wins per kind), keyed by the
    vehicle's id; a vehicle's sender is added on first use."""

    def __init__(self, senders: DongleSenders) -> None:
        self.senders = senders

    def add(self, v: Vehicle) -> None:
        with contextlib.suppress(ValueError):  # ValueError: added already, by another thread
            self.senders.add(v.ident, getattr(v.link, "uri", f"dry://{v.ident}"))

    def submit(self, v: Vehicle, kind: str, send: Callable[[], object]) -> None:
        if not self.senders.submit(v.ident, kind, send):
            self.add(v)
            self.senders.submit(v.ident, kind, send)

    def forget(self, ident: str) -> None:
        """``ident``'s packets go to another dongle from now on (a slot's new vehicle)."""
        self.senders.remove(ident)


class Flight:
    """The flown vehicles (``roster.slots``, in row order) from take-off to down.

    Parameters
    ----------
    sc : the scenario (take-off heights, landing speed, the floor).
    roster : the bridge's vehicles.
    outbox : their dongles' senders.
    counters : the bridge's counters, written as events happen.
    pilot : rates mode's off-board controllers (None: position mode).
    takeoff_s : the high-level commander's take-off duration [s].
    latency_limit_s : rates mode: the most command latency a vehicle flies with [s].
    pose_late_s : rates mode: a pose this old hands the vehicle back [s].
    """

    def __init__(self, sc: Scenario, roster: Roster, outbox: Outbox, counters: HostCounters,
                 *, pilot: RatesPilot | None, takeoff_s: float, latency_limit_s: float,
                 pose_late_s: float) -> None:
        self.sc, self.roster, self.outbox, self.counters = sc, roster, outbox, counters
        self.pilot, self.takeoff_s = pilot, takeoff_s
        self.latency_limit_s, self.pose_late_s = latency_limit_s, pose_late_s
        self.killed = False  # every vehicle's motors cut

    def height(self, v: Vehicle) -> float:
        return float(self.sc.vehicle(v.ident).initial[2])

    # -- take-off ----------------------------------------------------------------------------
    def take_off(self, estop: threading.Event) -> bool:
        """Arm the vehicles that need it and wait until each can fly (one that does not
        stays down, the others fly: ``grounded``), take off with the high-level commander;
        in rates mode let the firmware's PID hover and measure each vehicle's hover thrust
        (``calibrate``). False if ``estop`` was set meanwhile."""
        for ident, why in arm(self.roster.flown()).items():
            self.counters.arming_failed += 1
            self.roster.slots[ident].ground(why)  # its motors never ran: nothing to land
            log.error("%s: %s; it stays on the ground", ident, why)
        up = [v for v in self.roster.flown() if v.grounded is None]
        for v in up:
            v.link.takeoff(self.height(v), self.takeoff_s)
        log.info("taking off %s in %.1f s", [v.ident for v in up], self.takeoff_s)
        # The high-level commander's take-off; an emergency stop is heard meanwhile.
        settle = HOVER_SETTLE_S if self.pilot is not None else 0.5
        if estop.wait(self.takeoff_s + settle):
            return False
        self.check_up(up)
        if self.pilot is not None:
            self.calibrate(self.pilot, [v for v in up if v.grounded is None])
        return True

    def check_up(self, vehicles: list[Vehicle]) -> None:
        """A vehicle not near its take-off height when the take-off is over did not take off
        (a take-off its firmware refused, a motor that did not spin): it is landed and left
        out, never handed to rates mode's controller on the ground."""
        for v in vehicles:
            z = v.track.pos[2] if v.track.pos is not None else 0.0
            want = self.height(v)
            if abs(z - want) <= TAKEOFF_TOLERANCE_M:
                continue
            why = f"did not take off: at z = {z:.2f} m when its take-off to {want:.2f} m was over"
            log.error("%s: %s; landed and left out", v.ident, why)
            self.land([self.roster.ids.index(v.ident)])
            v.ground(why)

    @staticmethod
    def calibrate(pilot: RatesPilot, vehicles: list[Vehicle]) -> None:
        """Each vehicle's hover thrust: the mean of its firmware PID's ``cmd_thrust`` over
        the last HOVER_WINDOW_S of the hover after take-off, read through its thrust map
        (the PID's integrator has taken up a heavier or lighter vehicle by then)."""
        since = time.monotonic() - HOVER_WINDOW_S
        nominal = pilot.params.hover_thrust_n
        for v in vehicles:
            samples = v.track.thrust_since(since)
            if not samples:
                log.warning("%s: no controller.cmd_thrust after take-off: flying with the "
                            "nominal hover thrust %.3f N", v.ident, nominal)
                continue
            thrust = thrust_of_command(float(np.mean(samples)), pilot.maps[v.ident])
            why = pilot.set_hover(v.ident, thrust)
            if why is not None:
                log.warning("%s: %s: flying with the nominal hover thrust", v.ident, why)
            else:
                log.info("%s: hover thrust %.4f N measured (%.0f %% of the nominal %.4f N, "
                         "%d samples)", v.ident, thrust, 100 * thrust / nominal, nominal,
                         len(samples))

    # -- the stream --------------------------------------------------------------------------
    def fly(self, m: Measurement | None, sp_pos: NDArray, sp_yaw: NDArray, flying: NDArray,
            holding: NDArray | None, arriving: NDArray | None) -> None:
        """One tick's setpoints (feswarm.host.backend.Fleet.fly); ``m``: the measurement
        now (rates mode flies from it; position mode needs none). A row ``arriving`` (a
        spare taking off into its slot: the high-level commander's) is neither flown nor
        landed."""
        vehicles = self.roster.flown()
        n = len(vehicles)
        skip = (np.array([v.grounded is not None for v in vehicles], dtype=bool)
                | (np.zeros(n, bool) if arriving is None else np.asarray(arriving, bool)))
        if self.pilot is not None:
            assert m is not None  # rates mode flies from the measurement
            self.fly_rates(self.pilot, m, sp_pos, sp_yaw, flying & ~skip, holding)
        else:
            now = time.monotonic()
            for j in np.flatnonzero(flying & ~skip):
                self.send_position(vehicles[j], tuple(sp_pos[j]), float(sp_yaw[j]), now)
        # The high-level commander lands at the same speed.
        self.land([int(j) for j in np.flatnonzero(~flying & ~skip)])

    def send_position(self, v: Vehicle, pos: tuple, yaw: float, now: float) -> None:
        link = v.link
        self.outbox.submit(v, "setpoint", lambda: link.send_position(pos, yaw))
        v.flew(now)

    def fly_rates(self, pilot: RatesPilot, m: Measurement, sp_pos: NDArray, sp_yaw: NDArray,
                  flying: NDArray, holding: NDArray | None) -> None:
        """Rates mode: the off-board controller's thrust and body rates to every flying
        vehicle whose pose is on time, whose command latency is within its limit and whose
        setpoint is not held; the others to the firmware's position hold."""
        vehicles = self.roster.flown()
        now = time.monotonic()
        # One pose late is one command from an older state (counted in the latency); a pose
        # that stopped is a hand-back, as is a latency whose recent median passes the limit.
        late = m.age_s > self.pose_late_s
        recent = [v.latency.recent(LATENCY_WINDOW) or 0.0 for v in vehicles]
        limit = self.latency_limit_s
        slow = np.array([v.latency_slow(r, limit, limit * LATENCY_RESUME_FRACTION)
                         for r, v in zip(recent, vehicles)], dtype=bool)
        held = np.zeros(len(vehicles), bool) if holding is None else np.asarray(holding, bool)
        lost = np.array([v.link.lost for v in vehicles], dtype=bool)
        active = flying & ~late & ~slow & ~held & ~lost
        thrust, rates = pilot.command(m.pos, m.vel, m.rpy, sp_pos, sp_yaw,
                                      [v.track.vbat for v in vehicles], active)
        self.count_pilot(pilot)
        for j in np.flatnonzero(flying & ~active):
            v = vehicles[j]
            if v.hand_back(True):
                if slow[j] and not late[j]:
                    self.counters.rates_latency_handbacks += 1
                log.warning("%s: %s: handed back to the firmware's position hold", v.ident,
                            self.handback_cause(m.age_s[j], recent[j], late[j], slow[j],
                                                lost[j]))
            # Where the vehicle was last seen (a late pose), or the held point.
            hold = m.pos[j] if late[j] else sp_pos[j]
            # Measured as a rate setpoint is: a vehicle handed back for its latency sends no
            # rate setpoint, and without this its median would stay over the limit for good.
            self.send_measured(v, functools.partial(v.link.send_position, tuple(hold),
                                                    float(sp_yaw[j])), now)
            v.flew(now)
            self.counters.rates_handbacks += 1
        for j in np.flatnonzero(active):
            v = vehicles[j]
            if v.hand_back(False):
                log.info("%s: pose, latency (under %.0f %% of its limit) and setpoint fine "
                         "again: rates mode", v.ident, LATENCY_RESUME_FRACTION * 100)
            payload = manual_rate_setpoint(float(thrust[j]), rates[j], pilot.maps[v.ident])
            self.send_measured(v, functools.partial(v.link.send_rates, payload), now)
            v.flew(now)
            self.counters.rates_sent += 1

    def handback_cause(self, age_s: float, latency_s: float, late: bool, slow: bool,
                       lost: bool) -> str:
        if late:
            return f"pose {age_s * 1e3:.0f} ms old ({POSE_LATE_PERIODS} ticks)"
        if slow:
            return (f"command latency {latency_s * 1e3:.0f} ms over its limit "
                    f"{self.latency_limit_s * 1e3:.0f} ms (the median of the last "
                    f"{LATENCY_WINDOW}; half the certified delay margin)")
        return "link lost" if lost else "setpoint held by the safety layer"

    def count_pilot(self, pilot: RatesPilot) -> None:
        c = self.counters
        c.rates_limited = pilot.limited
        if pilot.mpc is not None:
            c.mpc_solves, c.mpc_fallbacks = pilot.mpc.solves, pilot.mpc.fallbacks

    def send_measured(self, v: Vehicle, send_on_link: Callable[[], None], now: float) -> None:
        """A rates-mode command (a rate setpoint or the hand-back's hold) on the vehicle's
        dongle's sender; its latency measured when it has left cflib's radio driver."""
        latency, t = v.latency, v.track
        pose_at = now if t.updated == -math.inf else t.updated
        attitude_at = now if t.attitude_at is None else t.attitude_at

        def send() -> None:
            send_on_link()
            latency.sent(time.monotonic(), pose_at, attitude_at)

        self.outbox.submit(v, "setpoint", send)

    # -- the end -----------------------------------------------------------------------------
    def land(self, rows: list[int]) -> list[int]:
        """Hand vehicles back to the high-level commander to land, each once."""
        started = []
        vehicles = self.roster.flown()
        for j in rows:
            v = vehicles[j]
            if v.land_deadline is not None or self.killed or v.killed:
                continue
            z = max(float(v.track.pos[2] if v.track.pos is not None else self.height(v)), 0.0)
            duration = max(z / self.sc.safety.land_speed_mps, 1.0)
            link = v.link
            # On the setpoint's slot: it replaces a setpoint not yet sent, and no setpoint
            # queued before it can follow the notify-stop and take the vehicle back.
            self.outbox.submit(v, "setpoint", functools.partial(link.hand_back_and_land,
                                                                duration))
            now = time.monotonic()
            v.ended(now)
            v.landing(now + duration + 0.5)
            started.append(j)
        return started

    def kill(self, rows: list[int] | None = None) -> bool:
        """Cut the motors of ``rows`` (default: every vehicle, the retired ones landing
        too)."""
        vehicles = self.roster.flown()
        for j in range(len(vehicles)) if rows is None else rows:
            v = vehicles[j]
            self.outbox.submit(v, "setpoint", v.link.stop_motors)
            v.kill()
            v.ended(time.monotonic())
        if rows is None:
            for v in self.roster.retired:
                v.link.stop_motors()
            self.killed = True
        return True

    def landed(self) -> bool:
        return all(v.land_deadline is not None or v.killed for v in self.roster.flown())

    def finish(self) -> None:
        """Close no link before its vehicle is down: cflib's close sends a zero-thrust
        setpoint, which would stop the motors mid-air. A second Ctrl-C cuts this short."""
        deadlines = [v.land_deadline for v in self.roster.reported()
                     if v.land_deadline is not None]
        if deadlines and not self.killed:
            time.sleep(max(0.0, max(deadlines) - time.monotonic()))

    def down(self, row: int) -> bool:
        """Killed, or its landing's time is over and its newest pose is on the floor (a
        link lost: its firmware's watchdog has it; a pose gone stale: the time alone)."""
        v = self.roster.flown()[row]
        if v.killed or v.link.lost:
            return True
        now = time.monotonic()
        if (math.inf if v.land_deadline is None else v.land_deadline) > now:
            return False
        fresh = v.track.age_s(now) <= POSE_STALE_S
        floor = float(self.sc.region.lo[2])
        return not fresh or (v.track.pos is not None and v.track.pos[2] <= floor + LANDED_Z_M)

