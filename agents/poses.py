"""Poses into an agent: strict decode, per-stream tick order, the neighbours' recent poses.

One pose that lies about its tick costs at most itself (feswarm.kernel.order); a pose the
plant sends again (a tick it is still waiting on) is told apart from a new one, so that the
agent answers it again instead of planning twice (``OwnPose.again``).

A second pose for a tick already taken is compared with the first: the same is the plant
sending it again; a different one is a conflict (``Conflicts``). On an open router nothing
tells which of the two is the plant's (the first to arrive may be the lie: a forger answers
each real pose of tick k with its own of tick k + 1, ahead of the plant's), so the agent
does not step on a tick near a conflict: it keeps its last setpoint, counted
(agents/loop.py), until CONFLICT_HOLD_TICKS ticks pass without one.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from dataclasses import dataclass, field
from typing import NamedTuple, TypeVar

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.order import CounterOrder, Verdict, admit

log = logging.getLogger("agent")

M = TypeVar("M", bound=wire.Msg)
T = TypeVar("T", wire.Pose, wire.Poses)  # a pose, or a tick marker (coverage)

#: Poses kept per neighbour. With the one-tick setpoint delay the plant publishes tick k + 1
#: while agents still answer tick k, so a neighbour's newest pose may be a tick ahead.
RECENT_POSES = 4
#: Per neighbour channel: drained every step, so it holds a tick or two. A ring, not a FIFO
#: (here and for the own pose): a full FIFO blocks the session's receive thread, and with it
#: the pose the planning thread waits for on another channel. 1,800 garbage messages on a
#: neighbour's key while the agent waited for its own pose deadlocked it for good. A ring
#: drops its oldest instead: only what a flood pushes out is lost, never the whole agent.
NEIGHBOUR_POSE_QUEUE = 1024


#: A tick this close after a conflicted one is not stepped on either: the other pose of a
#: conflicted tick can come after the step on the first (a forged one ahead of the real).
CONFLICT_HOLD_TICKS = 8
#: Ticks whose first pose is kept per stream, to compare a second one with.
KEPT_TICKS = 8


class Conflicts:
    """The ticks on which one of an agent's pose streams brought two different poses
    (``flag``), counted in ``pose_conflicts``; ``near(k)``: whether tick k is too close
    after one to step on."""

    def __init__(self, counters: AgentCounters) -> None:
        self.counters = counters
        self.ticks: set[int] = set()  # the recent conflicted ticks

    def flag(self, tick: int, key: str) -> None:
        self.counters.pose_conflicts += 1
        if self.counters.pose_conflicts == 1:
            log.warning("two different poses for tick %d on %s: not stepping on it (further "
                        "conflicts counted as pose_conflicts)", tick, key)
        self.ticks.add(tick)
        if len(self.ticks) > 4 * CONFLICT_HOLD_TICKS:
            self.ticks.discard(min(self.ticks))

    def near(self, tick: int) -> bool:
        """Whether tick ``tick``, or one of the CONFLICT_HOLD_TICKS before it, conflicted."""
        return any(tick - CONFLICT_HOLD_TICKS <= k <= tick for k in self.ticks)


@dataclass
class PoseStream(CounterOrder):
    """A stream's tick order, and its first message of each of the last KEPT_TICKS ticks."""

    kept: dict[int, wire.Msg] = field(default_factory=dict)

    def keep(self, msg: wire.Pose | wire.Poses, verdict: Verdict) -> None:
        tick = msg.tick
        if verdict is Verdict.BACK:  # the ticks above were undone: not the publisher's
            self.kept = {k: m for k, m in self.kept.items() if k < tick}
        self.kept[tick] = msg
        if len(self.kept) > KEPT_TICKS:
            del self.kept[min(self.kept)]

    def differs(self, msg: wire.Pose | wire.Poses) -> bool:
        """Whether ``msg``'s tick was taken with other contents (an equal one: a resend)."""
        first = self.kept.get(msg.tick)
        return first is not None and first != msg


class OwnPose(NamedTuple):
    """What one sample on the own-pose key gave: the pose to plan on (None: refused, or
    not to be had) and, for a tick refused as a repeat, that tick (the plant sending it
    again: answer it again)."""

    pose: wire.Pose | None
    again: int | None = None


def decoded(sample: zenoh.Sample, kind: type[M], rejects: wire.Rejects) -> tuple[str, M | None]:
    """The sample's key and its message strictly decoded as ``kind`` (None: rejected,
    counted by ``rejects``)."""
    key = str(sample.key_expr)
    return key, wire.decode(kind, sample.payload.to_bytes(), key, rejects)


