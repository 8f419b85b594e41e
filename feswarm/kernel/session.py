"""Zenoh session configuration shared by every process, the CLI flags that set it, and the
one interruptible way to open a session.

Topology (see shared/ZENOH.md): one router, every other process a client of it. A router
does not relay between peers, and access control lives in the router, so clients it is.
Multicast scouting is off so that tests and containers are hermetic.

The lease (how long a silent process lives on) depends on the clock. A killed process is
seen at once whatever the lease: its socket closes. The lease only decides how soon a *hung*
or cut-off one is declared dead, and how much CPU starvation it takes to declare a live one
dead. In realtime a hung planner must be seen quickly (1 s); in lockstep a false death would
change the run's result, while a hung process only stalls the clock (the step timeout
bounds that), so the lease is long (10 s) and starvation on a crowded machine never expires
it. The lease that counts is the one the silent process announced (measured: a hung client
with 1 s is seen gone after 1 s whatever the router's lease, and the other way round), so
every process of a run sets it; ``feswarm run`` gives its children and its router the same.

The builder takes plain values (ZenohOptions), so that the processes, the compose entry and
the tests all build their configs the same way; ``from_args`` reads the CLI flags into one.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypeVar

import zenoh

from feswarm.kernel import qos
from feswarm.kernel.config import ScenarioError

log = logging.getLogger("session")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: The lease of a realtime process, and of any process that has no clock (a router).
LEASE_MS = 1000
#: The lease of a lockstep process: starvation of 64 processes on 2 cores outlasted 1 s.
LOCKSTEP_LEASE_MS = 10_000
MIN_LEASE_MS = 100
#: An hour: beyond it a hung process would never be seen gone in any run.
MAX_LEASE_MS = 3_600_000
KEEP_ALIVE = 4
#: How long a message that must not be lost (CongestionControl.BLOCK) may wait for room in a
#: full send queue before Zenoh closes the link, in leases. Zenoh's default, 5 s whatever
#: the lease, closed agents' links under starvation: 64 agents on 2 cores beside two busy
#: loops, at tick 0 (every agent filling its tiles at once), lost their links, reconnected
#: at once (so nobody saw them die), and the setpoints they had just sent were gone: the
#: plant waited for them for good. The lease is the bound on a process that is truly stuck
#: (it closes the link of a silent peer), so waiting a few leases for a slow one is safe.
BLOCK_CLOSE_LEASES = 6
ZENOH_BLOCK_CLOSE_MS = 5000
#: A client waits for a router that is not up yet instead of failing at once, so processes
#: can be started in any order, by hand or by compose.
WAIT_FOREVER = -1

T = TypeVar("T")


@dataclass(frozen=True)
class ZenohOptions:
    """What feswarm sets in a Zenoh config, as plain values.

    endpoints: where a client connects, or where a router listens. Empty means the config
      file's endpoints, or DEFAULT_ENDPOINT without a file.
    config_file: a Zenoh JSON5 config read first; the settings below go over it.
    multicast_scouting: off by default, so that runs are hermetic.
    lease_ms: a silent peer is declared dead after this long [ms]. The lease that counts is
      the one the dying process announced, so every process sets it.
    keep_alive: keep-alive messages sent per lease.
    connect_timeout_ms: how long a client's open waits for a router [ms]; -1 is forever.
    """

    endpoints: tuple[str, ...] = ()
    config_file: str | None = None
    multicast_scouting: bool = False
    lease_ms: int = LEASE_MS
    keep_alive: int = KEEP_ALIVE
    connect_timeout_ms: int = WAIT_FOREVER

    def __post_init__(self) -> None:
        if isinstance(self.endpoints, str) or not all(isinstance(e, str) and e
                                                      for e in self.endpoints):
            raise ValueError(f"ZenohOptions.endpoints: {self.endpoints!r} is not a sequence "
                             f"of endpoints such as ({DEFAULT_ENDPOINT!r},)")
        object.__setattr__(self, "endpoints", tuple(self.endpoints))
        if problem := lease_problem(self.lease_ms):
            raise ValueError(f"ZenohOptions.lease_ms: {problem}")
        if self.keep_alive < 1:
            raise ValueError(f"ZenohOptions.keep_alive: {self.keep_alive} keep-alives per "
                             f"lease (>= 1)")
        if self.connect_timeout_ms < WAIT_FOREVER:
            raise ValueError(f"ZenohOptions.connect_timeout_ms: {self.connect_timeout_ms} "
                             f"(>= 0 ms, or {WAIT_FOREVER} to wait forever)")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ZenohOptions:
        """The options of the flags ``add_zenoh_arguments`` declares (client or router);
        without ``--lease-ms``, LEASE_MS (a process with a scenario takes its clock's
        lease from ``procargs.begin_process`` instead)."""
        lease = getattr(args, "lease_ms", None)
        return cls(endpoints=tuple(getattr(args, "connect", None)
                                   or getattr(args, "listen", None) or ()),
                   config_file=getattr(args, "zenoh_config", None),
                   multicast_scouting=bool(getattr(args, "multicast_scouting", False)),
                   lease_ms=LEASE_MS if lease is None else lease)


def lease_for_clock(clock: str) -> int:
    """The default lease of a process of a ``clock`` ("lockstep" or "realtime") run [ms]."""
    if clock not in ("lockstep", "realtime"):
        raise ValueError(f"clock: {clock!r} is neither 'lockstep' nor 'realtime'")
    return LOCKSTEP_LEASE_MS if clock == "lockstep" else LEASE_MS


def lease_problem(ms: int) -> str:
    """What is wrong with a lease of ``ms`` milliseconds, or "" if nothing."""
    if ms < MIN_LEASE_MS:
        return f"{ms} ms is too short to be meaningful (>= {MIN_LEASE_MS})"
    if ms > MAX_LEASE_MS:
        return f"{ms} ms is longer than an hour (<= {MAX_LEASE_MS})"
    return ""


def lease_arg(text: str) -> int:
    """argparse type of ``--lease-ms``: argparse prefixes the error with the flag."""
    try:
        ms = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of "
                                         f"milliseconds") from None
    if problem := lease_problem(ms):
        raise argparse.ArgumentTypeError(problem)
    return ms


LEASE_HELP = (f"Zenoh lease: a silent (hung or cut-off) process is declared dead after this "
              f"long; a killed one is seen at once (default: {LOCKSTEP_LEASE_MS} in lockstep, "
              f"{LEASE_MS} in realtime, by the scenario's clock; raise it on lossy links, or "
              f"they cause false deaths)")


def add_zenoh_arguments(parser: argparse.ArgumentParser, *, router: bool = False) -> None:
    g = parser.add_argument_group("zenoh")
    if router:
        g.add_argument("--listen", action="append", metavar="ENDPOINT",
                       help=f"endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT})")
    else:
        g.add_argument("--connect", action="append", metavar="ENDPOINT",
                       help=f"router endpoint to connect to (repeatable; default "
                            f"{DEFAULT_ENDPOINT})")
    g.add_argument("--zenoh-config", metavar="FILE.json5",
                   help="a Zenoh config file; the flags above override its endpoints")
    g.add_argument("--multicast-scouting", action="store_true",
                   help="turn multicast scouting on (off by default: hermetic runs)")
    g.add_argument("--lease-ms", type=lease_arg, default=None, metavar="MS",
                   help=(f"Zenoh lease of this router: how soon its clients see it gone when "
                         f"it hangs; a killed router is seen at once (default {LEASE_MS}; "
                         f"give a lockstep swarm's router its {LOCKSTEP_LEASE_MS})")
                   if router else LEASE_HELP)


def settings(opts: ZenohOptions, mode: str) -> dict[str, object]:
    """The config paths feswarm sets, with their values, for a ``mode`` ("client" or
    "router") session. The endpoints go under connect (client) or listen (router)."""
    if mode not in ("client", "router"):
        raise ValueError(f"mode: {mode!r} is neither 'client' nor 'router'")
    section = "connect" if mode == "client" else "listen"
    endpoints = opts.endpoints or (() if opts.config_file else (DEFAULT_ENDPOINT,))
    out: dict[str, object] = {"mode": mode}
    if endpoints:
        out[f"{section}/endpoints"] = list(endpoints)
    if mode == "client":
        out["connect/timeout_ms"] = opts.connect_timeout_ms
    out["scouting/multicast/enabled"] = opts.multicast_scouting
    out["transport/link/tx/lease"] = opts.lease_ms
    out["transport/link/tx/keep_alive"] = opts.keep_alive
    out["transport/link/tx/queue/congestion_control/block/wait_before_close"] = (
        block_close_ms(opts.lease_ms) * 1000)  # [us]
    out["transport/link/tx/queue/size/data_high"] = qos.STREAM_QUEUE_BATCHES
    return out


def block_close_ms(lease_ms: int) -> int:
    """How long a BLOCK message may wait for room before its link is closed [ms]: a few
    leases (BLOCK_CLOSE_LEASES), never less than Zenoh's own 5 s."""
    return max(ZENOH_BLOCK_CLOSE_MS, BLOCK_CLOSE_LEASES * lease_ms)


