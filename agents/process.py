"""The agent process of one UAV: measurements in, a planner's target out (formation:
Algorithm 1 or a master's trajectory, agents/formation_planner.py; coverage: one Lloyd step,
agents/coverage_planner.py).

Declare (the run's end, the liveliness watched, our publishers), join (the host's scenario
checked, the planner made, our token last, one agent per UAV), then the loop
(agents/loop.py): one setpoint per own pose or period, as the pace says (agents/pace.py:
lockstep answers each pose tick with a setpoint carrying the same tick; realtime steps every
tau on the wall clock with the newest poses it has).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import threading

import zenoh
from feswarm.agents.joining import already_running, only_holder
from feswarm.agents.loop import AgentLoop
from feswarm.agents.pace import make_pace
from feswarm.agents.planner import Planner
from feswarm.agents.poses import (  # noqa: F401  (re-exported: tests/test_intake.py)
    RECENT_POSES,
    NeighbourPoses,
    PoseInbox,
    pose_at,
)
from feswarm.agents.run_end import RunEnd
from feswarm.agents.status import AgentStatus

from feswarm.host.claims import Claims
from feswarm.kernel import qos, wire
from feswarm.kernel.clock import tick_period
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.inbox import Members
from feswarm.kernel.joining import check_host_scenario, scenario_digest
from feswarm.kernel.procargs import add_scenario_arguments, begin_process
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.session import add_zenoh_arguments, flush, open_client

log = logging.getLogger("agent")

OWN_POSE_QUEUE = 1024


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--id", required=True, help="the UAV this agent plans for")
    add_zenoh_arguments(p)


class AgentShell:
    """One agent's Zenoh side; ``run`` returns its exit status. ``counters``: the agent's
    one counter Struct, written by every part."""

    def __init__(self, sc: Scenario, session: zenoh.Session, me: str,
                 stack: contextlib.ExitStack) -> None:
        self.sc, self.session, self.me, self.swarm = sc, session, me, sc.name
        self.alive_key = wire.key_alive(sc.name, "agent", me)  # our token's, any session's
        self.rejects = wire.Rejects(log)
        self.counters = AgentCounters()
        self.neighbours = Members()
        self.plants = Members()  # whoever publishes the poses: a plant or a bridge
        self.end = RunEnd(self.rejects, self.plants, sc.duration_s, me,
                          Claims(sc.ids, self.rejects), self.counters, tick_period(sc))
        self.stack, self.hold = stack, stack.enter_context
        # Zenoh undeclares what is dropped: ``held`` keeps what the planners declare.
        self.held: list[zenoh.Subscriber] = []
        stack.callback(self.held.clear)
        # The own poses' channel: closed once, from whichever thread comes first (the run's
        # end, or the exit): two threads undeclaring one subscriber fail "Already borrowed".
        self.own_sub: zenoh.Subscriber | None = None
        self.own_close_lock = threading.Lock()
        s, hold, swarm = session, self.hold, self.swarm
        hold(s.declare_subscriber(wire.key_run(swarm), self.end.on_run))
        for role in wire.POSE_PUBLISHERS:
            hold(s.declare_subscriber(wire.key_status(swarm, role), self.end.on_host_status))
            hold(s.liveliness().declare_subscriber(wire.key_alive(swarm, role),
                                                   self.plants.on_sample, history=True))
        hold(s.liveliness().declare_subscriber(wire.key_alive(swarm, "agent"),
                                               self.neighbours.on_sample, history=True))
        self.sp_pub = hold(s.declare_publisher(wire.key_setpoint(swarm, me), **qos.STREAM))
        self.pace = make_pace(sc, self.counters, self.sp_pub.put)
        self.status = AgentStatus(
            hold(s.declare_publisher(wire.key_status(swarm, "agent", me), **qos.STATE)), me,
            scenario_digest(sc), self.rejects, self.counters, self.others_in,
            self.token_conflicts)
        self.watches: tuple[Members, ...] = ()  # the planner's own liveliness, once made

    def others_in(self) -> int:
        """Run states and liveliness changes received."""
        members = (self.neighbours, self.plants, *self.watches)
        return self.end.run_states + sum(m.samples for m in members)

    def token_conflicts(self) -> int:
        """Second sessions' tokens for an agent's or a host's id held, and host ids bound
        to a new session (a plant restarted, or another under its name)."""
        return self.neighbours.impostors + self.plants.impostors + self.plants.rebinds

    def make_planner(self) -> Planner | None:
        """The formation or coverage planner; None if coverage has no demand in time."""
        sc, args = self.sc, (self.sc, self.session, self.me, self.rejects, self.neighbours,
                             self.pace, self.counters, self.held)
        if sc.kind != "coverage":
            from feswarm.agents.formation_planner import FormationPlanner

            return FormationPlanner(*args)
        # Imported here: a formation agent need not load scipy's geometry at start-up.
        from feswarm.agents.coverage_planner import CoveragePlanner

        planner = CoveragePlanner(*args)
        if not planner.wait_for_density(sc.timing.startup_timeout_s):
            log.error("no demand density on %s after %.0f s: is the density driver running?",
                      wire.key_density(self.swarm), sc.timing.startup_timeout_s)
            return None
        return planner

    def run(self) -> ExitStatus:
        # Refuse a host whose scenario differs (raises ScenarioMismatch), before the token.
        check_host_scenario(self.session, self.sc, self.plants,
                            self.sc.timing.startup_timeout_s)
        planner = self.make_planner()
        if planner is None:
            return ExitStatus.STARTUP_TIMEOUT
        self.watches = planner.watches
        # Our own pose comes through a channel read by the planning thread: one pose, one
        # wake-up, no Python callback thread in between (coverage: the tick marker after
        # the tiles, agents/sensing.py).
        self.own_sub = own_sub = self.session.declare_subscriber(
            planner.own_key, zenoh.handlers.RingChannel(OWN_POSE_QUEUE))
        self.stack.callback(self.close_own_poses)
        # The token last: once others see it, this agent's subscriptions are declared.
        self.hold(self.session.liveliness().declare_token(
            wire.key_token(self.swarm, "agent", self.me, self.session)))
        if not only_holder(self.session, self.neighbours, self.swarm, self.me):
            return ExitStatus.CONFIG
        log.info("%s up (%s)", self.me, self.sc.kind)

        def on_end() -> None:
            self.close_own_poses()
            planner.interrupt()

        threading.Thread(target=self.end.watch, args=(self.session, on_end), daemon=True,
                         name="close-on-done").start()
        own = AgentLoop(self.sc, self.me, planner, self.pace, self.status, self.counters,
                        own_sub.handler, self.sp_pub, self.end.done, self.end.reach).run()
        self.linger(own.t if own is not None else 0.0)
        # The final status and its counters must not die with the session.
        flush(self.session, self.alive_key)
        log.info("%s done after %d steps; %d rejected messages", self.me,
                 self.counters.steps, self.rejects.total)
        return ExitStatus.SUCCESS

    def linger(self, t: float) -> None:
        """The final status, and again every qos.SAY_AGAIN_S until the plant or bridge has
        gone (at most qos.LINGER_S): it stays until the monitors, which wait for this
        status, have left, and a status is sent without blocking (feswarm.kernel.qos)."""
        def gone(timeout: float) -> bool:  # without a router nobody hears it: leave
            return (not list(self.session.info.routers_zid())
                    or self.plants.wait_for(lambda alive: not self.end.my_hosts(alive),
                                            timeout))

        qos.say_until(lambda: self.status.publish("done", t), gone)

    def close_own_poses(self) -> None:
        with self.own_close_lock:
            sub, self.own_sub = self.own_sub, None
            if sub is not None:
                with contextlib.suppress(zenoh.ZError):
                    sub.undeclare()


def run_agent(sc: Scenario, session: zenoh.Session, me: str) -> ExitStatus:
    if already_running(session, sc.name, me):
        return ExitStatus.CONFIG
    with contextlib.ExitStack() as stack:
        return AgentShell(sc, session, me, stack).run()


def main(args: argparse.Namespace) -> int:
    sc, opts = begin_process("agent", args.id, args)
    sc.vehicle(args.id)  # fail early, naming the id, if it is not in the scenario
    with open_client(opts) as session:
        return run_agent(sc, session, args.id)
