"""feswarm: one subcommand per process kind, plus run for a whole experiment."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from typing import NoReturn

import feswarm
from feswarm.kernel.exits import ExitStatus, Unreachable
from feswarm.kernel.scenario import ScenarioError

#: subcommand -> (module with add_arguments/main, help). Modules are imported on demand so
#: that an agent does not pay for the plant's imports (scipy, matplotlib) at start-up.
COMMANDS = {
    "run": ("feswarm.tools.run", "run a whole scenario: embedded router, plant, agents, monitor"),
    "check": ("feswarm.tools.check",
              "the pre-flight certificate: the thesis' assumptions for a scenario"),
    "figures": ("feswarm.tools.figures",
                "the thesis' Figs. 5.2-5.5 from runs it makes, and its claims checked"),
    "sweep": ("feswarm.tools.sweep",
              "a formation's final error and settle time over a grid of tau and mu"),
    "new": ("feswarm.tools.new", "write a commented scenario file to start from"),
    "compare": ("feswarm.tools.compare", "run a scenario once per local controller and compare"),
    "router": ("feswarm.tools.router", "the swarm's Zenoh router"),
    "keys": ("feswarm.tools.keys", "a swarm's credentials (one user per process, the "
             "router's access control) and, --tls, test certificates"),
    "plant": ("feswarm.plant.process",
              "the simulated plant: nonlinear quadcopters + local control"),
    "agent": ("feswarm.agents.process", "the agent process of one UAV"),
    "bridge": ("feswarm.bridge.process",
               "real Crazyflies (cflib) in place of the simulated plant"),
    "density": ("feswarm.tools.density_driver",
                "the density driver: the coverage demand rho(q, t)"),
    "monitor": ("feswarm.monitor.process", "records the run and writes its results"),
    "estop": ("feswarm.tools.estop", "emergency stop: every vehicle of the swarm lands (or "
              "one, --uav)"),
    "land": ("feswarm.tools.land", "one vehicle lands, the rest fly on"),
    "swap": ("feswarm.tools.swap",
             "one vehicle lands and a bridge's spare Crazyflie takes its slot in flight"),
    "record": ("feswarm.tools.record",
               "every message of a swarm into an MCAP file, with a Foxglove 3D scene"),
    "view": ("feswarm.tools.view", "the running swarm live in the browser: a page on localhost"),
    "replay": ("feswarm.tools.replay",
               "a recording put back onto Zenoh, for a monitor, a view or echo to see again"),
    "ls": ("feswarm.tools.ls", "the processes of the swarms on a router: roles, ids, hosts, "
           "states, scenario digests"),
    "echo": ("feswarm.tools.echo", "the messages on a key expression, decoded, as JSON lines"),
    "hz": ("feswarm.tools.hz", "the rate of the messages on a key expression"),
    "fault-relay": ("feswarm.faults.relay",
                    "one agent's link to the router, with scripted drops and delays"),
    "radio-plan": ("feswarm.tools.radio_plan",
                   "which Crazyradio flies which vehicle of a crazyflies.yaml, and the "
                   "setpoint and log rates that predicts"),
}


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser: --help, --version and the list of commands. A command's own
    flags are declared by its module, imported only once the command is known."""
    parser = argparse.ArgumentParser(prog="feswarm", description=__doc__)
    parser.add_argument("--version", action="version", version=f"%(prog)s {feswarm.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_)
    return parser


def command_parser(name: str) -> argparse.ArgumentParser:
    """The parser of ``feswarm NAME``, with the flags its module declares."""
    module, help_ = COMMANDS[name]
    parser = argparse.ArgumentParser(prog=f"feswarm {name}", description=help_)
    importlib.import_module(module).add_arguments(parser)
    return parser


#: The processes of a swarm that end with ``os._exit`` once their work is written and their
#: session closed: the interpreter's teardown cost a monitor that drew its figures 0.36 s
#: and a plant that loaded numba 0.2 s, and ``feswarm run`` waits for both at every end.
EXIT_AT_ONCE = frozenset({"monitor", "plant", "agent"})


def run() -> NoReturn:
    """The ``feswarm`` command: the console script and ``python -m feswarm``."""
    code = main()
    if sys.argv[1:2] and sys.argv[1] in EXIT_AT_ONCE:
        logging.shutdown()  # every log line written and flushed
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in COMMANDS:
        build_parser().parse_args(argv)  # --help, --version or a usage error: exits
    args = command_parser(argv[0]).parse_args(argv[1:])
    module = importlib.import_module(COMMANDS[argv[0]][0])
    try:
        return int(module.main(args))
    except ScenarioError as e:
        print(f"feswarm: {e}", file=sys.stderr)
        return ExitStatus.CONFIG
    except Unreachable as e:
        print(f"feswarm: {e}", file=sys.stderr)
        return ExitStatus.STARTUP_TIMEOUT
    except KeyboardInterrupt:
        return ExitStatus.INTERRUPTED
