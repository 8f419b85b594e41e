"""The bridge's radio budget, in process: cflib's TOC cache warmed on first contact, the
start that does not wait for a robot that never answers, the per-vehicle report."""

from __future__ import annotations

import threading
import time

import msgspec
from feswarm.bridge.connect import Connector, default_cache_dir
from feswarm.bridge.crazyflies import Robot
from feswarm.bridge.link import CrazyflieLink
from feswarm.bridge.radio import FlightLog, LinkStats

from feswarm.kernel.results import process_status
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
        stats = second.stats.counters()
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


def test_the_per_vehicle_report_reaches_the_summary_typed():
    log = FlightLog()
    for k in range(150):
        log.sent("f1", 10.0 + k * 0.02, 100 + 2 * k)  # the first opens the window
    log.ended("f1", 13.0, 400)
    log.ended("f1", 20.0, 999)  # once
    stats = LinkStats()
    stats.packets_out, stats.pings, stats.ping_answers = 500, 30, 29
    stats.latency_ms, stats.link_quality = 1.25, 97.0
    counters = log.counters(["f1", "f2"], {"f1": 999, "f2": 7}, {"f1": stats.counters()}, 30.0)
    assert counters["vehicle.f1.setpoint_mhz"] == 50000
    assert counters["vehicle.f1.pose_mhz"] == 100000
    assert "vehicle.f2.setpoints" not in counters  # never flew, no link: nothing to say
    ps = process_status("bridge", "done", 0, {"flying": 1, **counters})
    f1 = ps.vehicles["f1"]
    assert (f1.flying_s, f1.setpoint_hz, f1.pose_hz, f1.setpoints) == (3.0, 50.0, 100.0, 150)
    assert (f1.pings, f1.ping_answers, f1.latency_ms, f1.link_quality) == (30, 29, 1.25, 97.0)
    assert not ps.unknown and ps.host.flying == 1
    # Older readers: a summary without the map reads back empty.
    raw = msgspec.json.encode(process_status("plant", "done", 0, {}))
    assert msgspec.json.decode(raw, type=type(ps)).vehicles == {}
