"""``feswarm land ID --scenario S``: one vehicle lands, the rest fly on. Its agent's setpoints
are no longer flown; the vehicle descends at the scenario's landing speed
(feswarm.tools.command, feswarm.host.commands).

Exit status: 0 done; 1 refused, unanswered or not done within ``--wait``; 2 a bad id or
flag; 5 two different answers to the command, none believed (an open router lets anyone
answer: feswarm.tools.command)."""

from __future__ import annotations

import argparse

from feswarm.kernel.procargs import setup_logging
from feswarm.tools.command import add_common_arguments, send


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("uav", metavar="ID", help="the vehicle to land (a scenario id)")
    add_common_arguments(p)


def main(args: argparse.Namespace) -> int:
    return send(args, args.uav, "land", setup_logging("land"))
