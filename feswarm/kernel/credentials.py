"""A swarm's credentials and access control, as data: who the users are, what each may
send (the router's ACL), and the config sections of the router and of each client.

Pure functions (ids and passwords in, dicts and text out); writing them to files, making
passwords and certificates is ``feswarm.tools.keys``'s, and ``feswarm run`` makes a fresh
set per run (feswarm.tools.run_keys).

Why the router and nothing else: zenoh-python gives a subscriber no trustworthy source of a
sample (``Sample.source_info`` is whatever the sender set, a claim like any payload field),
so identity can only come from the router's authentication (one user per process) and its
ACL (each user allowed to put only its own keys). On an open router anyone can say anything
under any name; a payload field or a key segment proves nothing there.

The ACL (default deny, allow-lists only): a rule applies to a message only when one of its
key expressions includes the message's whole key expression, so a put on ``fes/v1/**`` or
``**`` matches no allow rule and is dropped (a deny-list over default allow would let it
through). Zenoh's ACL has no per-user templates: every vehicle's agent gets its own rules,
subject and policy, hence the ids as input.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

#: Every key of every swarm: fes/v1/<swarm>/... The swarm chunk is a wildcard, so one
#: router config serves every scenario; one router per swarm keeps swarms apart.
P = "fes/v1/*"
#: compose_entry.py's ranking of the agent containers (liveliness, outside fes/v1).
COMPOSE_KEYS = "feswarm-compose/**"

#: Non-agent processes: user -> (role, id) as in status/<role>/<id> and alive/<role>/<id>,
#: with the processes' --id defaults (another --id needs its own rules).
SERVICES: Mapping[str, tuple[str, str]] = {
    "plant": ("plant", "plant"),
    "bridge": ("bridge", "bridge"),
    "monitor": ("monitor", "monitor"),
    "density": ("density", "density"),
}
#: Users with fixed rights besides the services and the agents: the operator (estop, land,
#: swap), an observer (ls, echo, hz, view: reads only), ``feswarm run``'s own session (says
#: the scripted faults), the recorder, and compose_entry.py's own session (ranks replicas).
OTHERS = ("operator", "observer", "run", "recorder", "compose")
#: A fault relay (feswarm fault-relay) of agent <id> speaks for it upstream: user relay-<id>.
RELAY = "relay-"

Rule = dict[str, object]


@dataclass(frozen=True)
class TlsFiles:
    """Paths (as the processes will see them) of a router's certificate and key."""

    cert: str
    key: str


def relay_user(ident: str) -> str:
    return f"{RELAY}{ident}"


def users_of(ids: Sequence[str]) -> list[str]:
    """Every user of a swarm whose vehicles are ``ids``: services, others, one per agent
    and one per agent's fault relay."""
    check_ids(ids)
    return [*SERVICES, *OTHERS, *ids, *(relay_user(i) for i in ids)]


def check_ids(ids: Iterable[str]) -> None:
    """ValueError naming a vehicle id that cannot be a user or a key chunk."""
    seen: set[str] = set()
    taken = {*SERVICES, *OTHERS}
    for i in ids:
        if not i or any(c in i for c in "/*?$#:\n ") or i in taken or i.startswith(RELAY):
            raise ValueError(f"ids: {i!r} cannot name a vehicle's user (a non-empty key "
                             f"chunk, not one of {sorted(taken)} nor relay-*)")
        if i in seen:
            raise ValueError(f"ids: {i!r} twice")
        seen.add(i)


