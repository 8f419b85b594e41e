"""``feswarm swap ID --spare ROBOT --scenario S``: vehicle ID lands, and the bridge's spare
ROBOT (a robot of its crazyflies.yaml, started with ``feswarm bridge --spare ROBOT``) takes
off where it stands and flies ID's agent's setpoints, while the rest fly on. The agent keeps
its slot and never knows: it plans on the poses of whichever vehicle flies it
(feswarm.tools.command, feswarm.host.commands).

Exit status: 0 done; 1 refused, unanswered or not done within ``--wait``; 2 a bad id or
flag; 5 two different answers to the command, none believed (an open router lets anyone
answer: feswarm.tools.command)."""

from __future__ import annotations

import argparse

from feswarm.kernel.procargs import setup_logging
from feswarm.tools.command import add_common_arguments, send


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("uav", metavar="ID", help="the vehicle to ground (a scenario id)")
    p.add_argument("--spare", required=True, metavar="ROBOT",
                   help="the spare robot to bring into its slot (crazyflies.yaml's name)")
    add_common_arguments(p)


def main(args: argparse.Namespace) -> int:
    return send(args, args.uav, "swap", setup_logging("swap"), spare=args.spare)
