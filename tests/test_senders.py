"""bridge/senders.py: a blocked dongle stalls neither another dongle's vehicles nor the
caller; latest wins; fair order; counters. The links are fake objects whose send blocks on
an event (the hardware edge: cflib's ``send_packet`` waiting for its one-packet queue)."""

from __future__ import annotations

import threading

import pytest
from feswarm.bridge.senders import DongleSenders, dongle_key, per_link, percentile

TIMEOUT_S = 10.0


class FakeLink:
    """A link whose sends are recorded, and block while ``gate`` is clear."""

    def __init__(self, gate: threading.Event | None = None, clock=None, cost_s: float = 0.0):
        self.gate = gate
        self.sent: list[object] = []
        self.entered = threading.Event()  # a send is under way
        self.clock, self.cost_s = clock, cost_s

    def send(self, value) -> None:
        self.entered.set()
        if self.gate is not None:
            assert self.gate.wait(TIMEOUT_S), "gate never opened"
        if self.clock is not None:
            self.clock.t += self.cost_s
        self.sent.append(value)


class StepClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def wait_until(cond) -> bool:
    """Poll ``cond`` until true (True) or the timeout (False)."""
    tick = threading.Event()
    for _ in range(int(TIMEOUT_S / 0.01)):
        if cond():
            return True
        tick.wait(0.01)
    return bool(cond())


def in_thread(fn) -> bool:
    """Run ``fn`` on a thread; True if it returned within the timeout (it did not block)."""
    t = threading.Thread(target=fn, daemon=True)
    t.start()
    t.join(TIMEOUT_S)
    return not t.is_alive()


def test_dongle_keys_follow_cflibs_uri():
    assert dongle_key("radio://0/80/2M/E7E7E7E701") == dongle_key("radio://0/90/2M") == "radio://0"
    assert dongle_key("radio://1/80/2M/E7E7E7E701") == "radio://1"
    assert dongle_key("udp://127.0.0.1:19850") != dongle_key("udp://127.0.0.1:19851")


def test_a_blocked_dongle_stalls_neither_another_dongle_nor_the_caller():
    gate = threading.Event()
    stuck, free = FakeLink(gate), FakeLink()
    with DongleSenders() as s:
        s.add("a", "radio://0/80/2M/E7E7E7E701")
        s.add("b", "radio://1/90/2M/E7E7E7E702")
        s.submit("a", "setpoint", lambda: stuck.send(0))
        assert stuck.entered.wait(TIMEOUT_S)  # dongle 0 is now inside a blocking send

        def tick():
            for k in range(200):
                assert s.submit("a", "setpoint", lambda k=k: stuck.send(k))
                assert s.submit("a", "extpos", lambda k=k: stuck.send(("pos", k)))
                assert s.submit("b", "setpoint", lambda k=k: free.send(k))

        assert in_thread(tick), "submit blocked behind a stuck dongle"
        assert s.wait_idle(0.0) is False  # dongle 0 still holds its packets
        # b's newest setpoint goes out while a is still stuck
        assert wait_until(lambda: free.sent and free.sent[-1] == 199)
        assert not gate.is_set()
        assert stuck.sent == []
        gate.set()
        assert s.wait_idle(TIMEOUT_S)
    # a: the first, then only the newest of each kind; the rest superseded
    assert stuck.sent[0] == 0 and sorted(map(str, stuck.sent[1:])) == sorted(
        map(str, [199, ("pos", 199)]))
    st = s.stats("a")
    assert (st.sent, st.superseded) == (3, 2 * 200 - 2)
    sb = s.stats("b")
    assert sb.sent + sb.superseded == 200 and sb.sent >= 1


def test_vehicles_sharing_a_dongle_wait_for_it_then_go():
    """Two links on one Crazyradio share its thread, as they share its USB device."""
    gate = threading.Event()
    a, c = FakeLink(gate), FakeLink()
    with DongleSenders() as s:
        s.add("a", "radio://0/80/2M/E7E7E7E701")
        s.add("c", "radio://0/80/2M/E7E7E7E703")
        assert s.dongles() == {"radio://0": ["a", "c"]}
        s.submit("a", "setpoint", lambda: a.send(1))
        assert a.entered.wait(TIMEOUT_S)
        s.submit("c", "setpoint", lambda: c.send(1))
        assert not s.wait_idle(0.05) and c.sent == []
        gate.set()
        assert s.wait_idle(TIMEOUT_S)
    assert c.sent == [1]


def test_latest_wins():
    gate = threading.Event()
    link = FakeLink(gate)
    with DongleSenders() as s:
        s.add("a", "udp://127.0.0.1:19850")
        s.submit("a", "setpoint", lambda: link.send("first"))
        assert link.entered.wait(TIMEOUT_S)
        for k in range(5):
            s.submit("a", "setpoint", lambda k=k: link.send(k))
        gate.set()
        assert s.wait_idle(TIMEOUT_S)
    assert link.sent == ["first", 4]
    assert s.stats("a")[:3] == (2, 4, 0)


