"""One agent per UAV: a second one would fight the first for the vehicle. Checked before
anything is declared, and again once our token is up (two started at the same instant)."""

from __future__ import annotations

import logging

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.inbox import Members
from feswarm.kernel.joining import TOKEN_SETTLE_S

log = logging.getLogger("agent")

DUPLICATE_CHECK_S = 2.0


def already_running(session: zenoh.Session, swarm: str, me: str) -> bool:
    """Whether another agent holds ``me``'s token. Asked before anything else is declared
    (seen here: a get issued after this session's liveliness subscribers with history
    missed a token that was up)."""
    up = [r.ok for r in session.liveliness().get(wire.key_alive(swarm, "agent", me),
                                                 timeout=DUPLICATE_CHECK_S) if r.ok]
    if up:
        # Without access control any client may hold an id's token: name the holder's
        # session, for an operator to find (every feswarm process logs its Zenoh id).
        log.error("another agent for %s is already running in swarm %s (session %s holds "
                  "its liveliness token): not starting a second one", me, swarm,
                  ", ".join(sorted(wire.token_of(str(s.key_expr))[1] for s in up)))
    return bool(up)


def only_holder(session: zenoh.Session, agents: Members, swarm: str, me: str) -> bool:
    """Whether ours is the one token for our id: the check before the token
    (``already_running``) misses an agent for the same vehicle started at the same instant
    (both ran, 3 times in 6 trials). After declaring, wait up to TOKEN_SETTLE_S for another
    session's token for our id: one seen, both withdraw (the caller undeclares the token)
    and exit, and neither flies. A session sees its own token at once, before the router's
    order of the two, so which came first cannot be told here; an agent started later
    still sees the running one's token (held, or from the check before) and is the one
    that exits."""
    zid = str(session.info.zid())
    others = agents.wait_for_tokens(me, lambda zids: bool(zids - {zid}), TOKEN_SETTLE_S)
    if others or agents.holder(me) not in (zid, None):
        log.error("another agent for %s is running in swarm %s (sessions %s hold its "
                  "token): not starting", me, swarm,
                  ", ".join(sorted(agents.holders(me) - {zid})) or "?")
        return False
    return True
