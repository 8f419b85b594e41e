"""The formation planner's tick without a swarm (agents/formation_planner.py): the real
planner on an in-process Zenoh session, its neighbours' poses put on their keys. Lockstep
plans on every neighbour as measured at the own pose's tick (Algorithm 1's synchronous
y^k), even when a newer pose is in; realtime on the newest; an own pose that lies about its
tick is not planned on, and counted; a master is on its trajectory w_j(t)."""

from __future__ import annotations

import logging
import time

import pytest
import zenoh
from feswarm.agents.formation import formation_role, formation_target
from feswarm.agents.formation_planner import FormationPlanner
from feswarm.agents.pace import LockstepPace, RealtimePace

from feswarm.kernel import wire
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.inbox import Members
from feswarm.kernel.scenario import load_scenario, resolve_scenario, with_overrides
from tests.test_pace import peer_session

SC = load_scenario(resolve_scenario("formation"))


@pytest.fixture
def session():
    s = peer_session()
    yield s
    s.close()


def pose(tick: int, x: float) -> wire.Pose:
    return wire.Pose(sender="plant", seq=tick, t=tick * 0.005, tick=tick, pos=(x, 0.5, 1.0))


def planner(session, sc, pace_of) -> tuple[FormationPlanner, AgentCounters, list]:
    c, held = AgentCounters(), list[zenoh.Subscriber]()
    p = FormationPlanner(sc, session, "f2", wire.Rejects(logging.getLogger("test")),
                         Members(), pace_of(c), c, held)
    return p, c, held


def put_neighbours(session, ticks: range) -> None:
    """f2's neighbours f1 and f3, each at x = tick / 100 (f1) and 1 + tick / 100 (f3)."""
    for tick in ticks:
        for j, x0 in (("f1", 0.0), ("f3", 1.0)):
            session.put(wire.key_pose(SC.name, j), wire.encode(pose(tick, x0 + tick / 100)))


def test_lockstep_plans_on_the_neighbours_of_the_own_tick(session):
    p, c, _ = planner(session, SC, lambda c: LockstepPace(SC, c, lambda payload: None))
    put_neighbours(session, range(0, 4))  # ticks 0-3: the plant a tick or more ahead
    own = pose(2, 0.4)
    want = formation_target(formation_role(SC, "f2"), own.pos,
                            [pose(2, 0.02).pos, pose(2, 1.02).pos], own.t)
    assert p.step(own) == want
    # Every neighbour pose taken from the channels is counted (those of tick 3 may still
    # be on their way: the wait ends with tick 2's).
    assert 6 <= c.poses_in == p.poses.received <= 8
    # An own pose far ahead of every neighbour's newest is a lie: not planned on, counted.
    assert p.step(pose(40, 0.4)) is None and c.own_ahead_of_neighbours == 1
    p.close()


def test_realtime_plans_on_the_newest(session):
    fast = with_overrides(SC, clock="realtime")
    p, c, _ = planner(session, fast, lambda c: RealtimePace(fast, c))
    put_neighbours(session, range(0, 4))
    own = pose(1, 0.4)
    want = formation_target(formation_role(fast, "f2"), own.pos,
                            [pose(3, 0.03).pos, pose(3, 1.03).pos], own.t)
    # The session delivers on its own thread: step until every pose is in (a count, with a
    # timeout), then once more on what is newest.
    deadline = time.monotonic() + 30.0
    while c.poses_in < 8 and time.monotonic() < deadline:
        p.step(own)
    assert c.poses_in == 8
    assert p.step(own) == want
    p.close()


def test_a_master_needs_no_neighbour_and_follows_its_trajectory(session):
    c, held = AgentCounters(), list[zenoh.Subscriber]()
    p = FormationPlanner(SC, session, "m2", wire.Rejects(logging.getLogger("test")),
                         Members(), LockstepPace(SC, c, lambda payload: None), c, held)
    assert p.nbrs == [] and held == []
    for t in (0.0, 5.0, 12.5, 20.0):
        own = wire.Pose(sender="plant", seq=0, t=t, tick=int(t / 0.005), pos=(0.0, 0.0, 1.0))
        assert p.step(own) == formation_target(formation_role(SC, "m2"), own.pos, [], t)
    p.close()
