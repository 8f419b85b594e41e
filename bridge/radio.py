"""The radio budget of each vehicle: what its link carried and what the bridge achieved.

Per vehicle, reported in the bridge's status as ``wire.Status.links`` (one
feswarm.kernel.counters.VehicleLink per vehicle, also in ``summary.json``):

- the achieved setpoint and pose rates, means over its flight (from its first setpoint,
  once the take-off is done, to its landing, its loss, or now), with the counts they come
  from;
- its link as cflib sees it (``LinkStats``): packets out and in; the link pings cflib sends
  every 100 ms once connected and their echoes (the acknowledgements every link has, the
  UDP one included); their 95th-percentile round trip; and on a radio link cflib's link
  quality, 100 - 10 x the mean retries of the last 100 acknowledged packets
  (cflib.crtp.radio_link_statistics).
"""

from __future__ import annotations

import logging
import threading
from collections import deque

import numpy as np

log = logging.getLogger(__name__)

LINKCTRL_PORT, PING_CHANNEL = 15, 0  # cflib.crazyflie.link_statistics: ping, echo
#: A ping round trip above this says the vehicle's downlink queue is backing up: its poses
#: reach the bridge that late. The vehicle queues what its radio cannot carry (its transmit
#: queue holds 200 packets: crazyflie-firmware crtp.c CRTP_TX_QUEUE_SIZE), so a saturated
#: radio shows as seconds of delay long before any packet is lost.
SLOW_LINK_MS = 250.0


class LinkStats:
    """cflib's view of one link, counted on cflib's threads (``attach`` before the link
    opens, so that the connect counts too). ``label`` names the vehicle in the warning a
    slow link gives (once per link, when cflib's ping round trip first passes
    SLOW_LINK_MS)."""

    def __init__(self, label: str = "") -> None:
        self._lock = threading.Lock()  # packets are sent from several threads
        self.label = label
        self.packets_out = self.packets_in = self.pings = self.ping_answers = 0
        self.latency_ms: float | None = None
        self.link_quality: float | None = None
        self.slow_warned = False

    def attach(self, cf) -> None:
        cf.packet_sent.add_callback(self._sent)
        cf.packet_received.add_callback(self._received)
        cf.link_statistics.latency_updated.add_callback(self._latency)
        cf.link_statistics.link_quality_updated.add_callback(self._quality)

    @staticmethod
    def _is_ping(pk) -> bool:
        return pk.port == LINKCTRL_PORT and pk.channel == PING_CHANNEL

    def _count(self, pk, direction: str) -> None:
        with self._lock:
            if direction == "out":
                self.packets_out += 1
                self.pings += self._is_ping(pk)
            else:
                self.packets_in += 1
                self.ping_answers += self._is_ping(pk)

    def _sent(self, pk) -> None:
        self._count(pk, "out")

    def _received(self, pk) -> None:
        self._count(pk, "in")

    def _latency(self, ms: float) -> None:
        self.latency_ms = float(ms)
        if self.latency_ms > SLOW_LINK_MS and not self.slow_warned:
            self.slow_warned = True
            log.warning("%s: the radio's round trip is %.0f ms (cflib's ping, 95th "
                        "percentile): its poses reach the bridge about that late. Its "
                        "Crazyradio carries less than the vehicles send: put fewer vehicles "
                        "on it or lower --pose-hz (`feswarm radio-plan` predicts the rates)",
                        self.label or "a vehicle", self.latency_ms)

    def _quality(self, q: float) -> None:
        self.link_quality = float(q)

    def figures(self) -> dict[str, int | float | None]:
        """This link's fields of VehicleLink."""
        with self._lock:
            return {"packets_out": self.packets_out, "packets_in": self.packets_in,
                    "pings": self.pings, "ping_answers": self.ping_answers,
                    "latency_ms": self.latency_ms, "link_quality": self.link_quality}


class FlightWindow:
    """One vehicle's streaming window (its first setpoint to its landing, loss or now) and
    the setpoints sent and poses received in it (the fleet's thread)."""

    def __init__(self) -> None:
        self.setpoints = 0
        self.start: float | None = None
        self.end: float | None = None
        self.poses_at: tuple[int, int | None] = (0, None)  # pose count at start, end

    def sent(self, now: float, poses: int) -> None:
        """One setpoint sent; the first opens the window (the take-off, flown by the
        high-level commander, is not streamed: it is not counted)."""
        if self.start is None:
            self.start, self.poses_at = now, (poses, None)
        self.setpoints += 1

    def ended(self, now: float, poses: int) -> None:
        """Landing, lost, killed: the window closes (once)."""
        if self.start is not None and self.end is None:
            self.end = now
            self.poses_at = (self.poses_at[0], poses)

    def figures(self, poses: int, now: float) -> dict[str, int | float]:
        """The flight's fields of VehicleLink (``poses``: the vehicle's pose count now);
        none before its first setpoint."""
        if self.start is None:
            return {}
        span = max(0.0, (now if self.end is None else self.end) - self.start)
        p0, p1 = self.poses_at
        n_poses = max(0, (poses if p1 is None else p1) - p0)
        return {"flying_s": span, "setpoints": self.setpoints, "poses": n_poses,
                "setpoint_hz": self.setpoints / span if span > 0 else 0.0,
                "pose_hz": n_poses / span if span > 0 else 0.0}


class CommandLatency:
    """Rates mode, one vehicle: the delay from a pose's arrival at the bridge to the command
    computed from it leaving cflib's radio driver, and the age of the attitude it used then
    (the sender's thread writes, the run's reads). The newest ``KEEP`` of each."""

    KEEP = 2000

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.command: deque[float] = deque(maxlen=self.KEEP)
        self.attitude: deque[float] = deque(maxlen=self.KEEP)

    def sent(self, now: float, pose_at: float, attitude_at: float) -> None:
        with self._lock:
            self.command.append(now - pose_at)
            self.attitude.append(now - attitude_at)

    def recent(self, n: int) -> float | None:
        """The median command latency [s] of the last ``n`` sends (None: fewer)."""
        with self._lock:
            d = self.command
            if len(d) < n:
                return None
            # Every tick, for every vehicle: the last n only, not a copy of the whole log.
            return float(np.median([d[-k] for k in range(1, n + 1)]))

    def figures(self) -> dict[str, float]:
        """The latency fields of VehicleLink [ms]; none before the first send."""
        with self._lock:
            c, a = list(self.command), list(self.attitude)
        if not c:
            return {}
        p50, p95 = np.percentile(c, [50, 95])
        return {"command_latency_p50_ms": float(p50) * 1e3,
                "command_latency_p95_ms": float(p95) * 1e3,
                "attitude_age_p95_ms": float(np.percentile(a, 95)) * 1e3}
