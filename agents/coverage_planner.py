"""The coverage planner of one agent (Sec. 4.2, Algorithm 3): the shell around the core.

Each step: the demand density from the density driver (as the pace takes it: lockstep, the
one valid at the own pose's tick; realtime, the newest), the exact Voronoi cell from spatial
sensing (Algorithm 2 over agents/sensing.py), one Lloyd step (4.14) at the measured
position. In 2D the cell lives in the plane z = altitude and the setpoint holds that height.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import numpy as np
import zenoh
from feswarm.agents.coverage import adjustable_radius_cell, lloyd_step
from feswarm.agents.pace import Pace
from feswarm.agents.poses import Conflicts, OwnPose, PoseStream, decoded
from feswarm.agents.sensing import NeighbourSensing

from feswarm.kernel import wire
from feswarm.kernel.clock import tick_limit
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.demand import mixture_from_message
from feswarm.kernel.inbox import Members
from feswarm.kernel.order import CounterOrder, admit
from feswarm.kernel.scenario import Scenario
from feswarm.math.density import GaussianMixture
from feswarm.math.voronoi import CoincidentAgents

log = logging.getLogger("agent")

#: Algorithm 2's closing line, r_i <- 2 max ||u_i - q||, with a little room so that the next
#: step, a few millimetres on, does not have to enlarge it again.
NEXT_RADIUS_FACTOR = 2.1


#: Versions of the demand kept: a lockstep agent plans at most a tick or two behind the
#: driver (it computes LOOKAHEAD_TICKS ahead of the newest pose).
KEEP_VERSIONS = 16


class DensityInbox:
    """The demand as the density driver sends it, strictly decoded and checked, keyed to
    the pose ticks: the last KEEP_VERSIONS versions with the tick each holds from, and the
    tick the driver has reached. Each version is turned into a mixture once; a message of
    the version already held only moves ``reached`` on.

    The driver's messages can be lost (feswarm.kernel.qos: nothing blocks). Its versions
    are consecutive, so a version held without the one before it means one was lost:
    ``reached`` then stays where it was until the lost one is in (counted in ``gaps``), so
    that a lockstep agent never plans a tick on the version before the right one. The
    driver sends its recent messages again when the plant sends a tick again, and the
    plant does while an answer is missing.

    Its counters (``counters``, the agent's): densities_in (every message), density_updates,
    density_gaps, density_restarts."""

    def __init__(self, dims: int, rejects: wire.Rejects, limit: int,
                 counters: AgentCounters | None = None) -> None:
        self.dims, self.rejects = dims, rejects
        self.counters = AgentCounters() if counters is None else counters
        #: (version, valid_from, rho), oldest first.
        self.versions: list[tuple[int, int, GaussianMixture]] = []
        #: The version held, and the driver's clock (the tick it has reached): one message
        #: that lies about either costs at most itself (feswarm.kernel.order).
        self.version_order = CounterOrder(limit)
        self.clock_order = CounterOrder(limit)
        self.previous: GaussianMixture | None = None  # the newest demand before a restart
        self.ready = threading.Event()
        self.cond = threading.Condition()
        self._wanted: int | None = None  # the tick the planner waits for, if it does

    @property
    def version(self) -> int:
        return self.version_order.last

    @property
    def reached(self) -> int:
        return self.clock_order.last

    @property
    def updates(self) -> int:
        return self.counters.density_updates

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.counters.densities_in += 1  # heartbeats and rejected ones included
        key, msg = decoded(sample, wire.Density, self.rejects)
        if msg is None:
            return
        if msg.version == self.version:  # the driver's clock moved on (or its heartbeat)
            self._reach(msg.tick, key)
            return
        order = self.version_order
        if any(v == msg.version for v, _, _ in self.versions):  # held, below the newest
            newer = [valid_from for v, valid_from, _ in self.versions if v > msg.version]
            if not newer or msg.tick < newer[0]:
                # A resend (the plant sent a tick again, and the driver its recent ticks):
                # the version was current at that tick, as held. Nothing to take or undo;
                # undoing the newer ones would plan a tick already reached on an older demand
                # until the resend brought them back (64-agent runs differed so).
                return
            # The driver says that this version is current at a tick from which a newer
            # one held would hold: those newer ones were not its own. Undo them.
            with self.cond:
                self.rejects.reject("Density: jump undone", key,
                                    f"{msg.version} after {order.last}: {order.last} refused")
                order.back_to(msg.version)
                self.versions = [x for x in self.versions if x[0] <= msg.version]
            return
        verdict = admit(order, msg.version, self.rejects, "Density", key, take=False)
        if not verdict.accepted:
            return
        try:
            rho = mixture_from_message(msg, self.dims)
        except ValueError as e:
            self.rejects.reject("Density: not positive definite", key, str(e))
            return
        with self.cond:
            order.take(msg.version, verdict)
            # A version below the newest undoes the jump to it (feswarm.kernel.order).
            kept = [x for x in self.versions if x[0] < msg.version]
            self.versions = kept[-(KEEP_VERSIONS - 1):] + [(msg.version, msg.valid_from, rho)]
            if self.lacks_a_version():
                self.counters.density_gaps += 1  # a lost message, or a lie about one
        self.counters.density_updates += 1
        self._reach(msg.tick, key)
        self.ready.set()

    def restart(self) -> None:
        """A driver of another session took over (a restart): its versions and ticks start
        again, so the windows over the last one's are let go (an agent is never locked out
        by what it did not send). Its newest demand stays the one planned on until the new
        driver's first."""
        with self.cond:
            if self.versions:
                self.previous = self.versions[-1][2]
            self.versions = []
            self.version_order = CounterOrder(self.version_order.limit)
            self.clock_order = CounterOrder(self.clock_order.limit)
            self.counters.density_restarts += 1
            self.cond.notify_all()

    def lacks_a_version(self) -> bool:
        """Whether a version between two held ones is missing (call with ``cond`` held)."""
        v = self.versions
        return any(b[0] != a[0] + 1 for a, b in zip(v, v[1:]))

    def _reach(self, tick: int, key: str) -> None:
        with self.cond:
            if tick == self.reached or self.lacks_a_version():
                return  # the driver's heartbeat; or the driver is ahead of what is here
            if not admit(self.clock_order, tick, self.rejects, "Density tick", key).accepted:
                return
            # Wake the planner only once what it waits for is in: one wake-up, not one per
            # message (see feswarm.kernel.inbox.Latest).
            if self._wanted is not None and self.reached >= self._wanted:
                self.cond.notify_all()

    def poke(self) -> None:
        """Wake a waiting planner to look again (the driver's token changed)."""
        with self.cond:
            self.cond.notify_all()

    @property
    def rho(self) -> GaussianMixture | None:
        """The newest version (realtime: plan on what is freshest)."""
        versions = self.versions
        return versions[-1][2] if versions else self.previous

    def at(self, tick: int) -> GaussianMixture | None:
        """The version valid at pose tick ``tick``: the newest one from ``tick`` or before
        (the oldest kept, for an agent that joined after ``tick``'s version was sent)."""
        with self.cond:
            versions = self.versions
        for _, valid_from, rho in reversed(versions):
            if valid_from <= tick:
                return rho
        return versions[0][2] if versions else self.previous

    def wait_for_tick(self, tick: int, timeout: float, gone: Callable[[], bool]) -> bool:
        """Until the driver has reached pose tick ``tick``, or ``gone()`` says it will not
        (it died); False after ``timeout`` seconds."""
        with self.cond:
            if self.reached >= tick:
                return True
            self._wanted = tick
            try:
                return self.cond.wait_for(lambda: self.reached >= tick or gone(), timeout)
            finally:
                self._wanted = None


