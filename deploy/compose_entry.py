"""Entry point of every compose service but the router (deploy/compose.yaml).

    python compose_entry.py agent --scenario S --connect tcp/router:7447
    python compose_entry.py monitor --scenario S --out /results --connect tcp/router:7447

Runs ``feswarm <args> $FESWARM_ARGS`` (the overrides, split like a shell would: compose
cannot splice a variable into several arguments of a command), with two additions:

* ``agent`` without ``--id``: the id comes from the container's replica number n, so that
  one ``agent`` service scaled to N = ``$FESWARM_AGENTS`` replicas flies N different UAVs:
  the n-th id (1-based) of ``$FESWARM_IDS`` (comma-separated), or of the scenario's
  ``[[vehicles]]`` when that is empty. n is ``$FESWARM_REPLICA`` if set, else a number at the
  end of the hostname (``...-3`` or ``..._3``), else the rank of this container's hostname
  among the N agent containers': each holds a Zenoh liveliness token
  ``feswarm-compose/<swarm>/agent/<hostname>`` on the router while it lives, and waits until
  N are up. (Neither podman-compose nor Docker Compose tells a replica its number: the
  hostname is the container id and /run/.containerenv is empty unless privileged.) A
  container restarted by its restart policy keeps its hostname, hence its rank and its id.
* ``$FESWARM_KEYS`` (where the container sees ``feswarm keys`` output): the child gets its
  own credentials (``agents/<id>.json5``, else ``clients/<role>.json5``), and this helper's
  session logs in as user ``compose``. Without it, everything is on an open router.
* Not the monitor: after ``feswarm`` exits 0 (the run is over), wait until no monitor of the
  swarm is alive any more (Zenoh liveliness), at most ``$FESWARM_LINGER_S`` (600) seconds.
  The monitor is thus the first container to exit, and ``up --exit-code-from monitor``
  (which stops every container as soon as any one exits) stops nothing still writing.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from contextlib import ExitStack

import zenoh

from feswarm.kernel.session import (
    ZenohOptions,
    add_zenoh_arguments,
    client_config,
    interruptible,
    open_session,
)

RANK_TIMEOUT_S = 300.0


def option(argv: list[str], flag: str) -> str | None:
    for i, a in enumerate(argv):
        if a == flag and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith(flag + "="):
            return a.split("=", 1)[1]
    return None


def swarm_ids(argv: list[str]) -> tuple[str, list[str]]:
    from feswarm.kernel.scenario import load_scenario, resolve_scenario

    sc = load_scenario(resolve_scenario(option(argv, "--scenario")))
    return sc.name, list(sc.ids)


def zenoh_options(argv: list[str]) -> ZenohOptions:
    """The Zenoh flags of ``feswarm <argv>`` (endpoints, config file, lease), so that this
    session attaches to the router exactly as the child will."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    add_zenoh_arguments(parser)
    return ZenohOptions.from_args(parser.parse_known_args(argv[1:])[0])


def keys_flags(argv: list[str], keys: str | None) -> list[str]:
    """``--zenoh-config`` of the child's own credentials, from ``$FESWARM_KEYS`` (the
    container's mount of ``feswarm keys --seen-as`` output): an agent's in ``agents/``,
    any other process's in ``clients/``; none without the variable (an open router)."""
    if not keys or option(argv, "--zenoh-config") is not None:
        return []
    if argv[0] == "agent":
        return ["--zenoh-config", f"{keys}/agents/{option(argv, '--id')}.json5"]
    return ["--zenoh-config", f"{keys}/clients/{argv[0]}.json5"]


def log(msg: str) -> None:
    print(f"compose_entry[{socket.gethostname()}]: {msg}", file=sys.stderr, flush=True)


