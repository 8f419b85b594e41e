"""The run's clock: lockstep ticks driven by the plant, or the wall clock (DESIGN.md, Clock).

In both modes time advances in ticks of a fixed period; tick k is at t = k * period seconds on
the run's clock. In ``lockstep`` the plant advances a tick when every live agent has answered
the last one; in ``realtime`` it paces the ticks with the wall clock (``WallTicker``).
"""

from __future__ import annotations

import math
import time

from feswarm.kernel.scenario import Scenario


def tick_period(sc: Scenario) -> float:
    """Seconds per plant tick: the planner period in lockstep (one pose per planner step),
    the motion-capture period in realtime."""
    return sc.planner.tau_s if sc.clock == "lockstep" else 1.0 / sc.plant.pose_rate_hz


def tick_count(sc: Scenario) -> int:
    """Number of ticks that make up the scenario's duration."""
    return math.ceil(sc.duration_s / tick_period(sc) - 1e-9)


def tick_limit(sc: Scenario) -> int:
    """The highest tick (or demand version, at most one a tick) the run can reach: a
    realtime run ticks on while its vehicles land after the end. Twice the run and a minute
    more is far beyond any landing, and far below a lie such as 2^62
    (feswarm.kernel.order)."""
    return 2 * tick_count(sc) + round(60.0 / tick_period(sc))


class WallTicker:
    """Sleeps until successive deadlines ``start + k * period``; counts overruns.

    A late tick is not made up by hurrying the next ones: after an overrun the schedule is
    re-anchored, so a stall does not turn into a burst.
    """

    def __init__(self, period: float) -> None:
        self.period = period
        self.overruns = 0
        self._next = time.monotonic() + period

    def wait(self) -> None:
        now = time.monotonic()
        if now < self._next:
            time.sleep(self._next - now)
            self._next += self.period
        else:
            self.overruns += 1
            self._next = now + self.period


class FrameTicker:
    """Ticks on the arrival of a frame (a motion-capture system's), not on a free-running
    clock, so that no tick waits for its pose: the first frame at least ``EARLIEST`` of a
    period after the last tick starts the next one, and where none comes within ``LATEST``
    periods the tick goes on without it (counted in ``overruns``, as a late tick is, and in
    ``frames_missed``). ``frame()`` is called by the frame source's thread."""

    EARLIEST, LATEST = 0.8, 1.5

    def __init__(self, period: float) -> None:
        import threading

        self.period = period
        self.overruns = self.frames_missed = self.frame_ticks = 0
        self._cond = threading.Condition()
        self._frames = 0
        self._last_tick = time.monotonic()

    def frame(self) -> None:
        with self._cond:
            self._frames += 1
            self._cond.notify_all()

    def wait(self) -> None:
        earliest = self._last_tick + self.EARLIEST * self.period
        latest = self._last_tick + self.LATEST * self.period
        now = time.monotonic()
        if now < earliest:
            time.sleep(earliest - now)  # a frame before then belongs to this tick's pose
        with self._cond:
            seen = self._frames
            ticked = self._cond.wait_for(lambda: self._frames != seen,
                                         max(0.0, latest - time.monotonic()))
        if ticked:
            self.frame_ticks += 1
        else:
            self.frames_missed += 1
            self.overruns += 1
        self._last_tick = time.monotonic()
