"""The density driver process: publishes the demand rho(q, t) of the scenario (Sec. 5.4).

It reads the run's clock from the poses of one vehicle, and publishes the density on
``density`` with a growing ``version`` whenever its parameters change, stamped with the pose
tick it holds from (``valid_from``) and the tick the driver has reached (``tick``).

In lockstep the demand is keyed to the ticks, as planning on poses is: the driver computes
it for every tick in order, ``LOOKAHEAD_TICKS`` past the newest pose (the demand is the
scenario's function of simulated time, so agents need not wait a hop for it), and says every
tick which tick it has reached; an agent answering tick k waits until it knows the version
valid at k. So a coverage run is the same whatever the processes' timing. After a router
outage (the plant resends old ticks) it sends its last RESEND_TICKS ticks again: what was
in flight died with the router. In realtime it publishes on a change, for the newest pose's
time, and agents use the newest version.

Either way it repeats the current version every HEARTBEAT_S, so that a process that joins
late (an agent restarted mid-run) has it at once.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import msgspec
import zenoh

from feswarm.kernel import qos, wire
from feswarm.kernel.clock import tick_period
from feswarm.kernel.counters import DensityCounters
from feswarm.kernel.demand import demand_message
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.inbox import Members
from feswarm.kernel.joining import check_host_scenario
from feswarm.kernel.procargs import add_scenario_arguments, start_process
from feswarm.kernel.scenario import Scenario, ScenarioError
from feswarm.kernel.session import add_zenoh_arguments, open_client

log = logging.getLogger("density")

HEARTBEAT_S = 0.5
#: Lockstep: the demand is computed this many ticks past the newest pose. With the one-tick
#: setpoint delay the plant publishes tick k + 1 while agents answer tick k.
LOOKAHEAD_TICKS = 2
#: Lockstep: the ticks sent again after a router outage (as the plant's resend).
RESEND_TICKS = 200
#: ... at most this often, however many old poses the plant's resend brings.
RESEND_EVERY_S = 1.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--id", default="density", help="this driver's id (default: density)")
    add_zenoh_arguments(p)


class Clock:
    """The run's clock as the newest pose says (tick and time), whether the plant resent
    older ticks (after a router outage), and whether the run is over."""

    def __init__(self, rejects: wire.Rejects) -> None:
        self.tick = -1
        self.t = 0.0
        self.rejects = rejects
        self.changed = threading.Event()
        self.resent = False
        self.done = False

    def take_resent(self) -> bool:
        """Whether the plant resent older ticks since the last call."""
        resent, self.resent = self.resent, False
        return resent

    def on_pose(self, sample: zenoh.Sample) -> None:
        pose = wire.decode(wire.Pose, sample.payload.to_bytes(), str(sample.key_expr),
                           self.rejects)
        if pose is None:
            return
        if pose.tick > self.tick:
            self.tick, self.t = pose.tick, pose.t
            self.changed.set()
        elif pose.tick < self.tick:
            self.resent = True
            self.changed.set()

    def on_run(self, sample: zenoh.Sample) -> None:
        run = wire.decode(wire.RunState, sample.payload.to_bytes(), str(sample.key_expr),
                          self.rejects)
        if run is not None and run.phase == "done":
            self.done = True
            self.changed.set()


class Driver:
    """Turns the clock into density messages: ``step`` after every clock change."""

    def __init__(self, sc: Scenario, ident: str, pub: zenoh.Publisher,
                 counters: DensityCounters | None = None) -> None:
        self.sc, self.ident, self.pub = sc, ident, pub
        self.counters = counters if counters is not None else DensityCounters()
        self.period = tick_period(sc)
        self.lockstep = sc.clock == "lockstep"
        self.seq = self.version = 0
        self.current: wire.Density | None = None  # the newest version, as last sent
        self.params: tuple[list[wire.GaussianComponent], float] | None = None
        self.reached = -1  # lockstep: the demand of every tick up to this one is out
        self.sent: dict[int, bytes] = {}  # lockstep: by tick, for a resend
        self.last_sent = 0.0
        self.last_resend = -RESEND_EVERY_S

    def demand(self, tick: int, t: float) -> wire.Density:
        """The demand at ``t``, as a new version (valid from ``tick``) if it changed."""
        msg = demand_message(self.sc.density, t, sender=self.ident, seq=self.seq,
                             version=self.version)
        params = (msg.components, msg.uniform)
        if params != self.params or self.current is None:
            self.version += 1
            self.params = params
            self.current = msgspec.structs.replace(msg, version=self.version,
                                                   valid_from=tick, tick=tick)
        return self.current

    def put(self, msg: wire.Density, tick: int, t: float) -> None:
        msg = msgspec.structs.replace(msg, seq=self.seq, t=t, tick=tick)
        payload = wire.encode(msg)
        self.pub.put(payload)
        self.seq += 1
        self.counters.densities_out += 1
        self.last_sent = time.monotonic()
        if self.lockstep:
            self.sent[tick] = payload
            for old in [k for k in self.sent if k <= tick - RESEND_TICKS]:
                del self.sent[old]

    def step(self, clock: Clock) -> None:
        if self.lockstep:
            self.step_lockstep(clock)
            return
        tick = max(clock.tick, 0)
        before = self.version
        msg = self.demand(tick, clock.t)
        if self.version != before or time.monotonic() - self.last_sent >= HEARTBEAT_S:
            self.put(msg, tick, clock.t)

    def step_lockstep(self, clock: Clock) -> None:
        if clock.take_resent() and time.monotonic() - self.last_resend >= RESEND_EVERY_S:
            self.last_resend = time.monotonic()
            log.info("the plant resent old ticks (a router outage): sending ticks %d..%d "
                     "again", min(self.sent), max(self.sent))
            self.counters.resends += 1
            for k in sorted(self.sent):
                self.pub.put(self.sent[k])
                self.counters.densities_again += 1
        # Before the first pose only tick 0's demand, repeated by the heartbeat: an agent
        # that subscribes late in the start-up gets it before it declares itself up, and
        # the versions of later ticks once the plant ticks, by when every agent listens.
        target = clock.tick + LOOKAHEAD_TICKS if clock.tick >= 0 else 0
        if target - self.reached > RESEND_TICKS:
            # Joined a run under way (a restart): from its clock on, not a burst of every
            # tick since 0 (agents take a driver of a new session as a restart).
            log.info("joining the run at tick %d", clock.tick)
            self.counters.joins_under_way += 1
            self.reached = clock.tick - 1
        if target <= self.reached:
            if time.monotonic() - self.last_sent >= HEARTBEAT_S and self.current is not None:
                self.put(self.current, self.reached, self.reached * self.period)
            return
        # Every tick in order: a version valid from a tick no agent was told about would
        # leave that tick on the one before, depending on when the driver woke.
        for k in range(self.reached + 1, target + 1):
            before = self.version
            msg = self.demand(k, k * self.period)
            if self.version != before or k == target:
                self.put(msg, k, k * self.period)
        self.reached = target


def run_driver(sc: Scenario, session: zenoh.Session, ident: str) -> ExitStatus:
    swarm = sc.name
    rejects = wire.Rejects(log)
    clock = Clock(rejects)
    hosts = Members()
    # Zenoh undeclares a subscriber or token when its handle is dropped: hold them.
    held: list[object] = [
        session.declare_subscriber(wire.key_pose(swarm, sc.ids[0]), clock.on_pose),
        session.declare_subscriber(wire.key_run(swarm), clock.on_run)]
    held += [session.liveliness().declare_subscriber(wire.key_alive(swarm, role),
                                                     hosts.on_sample, history=True)
             for role in wire.POSE_PUBLISHERS]
    pub = session.declare_publisher(wire.key_density(swarm), **qos.STREAM)
    # A demand for another scenario's run must not reach its agents.
    check_host_scenario(session, sc, hosts, sc.timing.startup_timeout_s)
    held.append(session.liveliness().declare_token(wire.key_token(swarm, "density", ident,
                                                                  session)))
    counters = DensityCounters()
    driver = Driver(sc, ident, pub, counters)
    log.info("driving the demand of %s (%d components, until t = %.1f s, %s)", swarm,
             len(sc.density.components), sc.t_max_s,
             f"keyed to the ticks, {LOOKAHEAD_TICKS} ahead" if driver.lockstep
             else "for the newest pose's time")
    driver.step(clock)  # the demand at the start, before any pose
    while not clock.done:
        clock.changed.wait(HEARTBEAT_S)
        clock.changed.clear()
        driver.step(clock)
    log.info("run over: %d densities published (%d sent again, in %d resends), last version "
             "%d, last tick %d, %d joins under way; %d rejected messages",
             counters.densities_out, counters.densities_again, counters.resends,
             driver.version, driver.reached, counters.joins_under_way, rejects.total)
    return ExitStatus.SUCCESS


def main(args: argparse.Namespace) -> int:
    sc = start_process("density", args)
    if sc.kind != "coverage":
        raise ScenarioError(f"scenario `{sc.name}` is {sc.kind}: it has no demand density")
    with open_client(args) as session:
        return run_driver(sc, session, args.id)
