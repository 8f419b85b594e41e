"""What a vehicle host has said, held where a monitor can ask for it (issue 12: an outage
must lose no safety event). A safety action is published once, without blocking (a slow
reader must not stall the host), so a monitor cut off from the router, or whose queue the
router dropped, misses it; and a realtime host does not send a tick again. The host keeps
every safety action and its last HISTORY_FRAMES frames of poses, and answers a query on
``wire.key_history`` with them: the monitor asks after a router outage and at the end, and
keeps what it did not have."""

from __future__ import annotations

import threading
from collections import deque

import zenoh

from feswarm.kernel import wire

#: Frames of poses kept: 10 s at 200 Hz, more than a router restart takes.
HISTORY_FRAMES = 2000
#: Safety actions kept: a mode change each is far more than a run makes.
HISTORY_EVENTS = 100_000


class History:
    """The host's said things, by reply key; ``answer`` is the queryable's callback."""

    def __init__(self, swarm: str, role: str, ident: str) -> None:
        self.base = wire.key_history(swarm, role, ident)
        self._lock = threading.Lock()
        self._events: deque[tuple[str, bytes]] = deque(maxlen=HISTORY_EVENTS)
        self._frames: deque[tuple[str, bytes]] = deque(maxlen=HISTORY_FRAMES)
        self.queries = 0

    def event(self, uav: str, payload: bytes) -> None:
        with self._lock:
            self._events.append((f"{self.base}/uav/{uav}/status", payload))

    def frame(self, tick: int, payload: bytes) -> None:
        with self._lock:
            self._frames.append((f"{self.base}/frame/{tick}", payload))

    def answer(self, query: zenoh.Query) -> None:
        self.queries += 1
        asked = query.key_expr
        with self._lock:
            held = list(self._events) + list(self._frames)
        for key, payload in held:
            if asked.intersects(zenoh.KeyExpr(key)):
                query.reply(key, payload)
