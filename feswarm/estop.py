"""``feswarm estop --scenario S [--kill]``: emergency stop. Every plant and bridge of the
swarm lands every vehicle; with ``--kill`` (or a bridge started with ``--kill``) a bridge cuts
the motors instead."""

from __future__ import annotations

import argparse
import time

import zenoh

from feswarm import wire
from feswarm.procargs import add_scenario_arguments, scenario_from_args, setup_logging
from feswarm.session import add_zenoh_arguments, client_config


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--id", default="operator", help="who stops (default: operator)")
    p.add_argument("--kill", action="store_true",
                   help="cut the motors instead of landing (bridges; the simulator lands)")
    add_zenoh_arguments(p)


def main(args: argparse.Namespace) -> int:
    log = setup_logging("estop")
    sc = scenario_from_args(args)
    with zenoh.open(client_config(args)) as session:
        session.put(wire.key_estop(sc.name),
                    wire.encode(wire.EStop(sender=args.id, seq=int(time.time() * 1e3),
                                           t=0.0, kill=args.kill)),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=zenoh.Priority.REAL_TIME)
    log.warning("emergency stop%s sent to swarm %s", " (kill)" if args.kill else "", sc.name)
    return 0
