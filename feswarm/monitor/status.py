"""The monitor's own status (``wire.Status`` on ``status/monitor/<id>``), as every process
of a run says its own: its state (``starting`` until the first frame, ``running``, ``done``
once its results are written), its rejections by kind and what it has taken so far
(``monitor_counters``), every STATUS_EVERY_S of wall clock. `feswarm ls` lists it so.

A monitor's status is not part of the run it records: a monitor leaves every monitor's
status out of its record (feswarm.monitor.recorder), and a replay does not put the
recorded one back (feswarm.tools.replay)."""

from __future__ import annotations

import time
from typing import Literal, Protocol

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.counters import MonitorCounters
from feswarm.kernel.procargs import cpu_ms, peak_rss_kb
from feswarm.monitor.conflicts import FrameConflicts

#: How often the monitor says its status [s of wall clock]: as an agent's, about every second.
STATUS_EVERY_S = 1.0

State = Literal["starting", "running", "done"]


class Taking(Protocol):
    """What the status reads of the record (feswarm.monitor.recorder.Recorder)."""

    frames_taken: int
    last_t: float
    samples: list
    from_history: dict[str, int]
    frames: FrameConflicts

    @property
    def tokens_taken(self) -> int: ...


class MonitorStatus:
    """Says the monitor's status on ``publisher``: ``every`` due one from the drain loop,
    and ``publish`` for the last."""

    def __init__(self, publisher: zenoh.Publisher, ident: str, digest: str,
                 rejects: wire.Rejects, rec: Taking) -> None:
        self.publisher, self.ident, self.digest = publisher, ident, digest
        self.rejects, self.rec = rejects, rec
        self.seq = 0
        self.next_at = 0.0  # time.monotonic() of the next due status

    def counters(self) -> MonitorCounters:
        rec = self.rec
        return MonitorCounters(cpu_ms=cpu_ms(), rss_peak_kb=peak_rss_kb(),
                               frames_in=rec.frames_taken, samples=len(rec.samples),
                               tokens_in=rec.tokens_taken,
                               frames_from_history=rec.from_history.get("frames", 0),
                               frames_again=rec.frames.again,
                               statuses_out=self.seq + 1)

    def publish(self, state: State, note: str = "") -> None:
        self.publisher.put(wire.encode(wire.Status(
            sender=self.ident, seq=self.seq, t=self.rec.last_t, role="monitor", state=state,
            rejected=self.rejects.total, rejects=dict(self.rejects.by_kind), note=note,
            digest=self.digest, host=wire.HOST, monitor_counters=self.counters())))
        self.seq += 1
        self.next_at = time.monotonic() + STATUS_EVERY_S

    def every(self) -> None:
        """A status if one is due: ``starting`` until the first frame, then ``running``."""
        if time.monotonic() >= self.next_at:
            self.publish("running" if self.rec.frames_taken else "starting")
