"""The radio budget of each vehicle: what its link carried and what the bridge achieved.

Per vehicle, reported in the bridge's status counters as ``vehicle.<id>.<name>``
(feswarm.kernel.results.VehicleLink, also in ``summary.json``):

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

import threading
from collections import Counter, deque

import numpy as np

from feswarm.kernel.results import VEHICLE_FIELDS, vehicle_key

LINKCTRL_PORT, PING_CHANNEL = 15, 0  # cflib.crazyflie.link_statistics: ping, echo


class LinkStats:
    """cflib's view of one link, counted on cflib's threads (``attach`` before the link
    opens, so that the connect counts too)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # packets are sent from several threads
        self.packets_out = self.packets_in = self.pings = self.ping_answers = 0
        self.latency_ms: float | None = None
        self.link_quality: float | None = None

    def attach(self, cf) -> None:
        cf.packet_sent.add_callback(self._sent)
        cf.packet_received.add_callback(self._received)
        cf.link_statistics.latency_updated.add_callback(self._latency)
        cf.link_statistics.link_quality_updated.add_callback(self._quality)

    @staticmethod
    def _is_ping(pk) -> bool:
        return pk.port == LINKCTRL_PORT and pk.channel == PING_CHANNEL

    def _sent(self, pk) -> None:
        with self._lock:
            self.packets_out += 1
            self.pings += self._is_ping(pk)

    def _received(self, pk) -> None:
        with self._lock:
            self.packets_in += 1
            self.ping_answers += self._is_ping(pk)

    def _latency(self, ms: float) -> None:
        self.latency_ms = float(ms)

    def _quality(self, q: float) -> None:
        self.link_quality = float(q)

    def counters(self) -> dict[str, int]:
        """This link's fields of VehicleLink, on the wire's integer scale."""
        with self._lock:
            out = {"packets_out": self.packets_out, "packets_in": self.packets_in,
                   "pings": self.pings, "ping_answers": self.ping_answers}
        if self.latency_ms is not None:
            out["latency_us"] = max(0, round(self.latency_ms * 1e3))
        if self.link_quality is not None:
            out["link_quality_pm"] = max(0, round(self.link_quality * 10))
        return out


class FlightLog:
    """Each vehicle's streaming window (its first setpoint to its landing, loss or now) and
    the setpoints sent and poses received in it (the fleet's thread)."""

    def __init__(self) -> None:
        self.setpoints: Counter[str] = Counter()
        self.start: dict[str, float] = {}
        self.end: dict[str, float] = {}
        self.poses_at: dict[str, tuple[int, int | None]] = {}  # pose count at start, end

    def sent(self, uav: str, now: float, poses: int) -> None:
        """One setpoint sent to ``uav``; its first opens its window (the take-off, flown by
        the high-level commander, is not streamed: it is not counted)."""
        if uav not in self.start:
            self.start[uav], self.poses_at[uav] = now, (poses, None)
        self.setpoints[uav] += 1

    def ended(self, uav: str, now: float, poses: int) -> None:
        """Landing, lost, killed: its window closes (once)."""
        if uav in self.start and uav not in self.end:
            self.end[uav] = now
            self.poses_at[uav] = (self.poses_at[uav][0], poses)

    def rename(self, uav: str, new: str) -> None:
        """``uav``'s record is now ``new``'s (a vehicle swapped out of its slot): the slot's
        next vehicle starts a record of its own."""
        for table in (self.setpoints, self.start, self.end, self.poses_at):
            if uav in table:
                table[new] = table.pop(uav)

    def counters(self, ids: list[str], poses: dict[str, int], links: dict[str, dict[str, int]],
                 now: float) -> dict[str, int]:
        """The ``vehicle.<id>.<name>`` counters of ``ids``: the flight's rates, then each
        link's statistics (``links``: LinkStats.counters by id)."""
        out: dict[str, int] = {}
        for uav in ids:
            fields = dict(links.get(uav, {}))
            if uav in self.start:
                span = max(0.0, self.end.get(uav, now) - self.start[uav])
                p0, p1 = self.poses_at[uav]
                n_poses = max(0, (poses.get(uav, 0) if p1 is None else p1) - p0)
                n_sp = self.setpoints[uav]
                fields.update(flying_ms=round(span * 1e3), setpoints=n_sp, poses=n_poses,
                              setpoint_mhz=round(n_sp / span * 1e3) if span > 0 else 0,
                              pose_mhz=round(n_poses / span * 1e3) if span > 0 else 0)
            out.update({vehicle_key(uav, k): int(v) for k, v in fields.items()
                        if k in VEHICLE_FIELDS})
        return out


class LatencyLog:
    """Rates mode, per vehicle: the delay from a pose's arrival at the bridge to the command
    computed from it leaving cflib's radio driver, and the age of the attitude it used then
    (the sender's thread writes, the run's reads). The newest ``KEEP`` of each."""

    KEEP = 2000

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.command: dict[str, deque] = {}
        self.attitude: dict[str, deque] = {}

    def sent(self, uav: str, now: float, pose_at: float, attitude_at: float) -> None:
        with self._lock:
            self.command.setdefault(uav, deque(maxlen=self.KEEP)).append(now - pose_at)
            self.attitude.setdefault(uav, deque(maxlen=self.KEEP)).append(now - attitude_at)

    def recent(self, uav: str, n: int) -> float | None:
        """The median command latency [s] of the last ``n`` sends (None: fewer)."""
        with self._lock:
            d = self.command.get(uav)
            if d is None or len(d) < n:
                return None
            # Every tick, for every vehicle: the last n only, not a copy of the whole log.
            return float(np.median([d[-k] for k in range(1, n + 1)]))

    def rename(self, uav: str, new: str) -> None:
        with self._lock:
            for table in (self.command, self.attitude):
                if uav in table:
                    table[new] = table.pop(uav)

    def counters(self, ids: list[str]) -> dict[str, int]:
        out: dict[str, int] = {}
        with self._lock:
            for uav in ids:
                c, a = self.command.get(uav), self.attitude.get(uav)
                if c:
                    p50, p95 = np.percentile(list(c), [50, 95])
                    out[vehicle_key(uav, "command_latency_p50_us")] = round(p50 * 1e6)
                    out[vehicle_key(uav, "command_latency_p95_us")] = round(p95 * 1e6)
                if a:
                    out[vehicle_key(uav, "attitude_age_p95_us")] = round(
                        float(np.percentile(list(a), 95)) * 1e6)
        return out
