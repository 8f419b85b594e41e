"""The bridge's radio budget, in process: cflib's TOC cache warmed on first contact, the
start that does not wait for a robot that never answers, the per-vehicle report."""

from __future__ import annotations

import logging
import threading
import time

import msgspec
import pytest
from feswarm.bridge.connect import Connector, default_cache_dir
from feswarm.bridge.crazyflies import Robot
from feswarm.bridge.link import CrazyflieLink
from feswarm.bridge.radio import SLOW_LINK_MS, CommandLatency, FlightWindow, LinkStats

from feswarm.kernel.counters import VehicleLink
from tests.fake_crazyflie import PORT_LOG, PORT_PARAM, FakeCrazyflie
from tests.test_bridge import udp_port


def toc_item_requests(fake) -> int:
    """TOC item requests (v2: [2, id lo, id hi]) on the log and parameter ports."""
    return sum(1 for port in (PORT_LOG, PORT_PARAM) for _, p in fake.recorded(port, 0)
               if p[:1] == b"\x02")


def test_the_toc_cache_is_warmed_on_first_contact_and_used_after(tmp_path):
    import cflib.crtp

    cflib.crtp.init_drivers()
    cache = tmp_path / "cache"
    with FakeCrazyflie(udp_port()) as a, FakeCrazyflie(udp_port()) as b:
        first = CrazyflieLink("f1", f"udp://127.0.0.1:{a.port}", str(cache))
        first.open(10)
        first.close()
        # Downloaded once, written by CRC: one file per TOC (log, parameters).
        assert toc_item_requests(a) == len(a.log_vars) + len(a.params)
        assert len(list(cache.glob("*.json"))) == 2
        # Another vehicle with the same firmware: only the TOCs' CRCs are asked for.
        second = CrazyflieLink("f2", f"udp://127.0.0.1:{b.port}", str(cache))
        second.open(10)
        stats = second.stats.figures()
        second.close()
    assert toc_item_requests(b) == 0
    assert stats["packets_out"] > 0 and stats["packets_in"] > 0


def test_the_default_cache_directory_is_xdgs():
    assert str(default_cache_dir({"XDG_CACHE_HOME": "/c"})) == "/c/feswarm/cflib"
    assert str(default_cache_dir({})).endswith(".cache/feswarm/cflib")


class StubLink:
    """A link that answers (or not) and connects after ``delay`` (or never: times out)."""

    def __init__(self, answers: bool, delay: float | None) -> None:
        self.answered = threading.Event()
        self.answers, self.delay = answers, delay
        self.closed = False
        self.release = threading.Event()

    def open(self, timeout_s: float) -> None:
        if self.answers:
            self.answered.set()
        if self.delay is None or self.delay > timeout_s:
            self.release.wait(timeout_s)
            raise ConnectionError("no answer")
        self.release.wait(self.delay)

    def close(self) -> None:
        self.closed = True


def test_the_start_waits_for_who_answered_not_for_who_is_silent():
    links = {"f1": StubLink(True, 0.01), "f2": StubLink(True, 0.3), "f3": StubLink(False, None),
             "f4": StubLink(False, 0.6)}
    c = Connector([Robot(i, "udp://x", None) for i in links], lambda r: links[r.id],
                  connect_timeout_s=1.0, answer_timeout_s=0.2).start()
    t0 = time.monotonic()
    connected, failed, pending = c.wait_for_start()
    waited = time.monotonic() - t0
    # f2 answered: waited for; f3 and f4 silent for 0.2 s: not waited for.
    assert sorted(connected) == ["f1", "f2"] and not failed
    assert sorted(pending) == ["f3", "f4"]
    assert 0.2 <= waited < 0.9
    c.close()  # every connect over: f3 timed out, f4 connected late
    late = sorted(c.late())
    assert late == [("f3", False, "no answer"), ("f4", True, "connected after the start")]
    assert links["f4"].closed and not links["f1"].closed
    assert c.late() == []  # each once


def test_the_per_vehicle_report_is_a_typed_vehicle_link():
    window = FlightWindow()
    for k in range(150):
        window.sent(10.0 + k * 0.02, 100 + 2 * k)  # the first opens the window
    window.ended(13.0, 400)
    window.ended(20.0, 999)  # once
    assert FlightWindow().figures(7, 30.0) == {}  # never flew: nothing to say
    stats = LinkStats()
    stats.packets_out, stats.pings, stats.ping_answers = 500, 30, 29
    stats.latency_ms, stats.link_quality = 1.25, 97.0
    latency = CommandLatency()
    for k in range(100):
        latency.sent(1.0 + k, 1.0 + k - 0.004 - 0.001 * (k % 2), 1.0 + k - 0.010)
    assert latency.recent(200) is None and latency.recent(20) == pytest.approx(0.0045)
    f1 = VehicleLink(**stats.figures(), **window.figures(999, 30.0), **latency.figures())
    assert (f1.flying_s, f1.setpoint_hz, f1.pose_hz, f1.setpoints) == (3.0, 50.0, 100.0, 150)
    assert (f1.pings, f1.ping_answers, f1.latency_ms, f1.link_quality) == (30, 29, 1.25, 97.0)
    assert f1.command_latency_p95_ms == pytest.approx(5.0)
    assert f1.attitude_age_p95_ms == pytest.approx(10.0)
    # On the wire as it is: floats, no scaled integers.
    raw = msgspec.json.encode({"f1": f1})
    assert msgspec.json.decode(raw, type=dict[str, VehicleLink]) == {"f1": f1}


def test_a_slow_link_is_named_once_with_its_remedy(caplog):
    """A round trip past SLOW_LINK_MS is a vehicle's downlink queue backing up (its poses
    are that late): warned once per link, naming it and what to change; a fast one says
    nothing."""
    fast, slow = LinkStats("f1 (radio://0/80/2M)"), LinkStats("f2 (radio://0/80/2M)")
    with caplog.at_level(logging.WARNING, logger="feswarm.bridge.radio"):
        for ms in (5.0, SLOW_LINK_MS, 12.0):
            fast._latency(ms)
        for ms in (40.0, 1800.0, 2300.0, 90.0, 1900.0):
            slow._latency(ms)
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1, warnings
    assert warnings[0].startswith("f2 (radio://0/80/2M): the radio's round trip is 1800 ms")
    assert "--pose-hz" in warnings[0] and "radio-plan" in warnings[0]
    assert slow.latency_ms == 1900.0  # the figure still follows cflib's
