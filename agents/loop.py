"""An agent's step loop: one setpoint per own pose (lockstep) or period (realtime), as its
pace says, until the run is over."""

from __future__ import annotations

import logging
import threading
import time
from typing import Protocol, cast

import zenoh
from feswarm.agents.pace import Pace
from feswarm.agents.planner import Planner
from feswarm.agents.status import AgentStatus

from feswarm.kernel import wire
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.units import Vec3

log = logging.getLogger("agent")

STATUS_EVERY_STEPS = 400


class Reach(Protocol):
    """agents/run_end.py's ``RunEnd.reach``."""

    def __call__(self, t: float, *, counts: bool = True) -> None: ...


class AgentLoop:
    """``own``: the channel of the planner's own-pose key; ``setpoints``: our setpoint's
    publisher; ``done``: set once the run is over (and by the loop on its way out);
    ``reach``: told the run time of each own pose stepped on (agents/run_end.py: a "done"
    is believed only at a time reached).

    A step on a tick with conflicting inputs (two different poses for it: agents/poses.py)
    is not taken: the last setpoint is sent again for that tick, counted as
    ``conflict_holds``, so that the vehicle stays where it was commanded while nobody can
    tell which pose was the plant's."""

    def __init__(self, sc: Scenario, me: str, planner: Planner, pace: Pace,
                 status: AgentStatus, counters: AgentCounters,
                 own: zenoh.handlers.Handler[zenoh.Sample], setpoints: zenoh.Publisher,
                 done: threading.Event, reach: Reach) -> None:
        self.me, self.yaw = me, sc.vehicle(me).yaw
        self.lo, self.hi = sc.region.lo, sc.region.hi
        self.planner, self.pace, self.status, self.counters = planner, pace, status, counters
        self.own, self.setpoints, self.done, self.reach = own, setpoints, done, reach
        self.last_target: tuple[float, ...] | None = None  # the last one stepped to

    def run(self) -> wire.Pose | None:
        """Until the run is over; the last own pose."""
        own: wire.Pose | None = None
        planned: wire.Pose | None = None  # the own pose last planned on
        c, pace, planner = self.counters, self.pace, self.planner
        # Sequence numbers from the wall clock: a restarted agent continues above its
        # previous life's, so the plant does not reject it as stale.
        seq = time.time_ns() // 1000
        self.status.publish("starting", 0.0)
        try:
            while not self.done.is_set():
                own = pace.own_pose(self.own, planner.take, own)
                if own is None or not pace.is_new(own, planned):
                    continue
                self.status.loop_started()
                target = self.step(own)
                if target is None:
                    continue
                target = self.unless_conflicted(own, target)
                # Every planner's target is a 3-vector (the region's dimension).
                payload = wire.encode(wire.Setpoint(sender=self.me, seq=seq, t=own.t,
                                                    tick=own.tick, pos=cast(Vec3, target),
                                                    yaw=self.yaw))
                self.setpoints.put(payload)
                pace.sent(own.tick, payload)
                c.setpoints_out += 1
                seq += 1
                planned = own
                c.steps += 1
                if report := planner.take_report():
                    self.status.publish("running", own.t, report)
                elif c.steps % STATUS_EVERY_STEPS == 0:
                    self.status.publish("running", own.t)
        except zenoh.ZError:
            pass  # the own-pose channel was closed: the run is over
        finally:
            self.done.set()  # releases the closer thread on every exit path
            planner.close()
        return own

    def unless_conflicted(self, own: wire.Pose,
                          target: tuple[float, ...]) -> tuple[float, ...]:
        """``target``, or the last setpoint (the measured position, clamped onto FR, before
        the first) if an input near ``own``'s tick conflicts; the own poses already in are
        taken first (lockstep: the plant's pose of a tick a lie came first for may be)."""
        self.pace.look_ahead(self.own, self.planner.take)
        if not self.planner.conflicted(own.tick):
            self.last_target = target
            self.reach(self.pace.run_time(own))
            return target
        self.counters.conflict_holds += 1
        self.reach(self.pace.run_time(own), counts=False)
        if self.last_target is not None:
            return self.last_target
        return self.clamped(own)

    def clamped(self, own: wire.Pose) -> tuple[float, ...]:
        """The measured position, clamped onto the flying region."""
        return tuple(min(max(float(v), a), b) for v, a, b in zip(own.pos, self.lo, self.hi))

    def step(self, own: wire.Pose) -> tuple[float, ...] | None:
        """The planner's step; a step that raises (a bug, or a state no test foresaw) holds
        the vehicle where it was measured (so that a lockstep plant is answered and goes
        on), is counted as ``step_failures``, logged and reported once: the agent lives
        on, and plans again on the next pose."""
        try:
            return self.planner.step(own)
        except zenoh.ZError:
            raise  # the run's end closing a channel a wait was blocked on
        except Exception as e:
            self.counters.step_failures += 1
            if self.counters.step_failures == 1:
                log.exception("step at tick %d failed; holding at the measured position "
                              "(further failures counted as step_failures)", own.tick)
                self.status.publish("running", own.t, f"step failed at tick {own.tick}: "
                                    f"{type(e).__name__}: {e}; holding")
            return self.clamped(own)
