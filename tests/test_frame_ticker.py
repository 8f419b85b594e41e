"""The bridge's tick tied to the arrival of a motion-capture frame (feswarm.kernel.clock
.FrameTicker), alone and wired into the fleet behind a stand-in for the cameras (the true
edge). Counts, not wall-clock windows: which ticks a frame started, and which went on
without one."""

from __future__ import annotations

import io
import math
import threading
import types

from feswarm.bridge.fleet import CrazyflieFleet, LinkOptions
from feswarm.bridge.link import DryRunLink

from feswarm.kernel.clock import FrameTicker, WallTicker
from feswarm.kernel.scenario import load_scenario, resolve_scenario


def frames(ticker: FrameTicker, stop: threading.Event, period_s: float) -> threading.Thread:
    def run():
        while not stop.wait(period_s):
            ticker.frame()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_every_tick_starts_on_a_frame_while_frames_come():
    # Frames come ten times a period: a tick goes on without one only if this process is
    # starved for 1.5 periods (75 ms), which a loaded 2-core machine does now and then.
    ticker = FrameTicker(0.05)
    stop = threading.Event()
    frames(ticker, stop, 0.005)
    try:
        for _ in range(20):
            ticker.wait()
    finally:
        stop.set()
    assert ticker.frame_ticks + ticker.frames_missed == 20
    assert ticker.frame_ticks >= 10, (ticker.frame_ticks, ticker.frames_missed)


def test_without_frames_the_ticks_go_on_and_are_counted():
    ticker = FrameTicker(0.005)
    for _ in range(10):
        ticker.wait()
    assert (ticker.frame_ticks, ticker.frames_missed, ticker.overruns) == (0, 10, 10)


class Cameras:
    """motioncapture's interface, a frame every ``period_s`` with every body at its place."""

    def __init__(self, bodies: dict[str, tuple[float, float, float]], period_s: float) -> None:
        self.bodies, self.period_s = bodies, period_s
        self.rigidBodies: dict = {}
        self.stop = threading.Event()

    def waitForNextFrame(self):
        if self.stop.wait(self.period_s):
            raise RuntimeError("cameras off")
        q = types.SimpleNamespace(w=1.0, x=0.0, y=0.0, z=0.0)
        self.rigidBodies = {n: types.SimpleNamespace(position=p, rotation=q)
                            for n, p in self.bodies.items()}


def test_a_bridge_with_motion_capture_ticks_on_its_frames_and_forwards_extpose():
    sc = load_scenario(resolve_scenario("formation"))
    out = io.StringIO()
    links = {v.id: DryRunLink(v.id, tuple(v.initial), out) for v in sc.vehicles}
    for link in links.values():
        link.open(1.0)
    cameras = Cameras({v.id: tuple(v.initial) for v in sc.vehicles}, 0.01)
    fleet = CrazyflieFleet(sc, links, LinkOptions(dry_run=True, mocap="vicon",
                                                  mocap_host="cameras"),
                           mocap_connect=lambda kind, opts: cameras)
    assert isinstance(CrazyflieFleet(sc, {}, LinkOptions()).ticker(0.01), WallTicker)
    fleet.start_measuring()
    try:
        ticker = fleet.ticker(0.04)  # four frames a tick: a miss needs 60 ms of starvation
        assert isinstance(ticker, FrameTicker)
        for _ in range(30):
            ticker.wait()
        counters = fleet.counters
        assert counters.frame_ticks + counters.frames_missed == 30
        assert counters.frame_ticks >= 15, counters
        assert all(v.track.pos is not None and all(math.isfinite(c) for c in v.track.pos)
                   for v in fleet.roster.flown())
        assert fleet.senders.wait_idle(2.0)
        # The frames went to the vehicles as external poses (orientation included).
        assert "extpose (" in out.getvalue()
    finally:
        cameras.stop.set()
        fleet.measuring.stop()
        fleet.close()
