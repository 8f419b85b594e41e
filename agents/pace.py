"""The agent's clock: ``LockstepPace`` and ``RealtimePace`` (the host side's LockstepRun and
RealtimeRun, feswarm.host, are the model). Every place where an agent's behaviour depends on
the clock asks its pace; nothing else in agents/ knows which clock runs.

Lockstep: the plant waits for every answer, so the agent answers each own pose once, with
inputs of exactly that pose's tick (the neighbours' poses, the demand, the sensed
vehicles), waiting for them as long as they take: a run is the same whatever the processes'
timing (Algorithm 1's synchronous y^k). A tick the plant sends again is answered again.
Realtime: every tau on the wall clock, plan on the newest of everything; nothing waits.
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import zenoh
from feswarm.agents.poses import NeighbourPoses, OwnPose

from feswarm.kernel import wire
from feswarm.kernel.clock import WallTicker, tick_period
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.inbox import Members
from feswarm.kernel.scenario import Scenario

if TYPE_CHECKING:
    from feswarm.math.density import GaussianMixture

log = logging.getLogger("agent")

#: Lockstep: our answers to the last few ticks, to send again when the plant sends a tick
#: again (its poses of tick k and k + 1: both may have been answered).
RECENT_ANSWERS = 4
#: Realtime: a sensed vehicle's pose older than this against ours is not sensed.
MAX_AGE_S = 0.1
#: Realtime: how long a sensing query may take (lockstep: the scenario's step timeout).
QUERY_TIMEOUT_S = 2.0

Take = Callable[[zenoh.Sample], OwnPose]


class Demand(Protocol):
    """The demand density as received (agents/coverage_planner.py, DensityInbox)."""

    @property
    def rho(self) -> GaussianMixture | None: ...

    def at(self, tick: int) -> GaussianMixture | None: ...

    def wait_for_tick(self, tick: int, timeout: float, gone: Callable[[], bool]) -> bool: ...


class Alive(Protocol):
    def current(self) -> set[str]: ...


class NotKnownDead:
    """Lockstep's generators of the Voronoi partition: every agent not known dead (its token
    seen, then gone with the router up), so that a run is the same whatever the timing: a
    token is delivered on a callback thread, which on a crowded machine may run after this
    agent's first steps, and an agent not yet seen alive would leave a hole in the cells it
    takes part in. (The plant starts only once every agent is up.)"""

    def __init__(self, ids: list[str], alive: Members, session: zenoh.Session) -> None:
        self.ids, self.alive, self.session = set(ids), alive, session
        self.last = set(ids)

    def current(self) -> set[str]:
        with self.alive.cond:
            dead = self.alive.seen - self.alive.alive
        if not dead:
            return self.ids
        # Every token goes with the router: that is no death.
        if list(self.session.info.routers_zid()):
            self.last = self.ids - dead
        return self.last


class LockstepPace:
    """One answer per own pose, on inputs of its tick. ``publish`` sends a setpoint's bytes
    (an answer sent again is the same bytes, so the same sequence number: a plant that has
    it counts a duplicate, one that lost it flies it)."""

    def __init__(self, sc: Scenario, counters: AgentCounters,
                 publish: Callable[[bytes], None]) -> None:
        self.counters, self.publish = counters, publish
        self.step_timeout_s = sc.timing.step_timeout_s
        # The plant waits for this step, so a query may take what the load makes it (64
        # agents' first queries on a crowded machine outlasted 2 s, and an agent that got
        # no reply planned as if it were alone).
        self.query_timeout_s = sc.timing.step_timeout_s
        self.answers: dict[int, bytes] = {}  # tick -> our setpoint to it, as sent
        self.period_s = tick_period(sc)
        #: Own poses taken ahead (``look_ahead``), not yet planned on, oldest first.
        self.ahead: collections.deque[OwnPose] = collections.deque()

    def own_pose(self, channel: zenoh.handlers.Handler[zenoh.Sample], take: Take,
                 prev: wire.Pose | None) -> wire.Pose | None:
        """Block for the next own pose; a tick the plant sends again that we answered is
        answered again (our answer may have been lost with a link closed and reopened)."""
        if self.ahead:
            own, again = self.ahead.popleft()
        else:
            sample = channel.recv()
            self.counters.poses_in += 1
            own, again = take(sample)
        if own is None and again is not None:
            payload = self.answers.get(again)
            if payload is not None:
                self.publish(payload)
                self.counters.setpoints_again += 1
        return own or prev

    def look_ahead(self, channel: zenoh.handlers.Handler[zenoh.Sample], take: Take) -> None:
        """Take the own poses in already, without waiting, to plan on later: a second pose
        of the tick being planned on is then compared with it before the answer goes
        (agents/poses.py, Conflicts). Taken in arrival order, as ``own_pose`` would."""
        while (sample := channel.try_recv()) is not None:
            self.counters.poses_in += 1
            self.ahead.append(take(sample))

    def run_time(self, own: wire.Pose) -> float:
        """The run's time at ``own``: its tick's (a lockstep pose's tick is bounded by the
        tick order and the neighbours' ticks; its ``t`` is its sender's word alone)."""
        return own.tick * self.period_s

    def is_new(self, own: wire.Pose, planned: wire.Pose | None) -> bool:
        """Each pose once. Not "a tick above the last": a pose that undoes a lying jump
        (feswarm.kernel.order) is older than the lie, and new."""
        return own is not planned

    def sent(self, tick: int, payload: bytes) -> None:
        self.answers[tick] = payload
        if len(self.answers) > RECENT_ANSWERS:  # the oldest: dicts keep order
            del self.answers[next(iter(self.answers))]

    def tick_of(self, own: wire.Pose) -> int | None:
        """The tick the inputs are taken at: the own pose's."""
        return own.tick

    def neighbour_poses(self, poses: NeighbourPoses, own: wire.Pose) -> bool:
        """Wait for every neighbour's pose of the own tick; False for an own pose that lies
        about its tick (NeighbourPoses.wait_for), counted."""
        if poses.wait_for(own.tick):
            return True
        self.counters.own_ahead_of_neighbours += 1
        log.warning("own pose of tick %d is ahead of the neighbours': not planned on (a pose "
                    "that lies about its tick)", own.tick)
        return False

    def demand(self, density: Demand, own: wire.Pose,
               gone: Callable[[], bool]) -> GaussianMixture | None:
        """The demand valid at the own tick, as formation plans on the neighbours' poses of
        that tick; waited for up to the step timeout unless the driver is ``gone``."""
        if not density.wait_for_tick(own.tick, self.step_timeout_s, gone):
            self.counters.waits_timed_out += 1
            log.warning("no demand for tick %d after %.0f s: planning on the newest (the run "
                        "now depends on timing)", own.tick, self.step_timeout_s)
        return density.at(own.tick)

    def sensed(self, recent: dict[int, wire.Pose], own: wire.Pose) -> wire.Pose | None:
        """A sensed vehicle's pose of the own tick."""
        return recent.get(own.tick)

    def overdue(self, newest: wire.Pose, own: wire.Pose, keep: int) -> bool:
        """Whether a vehicle seen within the last ``keep`` ticks should have a pose of the
        own tick (one that has none was not delivered: ask for it)."""
        return newest.tick >= own.tick - keep

    def generators(self, ids: list[str], alive: Members, session: zenoh.Session) -> Alive:
        return NotKnownDead(ids, alive, session)


