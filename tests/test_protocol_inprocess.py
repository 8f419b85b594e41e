"""The protocol's logic over real Zenoh, in one process: a router session on a loopback port
and client sessions beside it (a publisher, a receiver, an intruder), no interpreter started.

What the multiprocess fuzz and lie tests (test_fuzz, test_lies) show of a whole run, these
show of the code under it, on the transport it runs on: every fuzzed message a receiver
gets is refused by its strict decoder and counted exactly once, by kind, and the receiver
goes on accepting real messages; a status is believed only from its own key; a second
liveliness token for an id is ignored and counted, and does not hide the holder's death.
Every wait is on a condition, with a timeout.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from feswarm.host.intake import SetpointInbox
from feswarm.kernel import wire
from feswarm.kernel.inbox import Members
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.kernel.session import ZenohOptions, flush, open_session, router_config
from tests.conftest import client_session, free_port
from tests.test_fuzz import SAMPLES, garbage, is_rejected

BLOCK = zenoh.CongestionControl.BLOCK
WAIT_S = 30.0  # a generous bound on a condition that holds in milliseconds


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    """One router in this process, for every test of the module."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with open_session(router_config(ZenohOptions(endpoints=(ep,)))):
        yield ep


def drain(sub: zenoh.Subscriber, n: int) -> list[zenoh.Sample]:
    """Exactly ``n`` samples from a FIFO subscriber, within WAIT_S."""
    out: list[zenoh.Sample] = []
    deadline = time.monotonic() + WAIT_S
    while len(out) < n:
        sample = sub.handler.try_recv()
        if sample is not None:
            out.append(sample)
            continue
        assert time.monotonic() < deadline, f"{len(out)} of {n} samples arrived"
        time.sleep(0.001)  # polling a condition, with a deadline
    return out


def subscribe(session: zenoh.Session, key: str, depth: int) -> zenoh.Subscriber:
    """A FIFO subscriber the test drains (a full FIFO holds the sender back, it does not
    drop), known to the router when this returns."""
    sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(depth))
    flush(session, key)
    return sub


def test_every_fuzzed_message_is_refused_by_its_decoder_counted_once_by_kind():
    """test_fuzz's generator, without a transport: each payload is refused (never raises)
    and counted once, under a kind that names the message type."""
    rng = np.random.default_rng(7)
    for cls in SAMPLES:
        rejects = wire.Rejects(logging.getLogger("test"))
        made = 0
        while made < 300:
            payload = garbage(cls, rng)
            if not is_rejected(cls, payload):
                continue  # valid by chance
            made += 1
            assert wire.decode(cls, payload, "k", rejects) is None
        assert rejects.total == 300, cls
        assert all(kind.startswith(f"{cls.__name__}: ") for kind in rejects.by_kind), cls


def test_fuzzed_setpoints_through_zenoh_are_each_counted_and_a_real_one_still_flies(endpoint):
    """The plant's intake (test_fuzz's ``plant/plant`` count) on the wire: 500 fuzzed
    setpoints and one real answer after them, put on f1's key; the intake counts each
    refusal exactly and stores the real answer."""
    sc = load_scenario(resolve_scenario("formation"))
    rejects = wire.Rejects(logging.getLogger("test"))
    inbox = SetpointInbox(sc, rejects)
    inbox.published = 10
    key = wire.key_setpoint(sc.name, "f1")
    rng = np.random.default_rng(11)
    batch: list[bytes] = []
    while len(batch) < 500:
        payload = garbage(wire.Setpoint, rng)
        if is_rejected(wire.Setpoint, payload):
            batch.append(payload)
    real = wire.encode(wire.Setpoint(sender="f1", seq=1, t=0.05, tick=10,
                                     pos=(0.0, 0.0, 1.0)))
    with client_session(endpoint) as rx, client_session(endpoint) as tx:
        sub = subscribe(rx, key, len(batch) + 8)
        for payload in [*batch, real]:
            tx.put(key, payload, congestion_control=BLOCK)
        for sample in drain(sub, len(batch) + 1):
            inbox.on_sample(sample)
        sub.undeclare()
    assert rejects.total == len(batch)
    assert set(rejects.by_kind) <= {"Setpoint: invalid", "Setpoint: malformed"}
    assert inbox.recent.get("f1") is not None and inbox.recent.get("f1")[-1].seq == 1


def test_a_status_is_believed_only_from_its_own_key(endpoint):
    """test_fuzz's and test_lies' monitor counts: a well-formed Status of f1 put on f2's
    status key is not f2's; f2's own is."""
    key = wire.key_status("formation", "agent", "f2")
    forged = wire.Status(sender="f1", seq=1, t=0.1, role="agent", state="done")
    own = wire.Status(sender="f2", seq=1, t=0.1, role="agent", state="done")
    rejects = wire.Rejects(logging.getLogger("test"))
    with client_session(endpoint) as rx, client_session(endpoint) as tx:
        sub = subscribe(rx, key, 8)
        for st in (forged, own):
            tx.put(key, wire.encode(st), congestion_control=BLOCK)
        got = [wire.decode(wire.Status, s.payload.to_bytes(), str(s.key_expr), rejects)
               for s in drain(sub, 2)]
        sub.undeclare()
    assert [wire.status_from_its_sender(key, st) for st in got if st is not None] == [
        False, True]


def test_a_rogue_token_is_ignored_counted_and_does_not_hide_the_holders_death(endpoint):
    """test_lies row 3, on the liveliness the plant reads: f1's token from a second
    session, after the real agent's, is an impostor; when the real agent's session ends
    (as a SIGKILL closes its socket), f1 is dead, whatever the rogue still holds."""
    swarm_name = "formation"
    members = Members()
    with client_session(endpoint) as watcher:
        sub = watcher.liveliness().declare_subscriber(
            wire.key_alive(swarm_name, "agent"),
            members.on_sample, history=True)
        agent = client_session(endpoint)
        token = agent.liveliness().declare_token(wire.key_token(swarm_name, "agent", "f1",
                                                                agent))
        assert members.wait_for_tokens("f1", lambda held: len(held) == 1, WAIT_S)
        with client_session(endpoint) as rogue:
            fake = rogue.liveliness().declare_token(
                wire.key_token(swarm_name, "agent", "f1", rogue))
            assert members.wait_for_tokens("f1", lambda held: len(held) == 2, WAIT_S)
            assert members.impostors == 1 and members.alive == {"f1"}
            assert members.holder("f1") == str(agent.info.zid())
            del token
            agent.close()  # the real agent's end: its socket closes, its token goes
            assert members.wait_for_tokens(
                "f1", lambda held: held == {str(rogue.info.zid())}, WAIT_S)
            assert "f1" not in members.alive and "f1" in members.seen
            fake.undeclare()
        sub.undeclare()
    assert not members.alive
