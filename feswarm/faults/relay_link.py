"""The links of a fault relay (feswarm.faults.relay) between the agent's side and the
swarm's: samples one way (``Direction``, with the relay's verdict on each: pass, hold or
drop), liveliness tokens one way (``Tokens``), the agent's queries upstream
(``forward_query``), and the relay's own router the agent connects to (``AgentSide``)."""

from __future__ import annotations

import heapq
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.session import ZenohOptions, open_session, router_config

log = logging.getLogger("fault-relay")

QUERY_TIMEOUT_S = 10.0
REMOTE = zenoh.Locality.REMOTE

#: ``verdict(key, payload, direction)``: how long to hold a sample [s], or None to drop it.
Verdict = Callable[[str, bytes, str], "float | None"]

#: (key, payload, kind, congestion control, priority, express, attachment) of a sample.
Item = tuple[Any, ...]


def item_of(sample: zenoh.Sample) -> Item:
    att = sample.attachment
    return (str(sample.key_expr), sample.payload.to_bytes(), sample.kind,
            sample.congestion_control, sample.priority, sample.express,
            att.to_bytes() if att is not None else None)


class Direction:
    """One way through the relay: samples from a subscriber's callback into a queue, sent
    on by a thread of its own (no Zenoh call inside a callback), a delayed one when due;
    ``verdict`` says which to hold or drop. ``out`` is the session it sends on (None: no
    router on that side now), changed by ``rebind``."""

    def __init__(self, name: str, verdict: Verdict, out: zenoh.Session | None) -> None:
        self.name, self.verdict, self.out = name, verdict, out
        self.inbox: queue.Queue[Item | None] = queue.Queue()
        self.held: list[tuple[float, int, Item]] = []  # (due, order, item)
        self.order = 0
        self.last_due = 0.0
        self.due_by_key: dict[str, float] = {}  # the last held sample's due time, per key
        self.thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.inbox.put(item_of(sample))

    def rebind(self, out: zenoh.Session | None) -> None:
        """Send on ``out`` from now on (None: drop, as in a router outage)."""
        self.out = out

    def _send(self, item: Item) -> None:
        key, payload, kind, cc, prio, express, att = item
        if self.out is None:
            return  # no router on that side now: lost, as in a router outage
        try:
            if kind == zenoh.SampleKind.DELETE:
                self.out.delete(key, congestion_control=cc, priority=prio, express=express,
                                attachment=att, allowed_destination=REMOTE)
            else:
                self.out.put(key, payload, congestion_control=cc, priority=prio,
                             express=express, attachment=att, allowed_destination=REMOTE)
        except zenoh.ZError as e:  # a session closing at the end
            log.debug("%s: %s not sent: %s", self.name, key, e)

    def _loop(self) -> None:
        while True:
            timeout = None
            if self.held:
                timeout = max(0.0, self.held[0][0] - time.monotonic())
            try:
                item = self.inbox.get(timeout=timeout)
            except queue.Empty:
                item = ()
            now = time.monotonic()
            while self.held and self.held[0][0] <= now:
                self._send(heapq.heappop(self.held)[2])
            if item is None:
                return
            if item:
                self._route(item, now)

    def _route(self, item: Item, now: float) -> None:
        hold = self.verdict(item[0], item[1], self.name)
        if hold is None:
            return  # dropped
        key = item[0]
        behind = self.due_by_key.get(key, 0.0)
        if hold <= 0.0 and behind <= now:
            self._send(item)  # not delayed: it overtakes the delayed ones of other keys
            return
        # In order: never before the delayed sample held ahead of it, nor before one held
        # on its own key (a key's stream keeps its order, as on a TCP link: at a delay's
        # end, a lockstep setpoint overtaking the one before it was refused as stale).
        due = max(behind, now + hold)
        if hold > 0.0:
            due = max(self.last_due, due)
            self.last_due = due
        self.due_by_key[key] = due
        self.order += 1
        heapq.heappush(self.held, (due, self.order, item))

    def close(self) -> None:
        self.inbox.put(None)
        self.thread.join(timeout=5)


