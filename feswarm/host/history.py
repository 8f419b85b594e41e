"""What a vehicle host has said, held where a monitor can ask for it (issue 12: an outage,
or a queue the router dropped, must lose no safety event and no frame). Every message is
sent without blocking (feswarm.kernel.qos: a slow reader must not stall the host), so a
monitor cut off from the router, or starved long enough for its queue in the router to
fill, misses what was sent meanwhile; and a realtime host does not send a tick again.

The host keeps every safety action and its frames of poses (the newest, up to
HISTORY_FRAME_BYTES: a whole lockstep run of 64 vehicles for a minute is ~80 MB), and
answers a query on ``wire.key_history`` with them. A query may name the ticks it wants in
its ``ticks`` parameter (``frame_ticks_parameter``): the monitor asks for the ones it
lacks, at the end and after a router outage, and keeps what it did not have."""

from __future__ import annotations

import threading
from collections import deque

import zenoh

from feswarm.kernel import wire

#: Bytes of frames kept, oldest let go first.
HISTORY_FRAME_BYTES = 256 * 2**20
#: Safety actions kept: a mode change each is far more than a run makes.
HISTORY_EVENTS = 100_000
#: The selector parameter that names the ticks a query wants.
TICKS = "ticks"

#: Inclusive ranges of ticks; an end of None is open.
TickRanges = list[tuple[int, int | None]]


def frame_ticks_parameter(ranges: TickRanges) -> str:
    """``ranges`` as the ``ticks`` parameter's value: ``"3-9,12-12,40-"``."""
    return ",".join(f"{a}-{'' if b is None else b}" for a, b in ranges)


def parse_ticks(value: str | None) -> TickRanges | None:
    """The ranges a ``ticks`` parameter names; None (every tick) if absent or malformed:
    a bad query gets more than it asked for, never less."""
    if not value:
        return None
    out: TickRanges = []
    try:
        for part in value.split(","):
            a, _, b = part.partition("-")
            out.append((int(a), int(b) if b else None))
    except ValueError:
        return None
    return out


def wanted(tick: int, ranges: TickRanges | None) -> bool:
    return ranges is None or any(a <= tick and (b is None or tick <= b) for a, b in ranges)


class History:
    """The host's said things, by reply key; ``answer`` is the queryable's callback."""

    def __init__(self, swarm: str, role: str, ident: str) -> None:
        self.base = wire.key_history(swarm, role, ident)
        self._lock = threading.Lock()
        self._events: deque[tuple[str, bytes]] = deque(maxlen=HISTORY_EVENTS)
        self._frames: deque[tuple[int, str, bytes]] = deque()
        self._frame_bytes = 0
        self.queries = 0

    def event(self, uav: str, payload: bytes) -> None:
        with self._lock:
            self._events.append((f"{self.base}/uav/{uav}/status", payload))

    def frame(self, tick: int, payload: bytes) -> None:
        """Keep tick ``tick``'s frame; a tick sent again is held already."""
        with self._lock:
            if self._frames and tick <= self._frames[-1][0]:
                return
            self._frames.append((tick, f"{self.base}/frame/{tick}", payload))
            self._frame_bytes += len(payload)
            while self._frame_bytes > HISTORY_FRAME_BYTES and len(self._frames) > 1:
                self._frame_bytes -= len(self._frames.popleft()[2])

    def answer(self, query: zenoh.Query) -> None:
        self.queries += 1
        asked = query.key_expr
        ranges = parse_ticks(query.parameters.get(TICKS))
        with self._lock:
            events = list(self._events)
            frames = [(key, payload) for tick, key, payload in self._frames
                      if wanted(tick, ranges)]
        for key, payload in events + frames:
            if asked.intersects(zenoh.KeyExpr(key)):
                query.reply(key, payload)