def _config(opts: ZenohOptions, mode: str) -> zenoh.Config:
    conf = zenoh.Config.from_file(opts.config_file) if opts.config_file else zenoh.Config()
    for path, value in settings(opts, mode).items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def client_config(opts: ZenohOptions) -> zenoh.Config:
    """Config of a process that attaches to the swarm's router."""
    return _config(opts, "client")


def router_config(opts: ZenohOptions) -> zenoh.Config:
    """Config of the swarm's router."""
    return _config(opts, "router")


def interruptible(fn: Callable[..., T], *args: object) -> T:
    """``fn(*args)`` on a helper thread, joined in short slices. Python runs signal handlers
    on the main thread only, and not while it is blocked inside Rust (``zenoh.open`` of a
    client waits for its router without end): this way Ctrl-C and SIGTERM get through. What
    ``fn`` raises, SystemExit included, is raised again here."""
    box: dict[str, object] = {}

    def target() -> None:
        try:
            box["value"] = fn(*args)
        except BaseException as e:  # noqa: BLE001 - re-raised on the caller's thread
            box["error"] = e

    helper = threading.Thread(target=target, daemon=True, name="interruptible")
    helper.start()
    while helper.is_alive():
        helper.join(0.2)
    if "error" in box:
        raise box["error"]  # type: ignore[misc]
    return box["value"]  # type: ignore[return-value]


