"""Thread-safe latest-value stores filled by Zenoh callbacks and read by a process' loop.

Zenoh runs callbacks on its own threads and a slow callback stalls the whole link
(shared/ZENOH.md), so callbacks only decode, store and notify; the process' main loop waits
on a condition. Liveliness membership is tracked the same way.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Generic, TypeVar

import zenoh

from feswarm.kernel.wire import last_chunk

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
    """Who is alive under a liveliness pattern ``.../alive/<role>/*``: the ids, by token.

    ``on_sample`` is the liveliness subscriber's callback: PUT adds, DELETE removes.
    ``seen`` keeps everyone that was ever alive, so a loss can be told from an absence;
    ``changes`` counts the samples, so a reader can look again only when it moved.
    """

    def __init__(self, on_change: Callable[[], None] | None = None) -> None:
        self.alive: set[str] = set()
        self.seen: set[str] = set()
        self.changes = 0
        self.cond = threading.Condition()
        self._on_change = on_change

    def on_sample(self, sample: zenoh.Sample) -> None:
        ident = last_chunk(str(sample.key_expr))
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(ident)
                self.seen.add(ident)
            else:
                self.alive.discard(ident)
            self.changes += 1
            self.cond.notify_all()
        if self._on_change is not None:
            self._on_change()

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
