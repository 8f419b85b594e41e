"""The bridge's fleet in process, on dry-run links (no radio: each pose is the last command):
one record per vehicle, a swap that re-binds the spare's record to the slot, the typed
counters and per-vehicle figures, and the host's ``arriving`` mask."""

from __future__ import annotations

import io
import math
import threading
import time

import numpy as np
from feswarm.bridge.crazyflies import Robot, spare_id
from feswarm.bridge.dry_run import DryRunLink
from feswarm.bridge.fleet import CrazyflieFleet, LinkOptions
from feswarm.bridge.flight import LATENCY_RESUME_FRACTION, LATENCY_WINDOW

from feswarm.kernel.clock import FrameTicker, WallTicker
from feswarm.kernel.counters import HostCounters, VehicleLink
from feswarm.kernel.scenario import load_scenario, resolve_scenario


def dry_fleet(n: int = 2, counters: HostCounters | None = None, on_tick=None):
    """``n`` of the formation's vehicles and one spare (robot ``cf9``), checked and
    measuring."""
    sc = load_scenario(resolve_scenario("formation"))
    robots = [Robot(v.id, "dry://", None) for v in sc.vehicles[:n]]
    robots.append(Robot(spare_id("cf9"), "dry://", (-1.5, -1.8, 0.0), "cf9", spare=True))
    out = io.StringIO()
    links = {}
    for r in robots:
        start = r.initial_position or (*sc.vehicle(r.id).initial[:2], 0.0)
        links[r.id] = DryRunLink(r.id, start, out)
        links[r.id].open(1.0)
    fleet = CrazyflieFleet(sc, links, LinkOptions(dry_run=True), robots,
                           counters=counters or HostCounters(), on_tick=on_tick)
    assert fleet.set_mode() == {}
    fleet.start_measuring()
    assert fleet.preflight() == {}
    return fleet, out


def wait_for(condition, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)  # polling the dry run's pose thread, bounded by the deadline
    return True


def test_a_swap_rebinds_the_spares_record_to_the_slot_and_retires_the_old_one():
    ticks = []
    counters = HostCounters()
    fleet, out = dry_fleet(2, counters, on_tick=lambda: ticks.append(1))
    try:
        assert fleet.ids == ["m1", "m2"] and fleet.spares() == ["cf9"]
        assert counters.flying == 2
        spare = fleet.roster.spare_named("cf9")
        old = fleet.roster.slots["m2"]
        assert fleet.take_off(threading.Event())
        n = len(fleet.ids)
        sp = fleet.measure().pos
        fleet.fly(sp, np.zeros(n), np.ones(n, bool), 0.02)
        assert ticks == [1]  # the hook, declared at construction, once a tick
        fleet.land([1])
        assert not fleet.down(1)  # its landing's time is not over
        assert old.land_deadline is not None
        old.landing(0.0)  # over; down once a pose on the floor has come
        assert wait_for(lambda: fleet.down(1)), old.track.pos
        assert fleet.bring_in(1, "cf9") == fleet.opts.takeoff_s + 0.5
        # The spare's own record, with its poses, now flies the slot; the old one retired.
        assert fleet.roster.slots["m2"] is spare and spare.ident == "m2"
        assert spare.robot is not None and spare.robot.id == "m2" and not spare.robot.spare
        assert old.ident == "m2~m2" and fleet.roster.retired == [old]
        assert spare.land_deadline is None and not spare.killed
        assert fleet.spares() == [] and counters.swaps == 1
        assert "[dry-run] m2~m2: stop motors" in out.getvalue()  # the retired one, down
        assert "[dry-run] m2: high-level takeoff" in out.getvalue()  # the spare, renamed
        # Taking off, the slot is the host's arriving row: neither flown nor landed.
        landed_before = out.getvalue().count("m2: notify setpoint stop")
        fleet.fly(sp, np.zeros(n), np.zeros(n, bool), 0.02, arriving=np.array([False, True]))
        assert out.getvalue().count("m2: notify setpoint stop") == landed_before
        assert spare.land_deadline is None and fleet.roster.slots["m1"].land_deadline
        # The retired vehicle's landing is no slot's: m1 landing, the spare up: not landed.
        assert not fleet.landed()
        fleet.land([1])
        assert fleet.landed()
        assert fleet.bring_in(0, "cf9") == "no such spare"
        links = fleet.links()
        assert set(links) == {"m1", "m2", "m2~m2"}
        assert all(isinstance(v, VehicleLink) for v in links.values())
        assert links["m2~m2"].setpoints == 1 and links["m2"].setpoints == 0
        assert links["m1"].setpoints == 1 and links["m1"].flying_s > 0.0
    finally:
        fleet.close()