#: What a session's config says of its router: "authenticated" (the client presents a user
#: and password; the router holds a password dictionary) or "open".
RouterKind = Literal["open", "authenticated"]
OPEN_WARNING = (
    "OPEN ROUTER: %s, so anyone who reaches the router can send anything under any name "
    "(no payload field or key proves who sent it: what can be detected is counted, not "
    "prevented). "
    "`feswarm run` is authenticated unless given --open; elsewhere use `feswarm keys` "
    "and --zenoh-config (docs/security.md)")
_warned: list[bool] = []
#: The router kind of every session this process opened, by Zenoh id (``router_of``).
_kinds: dict[str, RouterKind] = {}


def router_kind(conf: zenoh.Config) -> RouterKind:
    """Whether a session of ``conf`` is on an authenticated router. A client with a user
    could not open a session on an open router (it insists on the password exchange), and
    one without could not on an authenticated one, so a client's own config tells; a
    router's is authenticated when it holds a password dictionary."""
    mode = json.loads(conf.get_json("mode"))
    path = "transport/auth/usrpwd/" + ("user" if mode == "client" else "dictionary_file")
    return "open" if json.loads(conf.get_json(path)) is None else "authenticated"


def warn_if_open(conf: zenoh.Config) -> RouterKind:
    """Log OPEN_WARNING once per process when ``conf`` is on an open router."""
    kind = router_kind(conf)
    if kind == "open" and not _warned:
        _warned.append(True)
        log.warning(OPEN_WARNING, "this router checks no credentials"
                    if json.loads(conf.get_json("mode")) == "router"
                    else "this process has no credentials")
    return kind


def router_of(session: zenoh.Session) -> RouterKind:
    """Whether ``session`` (opened by ``open_session``) is on an authenticated router; a
    session opened otherwise counts as on an open one."""
    return _kinds.get(str(session.info.zid()), "open")


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """``zenoh.open(conf)``, interruptible; a client announces where it connects first, and
    a process on an open router says so once (``warn_if_open``). Zenoh's own log goes to
    standard output when RUST_LOG asks for it (e.g. ``RUST_LOG=zenoh=warn``)."""
    zenoh.try_init_log_from_env()  # type: ignore[no-untyped-call]  # zenoh's stub: no "-> None"
    warn_if_open(conf)
    if json.loads(conf.get_json("mode")) == "client":
        wait_ms = json.loads(conf.get_json("connect/timeout_ms"))
        log.info("connecting to %s with a %s ms lease (%s)",
                 ", ".join(json.loads(conf.get_json("connect/endpoints"))) or "no endpoint",
                 json.loads(conf.get_json("transport/link/tx/lease")),
                 "waiting until a router answers" if wait_ms < 0
                 else f"waiting up to {wait_ms / 1000:g} s for a router")
    session = interruptible(zenoh.open, conf)
    _kinds[str(session.info.zid())] = router_kind(conf)
    # The id every token of this process carries (wire.key_token): what names a holder.
    log.info("session %s open", session.info.zid())
    return session


def open_router(conf: zenoh.Config) -> zenoh.Session:
    """``open_session`` of a router; ScenarioError naming ``--listen`` when it cannot listen
    where it is told (the port taken, an address not of this machine) instead of Zenoh's
    traceback."""
    try:
        return open_session(conf)
    except zenoh.ZError as e:
        where = ", ".join(json.loads(conf.get_json("listen/endpoints"))) or "its endpoints"
        text = str(e)
        why = ("the address is in use: another router, or another run, listens there "
               "(`feswarm ls --connect` it to see; or choose another port)"
               if "in use" in text else text.split(" at /")[0])
        raise ScenarioError(f"`--listen {where}`: cannot listen there: {why}") from None


def open_client(opts: ZenohOptions | argparse.Namespace) -> zenoh.Session:
    """A client session of the swarm's router, from options or from the CLI flags."""
    if isinstance(opts, argparse.Namespace):
        opts = ZenohOptions.from_args(opts)
    return open_session(client_config(opts))


def flush(session: zenoh.Session, key: str, timeout_s: float = 10.0) -> None:
    """Return once what this session sent before has reached the router: a liveliness query
    on ``key`` (one the process may query under access control: its own token's) is answered
    by the router after everything queued ahead of it on the same link. Closing a session
    right after a put can drop the put (seen with a final status under access control);
    call this between the two."""
    list(session.liveliness().get(key, timeout=timeout_s))


def has_subscribers(pub: zenoh.Publisher) -> bool:
    """Whether a subscriber matches ``pub`` now. zenoh-python 1.x returns a MatchingStatus
    whose ``matching`` says it; its type stub says bool, hence the one ignore here."""
    return bool(pub.matching_status.matching)  # type: ignore[attr-defined]