class RealtimePace:
    """Every tau on the wall clock, on the newest of everything."""

    def __init__(self, sc: Scenario, counters: AgentCounters) -> None:
        self.counters = counters
        self.ticker = WallTicker(sc.planner.tau_s)
        self.query_timeout_s = QUERY_TIMEOUT_S  # realtime cannot wait

    def own_pose(self, channel: zenoh.handlers.Handler[zenoh.Sample], take: Take,
                 prev: wire.Pose | None) -> wire.Pose | None:
        """At the period, the newest own pose."""
        self.ticker.wait()
        newest = prev
        while (sample := channel.try_recv()) is not None:
            self.counters.poses_in += 1
            newest = take(sample).pose or newest
        return newest

    def look_ahead(self, channel: zenoh.handlers.Handler[zenoh.Sample], take: Take) -> None:
        """Nothing: every step drains the own channel to its newest."""

    def run_time(self, own: wire.Pose) -> float:
        return own.t  # the wall clock's run time, as the host stamped it

    def is_new(self, own: wire.Pose, planned: wire.Pose | None) -> bool:
        return True  # a step every period, on whatever is newest

    def sent(self, tick: int, payload: bytes) -> None:
        """Nothing is answered again in realtime."""

    def tick_of(self, own: wire.Pose) -> int | None:
        return None  # the newest

    def neighbour_poses(self, poses: NeighbourPoses, own: wire.Pose) -> bool:
        poses.drain()
        return True

    def demand(self, density: Demand, own: wire.Pose,
               gone: Callable[[], bool]) -> GaussianMixture | None:
        return density.rho

    def sensed(self, recent: dict[int, wire.Pose], own: wire.Pose) -> wire.Pose | None:
        """A sensed vehicle's newest pose, if no older than MAX_AGE_S against ours."""
        newest = next(reversed(recent.values()))  # the last received
        return newest if own.t - newest.t <= MAX_AGE_S else None

    def overdue(self, newest: wire.Pose, own: wire.Pose, keep: int) -> bool:
        return False  # nothing is expected of a tick: what is not fresh is not sensed

    def generators(self, ids: list[str], alive: Members, session: zenoh.Session) -> Alive:
        return alive  # the agents alive now


Pace = LockstepPace | RealtimePace


def make_pace(sc: Scenario, counters: AgentCounters, publish: Callable[[bytes], None]) -> Pace:
    """The scenario's clock's pace."""
    if sc.clock == "lockstep":
        return LockstepPace(sc, counters, publish)
    return RealtimePace(sc, counters)