def test_a_spare_whose_battery_ran_down_on_the_ground_is_not_brought_in():
    fleet, _ = dry_fleet(1)
    try:
        spare = fleet.roster.spare_named("cf9")
        assert spare is not None
        assert fleet.spare_refusal(spare) is None
        spare.link.close()  # its pose thread ends: the dry run would report 4.2 V again
        assert wait_for(lambda: not spare.link._thread.is_alive())
        spare.track.on_pose("spare:cf9", 0.0, (-1.5, -1.8, 0.0), 0.0, 3.0)  # fresh, low
        fleet.land([0])
        fleet.roster.slots["m1"].landing(0.0)
        assert fleet.bring_in(0, "cf9") == "battery low: 3.00 V < 3.60 V"
        assert fleet.ids == ["m1"] and fleet.spares() == ["cf9"]
        assert fleet.counters.swaps == 0
    finally:
        fleet.close()


def test_with_motion_capture_the_frames_tick_the_run_and_are_counted_as_they_come():
    from tests.test_frame_ticker import Cameras

    sc = load_scenario(resolve_scenario("formation"))
    out = io.StringIO()
    links = {v.id: DryRunLink(v.id, tuple(v.initial), out) for v in sc.vehicles}
    for link in links.values():
        link.open(1.0)
    cameras = Cameras({v.id: tuple(v.initial) for v in sc.vehicles}, 0.01)
    counters = HostCounters()
    fleet = CrazyflieFleet(sc, links, LinkOptions(dry_run=True, mocap="vicon",
                                                  mocap_host="cameras"), counters=counters,
                           mocap_connect=lambda kind, opts: cameras)
    assert isinstance(CrazyflieFleet(sc, {}, LinkOptions()).ticker(0.01), WallTicker)
    fleet.start_measuring()
    try:
        ticker = fleet.ticker(0.04)  # four frames a tick: a miss needs 60 ms of starvation
        assert isinstance(ticker, FrameTicker)
        for _ in range(30):
            ticker.wait()
        # Written by the ticker at each tick, not gathered at a status.
        assert counters.frame_ticks + counters.frames_missed == 30
        assert counters.frame_ticks >= 15, counters
        assert (counters.frame_ticks, counters.frames_missed) == (ticker.frame_ticks,
                                                                  ticker.frames_missed)
        # Each rigid body's poses in its robot's record, finite.
        assert all(v.track.pos is not None and v.track.samples > 0
                   and all(math.isfinite(c) for c in v.track.pos)
                   for v in fleet.roster.flown())
        assert fleet.senders.wait_idle(2.0)
        assert "extpose (" in out.getvalue()  # forwarded to the vehicles
    finally:
        cameras.stop.set()
        fleet.measuring.stop()
        fleet.close()


def rates_fleet(limit_s: float) -> tuple[CrazyflieFleet, HostCounters, io.StringIO]:
    """Two dry-run vehicles of the seed formation in rates mode with a command latency limit
    of ``limit_s``: the fleet, its counters and what its links printed."""
    sc = load_scenario(resolve_scenario("formation"))
    robots = [Robot(v.id, "dry://", None) for v in sc.vehicles[:2]]
    out = io.StringIO()
    links = {r.id: DryRunLink(r.id, (*sc.vehicle(r.id).initial[:2], 0.0), out)
             for r in robots}
    for link in links.values():
        link.open(1.0)
    counters = HostCounters()
    fleet = CrazyflieFleet(sc, links, LinkOptions(dry_run=True, mode="rates", takeoff_s=0.2,
                                                  latency_limit_s=limit_s), robots,
                           counters=counters)
    return fleet, counters, out


