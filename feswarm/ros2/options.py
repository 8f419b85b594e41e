"""The ROS 2 flags of ``feswarm run``, ``feswarm plant`` and ``feswarm bridge``: off unless
``--ros2 [DOMAIN]`` is given (docs/ros2.md)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import zenoh

    from feswarm.kernel.scenario import Scenario
    from feswarm.ros2.publisher import Ros2Publishing

#: ROS 2's default domain (ROS_DOMAIN_ID unset), and the domains a ROS 2 install accepts.
DEFAULT_DOMAIN, MAX_DOMAIN = 0, 232
#: Poses per vehicle per second into ROS 2 by default, and the markers' rate: enough for an
#: RViz view or ``ros2 topic echo``, and within 5 % of the plant's CPU with 64 vehicles at
#: 100 Hz (bench/bench_ros2.py: a put per vehicle per tick would cost about half of it).
DEFAULT_HZ, MARKERS_HZ = 5.0, 1.0


@dataclass(frozen=True, slots=True)
class Ros2Options:
    """``domain``: ROS_DOMAIN_ID of the topics; ``hz``: poses per vehicle per second (at
    most the tick rate; every tick when 0); ``markers_hz``: the RViz markers' rate."""

    domain: int = DEFAULT_DOMAIN
    hz: float = DEFAULT_HZ
    markers_hz: float = MARKERS_HZ


def _domain(text: str) -> int:
    value = int(text)
    if not 0 <= value <= MAX_DOMAIN:
        raise argparse.ArgumentTypeError(f"a ROS domain is 0..{MAX_DOMAIN}, not {value}")
    return value


def _rate(text: str) -> float:
    value = float(text)
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"a rate is a finite number >= 0, not {text}")
    return value


def add_ros2_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ROS 2 (rmw_zenoh's wire, no ROS needed; docs/ros2.md)")
    g.add_argument("--ros2", nargs="?", const=DEFAULT_DOMAIN, type=_domain, metavar="DOMAIN",
                   help="publish every vehicle's pose (/<id>/pose) and RViz markers "
                        f"(/feswarm/markers) into ROS 2 domain DOMAIN (default "
                        f"{DEFAULT_DOMAIN}) on this swarm's router")
    g.add_argument("--ros2-hz", type=_rate, default=DEFAULT_HZ, metavar="HZ",
                   help=f"poses per vehicle per second into ROS 2 (default {DEFAULT_HZ:g}; "
                        "0: every tick)")
    g.add_argument("--ros2-markers-hz", type=_rate, default=MARKERS_HZ, metavar="HZ",
                   help=f"RViz markers per second (default {MARKERS_HZ:g}; 0: none)")


def ros2_options(args: argparse.Namespace) -> Ros2Options | None:
    """The options of ``args``; None when ``--ros2`` is not given (nothing is declared)."""
    domain = getattr(args, "ros2", None)
    if domain is None:
        return None
    return Ros2Options(domain, args.ros2_hz, args.ros2_markers_hz)


def ros2_flags(opts: Ros2Options | None) -> tuple[str, ...]:
    """The flags that give a child process ``opts``."""
    if opts is None:
        return ()
    return ("--ros2", str(opts.domain), "--ros2-hz", repr(opts.hz),
            "--ros2-markers-hz", repr(opts.markers_hz))


def ros2_publishing(session: zenoh.Session, sc: Scenario, host: str,
                    opts: Ros2Options | None) -> Ros2Publishing | None:
    """A host's ROS 2 collaborator for ``opts``; None (nothing declared) when it is None.
    ScenarioError if a vehicle's id cannot name a ROS namespace. The publisher is imported
    only here, with ``--ros2``: its markers' geometry (feswarm.ros2.scene) alone was a
    third of a second of every plant's start."""
    if opts is None:
        return None
    from feswarm.kernel.scenario import ScenarioError
    from feswarm.ros2.publisher import Ros2Publishing

    try:
        return Ros2Publishing(session, sc, host, opts)
    except ValueError as e:
        raise ScenarioError(f"--ros2: {e}") from None
