"""The publishing side of spatial sensing, shared by the plant and the bridge.

Each tick, the poses of the vehicles in one tile (feswarm.kernel.tiles) travel together: one
``Poses`` per occupied tile on ``space/<ix>/<iy>/<iz>``, so the plant's puts grow with the
occupied tiles, not with the vehicles. After the tick's tiles comes one empty ``Poses`` on
``space/tick``: Zenoh delivers one session's messages of one priority in order, so when an
agent holds the tick marker of tick k it already holds the tick-k poses of every tile it
subscribes to (its own pose among them, in its own tile). A queryable on ``space/**`` answers
the tile poses of the last few ticks, which is how an agent whose sensing ball just grew
fills in the tiles it has not subscribed to yet (Algorithm 2 doubles the radius within one
step; it cannot wait a tick for a subscription).
"""

from __future__ import annotations

import collections
import contextlib
import threading
from typing import Unpack

import msgspec
import numpy as np
import zenoh
from numpy.typing import ArrayLike

from feswarm.kernel import wire
from feswarm.kernel.qos import Publishing
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.tiles import Tile, tile_chunks, tiles_of

#: Ticks of history the queryable answers from: with the one-tick setpoint delay the plant
#: may already have published tick k + 1 while an agent still plans tick k.
HISTORY_TICKS = 3


class SpacePoses:
    """Per-tile pose publication and the queryable behind it; inert unless coverage."""

    def __init__(self, session: zenoh.Session, sc: Scenario,
                 **qos: Unpack[Publishing]) -> None:
        self.enabled = sc.kind == "coverage"
        self._session = session
        self._swarm = sc.name
        self._lo, self._hi = np.array(sc.region.lo), np.array(sc.region.hi)
        self._tile = sc.coverage.tile_m
        self._qos = qos
        #: (ix, iy, iz) -> its key and publisher, declared on first use.
        self._pubs: dict[Tile, tuple[str, zenoh.Publisher]] = {}
        self._history: collections.deque[list[tuple[str, bytes]]] = collections.deque(
            maxlen=HISTORY_TICKS)
        self._lock = threading.Lock()
        self.queries = 0
        self._queryable: zenoh.Queryable[None] | None = None
        self._tick_pub: zenoh.Publisher | None = None
        if self.enabled:
            self._queryable = session.declare_queryable(wire.key_space_all(sc.name),
                                                        self._on_query)
            self._tick_pub = session.declare_publisher(wire.key_space_tick(sc.name), **qos)

    def publish(self, positions: ArrayLike, frame: wire.Poses) -> int:
        """Publish one tick: ``frame.poses[j]`` is the pose of the vehicle at
        ``positions[j]``; by tile, then the tick marker. Returns the puts made."""
        if self._tick_pub is None or not frame.poses:  # not coverage, or nothing to say
            return 0
        groups: dict[Tile, list[wire.VehiclePose]] = {}
        for (ix, iy, iz), pose in zip(tiles_of(positions, self._lo, self._hi,
                                               self._tile).tolist(), frame.poses):
            groups.setdefault((ix, iy, iz), []).append(pose)
        tick: list[tuple[tuple[str, zenoh.Publisher], bytes]] = []
        for t, entries in groups.items():
            entry = self._pubs.get(t)
            if entry is None:  # a tile occupied for the first time
                key = wire.key_space(self._swarm, tile_chunks(t))
                entry = self._pubs[t] = (key, self._session.declare_publisher(key, **self._qos))
            tick.append((entry, wire.encode(msgspec.structs.replace(frame, poses=entries))))
        # Into the history before anything is put: an agent that misses its own pose at the
        # marker asks for the tick at once, and a reply without it would leave a lockstep
        # agent waiting for a marker the plant never sends (it waits for that agent).
        with self._lock:
            self._history.append([(key, payload) for (key, _), payload in tick])
        for (_, pub), payload in tick:
            pub.put(payload)
        self._tick_pub.put(wire.encode(msgspec.structs.replace(frame, poses=[])))
        return len(groups) + 1

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            recent = [kp for tick in self._history for kp in tick]
        self.queries += 1
        wanted = query.key_expr
        for key, payload in recent:
            if wanted.intersects(zenoh.KeyExpr(key)):
                query.reply(key, payload)

    def close(self) -> None:
        declared: list[zenoh.Publisher | zenoh.Queryable[None] | None] = [
            pub for _, pub in self._pubs.values()]
        for d in [*declared, self._tick_pub, self._queryable]:
            if d is not None:
                with contextlib.suppress(zenoh.ZError):
                    d.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub: no "-> None"