def test_pending_slots_are_served_round_robin():
    """Three vehicles, two kinds each, all pending behind one held send: each slot goes once
    before any goes twice, vehicles in turn (the first held one aside)."""
    gate = threading.Event()
    link = FakeLink(gate)
    with DongleSenders() as s:
        for uav in "xyz":
            s.add(uav, f"radio://0/80/2M/E7E7E7E7{ord(uav):02X}")
        s.submit("x", "setpoint", lambda: link.send("hold"))
        assert link.entered.wait(TIMEOUT_S)
        for uav in "zyx":
            for kind in ("extpos", "setpoint"):
                s.submit(uav, kind, lambda uav=uav, kind=kind: link.send((uav, kind)))
        gate.set()
        assert s.wait_idle(TIMEOUT_S)
    served = link.sent[1:]
    assert sorted(served) == sorted((u, k) for u in "xyz" for k in ("setpoint", "extpos"))
    # after x's setpoint: x extpos, then y's, then z's, then x's setpoint (round robin)
    assert served == [("x", "extpos"), ("y", "setpoint"), ("y", "extpos"), ("z", "setpoint"),
                      ("z", "extpos"), ("x", "setpoint")]


def test_send_time_percentiles_on_an_injected_clock():
    clock = StepClock()
    link = FakeLink(clock=clock, cost_s=0.003)
    with DongleSenders(clock=clock) as s:
        s.add("a", "udp://127.0.0.1:19850")
        for k in range(20):
            s.submit("a", "setpoint", lambda k=k: link.send(k))
            assert s.wait_idle(TIMEOUT_S)
    st = s.stats("a")
    assert st.sent == 20 and st.send_p50_ms == pytest.approx(3.0)
    assert st.send_p95_ms == pytest.approx(3.0)


def test_a_failing_send_is_counted_and_the_thread_lives_on():
    link = FakeLink()

    def boom():
        raise RuntimeError("link closed")

    with DongleSenders() as s:
        s.add("a", "udp://127.0.0.1:19850")
        s.submit("a", "setpoint", boom)
        assert s.wait_idle(TIMEOUT_S)
        s.submit("a", "setpoint", lambda: link.send(1))
        assert s.wait_idle(TIMEOUT_S)
    assert link.sent == [1] and s.stats("a")[:3] == (1, 0, 1)


def test_close_stops_the_threads_and_refuses_more():
    gate = threading.Event()
    link = FakeLink(gate)
    s = DongleSenders()
    s.add("a", "radio://0/80/2M/E7E7E7E701")
    s.add("b", "radio://1/80/2M/E7E7E7E702")
    s.submit("a", "setpoint", lambda: link.send(1))
    assert link.entered.wait(TIMEOUT_S)
    assert s.close(timeout_s=0.05) == ["radio://0"]  # still inside its send: reported
    gate.set()
    assert s.close() == []
    assert not s.submit("a", "setpoint", lambda: link.send(2))
    with pytest.raises(RuntimeError, match="closed"):
        s.add("c", "udp://127.0.0.1:1")


def test_bad_use_is_refused_not_crashed():
    with DongleSenders() as s:
        s.add("a", "udp://127.0.0.1:19850")
        with pytest.raises(ValueError, match="added already"):
            s.add("a", "udp://127.0.0.1:19851")
        assert not s.submit("nobody", "setpoint", lambda: None)
        assert not s.submit("a", "rpyt", lambda: None)
        s.remove("a")
        assert not s.submit("a", "setpoint", lambda: None)
    with pytest.raises(ValueError, match="kinds"):
        DongleSenders(kinds=("setpoint", "setpoint"))


def test_percentile_by_nearest_rank():
    assert percentile([], 0.5) is None
    assert percentile([3.0, 1.0, 2.0], 0.5) == 2.0
    assert percentile([float(i) for i in range(101)], 0.95) == 95.0


def test_per_link_senders_do_not_wait_for_a_sibling_link():
    """key_of=per_link: a link stuck in its send holds up no other link of its dongle."""
    gate = threading.Event()
    a, c = FakeLink(gate), FakeLink()
    with DongleSenders(key_of=per_link) as s:
        s.add("a", "radio://0/80/2M/E7E7E7E701")
        s.add("c", "radio://0/80/2M/E7E7E7E703")
        s.submit("a", "setpoint", lambda: a.send(1))
        assert a.entered.wait(TIMEOUT_S)
        s.submit("c", "setpoint", lambda: c.send(1))
        assert wait_until(lambda: c.sent == [1]) and not gate.is_set()
        gate.set()
