"""Spatial sensing over Zenoh: "detect the agents within r_i" of Algorithm 2.

An agent subscribes to the spatial tiles (feswarm.kernel.tiles) that meet a ball around its
position, somewhat larger than its current sensing radius, and keeps the last few poses of
every vehicle those tiles bring, its own among them: the plant publishes one ``Poses`` per
occupied tile and tick, then a tick marker, and the marker of tick k is the agent's clock
(``accept_tick``): by then the tiles hold every subscribed pose of tick k. ``sense(r)``
answers from that table when the ball of radius r is covered by the subscription; when it
is not (the radius grew, or the agent moved), it subscribes to the new tiles and fills them
in at once with a query to the plant's or bridge's queryable (feswarm.kernel.space).
Inbound traffic is counted: it follows the agent's Voronoi neighbourhood, not the swarm's
size.
"""

from __future__ import annotations

import logging

import numpy as np
import zenoh
from feswarm.agents.pace import Alive, Pace
from feswarm.agents.poses import Conflicts, OwnPose, decoded, in_order

from feswarm.kernel import wire
from feswarm.kernel.clock import tick_limit
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.order import CounterOrder
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.tiles import Tile, tile_chunks, tiles_meeting_ball
from feswarm.kernel.units import Vec3

log = logging.getLogger("agent")

#: Per tile channel: a tick holds at most one pose per vehicle, drained every step.
TILE_QUEUE = 1024
KEEP_TICKS = 4  # per vehicle: enough for the plant to run one tick ahead of the planner
#: The subscription covers this much more than the radius asked for, and shrinks only when
#: far too large: re-subscribing is rare, not every step.
GROW = 1.1
SHRINK_WHEN = 2.5
#: A vehicle last seen this far inside the subscribed ball cannot have left it in a tick.
MISS_MARGIN_M = 0.1


