"""Bounded trust in a stream's counter (a pose's tick, a density's version): which values
to accept, given the ones accepted before, so that one message that lies about its counter
can cost a receiver at most that message, never the stream.

A receiver used to accept any counter above the last it had accepted. One pose with tick
2^62 then made every real pose after it "stale": the agent never planned again. Here:

- a counter beyond ``limit`` (what the run can reach) is refused outright;
- a counter above the last accepted one is accepted (``NEW``);
- the last one again is a ``DUPLICATE``; one of the last KEEP accepted, or one no higher
  than the newest of those let go as older than the last KEEP, is ``STALE``: how a tick
  sent again arrives;
- a counter between two of the last KEEP accepted, that none of them has, is accepted too
  (``BACK``), and the accepted ones above it are forgotten: a publisher's own messages
  arrive in order, so a value inside a jump means that the jump, or this message, was not
  the publisher's. Either way the receiver loses one message per lie, and a real stream that
  goes on after any number of lies in a row takes over again at its next message (its next
  value is above the floor, which is its own last), instead of being refused for good.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol


class Verdict(enum.Enum):
    NEW = "new"
    BACK = "back"  # accepted: it takes the last accepted value's place
    DUPLICATE = "duplicate"
    STALE = "stale"
    BEYOND = "beyond"  # above what the run can reach: a lie

    @property
    def accepted(self) -> bool:
        return self in (Verdict.NEW, Verdict.BACK)


#: Accepted values remembered per stream.
KEEP = 8


@dataclass
class CounterOrder:
    """One stream's last KEEP accepted counter values, in increasing order (what it has
    accepted in that order, less what a ``BACK`` undid), and ``floor``, the newest value
    let go as older than those (-1: none; counters are never negative)."""

    limit: int
    accepted: tuple[int, ...] = ()
    floor: int = -1

    @property
    def last(self) -> int:
        """The newest accepted value, -1 for none (counters are never negative)."""
        return self.accepted[-1] if self.accepted else -1

    def judge(self, value: int) -> Verdict:
        seen = self.accepted
        if value > self.limit:
            return Verdict.BEYOND
        if value > self.last:
            return Verdict.NEW
        if value == self.last:
            return Verdict.DUPLICATE
        return Verdict.STALE if value <= self.floor or value in seen else Verdict.BACK

    def take(self, value: int, verdict: Verdict) -> None:
        """Remember ``value``, accepted as ``verdict`` (``judge``'s)."""
        if verdict.accepted:
            # NEW, the case of nearly every message: everything kept is below it already.
            below = (self.accepted if verdict is Verdict.NEW
                     else tuple(v for v in self.accepted if v < value))
            kept = below + (value,)
            if len(kept) > KEEP:
                self.floor = kept[-KEEP - 1]
            self.accepted = kept[-KEEP:]

    def back_to(self, value: int) -> None:
        """Forget the accepted values above ``value``: a publisher that sends only its
        newest (a heartbeat) has just sent ``value`` again, so those were not its own."""
        self.accepted = tuple(v for v in self.accepted if v <= value)

    def admit(self, value: int) -> Verdict:
        """Judge ``value`` and, if it is accepted, remember it."""
        verdict = self.judge(value)
        self.take(value, verdict)
        return verdict


class Rejecter(Protocol):
    def reject(self, kind: str, key: str, detail: str) -> None: ...


def admit(order: CounterOrder, value: int, rejects: Rejecter, what: str, key: str, *,
          take: bool = True) -> Verdict:
    """``order.admit(value)`` (only ``judge`` if not ``take``), with every message it refuses
    or undoes counted as a rejection of kind ``"<what>: <verdict>"`` (a ``BACK`` undoes the
    jump before it)."""
    last = order.last
    verdict = order.admit(value) if take else order.judge(value)
    if verdict is Verdict.BEYOND:
        rejects.reject(f"{what}: beyond the run", key, f"{value} > {order.limit}")
    elif verdict is Verdict.BACK:
        rejects.reject(f"{what}: jump undone", key, f"{value} after {last}: {last} refused")
    elif not verdict.accepted:
        rejects.reject(f"{what}: {verdict.value}", key, f"{value} after {last}")
    return verdict
