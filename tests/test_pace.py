"""The agent's clock, one object per clock (agents/pace.py), over an in-process Zenoh
session: lockstep answers each own pose once and a tick sent again with the same bytes;
realtime takes the newest. Event counts, never wall-clock windows."""

from __future__ import annotations

import logging
import time

import pytest
import zenoh
from feswarm.agents.pace import LockstepPace, NotKnownDead, RealtimePace
from feswarm.agents.poses import PoseInbox

from feswarm.kernel import wire
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.inbox import Members
from feswarm.kernel.scenario import load_scenario, resolve_scenario, with_overrides
from tests.conftest import free_port

SC = load_scenario(resolve_scenario("formation"))


def peer_session() -> zenoh.Session:
    """One peer session on a loopback port, alone: what it puts, its own subscribers
    receive (no router, no other process)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{free_port()}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


@pytest.fixture(scope="module")
def session():
    s = peer_session()
    yield s
    s.close()


def pose(tick: int) -> bytes:
    return wire.encode(wire.Pose(sender="plant", seq=tick, t=tick * 0.005, tick=tick,
                                 pos=(0.0, 0.0, 1.0)))


def test_lockstep_answers_a_tick_sent_again_with_the_same_bytes_once_per_repeat(session):
    key = wire.key_pose("formation", "f1")
    sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(64))
    c, sent = AgentCounters(), []
    pace = LockstepPace(SC, c, sent.append)
    inbox = PoseInbox(wire.Rejects(logging.getLogger("test")), 10**6)
    order = inbox.order()
    for tick in (0, 1, 1, 2):  # the plant sends tick 1 again (its answer went missing)
        session.put(key, pose(tick))
    got, planned = [], None
    for _ in range(4):
        own = pace.own_pose(sub.handler, lambda s: inbox.take(s, order), planned)
        if own is not None and pace.is_new(own, planned):
            got.append(own.tick)
            pace.sent(own.tick, f"answer {own.tick}".encode())
            planned = own
    sub.undeclare()
    assert got == [0, 1, 2]  # each pose planned on once
    assert sent == [b"answer 1"] and c.setpoints_again == 1 and c.poses_in == 4
    assert pace.tick_of(planned) == 2  # inputs of the own tick


def test_realtime_takes_the_newest_own_pose_each_period(session):
    key = wire.key_pose("formation", "f2")
    sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(64))
    fast = with_overrides(SC, clock="realtime")
    c = AgentCounters()
    pace = RealtimePace(fast, c)
    inbox = PoseInbox(wire.Rejects(logging.getLogger("test")), 10**6)
    order = inbox.order()
    for tick in (5, 6, 7):
        session.put(key, pose(tick))
    # The three are delivered in order, on the session's thread: wait for the count (with
    # a timeout), one period at a time.
    own, deadline = None, time.monotonic() + 30.0
    while c.poses_in < 3 and time.monotonic() < deadline:
        own = pace.own_pose(sub.handler, lambda s: inbox.take(s, order), own)
    sub.undeclare()
    assert own is not None and own.tick == 7 and c.poses_in == 3
    assert pace.is_new(own, own) and pace.tick_of(own) is None  # a step every period


def test_sensed_poses_by_the_clock():
    own = wire.Pose(sender="plant", seq=10, t=1.0, tick=10, pos=(0.0, 0.0, 1.0))
    recent = {t: wire.Pose(sender="plant", seq=t, t=0.95 + t * 0.005, tick=t,
                           pos=(1.0, 0.0, 1.0)) for t in (8, 9, 11)}
    lock = LockstepPace(SC, AgentCounters(), lambda payload: None)
    assert lock.sensed(recent, own) is None  # not of the own tick: not sensed ...
    assert lock.overdue(recent[11], own, keep=4)  # ... and overdue: asked for
    old = wire.Pose(sender="plant", seq=1, t=0.5, tick=1, pos=(1.0, 0.0, 1.0))
    assert not lock.overdue(old, own, keep=4)  # not seen for long: not expected
    real = RealtimePace(with_overrides(SC, clock="realtime"), AgentCounters())
    assert real.sensed(recent, own).tick == 11  # the last received, fresh enough
    assert real.sensed({1: old}, own) is None  # older than MAX_AGE_S
    assert not real.overdue(recent[11], own, keep=4)


def test_lockstep_generators_are_everyone_not_known_dead(session):
    alive = Members()
    gens = NotKnownDead(["a", "b", "c"], alive, session)
    assert gens.current() == {"a", "b", "c"}  # nobody seen yet: nobody dead
    alive.seen.update({"a", "b"})
    alive.alive.add("a")  # b seen, then gone
    # A lone peer has no router: every token goes with one, so no death is believed.
    assert gens.current() == {"a", "b", "c"}
    real = RealtimePace(with_overrides(SC, clock="realtime"), AgentCounters())
    assert real.generators(["a", "b", "c"], alive, session).current() == {"a"}
