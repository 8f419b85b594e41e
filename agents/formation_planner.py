"""The formation planner of one agent (Sec. 4.1): the shell around ``formation_target``.

A follower learns its neighbours N_i from the scenario's graph, watches their liveliness,
subscribes to its own and its neighbours' poses only, and every step runs one projected
pseudo-gradient step (Algorithm 1) at the *measured* positions. A master is a UAV too: its
agent publishes the scenario's trajectory w_j(t), with t the plant's clock as read from its
own pose, and needs no neighbour's pose.
"""

from __future__ import annotations

import logging

import zenoh
from feswarm.agents.formation import Master, formation_role, formation_target
from feswarm.agents.pace import Pace
from feswarm.agents.poses import Conflicts, NeighbourPoses, OwnPose, PoseInbox, pose_at

from feswarm.kernel import wire
from feswarm.kernel.clock import tick_limit
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.inbox import Members
from feswarm.kernel.scenario import Scenario

log = logging.getLogger("agent")


class FormationPlanner:
    """Formation (Sec. 4.1): the graph's neighbours, subscribed to by id (``alive``: the
    agents' liveliness). Its counters: neighbour_losses, neighbours_alive."""

    def __init__(self, sc: Scenario, session: zenoh.Session, me: str, rejects: wire.Rejects,
                 alive: Members, pace: Pace, counters: AgentCounters,
                 held: list[zenoh.Subscriber]) -> None:
        self.session, self.me, self.alive = session, me, alive
        self.pace, self.counters = pace, counters
        self.report = ""  # something the monitor should hear about now, in a status note
        self.role = formation_role(sc, me)
        #: Two different poses for one tick, own or a neighbour's: not stepped on near it.
        self.conflicts = Conflicts(counters)
        self.inbox = PoseInbox(rejects, tick_limit(sc), self.conflicts)
        self.own_key = wire.key_pose(sc.name, me)
        self.own_order = self.inbox.order()
        self.watches: tuple[Members, ...] = ()
        # A master follows its trajectory and needs no neighbour's pose: subscribe to none.
        self.nbrs = [] if isinstance(self.role, Master) else sc.neighbours(me)
        self.poses = NeighbourPoses(session, sc.name, self.nbrs, self.inbox, held, counters)
        self.alive_before: set[str] = set()
        self.alive_changes = -1  # the Members change count last looked at
        log.info("%s (%s) neighbours %s", me, sc.vehicle(me).role, self.nbrs)

    def take(self, sample: zenoh.Sample) -> OwnPose:
        return self.inbox.take(sample, self.own_order)

    def conflicted(self, tick: int) -> bool:
        """Whether a pose near ``tick`` came twice, different (agents/poses.py)."""
        return self.conflicts.near(tick)

    def step(self, own: wire.Pose) -> tuple[float, ...] | None:
        if isinstance(self.role, Master):
            return formation_target(self.role, own.pos, (), own.t)
        nbrs, poses = self.nbrs, self.poses
        if not self.pace.neighbour_poses(poses, own):
            return None
        recent = poses.recent
        if not all(recent[j] for j in nbrs):
            return None  # no measurement of a neighbour yet: nothing to plan from
        if self.alive.changes != self.alive_changes:
            self.watch_liveliness()
        # Lockstep: every neighbour as measured at the own pose's tick (Algorithm 1's
        # synchronous y^k), so a run is the same whatever the processes' timing.
        at = self.pace.tick_of(own)
        return formation_target(self.role, own.pos, [pose_at(recent[j], at).pos for j in nbrs],
                                own.t)

    def watch_liveliness(self) -> None:
        """On a change of the agents' tokens: a neighbour lost is counted and reported."""
        self.alive_changes = self.alive.changes
        alive_now = self.alive.current() & set(self.nbrs)
        lost = self.alive_before - alive_now
        # Every token vanishes with the router too: only a loss with the router up is one.
        if lost and list(self.session.info.routers_zid()):
            self.counters.neighbour_losses += len(lost)
            # The formation's optimum (4.6) needs every follower's path to a master: say
            # that it is broken, instead of converging quietly to something else.
            self.report = (f"neighbour(s) {', '.join(sorted(lost))} lost (liveliness): the "
                           f"path through {self.me} is broken; planning on their last poses")
            log.warning("%s", self.report)
        self.alive_before = alive_now
        self.counters.neighbours_alive = len(alive_now)

    def take_report(self) -> str:
        report, self.report = self.report, ""
        return report

    def interrupt(self) -> None:
        """End a blocking wait for the neighbours' poses (the run is over)."""
        self.poses.close()

    def close(self) -> None:
        self.poses.close()
