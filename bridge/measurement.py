"""How the bridge measures its vehicles: cflib's logging of the on-board estimate, or a
motion-capture system whose poses then also go to the vehicles as external pose; and the
fleet's ``Measurement`` of the vehicles flown (feswarm.host.backend).

Each vehicle's measurements land in its own record's track (feswarm.bridge.vehicle): a swap
moves a record to another slot, and its poses, its rigid body and its forwarding with it.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from feswarm.bridge.link import VBAT_LOG_MS
from feswarm.bridge.mocap import MocapSource
from feswarm.bridge.vehicle import Vehicle
from numpy.typing import NDArray

from feswarm.host.backend import Measurement
from feswarm.kernel.clock import FrameTicker, WallTicker
from feswarm.kernel.counters import HostCounters

POSE_STALE_S = 0.5  # a vehicle whose pose is older is lost: it lands

#: Sends one packet on a vehicle's dongle's sender (feswarm.bridge.flight.Outbox.submit).
Submit = Callable[[Vehicle, str, Callable[[], object]], None]


class CountedFrameTicker(FrameTicker):
    """A FrameTicker that writes its frame counts into the bridge's counters at each tick."""

    def __init__(self, period: float, counters: HostCounters) -> None:
        super().__init__(period)
        self.counters = counters

    def wait(self) -> None:
        super().wait()
        c = self.counters
        c.frame_ticks, c.frames_missed = self.frame_ticks, self.frames_missed


class Measuring:
    """The pose source of every vehicle (``start``) and the run's ticker (``ticker``).

    Parameters
    ----------
    pose_hz : the pose rate asked of the logs [Hz].
    rates : rates mode: the on-board attitude (and the thrust command) is logged too.
    mocap, mocap_host : the motion-capture system and its server (None: the on-board
        estimate).
    mocap_connect : a stand-in for motioncapture.connect (tests); None: the package's.
    counters : the bridge's counters (the frame ticker's counts).
    """

    def __init__(self, *, pose_hz: float, rates: bool, counters: HostCounters,
                 mocap: str | None = None, mocap_host: str | None = None,
                 mocap_connect=None) -> None:
        self.pose_hz, self.rates, self.counters = pose_hz, rates, counters
        self.mocap_kind, self.mocap_host, self.mocap_connect = mocap, mocap_host, mocap_connect
        self.mocap: MocapSource | None = None
        #: The run's ticker when a motion-capture system gives the poses (``ticker``); its
        #: frames are the ticks.
        self.frame_ticker: FrameTicker | None = None

    def start(self, vehicles: list[Vehicle], submit: Submit) -> None:
        """Pose source: the on-board estimate by cflib logging, or the motion-capture
        system (whose poses also go to the vehicles as external position). Rates mode logs
        the on-board attitude as well, whatever gives the position."""
        period_ms = max(10, int(round(1000 / self.pose_hz)))
        if self.mocap_kind:
            # Rigid bodies are named as the robots in crazyflies.yaml, not the scenario ids:
            # a body's poses go to its robot's record, whichever slot that flies.
            by_body = {v.name: v for v in vehicles}

            def on_frame(body, frame, pos, yaw, vbat):  # frames: stamped at arrival
                by_body[body].track.on_pose(body, time.monotonic() * 1e3, pos, yaw, vbat)

            self.mocap = MocapSource(self.mocap_kind, self.mocap_host or "", list(by_body),
                                     on_frame,
                                     forward={v.name: forwarder(v, submit) for v in vehicles},
                                     connect=self.mocap_connect, on_frame=self._frame)
            self.mocap.start()
        for v in vehicles:
            t, link = v.track, v.link
            if self.rates:
                link.start_state_log(period_ms, None if self.mocap else t.on_pose,
                                     t.on_attitude, t.on_vbat, t.on_cmd_thrust)
            elif self.mocap is None:
                link.start_pose_log(period_ms, t.on_pose)
            else:  # the battery only: the radio's downlink is not spent on a pose unused
                link.start_pose_log(VBAT_LOG_MS, t.on_vbat)

    def drop(self, v: Vehicle) -> None:
        """A vehicle left out: its rigid body is no longer reported or forwarded."""
        if self.mocap is not None:
            self.mocap.drop(v.name)

    def ticker(self, period: float) -> WallTicker | FrameTicker:
        """The run's ticker (feswarm.host.realtime): with motion capture a tick starts on a
        frame's arrival (feswarm.kernel.clock.FrameTicker), so no command waits for the next
        tick of a free-running clock with its pose in hand; else the wall clock's."""
        if self.mocap is None:
            return WallTicker(period)
        self.frame_ticker = CountedFrameTicker(period, self.counters)
        return self.frame_ticker

    def _frame(self) -> None:
        t = self.frame_ticker
        if t is not None:
            t.frame()

    def stop(self) -> None:
        if self.mocap is not None:
            self.mocap.stop()


def forwarder(v: Vehicle, submit: Submit) -> Callable[[tuple, tuple | None], None]:
    """A motion-capture frame to the vehicle as external pose, sent by its dongle's sender:
    the camera thread never waits on a radio."""
    def forward(pos, quat) -> None:
        link = v.link
        submit(v, "extpos", lambda: link.send_extpos(pos, quat))
    return forward


def measure(vehicles: list[Vehicle], start: NDArray, *, rates: bool) -> Measurement:
    """The newest measurement of ``vehicles`` (rows; ``start``: where each stands until its
    first pose). A pose older than POSE_STALE_S, or a lost link, is not fresh."""
    now = time.monotonic()
    pos = np.array([v.track.pos if v.track.pos is not None else tuple(start[j])
                    for j, v in enumerate(vehicles)], dtype=float).reshape(-1, 3)
    rpy = np.zeros_like(pos)
    rpy[:, 2] = [v.track.yaw for v in vehicles]
    vel = np.zeros_like(pos)
    if rates:
        rpy[:, 0:2] = [v.track.roll_pitch or (0.0, 0.0) for v in vehicles]
        vel[:] = [v.track.vel if v.track.vel is not None else (0.0, 0.0, 0.0)
                  for v in vehicles]
    age = np.array([v.track.age_s(now) for v in vehicles])
    fresh = (age <= POSE_STALE_S) & np.array([not v.link.lost for v in vehicles], dtype=bool)
    return Measurement(pos, vel, rpy, fresh, age)
