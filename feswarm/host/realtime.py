"""The realtime loop of any fleet: the wall clock paces the ticks, and each tick flies the
newest setpoint each planner has sent.

Per tick: measure, publish the fresh poses (a vehicle whose pose is stale is not published
as if it were fresh, and is landed), and every ``setpoint_every`` ticks take the newest
setpoints, run them through the safety layer and fly them. Real vehicles take off first and
land at the end; an emergency stop lands them (or cuts the motors, where asked and
possible); an exception or Ctrl-C lands them before it goes on.

The run's clock starts once every host of the run has its vehicles up, at the instant they
all agree on (feswarm.host.claims): with wall-clock time a pose's ``t`` is then seconds
since that instant on every host, whichever flies the vehicle.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from numpy.typing import NDArray

from feswarm.host.backend import Fleet, HasSpares, Kills, Lands, TakesOff, Ticker, TicksOnFrames
from feswarm.host.commands import refusal
from feswarm.host.host import VehicleHost
from feswarm.kernel import wire
from feswarm.kernel.clock import WallTicker
from feswarm.kernel.safety import HOLD, LAND, LANDED, grounded, initial_guard, revived

log = logging.getLogger("host")

RUNSTATE_EVERY_S = 0.5
#: A spare up in its slot whose pose has not come this long after is landed.
SPARE_POSE_GRACE_S = 1.0
STATUS_EVERY_S = 1.0


class RealtimeRun:
    """One realtime run of ``fleet`` behind ``host``.

    ``ticks``: stop after this many ticks (a simulated fleet's duration), or None to run
    until the fleet has landed at the end. ``wall_time``: poses carry seconds since the run
    started, else ``k * period`` (a simulated fleet's own clock).
    """

    def __init__(self, host: VehicleHost, fleet: Fleet, *, period: float,
                 setpoint_every: int = 1, ticks: int | None = None, wall_time: bool = False,
                 kill_on_estop: bool = False) -> None:
        self.host, self.fleet, self.sc = host, fleet, host.sc
        self.period, self.every, self.ticks = period, setpoint_every, ticks
        self.wall_time, self.kill_on_estop = wall_time, kill_on_estop
        self.ids = fleet.ids
        self.index = {v: j for j, v in enumerate(self.ids)}
        self.yaw = np.array([self.sc.vehicle(i).yaw for i in self.ids])
        self.lost: set[str] = set()
        self.t = 0.0
        self.killed = False
        self.interrupted = False
        self.start_failed = False  # the other hosts of the run were not up in time
        self.overruns = 0
        # One vehicle's commands (feswarm.host.commands), by row: told to land and why; to
        # be swapped for a spare once down; a spare taking off, up at (t, spare).
        self.landing: dict[int, wire.Cause] = {}
        self.swaps: dict[int, str] = {}
        self.arriving: dict[int, tuple[float, str]] = {}
        # The fleet's capabilities (feswarm.host.backend), tested once: without one, the
        # fleet is handled as a simulation is.
        self.lands = fleet if isinstance(fleet, Lands) else None
        self.kills = fleet if isinstance(fleet, Kills) else None
        self.spare_fleet = fleet if isinstance(fleet, HasSpares) else None

    # -- the run -----------------------------------------------------------------------------
    def run(self) -> None:
        """Take off, fly to the end, land; on Ctrl-C or a failure land first, then
        (failure) re-raise."""
        host = self.host
        if isinstance(self.fleet, TakesOff) and not self.fleet.take_off(host.estop):
            self.on_estop_before_flight()
            return
        # One clock for every host of the run: its zero, agreed once all are up.
        start = host.agree_start(host.estop)
        if start is None:
            if host.estop.is_set():
                self.on_estop_before_flight()
            else:
                self.start_failed = True
                self.land_all(wire.Cause.OTHER, "the other hosts of the run were not up in "
                              "time: landing")
                self.finish()
            return
        # Seconds on the Unix clock to the agreed instant, on this machine's monotonic one.
        self.t0 = time.monotonic() + (start - time.time())
        if self.t0 > time.monotonic():
            time.sleep(self.t0 - time.monotonic())  # until the agreed instant (bounded)
        # The lease and speed limit start from where the vehicles are now, not from the
        # scenario's numbers: the first setpoint must not jump.
        now = self.fleet.measure().pos
        t_start = self.clock(0)
        self.state = initial_guard(now, t_start)
        self.planned = now.copy()
        self.last_seq = [-1] * len(self.ids)
        # A fleet with a frame source (a bridge with motion capture) ticks on its frames.
        ticker: Ticker = (self.fleet.ticker(self.period)
                          if isinstance(self.fleet, TicksOnFrames) else WallTicker(self.period))
        host.run_state("running", t_start)
        host.status("running", t_start)
        host.commands.open(clock=lambda: self.t)
        try:
            k = 0
            while not self.tick(k):
                k += 1
                ticker.wait()
                self.overruns = host.counters.overruns = ticker.overruns
        except BaseException as e:  # Ctrl-C, SIGTERM or a bug: never leave vehicles up
            self.land_all_after(e)
            if not isinstance(e, KeyboardInterrupt):
                raise
            self.interrupted = True
        finally:
            host.commands.close("the run is over")
            self.finish()

    def clock(self, k: int) -> float:
        return time.monotonic() - self.t0 if self.wall_time else k * self.period

    def tick(self, k: int) -> bool:
        """One tick; True when the run is over."""
        host = self.host
        t = self.t = self.clock(k)
        if k % max(1, round(RUNSTATE_EVERY_S / self.period)) == 0:
            host.run_state("running", t)
        if k % max(1, round(STATUS_EVERY_S / self.period)) == 0 and k:
            host.status("running", t)
        self.publish_poses(k, t)
        if self.ticks is not None and k >= self.ticks:
            return True
        if k % self.every:
            return False
        if self.kill_requested():
            self.kill(t)
            return True
        self.apply_commands(t)
        fresh = host.intake.take(None, self.index, self.planned, self.yaw, self.last_seq)
        end = self.fleet.lands_at_end and t >= self.sc.duration_s
        stopping = end or host.estop.is_set()
        if stopping and (self.swaps or self.arriving):
            self.cancel_swaps(t)
        self.state, sp_pos = host.safety.guarded(
            self.state, t=t, dt=self.every * self.period, ids=self.ids, wanted=self.planned,
            fresh=fresh, measured=self.fleet.measure().pos, end=end, land=self.landing)
        if (self.swaps or self.arriving) and not (stopping or host.estop.is_set()):
            self.advance_swaps(t)
        flying = (self.state.mode <= HOLD) & np.array([i not in self.lost for i in self.ids])
        self.fleet.fly(sp_pos, self.yaw, flying, self.every * self.period,
                       holding=self.state.mode == HOLD, arriving=self.arriving_mask())
        if self.swaps or self.arriving:
            return False  # a slot is changing vehicles: not over while it does
        return bool(np.all(self.state.mode == LANDED)) or (self.lands is not None
                                                           and self.lands.landed())

    def arriving_mask(self) -> NDArray | None:
        """The rows with a spare taking off into their slot (None: no row)."""
        if not self.arriving:
            return None
        mask = np.zeros(len(self.ids), dtype=bool)
        mask[list(self.arriving)] = True
        return mask

    def publish_poses(self, k: int, t: float) -> None:
        """The fresh poses; a vehicle whose pose went stale is reported lost and landed."""
        m = self.fleet.measure()
        for j in np.flatnonzero(~m.fresh):
            uav = self.ids[j]
            if uav not in self.lost:
                self.lost.add(uav)
                self.host.vehicle_status(uav, wire.Mode.LOST, wire.Cause.POSE_LOST, t,
                                         f"no pose for {m.age_s[j]:.1f} s: landing")
                self.land([int(j)])
        self.host.publish_poses(*self.host.encode_poses(m, k, t, np.flatnonzero(m.fresh)))

    # -- the fleet's capabilities, or a simulation's lack of them ----------------------------
    def land(self, rows: list[int]) -> list[int]:
        """Land ``rows`` by the fleet's own means: the rows it started landing now (none
        without: the safety layer's descending setpoints land them)."""
        return self.lands.land(rows) if self.lands is not None else []

    def finish(self) -> None:
        if self.lands is not None:
            self.lands.finish()

    def spares(self) -> list[str]:
        return self.spare_fleet.spares() if self.spare_fleet is not None else []

    # -- one vehicle's commands (feswarm.host.commands) ---------------------------------------
    def refusal(self, uav: str, cmd: wire.Command) -> str | None:
        """Why this run does not take ``cmd`` for ``uav`` now, or None."""
        j = self.index[uav]
        if self.killed:
            return "every motor is off (emergency stop)"
        if self.host.estop.is_set() and cmd.action != "kill":
            return "an emergency stop is landing every vehicle"
        if uav in self.lost and cmd.action not in ("swap", "kill"):
            return "it is lost: its pose stopped, it is landing"
        mode = int(self.state.mode[j])
        if j in self.landing and cmd.action != "kill":
            mode = max(mode, LAND)
        if uav in self.lost:
            mode = min(mode, HOLD)  # a lost vehicle's slot may take a spare
        claimed = set(self.swaps.values()) | {s for _, s in self.arriving.values()}
        return refusal(cmd.action, mode=mode, swapping=j in self.swaps or j in self.arriving,
                       spare=cmd.spare,
                       spares=[s for s in self.spares() if s not in claimed])

    def apply_commands(self, t: float) -> None:
        """Some of the commands queued (at most the desk's JUDGED_PER_TICK, whatever a
        flood queued: the tick is the poses' and the setpoints' first): each judged, acted
        on and answered here, one after the other, on the run's own state; then the answers
        to commands said again."""
        desk = self.host.commands
        desk.answer_again()
        for uav, cmd in desk.take():
            why = self.refusal(uav, cmd)
            desk.answer(uav, cmd, why)
            if why is not None:
                continue
            j = self.index[uav]
            if cmd.action == "kill":
                self.swaps.pop(j, None)  # a swap in progress ends here
                self.arriving.pop(j, None)
                if self.kills is not None and self.kills.kill([j]):
                    self.state = grounded(self.state, [j])
                    self.landing.pop(j, None)
                    self.host.vehicle_status(uav, wire.Mode.LANDED, wire.Cause.ESTOP_KILL, t,
                                             "operator: motors cut")
                else:  # a simulator: its safety layer lands it
                    self.landing[j] = wire.Cause.ESTOP
            elif cmd.action == "land":
                self.landing[j] = wire.Cause.OPERATOR_LAND
            elif cmd.action == "estop":
                self.landing[j] = wire.Cause.ESTOP
            elif cmd.action == "swap":
                self.landing[j] = wire.Cause.SWAP_OUT
                self.swaps[j] = cmd.spare

    def advance_swaps(self, t: float) -> None:
        """A slot whose vehicle is down takes off its spare; a spare that is up flies the
        slot's setpoints from where it is (the speed limit leads it in)."""
        fleet = self.spare_fleet
        if fleet is None:
            return  # no swap is taken without spares
        for j, spare in list(self.swaps.items()):
            if self.state.mode[j] == LANDED and fleet.down(j):
                del self.swaps[j]
                up_in = fleet.bring_in(j, spare)
                if isinstance(up_in, str):
                    self.host.counters.swaps_failed += 1
                    self.host.vehicle_status(self.ids[j], wire.Mode.LANDED, wire.Cause.OTHER,
                                             t, f"spare {spare} not brought in: {up_in}")
                    continue
                self.lost.discard(self.ids[j])
                self.arriving[j] = (t + up_in, spare)
        for j, (t_up, spare) in list(self.arriving.items()):
            if t >= t_up:
                m = self.fleet.measure()
                if not m.fresh[j]:
                    if t >= t_up + SPARE_POSE_GRACE_S:
                        # Up, and no pose to fly it on: it lands where it is.
                        del self.arriving[j]
                        self.land([j])
                        self.host.counters.swaps_failed += 1
                        self.host.vehicle_status(
                            self.ids[j], wire.Mode.LOST, wire.Cause.POSE_LOST, t,
                            f"spare {spare}: no pose after its take-off: landing")
                    continue
                del self.arriving[j]
                self.landing.pop(j, None)
                self.state = revived(self.state, j, m.pos[j], t)
                self.host.vehicle_status(self.ids[j], wire.Mode.FLY, wire.Cause.SWAP_IN, t,
                                         f"spare {spare} flies {self.ids[j]}'s slot")

    def cancel_swaps(self, t: float) -> None:
        """The run ends or stops: no spare comes in, one taking off lands."""
        self.swaps.clear()
        rows = list(self.arriving)
        self.arriving.clear()
        for j in self.land(rows):
            self.host.vehicle_status(self.ids[j], wire.Mode.LAND, wire.Cause.ESTOP
                                     if self.host.estop.is_set() else wire.Cause.END_OF_RUN,
                                     t, "a spare taking off: landing")

    # -- emergencies -------------------------------------------------------------------------
    def kill_requested(self) -> bool:
        host = self.host
        return (not self.killed and host.estop.is_set()
                and (self.kill_on_estop or host.estop_kill.is_set()))

    def kill(self, t: float) -> bool:
        """Cut the motors if the fleet can; a fleet that cannot lands through the safety
        layer (the emergency stop is set)."""
        self.killed = self.kills is not None and self.kills.kill()
        if self.killed:
            for uav in self.ids:
                self.host.vehicle_status(uav, wire.Mode.LANDED, wire.Cause.ESTOP_KILL, t)
        return self.killed

    def on_estop_before_flight(self) -> None:
        if self.kill_requested() and self.kill(0.0):
            return
        for j in self.land(list(range(len(self.ids)))):
            self.host.vehicle_status(self.ids[j], wire.Mode.LAND, wire.Cause.ESTOP, 0.0,
                                     "emergency stop during take-off: landing")
        self.finish()

    def land_all(self, cause: wire.Cause, reason: str) -> None:
        for j in self.land(list(range(len(self.ids)))):
            self.host.vehicle_status(self.ids[j], wire.Mode.LAND, cause, self.t, reason)

    def land_all_after(self, e: BaseException) -> None:
        interrupted = isinstance(e, KeyboardInterrupt)
        if not interrupted:
            log.exception("%s failure", self.host.role)
        if self.killed:
            return
        cause = wire.Cause.INTERRUPTED if interrupted else wire.Cause.FAILURE
        reason = ("interrupted: landing" if interrupted
                  else f"{self.host.role} failure ({type(e).__name__}): landing")
        for j in self.land(list(range(len(self.ids)))):
            self.host.vehicle_status(self.ids[j], wire.Mode.LAND, cause, self.t, reason)
