"""The bridge's radio budget on stand-ins (issue 14, item 3): 20 Crazyflies configured, one
unreachable, the others flying within 5 s of the bridge's start; a link that stops. The
vehicles are tests/fake_crazyflie.py on cflib's UDP link, the agents tests/stand_in_agents.py
(one session for all: the bridge and its links are measured, not planners)."""

from __future__ import annotations

import logging
import threading
import time

import pytest

from feswarm.kernel import wire
from feswarm.kernel.scenario import load_scenario
from tests.conftest import ROOT, client_session, read_summary
from tests.fake_crazyflie import FakeCrazyflie
from tests.stand_in_agents import StandInAgents
from tests.test_bridge import decode_setpoints, udp_port, write_yaml

# flies on the wall clock and asserts its rates: alone (pyproject's markers)
pytestmark = [pytest.mark.multiprocess, pytest.mark.alone]

RADIO20 = ROOT / "tests" / "scenarios" / "radio20.toml"


def takeoff_time(fake) -> float | None:
    """When the stand-in got its high-level take-off (8/0 TAKEOFF_2), monotonic."""
    return next((t for t, p in fake.recorded(8, 0) if p[:1] == b"\x07"), None)


class Heard:
    """The bridge's vehicle statuses and its own status, as a session of the test hears
    them, with their monotonic arrival times."""

    def __init__(self, session, sc) -> None:
        self.rejects = wire.Rejects(logging.getLogger("test"))
        self.uav: list[tuple[float, str, wire.UavStatus]] = []
        self.status: wire.Status | None = None
        self.lock = threading.Lock()
        self.subs = [
            session.declare_subscriber(wire.key_uav_status(sc.name, "*"), self._on_uav),
            session.declare_subscriber(wire.key_status(sc.name, "bridge", "*"),
                                       self._on_status)]

    def _on_uav(self, sample) -> None:
        st = wire.decode(wire.UavStatus, sample.payload.to_bytes(), "", self.rejects)
        if st is not None:
            uav = str(sample.key_expr).split("/")[-2]
            with self.lock:
                self.uav.append((time.monotonic(), uav, st))

    def _on_status(self, sample) -> None:
        st = wire.decode(wire.Status, sample.payload.to_bytes(), "", self.rejects)
        if st is not None:
            self.status = st

    def first(self, uav: str, mode: wire.Mode) -> tuple[float, wire.UavStatus] | None:
        with self.lock:
            return next(((t, s) for t, u, s in self.uav if u == uav and s.mode == mode), None)


def fakes_for(sc, ids):
    fakes, robots = {}, []
    for i in ids:
        v = sc.vehicle(i)
        start = (v.initial[0], v.initial[1], 0.0)
        fakes[i] = FakeCrazyflie(udp_port(), start).__enter__()
        robots.append((i, fakes[i].port, start))
    return fakes, robots


def test_twenty_crazyflies_one_unreachable_nineteen_fly_within_5_s(swarm, tmp_path):
    sc = load_scenario(str(RADIO20))
    reachable, dead = sc.ids[:-1], sc.ids[-1]
    fakes, robots = fakes_for(sc, sc.ids)
    # Unreachable: its socket is there (a closed port would refuse at once) and never
    # answers, as a Crazyflie out of range.
    fakes[dead].silent.set()
    write_yaml(tmp_path / "cf.yaml", robots)
    swarm.router()
    try:
        with client_session(swarm.endpoint) as session, \
                StandInAgents(session, sc, reachable):
            heard = Heard(session, sc)
            t0 = time.monotonic()
            swarm.spawn("bridge", "bridge", "--scenario", str(RADIO20), "--crazyflies",
                        str(tmp_path / "cf.yaml"), "--connect-timeout", "3",
                        "--no-wait-monitor", "--cache-dir", str(tmp_path / "cache"),
                        "--duration", "2")
            assert swarm.wait("bridge", 60) == 0, swarm.logs(30)
            for s in heard.subs:
                s.undeclare()
    finally:
        for f in fakes.values():
            f.__exit__(None, None, None)
    took_off = {i: takeoff_time(fakes[i]) for i in reachable}
    assert all(t is not None for t in took_off.values()), took_off
    worst = max(took_off.values()) - t0
    lost = heard.first(dead, wire.Mode.LOST)
    print(f"19 of 20 took off {min(took_off.values()) - t0:.2f}-{worst:.2f} s after the "
          f"bridge's start; the unreachable one reported lost at {lost[0] - t0:.2f} s")
    assert worst < 5.0
    # The unreachable one: reported lost after its connect timeout, while the others flew
    # (their setpoints streamed on after it), and never sent anything it could obey.
    assert lost is not None and lost[1].cause == wire.Cause.UNREACHABLE, heard.uav
    assert lost[0] - t0 >= 3.0
    assert not fakes[dead].packets  # nothing reached it
    for i in reachable:
        sps = decode_setpoints(fakes[i])
        assert sps and sps[-1][0] > lost[0], i
        assert [p[0] for _, p in fakes[i].recorded(8, 0)] == [7, 8]  # took off, landed
    # Per vehicle on the status key: achieved rates and the link's pings answered.
    links = heard.status.links  # wire.Status.links: one typed VehicleLink each
    assert sorted(links) == sorted(reachable)
    for i, link in links.items():
        assert link.setpoints > 0 and link.poses > 0 and link.flying_s > 0, (i, link)
        assert link.pings > 0 and link.ping_answers > 0, (i, link)
        assert link.link_quality is None  # a radio link's; UDP has none
    rates = sorted(round(lk.setpoint_hz) for lk in links.values())
    print(f"setpoint rates {rates[0]}-{rates[-1]} Hz, pose rates "
          f"{min(lk.pose_hz for lk in links.values()):.0f}-"
          f"{max(lk.pose_hz for lk in links.values()):.0f} Hz")


