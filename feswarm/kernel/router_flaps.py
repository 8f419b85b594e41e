"""What a consumer took, held until the router is known to have stayed.

A router's loss takes every liveliness token with it: a client's session then says that
each one went, and when the router is back, that each one came again. That is not the
processes' deaths. So a consumer that dates processes' losses (the monitor, the recorder)
holds what it took for ``ROUTER_GRACE_S`` of wall clock before it lets it through. A token
lost in a window in which the router was found gone is the router's loss: it is dropped,
and so is that token coming back with the router. One that has not come back within
``RETURN_S`` of the router's return did go while the router was away: its loss is let
through then, as it was taken (dated, and in its place, by what was taken before it).

A router flap shorter than the consumer's look at its session is not seen, and its losses
pass as losses; the token's return says it is alive again.
"""

from __future__ import annotations

import collections
from typing import Generic, TypeVar

#: How long a token's loss waits to see whether the router went with it [s of wall clock]:
#: a session may say that its router went after it said that the tokens went (as
#: feswarm.host.lockstep's TOKEN_LOSS_GRACE_S).
ROUTER_GRACE_S = 0.25
#: How long after the router's return a token lost with it may take to come back [s]:
#: tokens come back within milliseconds of the session's reconnection.
RETURN_S = 2.0

T = TypeVar("T")


class RouterFlaps(Generic[T]):
    """Items in the order taken, each with its wall-clock time, and whether it is a token's
    loss or return (``key``: the token; None for an item that is no token change, held to
    keep its place among them)."""

    def __init__(self, grace_s: float = ROUTER_GRACE_S, return_s: float = RETURN_S) -> None:
        self.grace_s, self.return_s = grace_s, return_s
        self.held: collections.deque[tuple[float, str | None, bool, T]] = collections.deque()
        #: The router's losses of tokens, by token: dropped unless they stay lost.
        self.lost_with_router: dict[str, T] = {}
        self.back_at: float | None = None  # when the router came back after an outage
        self.router_was_up = True
        self.dropped = 0  # token changes that were the router's, not the processes'

    def add(self, now: float, item: T, key: str | None = None, alive: bool = True) -> None:
        self.held.append((now, key, alive, item))

    def release(self, now: float, router_up: bool) -> list[T]:
        """What has been held for the grace, in the order taken, less the router's token
        changes; and the losses of tokens that did not come back with the router."""
        if not router_up:
            self.router_was_up = False
            kept: collections.deque[tuple[float, str | None, bool, T]] = collections.deque()
            for entry in self.held:
                _, key, alive, item = entry
                if key is not None and not alive:
                    self.lost_with_router[key] = item
                    self.dropped += 1
                else:
                    kept.append(entry)
            self.held = kept
        elif not self.router_was_up:
            self.router_was_up, self.back_at = True, now
        out = []
        while self.held and self.held[0][0] + self.grace_s <= now:
            _, key, alive, item = self.held.popleft()
            if key is not None and alive and key in self.lost_with_router:
                del self.lost_with_router[key]  # back with the router: no news
                self.dropped += 1
                continue
            out.append(item)
        if router_up and self.back_at is not None and now - self.back_at >= self.return_s:
            out += self.lost_with_router.values()  # these went while the router was away
            self.lost_with_router, self.back_at = {}, None
        return out

    def flush(self, now: float, router_up: bool) -> list[T]:
        """Everything held, as if the grace and the return time were over (the end)."""
        out = self.release(now, router_up)
        for _, key, alive, item in self.held:
            if key is not None and alive and key in self.lost_with_router:
                del self.lost_with_router[key]
            else:
                out.append(item)
        out += self.lost_with_router.values()
        self.held, self.lost_with_router, self.back_at = collections.deque(), {}, None
        return out
