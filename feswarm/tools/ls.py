"""``feswarm ls``: the processes of the swarms on a router, as ``ros2 node list`` lists nodes.

Who is alive comes from the liveliness tokens (``fes/v1/<swarm>/alive/<role>/<id>/<zid>``);
what each says of itself, from the Status it publishes (every second or 200 ticks while it
runs): its state, its host and the digest of its effective scenario, heard for ``--wait``
seconds. A process whose token is up but whose status was not heard in that time shows
``?``; one heard but without a token is marked ``gone``.
"""

from __future__ import annotations

import argparse
import json
import threading
import time

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import setup_logging
from feswarm.kernel.scenario import ScenarioError
from feswarm.kernel.session import add_zenoh_arguments
from feswarm.tools.reach import connect, reach

COLUMNS = ("swarm", "role", "id", "host", "state", "digest", "zid")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--swarm", default="*", help="one swarm's name (default: every swarm)")
    p.add_argument("--wait", type=float, default=2.0, metavar="S",
                   help="how long to listen for the processes' statuses (default 2)")
    p.add_argument("--json", action="store_true", help="JSON lines instead of a table")
    add_zenoh_arguments(p)


def token_parts(key: str) -> tuple[str, str, str, str] | None:
    """(swarm, role, id, zid) of a liveliness token's key."""
    parts = key.split("/")
    if len(parts) != 7 or parts[:2] != wire.PREFIX.split("/") or parts[3] != "alive":
        return None
    return parts[2], parts[4], parts[5], parts[6]


def listing(tokens: list[str], statuses: dict[tuple[str, str, str], wire.Status]) -> list[dict]:
    """One row per process: every token, and every status heard without one."""
    rows: dict[tuple[str, str, str], dict] = {}
    for key in tokens:
        parts = token_parts(key)
        if parts is None:
            continue
        swarm, role, ident, zid = parts
        rows.setdefault((swarm, role, ident), {"swarm": swarm, "role": role, "id": ident,
                                               "host": "?", "state": "?", "digest": "?",
                                               "zid": zid})
    for who, st in statuses.items():
        row = rows.setdefault(who, {"swarm": who[0], "role": who[1], "id": who[2],
                                    "zid": "", "gone": True})
        row.update(host=st.host or "?", state=st.state + (" (gone)" if row.get("gone")
                                                          else ""), digest=st.digest or "?")
        row.pop("gone", None)
    return [rows[k] for k in sorted(rows)]


def table(rows: list[dict]) -> str:
    if not rows:
        return "no feswarm process is alive on this router"
    widths = {c: max(len(c), *(len(str(r[c])) for r in rows)) for c in COLUMNS}
    out = ["  ".join(c.upper().ljust(widths[c]) for c in COLUMNS)]
    out += ["  ".join(str(r[c]).ljust(widths[c]) for c in COLUMNS) for r in rows]
    return "\n".join(out)


def main(args: argparse.Namespace) -> int:
    if not 0 <= args.wait <= 60:
        raise ScenarioError(f"`--wait`: {args.wait} is not in [0, 60] seconds")
    lock = threading.Lock()
    statuses: dict[tuple[str, str, str], wire.Status] = {}
    rejects = wire.Rejects(setup_logging("ls"))

    def on_status(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        st = wire.decode(wire.Status, sample.payload.to_bytes(), key, rejects)
        if st is None or not wire.status_from_its_sender(key, st):
            return
        with lock:
            statuses[(key.split("/")[2], st.role, st.sender)] = st

    where = reach(args, "observer", swarm=args.swarm)
    # A live run's router lets its users read their own swarm's keys only (its access
    # control): ask for that swarm, not for every one.
    swarm = where.run.swarm if where.run is not None and args.swarm == "*" else args.swarm
    with connect(where) as session, session.declare_subscriber(
            f"{wire.PREFIX}/{swarm}/status/*/*", on_status):
        time.sleep(args.wait)  # statuses come every second: listen that long, then list
        tokens = [str(r.ok.key_expr) for r in session.liveliness().get(
            f"{wire.PREFIX}/{swarm}/alive/**", timeout=5.0) if r.ok is not None]
    with lock:
        rows = listing(tokens, dict(statuses))
    if args.json:
        for r in rows:
            print(json.dumps(r))
    else:
        print(table(rows))
    return ExitStatus.SUCCESS

