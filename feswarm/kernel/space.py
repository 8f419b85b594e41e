"""The publishing side of spatial sensing, shared by the plant and the bridge.

Every pose is published a second time under its tile's key (feswarm.kernel.tiles), *before* the
vehicle's own pose key: Zenoh delivers one session's messages of one priority in order, so
when an agent holds its own pose of tick k it already holds the tick-k poses of every
subscribed tile. A queryable on ``space/**`` answers the poses of the last few ticks, which
is how an agent whose sensing ball just grew fills in the tiles it has not subscribed to yet
(Algorithm 2 doubles the radius within one step; it cannot wait a tick for a subscription).
"""

from __future__ import annotations

import collections
import threading

import numpy as np
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.tiles import tile_chunks, tiles_of

#: Ticks of history the queryable answers from: with the one-tick setpoint delay the plant
#: may already have published tick k + 1 while an agent still plans tick k.
HISTORY_TICKS = 3


class SpacePoses:
    """Per-tile pose publication and the queryable behind it; inert unless coverage."""

    def __init__(self, session: zenoh.Session, sc: Scenario, **qos) -> None:
        self.enabled = sc.kind == "coverage"
        self._session = session
        self._swarm = sc.name
        self._lo, self._hi = np.array(sc.region.lo), np.array(sc.region.hi)
        self._tile = sc.coverage.tile_m
        self._qos = qos
        #: (uav, ix, iy, iz) -> its key and publisher, declared on first use.
        self._pubs: dict[tuple, tuple[str, zenoh.Publisher]] = {}
        self._history: collections.deque[list[tuple[str, bytes]]] = collections.deque(
            maxlen=HISTORY_TICKS)
        self._lock = threading.Lock()
        self.queries = 0
        self._queryable = (session.declare_queryable(wire.key_space_all(sc.name),
                                                     self._on_query)
                           if self.enabled else None)

    def publish(self, uavs: list[str], positions, payloads: list[bytes]) -> None:
        """Publish one tick: ``payloads[j]`` is the encoded Pose of ``uavs[j]`` at
        ``positions[j]``."""
        if not self.enabled or not uavs:
            return
        tick = []
        tiles = tiles_of(positions, self._lo, self._hi, self._tile).tolist()
        for uav, t, payload in zip(uavs, tiles, payloads):
            entry = self._pubs.get((uav, *t))
            if entry is None:  # a vehicle entering a tile for the first time
                key = wire.key_space(self._swarm, tile_chunks(t), uav)
                entry = self._pubs[(uav, *t)] = (
                    key, self._session.declare_publisher(key, **self._qos))
            key, pub = entry
            pub.put(payload)
            tick.append((key, payload))
        with self._lock:
            self._history.append(tick)

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            recent = [kp for tick in self._history for kp in tick]
        self.queries += 1
        wanted = query.key_expr
        for key, payload in recent:
            if wanted.intersects(zenoh.KeyExpr(key)):
                query.reply(key, payload)
