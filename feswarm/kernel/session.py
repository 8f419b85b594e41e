"""Zenoh session configuration shared by every process, and the CLI flags that set it.

Topology (see shared/ZENOH.md): one router, every other process a *client* of it. A router
does not relay between peers, and access control lives in the router, so clients it is.
Multicast scouting is off so that tests and containers are hermetic; a short lease makes a
hung or cut-off process visible as dead within about a second.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading

import zenoh

log = logging.getLogger("session")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LEASE_MS = 1000
KEEP_ALIVE = 4


def _lease(text: str) -> int:
    ms = int(text)
    if ms < 100:
        raise argparse.ArgumentTypeError(f"{ms} ms is too short to be meaningful (>= 100)")
    return ms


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
    g.add_argument("--lease-ms", type=_lease, default=LEASE_MS, metavar="MS",
                   help=f"Zenoh lease: a silent peer is declared dead after this long "
                        f"(default {LEASE_MS}; raise it on lossy links, or they cause false "
                        f"deaths)")


def _config(args: argparse.Namespace, mode: str, section: str,
            endpoints: list[str] | None) -> zenoh.Config:
    """The file's config (if any) with feswarm's settings over it: mode, endpoints of
    ``section`` ("connect" or "listen"), multicast scouting, lease and keep-alive."""
    conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    endpoints = endpoints or ([] if args.zenoh_config else [DEFAULT_ENDPOINT])
    if endpoints:
        conf.insert_json5(f"{section}/endpoints", json.dumps(endpoints))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(args.multicast_scouting)))
    # The lease that counts is the one the dying process announced: set it everywhere.
    conf.insert_json5("transport/link/tx/lease", json.dumps(getattr(args, "lease_ms", LEASE_MS)))
    conf.insert_json5("transport/link/tx/keep_alive", json.dumps(KEEP_ALIVE))
    return conf


def client_config(args: argparse.Namespace) -> zenoh.Config:
    """Config of a process that attaches to the swarm's router."""
    conf = _config(args, "client", "connect", args.connect)
    # Wait for a router that is not up yet instead of failing at once, so processes can be
    # started in any order, by hand or by compose.
    conf.insert_json5("connect/timeout_ms", json.dumps(-1))
    return conf


def open_client(args: argparse.Namespace) -> zenoh.Session:
    """A client session, announced and interruptible. ``zenoh.open`` waits for a router
    without end (``client_config``) and, blocked in Rust, lets neither Ctrl-C nor SIGTERM
    through: it runs on a helper thread while this one joins it in short slices, where the
    signal's exception is raised."""
    conf = client_config(args)
    endpoints = json.loads(conf.get_json("connect/endpoints"))
    log.info("connecting to %s (waiting until a router answers)",
             ", ".join(endpoints) or "no endpoint")
    box: dict[str, object] = {}

    def target() -> None:
        try:
            box["session"] = zenoh.open(conf)
        except Exception as e:  # noqa: BLE001 - re-raised on the caller's thread
            box["error"] = e

    opener = threading.Thread(target=target, daemon=True, name="zenoh-open")
    opener.start()
    while opener.is_alive():
        opener.join(0.2)
    if "error" in box:
        raise box["error"]  # type: ignore[misc]
    return box["session"]  # type: ignore[return-value]


def router_config(args: argparse.Namespace) -> zenoh.Config:
    """Config of the swarm's router."""
    return _config(args, "router", "listen", args.listen)


def flush(session: zenoh.Session, key: str, timeout_s: float = 2.0) -> None:
    """Return once what this session sent before has reached the router: a liveliness query
    on ``key`` (one the process may query under access control: its own token's) is answered
    by the router after everything queued ahead of it on the same link. Closing a session
    right after a put can drop the put (seen with a final status under access control);
    call this between the two."""
    list(session.liveliness().get(key, timeout=timeout_s))