def test_a_link_that_stops_the_watchdog_lands_it_the_rest_fly_on(swarm, tmp_path):
    """One stand-in goes silent in flight (out of range: nothing in, nothing out): its
    firmware's watchdog cuts its motors 2 s after its last setpoint, the bridge reports it
    lost (its pose stopped), and the other three fly to the end and land."""
    sc = load_scenario(str(RADIO20))
    ids = sc.ids[:4]
    gone = ids[1]
    fakes, robots = fakes_for(sc, ids)
    write_yaml(tmp_path / "cf.yaml", robots)
    out = tmp_path / "out"
    swarm.router()
    common = ["--scenario", str(RADIO20), "--duration", "5"]
    try:
        swarm.spawn("monitor", "monitor", *common, "--clock", "realtime", "--out", str(out))
        with client_session(swarm.endpoint) as session, StandInAgents(session, sc, ids):
            heard = Heard(session, sc)
            swarm.spawn("bridge", "bridge", *common, "--crazyflies", str(tmp_path / "cf.yaml"),
                        "--cache-dir", str(tmp_path / "cache"))
            swarm.wait_for_time(sc.name, ids[0], 1.5)
            fakes[gone].silent.set()
            t_cut = time.monotonic()
            assert swarm.wait("bridge", 60) == 0, swarm.logs(30)
            assert swarm.wait("monitor", 60) == 0, swarm.logs(30)
            for s in heard.subs:
                s.undeclare()
    finally:
        for f in fakes.values():
            f.__exit__(None, None, None)
    f = fakes[gone]
    last_sp = max(t for t, p in f.recorded(7, 0))
    assert f.watchdog_at is not None and f.watchdog_at - last_sp >= 2.0
    assert f.pos[2] < 0.05  # down
    assert [p[0] for _, p in f.recorded(8, 0)] == [7]  # its land command never arrived
    lost = heard.first(gone, wire.Mode.LOST)
    assert lost is not None and lost[1].cause == wire.Cause.POSE_LOST, heard.uav
    print(f"{gone}: silent; reported lost after {lost[0] - t_cut:.2f} s, motors off by its "
          f"watchdog {f.watchdog_at - last_sp:.2f} s after its last setpoint")
    for i in ids:
        if i != gone:
            assert [p[0] for _, p in fakes[i].recorded(8, 0)] == [7, 8], i
            assert decode_setpoints(fakes[i])[-1][0] > f.watchdog_at, i  # flew on
            assert heard.first(i, wire.Mode.LOST) is None, i
    # In summary.json: every vehicle's achieved rates and link, the lost one's shorter.
    s = read_summary(out)
    links = s.processes["bridge/bridge"].vehicles
    assert sorted(links) == sorted(ids)
    assert any(e.uav == gone and e.mode == wire.Mode.LOST for e in s.safety_events)
    assert links[gone].flying_s < min(links[i].flying_s for i in ids if i != gone)
    assert links[gone].ping_answers < links[gone].pings
    for i in ids:
        if i != gone:
            # Loose: a loaded machine's bridge runs late, it never runs fast.
            assert 25 <= links[i].setpoint_hz <= 52 and 50 <= links[i].pose_hz <= 104, links[i]
    print({i: (round(lk.setpoint_hz, 1), round(lk.pose_hz, 1), lk.pings, lk.ping_answers)
           for i, lk in links.items()})
