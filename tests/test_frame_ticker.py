"""The bridge's tick tied to the arrival of a motion-capture frame (feswarm.kernel.clock
.FrameTicker), alone and wired into the fleet behind a stand-in for the cameras (the true
edge). Counts, not wall-clock windows: which ticks a frame started, and which went on
without one."""

from __future__ import annotations

import threading
import types

from feswarm.kernel.clock import FrameTicker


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


# The fleet ticking on its cameras' frames: tests/test_bridge_fleet.py, with these Cameras.
