"""Thread-safe latest-value stores filled by Zenoh callbacks and read by a process' loop.

Zenoh runs callbacks on its own threads and a slow callback stalls the whole link
(shared/ZENOH.md), so callbacks only decode, store and notify; the process' main loop waits
on a condition. Liveliness membership is tracked the same way.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Generic, TypeVar

import zenoh

from feswarm.kernel.wire import token_of

log = logging.getLogger("feswarm")

V = TypeVar("V")


class Latest(Generic[V]):
    """The newest value per key, and a condition to wait on for new ones.

    A waiter's predicate is evaluated by ``put`` on the callback thread, and the waiter is
    woken only once it holds: on two cores shared by a whole swarm, a wake-up per sample
    (three or five per tick) costs more than the planning itself.
    """

    def __init__(self) -> None:
        self._values: dict[str, V] = {}
        self.cond = threading.Condition()
        self._predicate: Callable[[dict[str, V]], bool] | None = None

    def put(self, key: str, value: V) -> None:
        with self.cond:
            self._values[key] = value
            pred = self._predicate
            if pred is None or pred(self._values):
                self.cond.notify_all()

    def poke(self) -> None:
        """Wake the waiter to re-evaluate its predicate (something it depends on changed)."""
        with self.cond:
            self.cond.notify_all()

    def get(self, key: str) -> V | None:
        with self.cond:
            return self._values.get(key)

    def snapshot(self) -> dict[str, V]:
        with self.cond:
            return dict(self._values)

    def wait_for(self, predicate: Callable[[dict[str, V]], bool], timeout: float) -> bool:
        """Block until ``predicate(values)`` holds or ``timeout`` seconds pass."""
        with self.cond:
            self._predicate = predicate
            try:
                return self.cond.wait_for(lambda: predicate(self._values), timeout)
            finally:
                self._predicate = None


class Members:
    """Who is alive under a liveliness pattern ``.../alive/<role>/*/*``: the ids, each bound
    to the session that declared its token first (``wire.key_token``).

    ``on_sample`` is the liveliness subscriber's callback: a PUT of an id nobody holds makes
    its session the holder; a PUT from another session while the id is held is ignored and
    counted (``impostors``: a rogue token, or a second process for the id); only the
    holder's DELETE ends the id, whoever else still holds a token for it. ``seen`` keeps
    everyone that was ever alive, so a loss can be told from an absence; ``changes`` counts
    the changes, so a reader can look again only when it moved, and ``samples`` every
    sample.

    Two sessions with a token for one id at once is a conflict about who that id is
    (``disputed``): on an open router nothing tells which session is the real process (the
    key's session id is a claim like any other), so a user of this class that acts for the
    id (a host flying its vehicle) holds it while the dispute lasts. ``disputes`` counts the
    ids that became disputed, ``rebinds`` the ids bound to another session after their
    holder had gone (a restarted process, or another one taking its name).
    """

    def __init__(self, on_change: Callable[[], None] | None = None) -> None:
        self.alive: set[str] = set()
        self.seen: set[str] = set()
        self.changes = 0
        self.changed_at = time.monotonic()  # when ``changes`` last grew
        self.samples = 0  # liveliness samples received, whatever they changed
        self.impostors = 0
        self.disputes = 0
        self.rebinds = 0
        self.cond = threading.Condition()
        self._holder: dict[str, str] = {}  # id -> the Zenoh id of its session
        self._present: dict[str, set[str]] = {}  # id -> the sessions with a token for it
        self._first: dict[str, str] = {}  # id -> the session it was first bound to
        self._on_change = on_change

    def on_sample(self, sample: zenoh.Sample) -> bool:
        """Apply one liveliness sample; whether it changed who is alive."""
        ident, zid = token_of(str(sample.key_expr))
        with self.cond:
            self.samples += 1
            holder = self._holder.get(ident)
            present = self._present.setdefault(ident, set())
            was_disputed = len(present) > 1
            if sample.kind == zenoh.SampleKind.PUT:
                present.add(zid)
                if holder is None:
                    first = self._first.setdefault(ident, zid)
                    if first != zid:
                        self.rebinds += 1
                        self._first[ident] = zid
                    self._holder[ident] = zid
                    self.alive.add(ident)
                    self.seen.add(ident)
                    changed = True
                else:
                    changed = False
                    if holder != zid:
                        self.impostors += 1
                        log.warning("a second liveliness token for `%s`, from session %s: "
                                    "ignored (it is held by session %s)", ident, zid, holder)
            else:
                present.discard(zid)
                changed = holder == zid
                if changed:
                    del self._holder[ident]
                    self.alive.discard(ident)
            disputed = len(present) > 1
            if disputed and not was_disputed:
                self.disputes += 1
                if self.disputes == 1:  # a token toggled on and off must not flood the log
                    log.warning("`%s` is claimed by %d sessions at once (%s): held while the "
                                "dispute lasts (further disputes counted, not logged)", ident,
                                len(present), ", ".join(sorted(present)))
            if changed:
                self.changes += 1
                self.changed_at = time.monotonic()
            self.cond.notify_all()  # a waiter may watch the tokens present, not only who is
        if (changed or disputed != was_disputed) and self._on_change is not None:
            self._on_change()
        return changed

    def disputed(self) -> set[str]:
        """The ids that two or more sessions hold a token for now."""
        with self.cond:
            return {i for i, zids in self._present.items() if len(zids) > 1}

    def holders(self, ident: str) -> set[str]:
        """The Zenoh ids of every session with a token for ``ident`` now."""
        with self.cond:
            return set(self._present.get(ident, ()))

    def wait_for_tokens(self, ident: str, predicate: Callable[[set[str]], bool],
                        timeout: float) -> bool:
        """Until ``predicate(holders(ident))``, or ``timeout`` s (False)."""
        with self.cond:
            return self.cond.wait_for(
                lambda: predicate(set(self._present.get(ident, ()))), timeout)

    def holder(self, ident: str) -> str | None:
        """The Zenoh id of the session ``ident`` is bound to, if it is alive."""
        with self.cond:
            return self._holder.get(ident)

    def current(self) -> set[str]:
        with self.cond:
            return set(self.alive)

    def poke(self) -> None:
        """Wake a waiter to re-evaluate its predicate (something it depends on changed)."""
        with self.cond:
            self.cond.notify_all()

    def wait_for(self, predicate: Callable[[set[str]], bool], timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: predicate(self.alive), timeout)
