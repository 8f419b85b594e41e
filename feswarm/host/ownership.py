"""One host per id: a second plant (or bridge) under a name the swarm already has is
refused at its start, before it says anything.

On an open router anyone can declare any token, so this stops a second *feswarm* host (a
plant started twice, or restarted while the first still runs, under one swarm name), not
an attacker; the runtime then counts what it can see (``HostCounters.host_conflicts``: a
second session's token for the host's own id, or its id bound to a new session). Under
the router's access control (deploy/zenoh/secure) only the host's own credentials may
declare its token at all.
"""

from __future__ import annotations

import zenoh

from feswarm.host.claims import Claims
from feswarm.kernel import wire
from feswarm.kernel.inbox import Members
from feswarm.kernel.scenario import ScenarioError

#: How long the query for a running host's token may take (a router answers at once).
QUERY_TIMEOUT_S = 2.0


class HostConflict(ScenarioError):
    """Another session holds this host's id in the swarm: this one does not start."""


def message(swarm: str, ident: str, sessions: set[str]) -> str:
    return (f"another plant or bridge `{ident}` is running in swarm `{swarm}` (session "
            f"{', '.join(sorted(sessions)) or '?'} holds its liveliness token): not starting "
            "a second one; stop it, or give this run another swarm name")


def refuse_second_host(session: zenoh.Session, swarm: str, ident: str) -> None:
    """Raise HostConflict if a plant's or bridge's token for ``ident`` is up already; asked
    before anything is declared, so that a refused host has published nothing."""
    held: set[str] = set()
    for reply in session.liveliness().get(wire.key_alive(swarm, "*", ident),
                                          timeout=QUERY_TIMEOUT_S):
        key = str(reply.ok.key_expr) if reply.ok is not None else ""
        role = key.split("/")[-3] if key.count("/") >= 3 else ""
        if role in wire.POSE_PUBLISHERS:  # an agent or a monitor of that name is no host
            held.add(wire.token_of(key)[1])
    if held:
        raise HostConflict(message(swarm, ident, held))


def check_ownership(session: zenoh.Session, hosts: Members, claims: Claims, swarm: str,
                    ident: str) -> None:
    """Raise HostConflict if another session holds a token for ``ident`` beside ours (two
    hosts of one name started at the same instant: each sees the other, both refuse, as two
    hosts claiming one vehicle do); ScenarioError, naming both, if another live host claims
    a vehicle of ours (feswarm.host.claims: each vehicle is flown by one host)."""
    others = hosts.holders(ident) - {str(session.info.zid())}
    if others:
        raise HostConflict(message(swarm, ident, others))
    alive = hosts.current()
    both = {u: h for u, h in claims.refused_by(ident).items() if h in alive}
    if both:
        raise ScenarioError(
            "each vehicle is flown by one plant or bridge: " + "; ".join(
                f"`{u}` is claimed by `{ident}` (here) and by `{h}`"
                for u, h in sorted(both.items()))
            + " (is one robot in two crazyflies.yaml files?)")


#: How long a host listens at most for the claim of another host whose token it knows [s]:
#: a running host says its claim every second, a starting one every SAY_STATUS_EVERY_S
#: (feswarm.host.host); a token whose claim has not come by then claims nothing.
CLAIMS_HEARD_S = 1.5


def ask_for_hosts(session: zenoh.Session, swarm: str, hosts: Members) -> None:
    """The plants' and bridges' tokens the router has now, into ``hosts``. Asked after the
    host's own token is up: of two hosts starting together, at least one finds the other
    here (a subscriber's history comes when it comes), and refuses a vehicle both claim;
    the other refuses too if it is still waiting when that token reaches it."""
    for role in wire.POSE_PUBLISHERS:
        for reply in session.liveliness().get(wire.key_alive(swarm, role),
                                              timeout=QUERY_TIMEOUT_S):
            if reply.ok is not None:
                hosts.on_sample(reply.ok)


def claims_unheard(hosts: Members, claims: Claims, ident: str, listening_s: float
                   ) -> list[str]:
    """The other live hosts whose claim host ``ident`` has not heard, while CLAIMS_HEARD_S
    of listening (``listening_s`` so far) lasts: a host starts once it has heard every
    other host it knows of, not after a fixed window (it was 1.5 s at every start)."""
    if listening_s >= CLAIMS_HEARD_S:
        return []
    return sorted(h for h in hosts.current() - {ident} if claims.status(h) is None)
