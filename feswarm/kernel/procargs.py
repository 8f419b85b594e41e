"""What every process of a run shares on its command line: the scenario and its overrides,
logging, and a SIGTERM that unwinds like Ctrl-C (so Zenoh sessions close and the
interpreter can exit: an unclosed session with callbacks hangs it)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import resource
import signal
import sys
from types import FrameType
from typing import NoReturn

from feswarm.kernel.scenario import Scenario, load_scenario, resolve_scenario, with_overrides
from feswarm.kernel.session import ZenohOptions, lease_for_clock


def add_scenario_arguments(parser: argparse.ArgumentParser, *, positional: bool = False,
                           of_live_run: bool = False) -> None:
    """The scenario and its overrides; ``of_live_run``: a tool's ``--scenario`` may be left
    out, the newest running ``feswarm run``'s is taken (feswarm.tools.reach.live_scenario)."""
    if positional:
        parser.add_argument("scenario", help="scenario name (deploy/scenarios/NAME.toml) or file")
    elif of_live_run:
        parser.add_argument("--scenario",
                            help="scenario name (deploy/scenarios/NAME.toml) or file "
                                 "(default: the running `feswarm run`'s, with its overrides)")
    else:
        parser.add_argument("--scenario", required=True,
                            help="scenario name (deploy/scenarios/NAME.toml) or file")
    g = parser.add_argument_group("scenario overrides (give every process of a run the same)")
    g.add_argument("--controller", choices=["lqr", "mpc"],
                   help="local controller of every vehicle")
    g.add_argument("--noise", type=float, metavar="STD_M",
                   help="measurement noise standard deviation [m]")
    g.add_argument("--clock", choices=["lockstep", "realtime"], help="the run's clock")
    g.add_argument("--duration", type=float, metavar="S", help="scenario duration [s]")
    g.add_argument("--dims", type=int, choices=[2, 3],
                   help="coverage: cells in the plane z = altitude (2) or in the region (3)")


#: The scenario overrides ``add_scenario_arguments`` declares, with their types.
OVERRIDES: dict[str, type] = {"controller": str, "noise": float, "clock": str,
                              "duration": float, "dims": int}


def override_flags(args: argparse.Namespace) -> list[str]:
    """The override flags of ``args``, to pass on to child processes."""
    out: list[str] = []
    for flag in OVERRIDES:
        value = getattr(args, flag, None)
        if value is not None:
            out += [f"--{flag}", str(value)]
    return out


def scenario_from_args(args: argparse.Namespace, *, assumptions: bool = True) -> Scenario:
    """The effective scenario (file plus overrides); ``assumptions`` False leaves to the
    certificate what it reports (feswarm.kernel.scenario_checks.check_scenario)."""
    sc = load_scenario(resolve_scenario(args.scenario), assumptions=assumptions)
    return with_overrides(sc, controller=args.controller, noise=args.noise, clock=args.clock,
                          duration=args.duration, dims=getattr(args, "dims", None),
                          assumptions=assumptions)


def begin_process(kind: str, ident: str, args: argparse.Namespace
                  ) -> tuple[Scenario, ZenohOptions]:
    """What every process of a run does first (``_begin``), with the Zenoh options of its
    flags, whose lease is, without ``--lease-ms``, the default of the scenario's clock
    (feswarm.kernel.session)."""
    sc = _begin(kind, ident, args)
    opts = ZenohOptions.from_args(args)
    if getattr(args, "lease_ms", 0) is None:
        opts = dataclasses.replace(opts, lease_ms=lease_for_clock(sc.clock))
    return sc, opts


def _begin(kind: str, ident: str, args: argparse.Namespace) -> Scenario:
    """Log as ``kind[ident]``, let SIGTERM unwind like Ctrl-C, and load the effective
    scenario (file plus overrides)."""
    setup_logging(f"{kind}[{ident}]")
    unwind_on_sigterm()
    return scenario_from_args(args)


def setup_logging(name: str, verbose: bool = False) -> logging.Logger:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s {name} %(levelname)s %(message)s")
    logging.getLogger("zenoh").setLevel(logging.WARNING)
    return logging.getLogger(name)


def _raise_interrupt(signum: int, frame: FrameType | None) -> NoReturn:  # noqa: ARG001
    raise KeyboardInterrupt


def unwind_on_sigterm() -> None:
    signal.signal(signal.SIGTERM, _raise_interrupt)


def peak_rss_kb() -> int:
    """The most resident memory this process has held so far [kB]: Linux's VmHWM, the
    high-water mark of its own address space. Not ``ru_maxrss``: that keeps the forking
    parent's peak across the exec, so every child of a large parent reported the parent's
    size. Elsewhere ``ru_maxrss`` (bytes on macOS)."""
    try:
        with open("/proc/self/status", "rb") as f:
            for line in f:
                if line.startswith(b"VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak // 1024 if sys.platform == "darwin" else peak)


def cpu_ms() -> int:
    """CPU time this process has used so far (user + system, all threads) [ms]."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return int((ru.ru_utime + ru.ru_stime) * 1e3)
