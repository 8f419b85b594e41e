"""How an applier says its faults: one ``Applied`` record per fault, and the ``Teller``
that puts their state on ``fes/v1/<swarm>/fault`` (wire.Fault) when a fault begins and
ends, and again every SAY_EVERY_S; the monitor writes the newest into the summary's
``faults``."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import msgspec
import zenoh

from feswarm.faults.spec import Fault, spec_of
from feswarm.kernel import qos, wire

#: A fault's state is said again this often [s]: a router cut loses what was on its way.
SAY_EVERY_S = 0.5


@dataclass
class Applied:
    """What an applier knows of one fault: the wire.Fault it says. Changed only through
    its methods, by the applier that holds it."""

    index: int
    fault: Fault
    begin_t: float | None = None
    end_t: float | None = None
    begin_wall: float | None = None
    end_wall: float | None = None
    note: str = ""
    extra: dict[str, object] = field(default_factory=dict)

    def begin(self, t: float) -> None:
        """The fault is applied from run time ``t`` on."""
        self.begin_t, self.begin_wall = t, time.time()

    def end(self, t: float, wall: float | None = None) -> None:
        """The fault is over at run time ``t`` (wall clock ``wall``: now)."""
        self.end_t, self.end_wall = t, time.time() if wall is None else wall

    def noted(self, why: str) -> None:
        """Why the fault was not (fully) applied."""
        self.note = why

    def counted(self, extra: dict[str, object]) -> None:
        """The applier's counts of this fault (wire.Fault's seen, affected, ...)."""
        self.extra = extra

    @property
    def active(self) -> bool:
        return self.begin_t is not None and self.end_t is None

    def message(self, sender: str, seq: int, t: float) -> wire.Fault:
        f = self.fault
        said = wire.Fault(sender=sender, seq=seq, t=t, index=self.index, kind=f.kind,
                          spec=spec_of(f), target=f.target or "", key=f.key or "",
                          begin_t=self.begin_t, end_t=self.end_t, begin_wall=self.begin_wall,
                          end_wall=self.end_wall, note=self.note)
        return msgspec.structs.replace(said, **self.extra) if self.extra else said


class Teller:
    """Says the state of an applier's faults on ``key_fault``: at once on a change, and
    again every SAY_EVERY_S (from ``tick``), so that a monitor gets the newest even when a
    router cut took one saying with it."""

    def __init__(self, session: zenoh.Session, swarm: str, sender: str) -> None:
        self.pub = session.declare_publisher(wire.key_fault(swarm), **qos.STATE)
        self.sender = sender
        self.seq = 0
        self.last = 0.0
        self.lock = threading.Lock()

    def say(self, faults: list[Applied], t: float) -> None:
        with self.lock:
            for a in faults:
                if a.begin_t is None:
                    continue
                self.pub.put(wire.encode(a.message(self.sender, self.seq, t)))
                self.seq += 1
            self.last = time.monotonic()

    def tick(self, faults: list[Applied], t: float) -> None:
        if time.monotonic() - self.last >= SAY_EVERY_S:
            self.say(faults, t)
