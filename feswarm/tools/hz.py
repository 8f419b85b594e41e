"""``feswarm hz KEYEXPR``: the rate of the messages on a key expression, per key, every
second, as ``ros2 topic hz`` gives it: the mean rate over a sliding window of arrivals, the
shortest and longest gap, and their standard deviation. It counts samples as they arrive
and decodes nothing.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections import defaultdict, deque

import numpy as np
import zenoh

from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import setup_logging
from feswarm.kernel.scenario import ScenarioError
from feswarm.kernel.session import add_zenoh_arguments
from feswarm.tools.echo import key_expr
from feswarm.tools.reach import open_tool, swarm_of_key


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("keyexpr", help="a Zenoh key expression, e.g. 'fes/v1/formation/uav/*/pose'")
    p.add_argument("--window", type=int, default=1000, metavar="N",
                   help="arrivals per key the rate is taken over (default 1000)")
    p.add_argument("--total", action="store_true",
                   help="one line for all keys together instead of one per key")
    p.add_argument("--duration", type=float, metavar="S",
                   help="stop after S seconds (default: run until Ctrl-C)")
    add_zenoh_arguments(p)


def rate_line(key: str, arrivals: list[float], total: int) -> str:
    """What ``ros2 topic hz`` prints, for the arrival times (s) of one key."""
    if len(arrivals) < 2:
        return f"{key}: {total} messages, no rate yet"
    gaps = np.diff(arrivals)
    return (f"{key}: average rate {1.0 / gaps.mean():.2f} Hz, min {gaps.min():.4f} s, "
            f"max {gaps.max():.4f} s, std dev {gaps.std():.5f} s, window {len(arrivals)}, "
            f"{total} messages")


def main(args: argparse.Namespace) -> int:
    setup_logging("hz")
    if args.window < 2:
        raise ScenarioError("`--window`: at least 2 arrivals")
    if args.duration is not None and not args.duration > 0:
        raise ScenarioError("`--duration`: must be positive")
    ke = key_expr(args.keyexpr)
    lock = threading.Lock()
    arrivals: dict[str, deque[float]] = defaultdict(lambda: deque(maxlen=args.window))
    totals: dict[str, int] = defaultdict(int)

    def on_sample(sample: zenoh.Sample) -> None:
        key = "all" if args.total else str(sample.key_expr)
        now = time.monotonic()
        with lock:
            arrivals[key].append(now)
            totals[key] += 1

    end = None if args.duration is None else time.monotonic() + args.duration
    with open_tool(args, "observer", swarm=swarm_of_key(args.keyexpr)) as session, \
            session.declare_subscriber(ke, on_sample):
        while True:
            time.sleep(1.0 if end is None else max(0.0, min(1.0, end - time.monotonic())))
            with lock:
                snapshot = {k: (list(v), totals[k]) for k, v in sorted(arrivals.items())}
            if not snapshot:
                print(f"{args.keyexpr}: no messages yet", flush=True)
            for key, (times, total) in snapshot.items():
                print(rate_line(key, times, total), flush=True)
            if end is not None and time.monotonic() >= end:
                break
    return ExitStatus.SUCCESS