class NeighbourSensing:
    """Who is within r (``sense``), over the tiles. ``alive``: whose vehicles count
    (the pace's generators); its counters: inbound_poses, poses_in (the samples that
    brought them), space_queries (= queries_out), resubscriptions, sensing_misses."""

    def __init__(self, session: zenoh.Session, sc: Scenario, me: str, rejects: wire.Rejects,
                 alive: Alive, pace: Pace, counters: AgentCounters,
                 conflicts: Conflicts | None = None) -> None:
        """``conflicts``: where a tile's second, different pose of a vehicle for a tick
        taken is flagged (agents/poses.py; default: counted only)."""
        self._session = session
        self._swarm = sc.name
        self._me = me
        self._ids = set(sc.ids)
        self._rejects = rejects
        self._alive = alive
        self._pace, self._counters = pace, counters
        self._conflicts = Conflicts(counters) if conflicts is None else conflicts
        self._lo, self._hi = np.array(sc.region.lo), np.array(sc.region.hi)
        self._tile = sc.coverage.tile_m
        self._dims = sc.coverage.dims
        self._tick_limit = tick_limit(sc)
        self._query_timeout = pace.query_timeout_s
        self._table: dict[str, dict[int, wire.Pose]] = {}
        self._own: dict[int, wire.Pose] = {}  # our own poses, by tick
        self._subs: dict[Tile, zenoh.Subscriber] = {}
        self._centre = np.zeros(3)
        self._radius = -1.0  # nothing subscribed yet
        #: Whether the tiles subscribed before the first tick have been filled in: their
        #: first poses, lost on the way (a starved agent's queue), would leave vehicles
        #: never seen, which no later tick's check can miss.
        self._filled = False
        # Our own tile and those around it from the start: the first tick's own pose comes
        # through them (the tiles are declared before our token, which the plant waits for).
        self._subscribe(np.array(sc.vehicle(me).initial, dtype=float),
                        GROW * sc.coverage.r0_m + self._tile / 2, fill=False)

    def _drain(self) -> None:
        """Store what the tile channels hold. Zenoh's receive thread fills every channel of a
        session in arrival order, and the plant publishes a tick's tiles before its tick
        marker: once the marker of tick k is read, the tile poses of tick k are already in
        these channels (a Python callback would run later, on a thread of its own)."""
        for sub in self._subs.values():
            while (sample := sub.handler.try_recv()) is not None:
                self._store(sample)

    def _store(self, sample: zenoh.Sample) -> None:
        self._counters.poses_in += 1  # a tile's poses of a tick, or a query's reply
        key, msg = decoded(sample, wire.Poses, self._rejects)
        if msg is None:
            return
        if msg.tick > self._tick_limit:
            # Kept by tick, the oldest let go first: a lie far ahead would stay for good.
            self._rejects.reject("Poses: beyond the run", key,
                                 f"tick {msg.tick} > {self._tick_limit}")
            return
        for v in msg.poses:
            if v.uav == self._me:
                pose = msg.pose(v)
                first = self._own.get(msg.tick)
                if first is None:
                    self._own[msg.tick] = pose
                    if len(self._own) > KEEP_TICKS:
                        del self._own[next(iter(self._own))]  # the first received
                elif first != pose:
                    self._conflicts.flag(msg.tick, key)  # not a reply's repeat: a conflict
                continue
            if v.uav not in self._ids:
                self._rejects.reject("Poses: unknown uav", key, f"no vehicle `{v.uav}` here")
                continue
            self._counters.inbound_poses += 1
            recent = self._table.setdefault(v.uav, {})
            if msg.tick in recent:
                # The same tick again: a query reply for a subscribed tile is the same pose;
                # another one is a conflict (the first may be the lie: not stepped on).
                if recent[msg.tick] != msg.pose(v):
                    self._conflicts.flag(msg.tick, key)
                continue
            recent[msg.tick] = msg.pose(v)
            if len(recent) > KEEP_TICKS:
                # The first received, not the lowest tick: a lie about the tick then ages
                # out after KEEP_TICKS real ticks, as the real ones do.
                del recent[next(iter(recent))]

    def accept_tick(self, sample: zenoh.Sample, order: CounterOrder) -> OwnPose:
        """A tick marker from ``space/tick``: our own pose of that tick (None for a marker
        ``order`` refuses, counted, or if the pose is not to be had)."""
        marker, again = in_order(sample, wire.Poses, order, self._rejects, self._conflicts)
        if marker is None:
            return OwnPose(None, again)
        self._drain()
        # (A lie about the tick in a tile's poses ages out of ``_own`` after KEEP_TICKS.)
        if marker.tick not in self._own and marker.tick > max(self._own, default=-1):
            # Our tile not (yet) subscribed where the router routes from: ask for the tick.
            # (A marker older than our newest pose is one a realtime agent drains on its
            # way to the newest: its pose may have been let go, and is not wanted.)
            self._counters.sensing_misses += 1
            self._query_keys([wire.key_space_all(self._swarm)])
            if marker.tick not in self._own:
                # In lockstep the plant waits for this tick's answer: say why it will not come.
                log.warning("tick %d: no own pose, not even from the plant's queryable; "
                            "waiting for the next tick", marker.tick)
        return OwnPose(self._own.get(marker.tick))

    # -- the planner's side ----------------------------------------------------------------
    def sense(self, p: np.ndarray, r: float, own: wire.Pose) -> np.ndarray:
        """Positions (m, dims) of the live agents other than us within r of ``p`` (3,), as
        the pace takes them: at ``own``'s tick (lockstep) or fresh (realtime)."""
        self._drain()
        if not self._filled:
            # The tiles of the start, subscribed before the plant was up: asked for once.
            # Their poses of this tick then are in whatever came through them.
            self._filled = True
            self._query(set(self._subs))
        if self._offset(p) + r > self._radius:
            self._subscribe(p, GROW * r + self._tile / 2, fill=True)
        alive = self._alive.current()
        found, missing = self._lookup(own, alive, p)
        if missing:
            # Expected but not delivered: a vehicle last seen well inside the subscribed
            # ball has no pose of this tick (a tile subscribed to so recently that the
            # router had not applied it when the tick was published). Ask for it by id.
            self._counters.sensing_misses += len(missing)
            self._query_keys([wire.key_space_all(self._swarm)])
            found, _ = self._lookup(own, alive, p)
        q = np.array(found, dtype=float).reshape(-1, 3)[:, :self._dims]
        return q[np.linalg.norm(q - p[:self._dims], axis=1) <= r]

    def _lookup(self, own: wire.Pose, alive: set[str],
                p: np.ndarray) -> tuple[list[Vec3], list[str]]:
        """The sensed positions, and the vehicles whose pose should be here and is not. In
        the order of the vehicles' ids, not of arrival: the table fills in whichever order
        the tiles and query replies came, and the cell's round-off depends on the order of
        its generators (in 3D one step in about a hundred differed in the last bit)."""
        found, missing = [], []
        inside = self._radius - self._offset(p) - MISS_MARGIN_M
        pace, table = self._pace, self._table
        for uav in sorted(table):
            recent = table[uav]
            if uav not in alive:
                continue  # its agent is gone: its vehicle no longer covers (holds, lands)
            pose = pace.sensed(recent, own)
            if pose is not None:
                found.append(pose.pos)
                continue
            newest = next(reversed(recent.values()))  # the last received
            if pace.overdue(newest, own, KEEP_TICKS) and np.linalg.norm(
                    (np.array(newest.pos) - p)[:self._dims]) < inside:
                missing.append(uav)
        return found, missing

    def settle(self, p: np.ndarray, r_used: float) -> None:
        """After a step: drop a subscription that has grown far larger than needed."""
        need = self._offset(p) + r_used
        if self._radius > SHRINK_WHEN * need + self._tile:
            self._subscribe(p, GROW * r_used + self._tile / 2, fill=False)

    def _offset(self, p: np.ndarray) -> float:
        """How far we are from where the subscription was centred (in the coverage space)."""
        return float(np.linalg.norm((p - self._centre)[:self._dims]))

    def _subscribe(self, p: np.ndarray, radius: float, *, fill: bool) -> None:
        want = tiles_meeting_ball(p, radius, self._lo, self._hi, self._tile, self._dims)
        new = want - self._subs.keys()
        for t in self._subs.keys() - want:
            self._subs.pop(t).undeclare()
        for t in new:
            # A ring, not a FIFO: a full FIFO blocks the session's receive thread, and so
            # the own pose this thread waits for before it drains the tiles (a flood of
            # tile messages deadlocked an agent). A ring drops the oldest instead; what a
            # flood pushes out is asked for again as a miss.
            self._subs[t] = self._session.declare_subscriber(
                wire.key_space(self._swarm, tile_chunks(t)),
                zenoh.handlers.RingChannel(TILE_QUEUE))
        self._centre, self._radius = p.copy(), radius
        self._counters.resubscriptions += 1
        if fill and new:
            self._query(new)

    def _query(self, tiles: set[Tile]) -> None:
        """The recent poses in ``tiles``, now: one get per tile, all in flight together (a
        get on everything when there are many)."""
        self._query_keys([wire.key_space(self._swarm, tile_chunks(t)) for t in tiles]
                         if len(tiles) <= 8 else [wire.key_space_all(self._swarm)])

    def _query_keys(self, keys: list[str]) -> None:
        pending = [self._session.get(k, consolidation=zenoh.ConsolidationMode.NONE,
                                     timeout=self._query_timeout) for k in keys]
        self._counters.space_queries += len(keys)
        self._counters.queries_out += len(keys)
        for replies in pending:
            for reply in replies:
                if reply.ok is not None:
                    self._store(reply.ok)

    def close(self) -> None:
        for sub in self._subs.values():
            sub.undeclare()
        self._subs.clear()
