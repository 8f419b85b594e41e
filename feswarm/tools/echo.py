"""``feswarm echo KEYEXPR``: the swarm's messages on a key expression, decoded, as JSON lines.

Every payload on the swarm's keys is msgpack of a typed message (feswarm.kernel.wire); the
key says which (``wire.message_type``). A line per sample:
``{"key": ..., "type": "Pose", "msg": {...}}``; a payload that does not decode as its key's
type is printed as ``{"key": ..., "type": ..., "error": ..., "bytes": n}`` and counted, not
fatal; a key of no known type gives its payload's size only. What ``ros2 topic echo`` is to
a ROS 2 user.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import msgspec
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import setup_logging
from feswarm.kernel.scenario import ScenarioError
from feswarm.kernel.session import add_zenoh_arguments
from feswarm.tools.reach import open_tool, swarm_of_key

#: Samples waiting to be printed: a slow terminal drops the newest, never blocks Zenoh.
QUEUE = 4096


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("keyexpr", help="a Zenoh key expression, e.g. 'fes/v1/formation/uav/*/pose'")
    p.add_argument("--count", type=int, metavar="N", help="stop after N messages")
    p.add_argument("--timeout", type=float, metavar="S",
                   help="stop after S seconds (default: run until Ctrl-C)")
    add_zenoh_arguments(p)


def key_expr(text: str) -> zenoh.KeyExpr:
    try:
        return zenoh.KeyExpr(text)
    except zenoh.ZError as e:
        raise ScenarioError(f"`KEYEXPR`: {text!r} is not a key expression ({e})") from None


def line(key: str, payload: bytes) -> tuple[str, bool]:
    """The JSON line of one sample, and whether it decoded."""
    cls = wire.message_type(key)
    if cls is None:
        return json.dumps({"key": key, "type": None, "bytes": len(payload)}), True
    try:
        msg = msgspec.msgpack.decode(payload, type=cls)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        return json.dumps({"key": key, "type": cls.__name__, "error": str(e),
                           "bytes": len(payload)}), False
    return json.dumps({"key": key, "type": cls.__name__, "msg": msgspec.to_builtins(msg)}), True


def main(args: argparse.Namespace) -> int:
    setup_logging("echo")
    if args.count is not None and args.count < 1:
        raise ScenarioError("`--count`: at least 1")
    if args.timeout is not None and not args.timeout > 0:
        raise ScenarioError("`--timeout`: must be positive")
    ke = key_expr(args.keyexpr)
    lines: list[str] = []
    cond = threading.Condition()
    bad = dropped = 0

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal bad, dropped
        text, ok = line(str(sample.key_expr), sample.payload.to_bytes())
        with cond:
            bad += not ok
            if len(lines) >= QUEUE:
                dropped += 1
                return
            lines.append(text)
            cond.notify()

    printed = 0
    deadline = None if args.timeout is None else time.monotonic() + args.timeout
    with open_tool(args, "observer", swarm=swarm_of_key(args.keyexpr)) as session, \
            session.declare_subscriber(ke, on_sample):
        while args.count is None or printed < args.count:
            with cond:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    break
                cond.wait_for(lambda: lines, timeout=min(0.5, left) if left else 0.5)
                todo, lines[:] = lines[:], []
            for text in todo[:None if args.count is None else args.count - printed]:
                print(text, flush=True)
                printed += 1
    if bad or dropped:
        print(f"feswarm echo: {bad} payloads did not decode as their key's type; {dropped} "
              "dropped (the terminal was slower than the messages)", file=sys.stderr)
    return ExitStatus.SUCCESS
