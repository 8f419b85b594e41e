"""Joining a run: every process of a run must fly the same scenario, overrides included.

The vehicle host (plant or bridge) answers a queryable on ``key_scenario`` with its effective
scenario. Every other process (agent, monitor, density driver) asks it before it declares
its liveliness token, and refuses to join a host whose scenario differs from its own, naming
the fields: processes started with different ``--duration`` or ``--clock`` would otherwise run
together silently, and the results would report the wrong settings. Every process also
announces ``scenario_digest`` in its Status, and the host in its RunState.
"""

from __future__ import annotations

import hashlib
import logging
import time
from typing import Any

import msgspec
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.inbox import Members
from feswarm.kernel.scenario import Scenario, ScenarioError

log = logging.getLogger("joining")

#: How long one query for the host's scenario may take: the host answers from memory.
QUERY_TIMEOUT_S = 2.0
#: After declaring its token, an agent watches this long for another session's token for
#: its id before it plans (agents/process.py, ``only_holder``). It need only outlast the
#: token's way through the router (milliseconds; an agent started later sees ours
#: instead). A realtime host starts its clock only this long (and START_SLACK_S) after the
#: last agent's token came: started at once, every vehicle held at the start, its first
#: setpoints later than the lease.
TOKEN_SETTLE_S = 0.5
START_SLACK_S = 0.25
WAITING_LOG_EVERY_S = 10.0


class ScenarioMismatch(ScenarioError):
    """This process' scenario differs from the host's; the message names the fields."""


def scenario_digest(sc: Scenario) -> str:
    """A short hex digest of the effective scenario: equal digests, equal scenarios."""
    return hashlib.sha256(msgspec.msgpack.encode(sc)).hexdigest()[:16]


def _flatten(value: Any, path: str, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(v, f"{path}.{k}", out)
    elif isinstance(value, list) and value and isinstance(value[0], dict) and "id" in value[0]:
        for v in value:  # vehicles: by id, so one vehicle too many is one field, not all
            _flatten(v, f"{path}[{v['id']}]", out)
    else:
        out[path] = value


def differing_fields(mine: Scenario, theirs: Scenario) -> list[str]:
    """The fields in which two scenarios differ, in msgspec's path notation, with both
    values: ``$.duration_s: 5.0 here, 25.0 at the host``."""
    a: dict[str, Any] = {}
    b: dict[str, Any] = {}
    _flatten(msgspec.to_builtins(mine), "$", a)
    _flatten(msgspec.to_builtins(theirs), "$", b)
    missing = object()
    return [f"{k}: {a.get(k, '(absent)')!r} here, {b.get(k, '(absent)')!r} at the host"
            for k in sorted(a.keys() | b.keys()) if a.get(k, missing) != b.get(k, missing)]


def answer_scenario_queries(session: zenoh.Session, sc: Scenario) -> zenoh.Queryable[None]:
    """The host's side: reply to every query with the effective scenario (msgpack)."""
    payload = msgspec.msgpack.encode(sc)
    key = wire.key_scenario(sc.name)

    def on_query(query: zenoh.Query) -> None:
        query.reply(key, payload)

    return session.declare_queryable(key, on_query)


def check_host_scenario(session: zenoh.Session, sc: Scenario, hosts: Members,
                        timeout_s: float) -> None:
    """The joiner's side: wait for a plant or bridge (as long as it takes: processes start
    in any order), fetch its scenario, and raise ScenarioMismatch if it differs from ``sc``.
    ``hosts`` is a Members fed by the liveliness of ``wire.POSE_PUBLISHERS``. A host that
    does not answer within ``timeout_s`` is an error too (ScenarioError): a check that could
    not be made is not a match (under access control the host must be allowed to reply on
    ``key_scenario``, as deploy/zenoh/secure allows it)."""
    t0 = time.monotonic()
    # Slices, so that Ctrl-C gets through and the wait is said at once and then again.
    while not hosts.wait_for(bool, WAITING_LOG_EVERY_S):
        log.info("waiting for a plant or bridge of swarm %s (%.0f s)", sc.name,
                 time.monotonic() - t0)
    deadline = time.monotonic() + timeout_s
    while True:
        theirs = fetch_host_scenarios(session, sc.name)
        if theirs:
            break
        if time.monotonic() > deadline:
            raise ScenarioError(
                f"the plant or bridge of swarm `{sc.name}` did not answer its scenario on "
                f"`{wire.key_scenario(sc.name)}` within {timeout_s:.0f} s, so this "
                "process cannot check that it flies the same run (does the router's access "
                "control allow the host to reply there? see deploy/zenoh/secure)")
    for host_sc in theirs:
        diff = differing_fields(sc, host_sc)
        if diff:
            raise ScenarioMismatch(
                f"this process' scenario `{sc.name}` differs from the running host's in "
                f"{len(diff)} field(s); start every process of a run with the same scenario "
                "file and overrides:\n  " + "\n  ".join(diff))
    log.info("scenario %s (digest %s) matches the host's", sc.name, scenario_digest(sc))


def fetch_host_scenarios(session: zenoh.Session, swarm: str) -> list[Scenario]:
    """The scenarios the hosts of ``swarm`` answer (one per host); undecodable replies are
    counted and logged, not returned."""
    rejects = wire.Rejects(log)
    out = []
    for reply in session.get(wire.key_scenario(swarm), timeout=QUERY_TIMEOUT_S):
        if reply.ok is None:
            continue
        try:
            out.append(msgspec.msgpack.decode(reply.ok.payload.to_bytes(), type=Scenario))
        except msgspec.DecodeError as e:  # ValidationError included
            rejects.reject("Scenario: invalid", str(reply.ok.key_expr), str(e))
    return out