class CoveragePlanner:
    """Coverage (Sec. 4.2): the own pose from the tick marker after the tiles
    (NeighbourSensing.accept_tick), the demand from the density driver, the cell from
    spatial sensing. Its counters: radius_enlargements, coincident, cell_failures, sensed,
    sensed_most (and its parts': DensityInbox's, NeighbourSensing's)."""

    def __init__(self, sc: Scenario, session: zenoh.Session, me: str, rejects: wire.Rejects,
                 alive: Members, pace: Pace, counters: AgentCounters,
                 held: list[zenoh.Subscriber]) -> None:
        cov = sc.coverage
        self.d = cov.dims
        self.altitude = cov.altitude_m
        self.lo = np.array(sc.region.lo)[:self.d]
        self.hi = np.array(sc.region.hi)[:self.d]
        self.nu = sc.planner.nu
        self.r = cov.r0_m
        self.counters, self.pace = counters, pace
        self.own_key = wire.key_space_tick(sc.name)
        #: Two different poses (or tick markers) for one tick: not stepped on near it.
        self.conflicts = Conflicts(counters)
        self.own_order = PoseStream(tick_limit(sc))
        self.density = DensityInbox(self.d, rejects, tick_limit(sc), counters)
        self.session = session
        self.step_timeout_s = sc.timing.step_timeout_s
        held.append(session.declare_subscriber(wire.key_density(sc.name),
                                               self.density.on_sample))
        # A dead driver sends no more ticks: plan on its last demand rather than wait.
        self.drivers = Members(on_change=self.on_driver_change)
        self.watches: tuple[Members, ...] = (self.drivers,)
        self._driver_sessions: set[str] = set()  # the sessions whose demand is held
        held.append(session.liveliness().declare_subscriber(
            wire.key_alive(sc.name, "density"), self.drivers.on_sample, history=True))
        self.sensing = NeighbourSensing(session, sc, me, rejects,
                                        pace.generators(sc.ids, alive, session), pace, counters,
                                        self.conflicts)

    def take(self, sample: zenoh.Sample) -> OwnPose:
        return self.sensing.accept_tick(sample, self.own_order)

    def conflicted(self, tick: int) -> bool:
        """Whether a pose near ``tick`` came twice, different (agents/poses.py)."""
        return self.conflicts.near(tick)

    def wait_for_density(self, timeout: float) -> bool:
        return self.density.ready.wait(timeout)

    def on_driver_change(self) -> None:
        """A driver token came or went. One from a session whose demand is not the one held
        is a restart (DensityInbox.restart)."""
        sessions = {z for i in self.drivers.current() if (z := self.drivers.holder(i))}
        if sessions - self._driver_sessions and self._driver_sessions:
            log.info("a density driver of another session (%s) took over: its versions "
                     "start again", ", ".join(sorted(sessions - self._driver_sessions)))
            self.density.restart()
        if sessions:
            self._driver_sessions = sessions
        self.density.poke()

    def driver_gone(self) -> bool:
        """The density driver died: it was seen, its token is gone, and the router is up
        (every token goes with the router, and the driver sends again once it is back)."""
        return (bool(self.drivers.seen) and not self.drivers.current()
                and bool(list(self.session.info.routers_zid())))

    def step(self, own: wire.Pose) -> tuple[float, float, float]:
        p = np.array(own.pos)
        y = p[:self.d]
        rho = self.pace.demand(self.density, own, self.driver_gone)
        try:
            cell = adjustable_radius_cell(
                y, lambda r: self.sensing.sense(p, r, own), self.lo, self.hi, r0=self.r)
        except ValueError as e:
            # No cell to plan on: two vehicles at one point (CoincidentAgents; the plant's
            # or the bridge's safety layer keeps them apart, the next step sees them apart),
            # or a cell's LP that failed. Hold rather than crash, which would land the
            # vehicle; counted by kind, and said once.
            c = self.counters
            if isinstance(e, CoincidentAgents):
                c.coincident += 1
                first = c.coincident == 1
            else:
                c.cell_failures += 1
                first = c.cell_failures == 1
            if first:
                log.warning("no cell at %s: %s; holding position", y.tolist(), e)
            return self._setpoint(np.clip(y, self.lo, self.hi))
        self.counters.radius_enlargements += cell.enlargements
        self.counters.sensed = len(cell.neighbours)
        self.counters.sensed_most = max(self.counters.sensed_most, len(cell.neighbours))
        self.r = NEXT_RADIUS_FACTOR * cell.reach
        self.sensing.settle(p, cell.radius)
        if rho is None:  # not after wait_for_density: a demand once held is kept
            raise ValueError("no demand density to plan on")
        target = lloyd_step(y, cell.vertices, rho, nu=self.nu, lo=self.lo, hi=self.hi)
        return self._setpoint(target)

    def _setpoint(self, target: np.ndarray) -> tuple[float, float, float]:
        x = target.tolist()
        return (x[0], x[1], x[2] if self.d == 3 else self.altitude)

    def take_report(self) -> str:
        return ""  # a lost neighbour is not news in coverage: the cells re-partition

    def interrupt(self) -> None:
        """Nothing a coverage step waits for blocks without a timeout: nothing to end."""

    def close(self) -> None:
        self.sensing.close()