def in_order(sample: zenoh.Sample, kind: type[T], order: CounterOrder,
             rejects: wire.Rejects,
             conflicts: Conflicts | None = None) -> tuple[T | None, int | None]:
    """The sample's pose (or tick marker) if it decodes and ``order`` admits its tick (else
    None, counted by kind) and, for a stale or duplicate tick (a replay, or the plant
    sending a tick again: never planned on twice), that tick. A ``PoseStream`` ``order``
    compares a repeated tick with its first: different, it is flagged in ``conflicts``."""
    key, msg = decoded(sample, kind, rejects)
    if msg is None:
        return None, None
    verdict = admit(order, msg.tick, rejects, "Pose", key)
    if isinstance(order, PoseStream):
        if verdict.accepted:
            order.keep(msg, verdict)
        elif conflicts is not None and order.differs(msg):
            conflicts.flag(msg.tick, key)
    again = msg.tick if verdict in (Verdict.STALE, Verdict.DUPLICATE) else None
    return (msg if verdict.accepted else None), again


class PoseInbox:
    """Strict decode and per-stream tick order of poses."""

    def __init__(self, rejects: wire.Rejects, tick_limit: int,
                 conflicts: Conflicts | None = None) -> None:
        """``conflicts``: where two different poses for one tick of a stream are flagged
        (default: nowhere)."""
        self.rejects = rejects
        self.tick_limit = tick_limit
        self.conflicts = conflicts

    def order(self) -> PoseStream:
        """The tick order of one more stream of poses."""
        return PoseStream(self.tick_limit)

    def take(self, sample: zenoh.Sample, order: CounterOrder) -> OwnPose:
        return OwnPose(*in_order(sample, wire.Pose, order, self.rejects, self.conflicts))

    def accept(self, sample: zenoh.Sample, order: CounterOrder) -> wire.Pose | None:
        return self.take(sample, order).pose


class NeighbourPoses:
    """The neighbours' poses, each on a channel of its own, read by the planning thread
    itself: no Python callback thread, lock or wake-up per pose (a callback per pose cost
    an agent more than its whole step). Each neighbour's last RECENT_POSES poses, oldest
    first."""

    def __init__(self, session: zenoh.Session, swarm: str, nbrs: list[str], inbox: PoseInbox,
                 held: list[zenoh.Subscriber], counters: AgentCounters | None = None) -> None:
        self.inbox = inbox
        self.counters = AgentCounters() if counters is None else counters
        self.subs = {j: session.declare_subscriber(wire.key_pose(swarm, j),
                                                   zenoh.handlers.RingChannel(
                                                       NEIGHBOUR_POSE_QUEUE))
                     for j in nbrs}
        held.extend(self.subs.values())
        self.recent: dict[str, tuple[wire.Pose, ...]] = {j: () for j in nbrs}
        self.orders = {j: inbox.order() for j in nbrs}
        #: Poses taken from these channels, rejected ones included (also counted in the
        #: agent's ``poses_in``, with its own pose).
        self.received = 0
        # Closed from the closer thread and again on the way out: one undeclare per
        # subscriber (two at once fail in Zenoh's bindings: "Already borrowed").
        self._close_lock = threading.Lock()

    def store(self, j: str, sample: zenoh.Sample) -> None:
        self.received += 1
        self.counters.poses_in += 1
        pose = self.inbox.accept(sample, self.orders[j])
        if pose is not None:
            recent = self.recent[j]
            if recent and pose.tick < recent[-1].tick:
                # A pose accepted below the newest undoes the jump to it.
                recent = tuple(p for p in recent if p.tick < pose.tick)
            self.recent[j] = recent[-(RECENT_POSES - 1):] + (pose,)

    def drain(self) -> None:
        """Store what the channels hold, without waiting."""
        for j, sub in self.subs.items():
            handler = sub.handler
            while (sample := handler.try_recv()) is not None:
                self.store(j, sample)

    def wait_for(self, tick: int) -> bool:
        """Until every neighbour's pose of ``tick`` or later is in. The plant publishes a
        tick's poses in one burst, so this wait ends with the burst the own pose came in,
        and, like the wait for the own pose, has no timeout of its own (a result that
        depended on how long a wait took would not be the lockstep run). The run's end ends
        it: ``close`` undeclares the channels, and a blocking recv() raises ZError.

        False, without waiting, for an own pose more than a tick ahead of a neighbour's
        newest: the session receives a burst in order, so every neighbour's pose of the tick
        before is in by then. Such an own pose is a lie, and the wait for it would never end.
        """
        self.drain()
        for j, sub in self.subs.items():
            while not self.recent[j]:
                self.store(j, sub.handler.recv())
        if any(tick > self.recent[j][-1].tick + 1 for j in self.subs):
            return False
        for j, sub in self.subs.items():
            while self.recent[j][-1].tick < tick:
                self.store(j, sub.handler.recv())
        return True

    def close(self) -> None:
        with self._close_lock:
            subs, self.subs = self.subs, {}
            for sub in subs.values():
                with contextlib.suppress(zenoh.ZError):
                    sub.undeclare()


def pose_at(recent: tuple[wire.Pose, ...], tick: int | None) -> wire.Pose:
    """The pose measured at ``tick``, else the newest one before it, else the oldest kept;
    with ``tick`` None the newest (realtime: plan on what is freshest)."""
    if tick is None:
        return recent[-1]
    for pose in reversed(recent):
        if pose.tick <= tick:
            return pose
    return recent[0]