def replica_number(session: zenoh.Session, swarm: str, held: ExitStack) -> int:
    if os.environ.get("FESWARM_REPLICA"):
        return int(os.environ["FESWARM_REPLICA"])
    host = socket.gethostname()
    if m := re.search(r"[_-](\d+)$", host):
        return int(m.group(1))
    n = int(os.environ.get("FESWARM_AGENTS") or 0)
    if n < 1:
        raise SystemExit("compose_entry: set FESWARM_AGENTS (the number of agent replicas) "
                         "or FESWARM_REPLICA")
    prefix = f"feswarm-compose/{swarm}/agent"
    held.enter_context(session.liveliness().declare_token(f"{prefix}/{host}"))
    deadline = time.monotonic() + RANK_TIMEOUT_S
    while True:
        # A set: a get may answer a token twice (this session's own, and the router's).
        hosts = sorted({str(r.ok.key_expr).rsplit("/", 1)[-1]
                        for r in session.liveliness().get(f"{prefix}/*", timeout=2.0) if r.ok})
        if len(hosts) >= n and host in hosts[:n]:
            log(f"replica {hosts.index(host) + 1} of the agent containers {hosts}")
            return hosts.index(host) + 1
        if time.monotonic() > deadline:
            raise SystemExit(f"compose_entry: {len(hosts)} of {n} agent containers up after "
                             f"{RANK_TIMEOUT_S:.0f} s: {hosts}")
        time.sleep(0.2)  # polling the other replicas' tokens, with a deadline


def agent_id(argv: list[str], session: zenoh.Session, held: ExitStack) -> str:
    swarm, ids = swarm_ids(argv)
    listed = [i.strip() for i in os.environ.get("FESWARM_IDS", "").split(",") if i.strip()]
    ids = listed or ids
    want = os.environ.get("FESWARM_AGENTS")
    if want and int(want) != len(ids):
        log(f"warning: FESWARM_AGENTS={want} agent containers for {len(ids)} ids {ids}")
    n = replica_number(session, swarm, held)
    if not 1 <= n <= len(ids):
        log(f"replica {n} has no UAV: the ids are {ids}")
        raise SystemExit(2)
    return ids[n - 1]


def wait_monitor_gone(session: zenoh.Session, swarm: str, limit_s: float) -> None:
    """Until no ``fes/v1/<swarm>/alive/monitor/*`` token is up, or ``limit_s``."""
    from feswarm.kernel import wire

    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if not [r for r in session.liveliness().get(wire.key_alive(swarm, "monitor"),
                                                    timeout=2.0) if r.ok]:
            return
        time.sleep(0.5)  # polling the monitor's token, with a deadline
    log(f"a monitor is still alive after {limit_s:.0f} s; exiting anyway")


def main(argv: list[str]) -> int:
    argv = [*argv, *shlex.split(os.environ.get("FESWARM_ARGS", ""))]
    child: subprocess.Popen | None = None
    stopping = False

    # Compose stops a container with SIGTERM: pass it on; the child unwinds like Ctrl-C.
    # Before the child or after its end there is nothing to unwind: exit at once.
    def forward(signum, frame):
        nonlocal stopping
        stopping = True
        if child is not None and child.poll() is None:
            child.send_signal(signum)
        else:
            os._exit(0 if child is not None and child.returncode == 0 else 128 + signum)

    signal.signal(signal.SIGTERM, forward)
    signal.signal(signal.SIGINT, forward)
    keys = os.environ.get("FESWARM_KEYS")
    with ExitStack() as held:
        # This helper's own session logs in as user compose: it ranks the agent containers
        # (tokens outside fes/v1) and watches the monitor's token, nothing else.
        opts = zenoh_options(argv)
        if keys:
            opts = dataclasses.replace(opts, config_file=f"{keys}/clients/compose.json5")
        session = open_session(client_config(opts))
        # Closed on the helper thread too: a close blocked in Rust would hold back a signal.
        held.callback(interruptible, session.close)
        if argv and argv[0] == "agent" and option(argv, "--id") is None:
            argv = [*argv, "--id", interruptible(agent_id, argv, session, held)]
        argv = [*argv, *keys_flags(argv, keys)]
        log("feswarm " + shlex.join(argv))
        child = subprocess.Popen(["feswarm", *argv])
        code = child.wait()
        if code == 0 and not stopping and argv[0] != "monitor":
            interruptible(wait_monitor_gone, session, swarm_ids(argv)[0],
                          float(os.environ.get("FESWARM_LINGER_S", "600")))
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