class Tokens:
    """Liveliness tokens seen on one side (``source``), declared on the other (``out``) under
    the same key; the ones this relay declared on a side are not sent back. Every change
    goes through this object's thread: the token jobs, and the two the outage asks for
    (``reset``: the source side is gone; ``rebind``: a new session to declare on).
    ``mine`` are the keys this side declares, ``theirs`` the other side's (the same set
    objects, crossed, for the two sides of a relay: ``token_pair``)."""

    def __init__(self, name: str, out: zenoh.Session | None, *, mine: set[str],
                 theirs: set[str]) -> None:
        self.name, self.out = name, out
        self.alive: set[str] = set()  # the source's tokens, not ours
        self.declared: dict[str, zenoh.LivelinessToken] = {}
        self.mine = mine  # keys declared here, added before the declaration
        self.theirs = theirs  # keys the other side declared: ours, not to send back
        self.jobs: queue.Queue[tuple[Any, ...] | None] = queue.Queue()
        self.thread = threading.Thread(target=self._loop, name=f"tokens-{name}", daemon=True)

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.jobs.put(("token", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def reset(self) -> None:
        self.jobs.put(("reset",))

    def rebind(self, out: zenoh.Session | None) -> None:
        self.jobs.put(("rebind", out))

    def _declare(self, key: str) -> None:
        if self.out is not None and key not in self.declared:
            self.mine.add(key)
            try:
                self.declared[key] = self.out.liveliness().declare_token(key)
            except zenoh.ZError as e:  # the session closing
                log.debug("token %s not declared: %s", key, e)

    def _undeclare(self, key: str) -> None:
        tok = self.declared.pop(key, None)
        self.mine.discard(key)
        if tok is not None:
            try:
                tok.undeclare()
            except zenoh.ZError as e:
                log.debug("token %s not undeclared: %s", key, e)

    def _loop(self) -> None:
        while (job := self.jobs.get()) is not None:
            if job[0] == "reset":
                for key in list(self.declared):
                    self._undeclare(key)
                self.alive.clear()
            elif job[0] == "rebind":
                self.declared.clear()  # they went with the old session
                self.mine.clear()
                self.out = job[1]
                for key in sorted(self.alive):
                    self._declare(key)
            else:
                _, key, up = job
                if key in self.theirs:
                    continue  # our own, declared on that side
                if up:
                    self.alive.add(key)
                    self._declare(key)
                else:
                    self.alive.discard(key)
                    self._undeclare(key)

    def close(self) -> None:
        self.jobs.put(None)
        self.thread.join(timeout=5)
        for key in list(self.declared):
            self._undeclare(key)


def token_pair(up: zenoh.Session) -> tuple[Tokens, Tokens]:
    """The relay's tokens to the agent's side (no session yet) and to the swarm's (``up``),
    each knowing the keys the other declared."""
    declared_down: set[str] = set()
    declared_up: set[str] = set()
    return (Tokens("down", None, mine=declared_down, theirs=declared_up),
            Tokens("up", up, mine=declared_up, theirs=declared_down))


class AgentSide:
    """The relay's own router, the one the agent connects to, with what is declared on it.
    Closed while the upstream side has no router: the agent then sees its router gone, as
    it would without the relay (it waits for the router instead of taking its neighbours'
    tokens' loss for their deaths), and reconnects when it is back."""

    def __init__(self, opts: ZenohOptions, up: zenoh.Session, upward: Direction,
                 to_up: Tokens, swarm: str, pool: ThreadPoolExecutor) -> None:
        self.opts, self.up, self.upward, self.to_up, self.pool = opts, up, upward, to_up, pool
        self.keys = f"{wire.PREFIX}/{swarm}/**"
        self.alive = f"{wire.PREFIX}/{swarm}/alive/**"
        self.session: zenoh.Session | None = None
        self.held: list[Any] = []

    def open(self) -> zenoh.Session:
        s = self.session = open_session(router_config(self.opts))
        self.held = [
            s.declare_subscriber(self.keys, self.upward.on_sample, allowed_origin=REMOTE),
            s.liveliness().declare_subscriber(self.alive, self.to_up.on_sample, history=True),
            s.declare_queryable(self.keys,
                                lambda q: self.pool.submit(forward_query, self.up, q),
                                complete=False, allowed_origin=REMOTE)]
        return s

    def close(self) -> None:
        for h in self.held:
            h.undeclare()
        self.held = []
        if self.session is not None:
            self.session.close()
            self.session = None
        self.to_up.reset()  # the agent's token is gone from the swarm too


def forward_query(up: zenoh.Session, query: zenoh.Query) -> None:
    """Ask upstream what the agent asked, and answer it with every reply."""
    try:
        payload = query.payload.to_bytes() if query.payload is not None else None
        replies = up.get(query.selector, target=zenoh.QueryTarget.ALL,
                         consolidation=zenoh.ConsolidationMode.NONE, timeout=QUERY_TIMEOUT_S,
                         payload=payload)
        for reply in replies:
            if reply.ok is not None:
                s = reply.ok
                query.reply(s.key_expr, s.payload.to_bytes())
            elif reply.err is not None:
                query.reply_err(reply.err.payload.to_bytes())
    except zenoh.ZError as e:
        log.debug("query %s not answered: %s", query.selector, e)
    finally:
        query.drop()