def _rule(rid: str, messages: list[str], flows: list[str], keys: list[str]) -> Rule:
    return {"id": rid, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": keys}


def _rules(ids: Sequence[str]) -> list[Rule]:
    rules = [
        # Deliveries to every authenticated process: samples, replies, and the
        # declarations that tell a publisher someone listens.
        _rule("read", ["put", "reply", "declare_subscriber", "declare_queryable",
                       "liveliness_token"], ["egress"], [f"{P}/**"]),
        # Subscribing, querying and watching liveliness: every authenticated process.
        _rule("subscribe", ["declare_subscriber", "query", "declare_liveliness_subscriber",
                            "liveliness_query"], ["ingress", "egress"], [f"{P}/**"]),
        # The plant or the bridge: measured poses (also per tile), safety actions, the
        # run's phase, answers to one vehicle's commands.
        _rule("vehicles", ["put"], ["ingress"],
              [f"{P}/uav/*/pose", f"{P}/uav/*/status", f"{P}/space/**", f"{P}/run",
               f"{P}/uav/*/command/reply"]),
        # The plant or the bridge answers recent tile poses, its effective scenario and
        # its history (what a monitor asks after an outage).
        _rule("host-queryables", ["declare_queryable", "reply"], ["ingress"],
              [f"{P}/space/**", f"{P}/scenario", f"{P}/history/**"]),
        _rule("estop", ["put"], ["ingress"], [f"{P}/estop", f"{P}/uav/*/command"]),
        _rule("density-put", ["put"], ["ingress"], [f"{P}/density"]),
        # Scripted faults as their appliers say them (feswarm run, a fault relay).
        _rule("fault", ["put"], ["ingress"], [f"{P}/fault"]),
        # The monitor's count of what it has taken (feswarm replay asks it).
        _rule("monitor-taken", ["declare_queryable", "reply"], ["ingress"],
              [f"{P}/taken/monitor/monitor"]),
        _rule("alive-recorder", ["liveliness_token"], ["ingress"],
              [f"{P}/alive/recorder/recorder/*"]),
        _rule("compose", ["liveliness_token", "liveliness_query",
                          "declare_liveliness_subscriber", "reply"], ["ingress", "egress"],
              [COMPOSE_KEYS]),
    ]
    for user, (role, ident) in SERVICES.items():
        rules.append(_rule(f"self-{user}", ["put"], ["ingress"],
                           [f"{P}/status/{role}/{ident}"]))
        rules.append(_rule(f"alive-{user}", ["liveliness_token"], ["ingress"],
                           [f"{P}/alive/{role}/{ident}/*"]))
    for u in ids:
        # Agent u: u's setpoint and its own status, nothing else; its own token.
        rules.append(_rule(f"agent-{u}", ["put"], ["ingress"],
                           [f"{P}/uav/{u}/setpoint", f"{P}/status/agent/{u}"]))
        rules.append(_rule(f"alive-agent-{u}", ["liveliness_token"], ["ingress"],
                           [f"{P}/alive/agent/{u}/*"]))
    return rules


def grants(ids: Sequence[str]) -> dict[str, list[str]]:
    """user -> the rules it holds besides reading (every user reads)."""
    g = {"plant": ["vehicles", "host-queryables", "self-plant", "alive-plant"],
         "bridge": ["vehicles", "host-queryables", "self-bridge", "alive-bridge"],
         "monitor": ["self-monitor", "alive-monitor", "monitor-taken"],
         "density": ["density-put", "self-density", "alive-density"],
         "operator": ["estop"], "observer": [], "run": ["fault"],
         "recorder": ["alive-recorder"], "compose": ["compose"]}
    for u in ids:
        g[u] = [f"agent-{u}", f"alive-agent-{u}"]
        g[relay_user(u)] = [f"agent-{u}", f"alive-agent-{u}", "fault"]
    return g


def access_control(ids: Sequence[str]) -> dict[str, object]:
    """The router's ``access_control`` section for a swarm of vehicles ``ids``."""
    users = users_of(ids)
    subjects: list[dict[str, object]] = [{"id": u, "usernames": [u]} for u in users]
    subjects.append({"id": "authenticated", "usernames": users})
    policies: list[dict[str, object]] = [
        {"id": "everyone-reads", "subjects": ["authenticated"], "rules": ["read", "subscribe"]}]
    policies += [{"id": u, "subjects": [u], "rules": rids}
                 for u, rids in grants(ids).items() if rids]
    return {"enabled": True, "default_permission": "deny", "rules": _rules(ids),
            "subjects": subjects, "policies": policies}


def router_settings(ids: Sequence[str], dictionary_file: str, *,
                    listen: Sequence[str] = (), tls: TlsFiles | None = None
                    ) -> dict[str, object]:
    """A router's config (JSON5 object): the password dictionary, the ACL, and with
    ``tls`` the certificate it presents. feswarm's own settings (mode, lease, ...) go over
    it when a process opens it (feswarm.kernel.session)."""
    transport: dict[str, object] = {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}}
    if tls is not None:
        transport["link"] = {"tls": {"listen_certificate": tls.cert,
                                     "listen_private_key": tls.key}}
    out: dict[str, object] = {"mode": "router"}
    if listen:
        out["listen"] = {"endpoints": list(listen)}
    out["transport"] = transport
    out["access_control"] = access_control(ids)
    return out


def client_settings(user: str, password: str, *, connect: Sequence[str] = (),
                    ca: str | None = None) -> dict[str, object]:
    """One process's client config (JSON5 object): its user and password, and the CA it
    checks a tls/ router's certificate against (tcp/ links ignore it)."""
    transport: dict[str, object] = {"auth": {"usrpwd": {"user": user, "password": password}}}
    if ca is not None:
        transport["link"] = {"tls": {"root_ca_certificate": ca}}
    out: dict[str, object] = {"mode": "client"}
    if connect:
        out["connect"] = {"endpoints": list(connect)}
    out["transport"] = transport
    return out


def dictionary_text(passwords: Mapping[str, str]) -> str:
    """The router's password dictionary: ``user:password`` per line."""
    for u, pw in passwords.items():
        if not pw or any(c in pw for c in ":\n") or ":" in u:
            raise ValueError(f"passwords[{u!r}]: empty, or holds ':' or a newline")
    return "".join(f"{u}:{pw}\n" for u, pw in passwords.items())
