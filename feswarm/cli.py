"""``feswarm``: one subcommand per process kind, plus ``run`` for a whole experiment."""

from __future__ import annotations

import argparse
import importlib
import sys
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.scenario import ScenarioError


#: subcommand -> (module with add_arguments/main, help). Modules are imported on demand so
#: that an agent does not pay for the plant's imports (scipy, matplotlib) at start-up.
COMMANDS = {
    "run": ("feswarm.tools.run", "run a whole scenario: embedded router, plant, agents, monitor"),
    "compare": ("feswarm.tools.compare", "run a scenario once per local controller and compare"),
    "router": ("feswarm.tools.router", "the swarm's Zenoh router"),
    "plant": ("feswarm.plant.process", "the simulated plant: nonlinear quadcopters + local control"),
    "agent": ("feswarm.agents.process", "the agent process of one UAV"),
    "bridge": ("feswarm.bridge.process", "real Crazyflies (cflib) in place of the simulated plant"),
    "density": ("feswarm.tools.density_driver", "the density driver: the coverage demand rho(q, t)"),
    "monitor": ("feswarm.monitor.process", "records the run and writes its results"),
    "estop": ("feswarm.tools.estop", "emergency stop: every vehicle of the swarm lands"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="feswarm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # Build only the needed subparser when the command is known: imports stay minimal.
    if argv and argv[0] in COMMANDS:
        module = importlib.import_module(COMMANDS[argv[0]][0])
        parser = argparse.ArgumentParser(prog=f"feswarm {argv[0]}",
                                         description=COMMANDS[argv[0]][1])
        module.add_arguments(parser)
        args = parser.parse_args(argv[1:])
    else:
        args = build_parser().parse_args(argv)
        module = importlib.import_module(COMMANDS[args.command][0])
    try:
        return int(module.main(args))
    except ScenarioError as e:
        print(f"feswarm: {e}", file=sys.stderr)
        return ExitStatus.CONFIG
    except KeyboardInterrupt:
        return ExitStatus.INTERRUPTED