def test_a_vehicle_handed_back_for_its_latency_comes_back_when_the_latency_does():
    """Rates mode: a recent median command latency over the limit hands a vehicle to the
    firmware's position hold; its hold setpoints are measured as the rate setpoints are,
    so once the latency is low again it flies in rates mode again (it once stayed in the
    hold for the rest of the flight: nothing measured it there)."""
    limit_s = 0.014
    fleet, counters, out = rates_fleet(limit_s)
    try:
        assert fleet.set_mode() == {}
        fleet.start_measuring()
        assert fleet.preflight() == {}
        assert fleet.take_off(threading.Event())
        m1 = fleet.roster.slots["m1"]
        now = time.monotonic()
        for _ in range(LATENCY_WINDOW):  # a stretch of 50 ms commands, as on a busy machine
            m1.latency.sent(now, now - 0.05, now)

        def tick():
            m = fleet.measure()
            fleet.fly(m.pos, np.zeros(2), np.ones(2, bool), 0.01)

        tick()
        assert m1.handed_back and counters.rates_latency_handbacks == 1
        assert wait_for(lambda: "m1: position setpoint" in out.getvalue())
        sent_before = counters.rates_sent
        deadline = time.monotonic() + 10.0
        while m1.handed_back:
            assert time.monotonic() < deadline, m1.latency.recent(LATENCY_WINDOW)
            time.sleep(0.01)  # the pose rate: the tick's pace, bounded by the deadline
            tick()
        assert m1.latency.recent(LATENCY_WINDOW) <= limit_s * LATENCY_RESUME_FRACTION
        assert counters.rates_sent > sent_before and counters.rates_latency_handbacks == 1
        assert not fleet.roster.slots["m2"].handed_back  # flown in rates mode throughout
    finally:
        fleet.close()


def test_a_latency_hovering_just_under_its_limit_does_not_flip_a_vehicle_back_and_forth():
    """Hysteresis: a vehicle handed back for its command latency stays in the firmware's
    position hold while the median is under the limit but above LATENCY_RESUME_FRACTION of
    it (a busy machine's latency hovering at the limit flipped vehicles between the two
    controllers every few sends), and comes back once it is below."""
    limit_s = 0.014
    fleet, counters, out = rates_fleet(limit_s)

    def latency(s: float) -> None:  # a whole window of commands this late
        now = time.monotonic()
        for _ in range(LATENCY_WINDOW):
            m1.latency.sent(now, now - s, now)

    def tick():
        m = fleet.measure()
        fleet.fly(m.pos, np.zeros(2), np.ones(2, bool), 0.01)

    try:
        assert fleet.set_mode() == {}
        fleet.start_measuring()
        assert fleet.preflight() == {}
        assert fleet.take_off(threading.Event())
        m1 = fleet.roster.slots["m1"]
        latency(1.2 * limit_s)
        tick()
        assert m1.handed_back and counters.rates_latency_handbacks == 1
        hovering = 0.5 * (1 + LATENCY_RESUME_FRACTION) * limit_s  # under the limit
        for _ in range(20):
            latency(hovering)
            tick()
            assert limit_s * LATENCY_RESUME_FRACTION < m1.latency.recent(LATENCY_WINDOW)
            assert m1.latency.recent(LATENCY_WINDOW) < limit_s
            assert m1.handed_back  # held: it would have flipped back without hysteresis
        latency(0.5 * LATENCY_RESUME_FRACTION * limit_s)
        tick()
        assert not m1.handed_back and counters.rates_latency_handbacks == 1
        # Back in rates mode, a median under the limit keeps it there.
        latency(hovering)
        tick()
        assert not m1.handed_back and counters.rates_latency_handbacks == 1
    finally:
        fleet.close()
