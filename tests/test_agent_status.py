"""An agent's status (agents/status.py) carries its one counter Struct typed
(``agent_counters``) and its rejections by kind (``rejects``), the old flat ``counters``
empty; the message totals are the sums of the counters' own fields, this status counted.
Over an in-process Zenoh session: the status as a monitor receives it."""

from __future__ import annotations

import logging
import time

import zenoh
from feswarm.agents.status import AgentStatus

from feswarm.kernel import wire
from feswarm.kernel.counters import AgentCounters
from tests.test_pace import peer_session


def test_the_status_carries_the_typed_counters_and_the_rejects_by_kind():
    got: list[wire.Status] = []
    with peer_session() as session:
        key = wire.key_status("formation", "agent", "f1")
        sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(16))
        rejects = wire.Rejects(logging.getLogger("test"))
        rejects.reject("Pose: stale", "fes/v1/formation/pose/f2", "tick 3 after 4")
        c = AgentCounters(poses_in=30, densities_in=2, setpoints_out=10, queries_out=4)
        status = AgentStatus(session.declare_publisher(key), "f1", "", rejects, c,
                             others_in=lambda: 5)
        status.publish("running", 1.0)
        status.publish("done", 2.0)
        deadline = time.monotonic() + 30.0
        while len(got) < 2 and time.monotonic() < deadline:
            sample = sub.handler.try_recv()
            if sample is None:
                time.sleep(0.01)
                continue
            st = wire.decode(wire.Status, sample.payload.to_bytes(), key, rejects)
            assert st is not None
            got.append(st)
        sub.undeclare()
    assert [st.state for st in got] == ["running", "done"]
    last = got[-1].agent_counters
    assert last is not None and got[-1].counters == {}
    assert got[-1].rejects == {"Pose: stale": 1} and got[-1].rejected == 1
    assert last.statuses_out == 2 and last.others_in == 5  # this status counted
    assert last.msgs_in == 30 + 2 + 5 and last.msgs_out == 10 + 2 + 4
    assert got[0].agent_counters is not None and got[0].agent_counters.statuses_out == 1
