"""``feswarm bridge``: real Crazyflies in place of the simulated plant, same keys.

Connects to every robot of ``crazyflies.yaml`` in parallel (an unreachable one is reported
and left out), checks each before take-off (pose updating, battery), takes off with the
high-level commander, then at ``--pose-hz`` publishes every vehicle's pose on the pose key and
at ``--setpoint-hz`` streams each agent's setpoint through the safety layer (feswarm.kernel.safety:
margin, speed limit, setpoint lease, emergency stop) to its Crazyflie. At the end, on a lease
expiry or an emergency stop it sends the notify-stop and lands with the high-level commander;
``--kill`` makes the emergency stop cut the motors instead.

``--mode position`` (the default) streams position setpoints: the firmware's PID flies them.
``--mode rates`` runs the scenario's LQR or MPC per vehicle here, at every pose tick, and
streams collective thrust and body rates to the firmware's rate loop (feswarm.bridge.rates,
feswarm.bridge.thrust); ``--setpoint-hz`` is then the pose rate.

Always realtime: the agents must run with ``--clock realtime``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path

import msgspec
import zenoh
from feswarm.bridge import crazyswarm2_process
from feswarm.bridge.connect import ANSWER_TIMEOUT_S, Connector, default_cache_dir, link_opener
from feswarm.bridge.crazyflies import Robot, parse_map, read_crazyflies
from feswarm.bridge.fleet import LOCAL_CONTROLLER, CrazyflieFleet, LinkOptions
from feswarm.bridge.platforms import known_releases

from feswarm.control.assumptions import controller_checks, rates_checks
from feswarm.control.delay_margin import latency_limit_s
from feswarm.host.host import VehicleHost
from feswarm.host.realtime import RealtimeRun
from feswarm.kernel import qos, wire
from feswarm.kernel.assumptions import game_checks
from feswarm.kernel.certificate import certificate, refuse_failing
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import add_scenario_arguments, begin_process
from feswarm.kernel.scenario import Scenario, ScenarioError
from feswarm.kernel.session import ZenohOptions, add_zenoh_arguments, open_client
from feswarm.ros2.options import add_ros2_arguments, ros2_options, ros2_publishing

log = logging.getLogger("bridge")

#: The bridge's on/off options and what each does (``add_arguments``).
FLAGS = (("--dry-run", "no radio: print what would be sent; poses echo the setpoints"),
         ("--kill", "an emergency stop cuts the motors instead of landing"),
         ("--no-wait-monitor", "start without waiting for a monitor to be alive"),
         ("--force", "fly a scenario whose pre-flight certificate fails (feswarm check)"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--crazyflies", help="Crazyswarm2's crazyflies.yaml (robots, URIs, "
                   "robot_types, firmware_params)")
    p.add_argument("--map", action="append", metavar="ROBOT=ID",
                   help="fly crazyflies.yaml's robot ROBOT as the scenario's vehicle ID "
                        "(repeatable; default: a robot flies the id equal to its name)")
    p.add_argument("--spare", action="append", metavar="ROBOT", default=[],
                   help="keep crazyflies.yaml's robot ROBOT on the ground, connected and "
                        "checked, for `feswarm swap ID --spare ROBOT` to bring into a "
                        "vehicle's slot in flight (repeatable)")
    p.add_argument("--id", default="bridge", help="this bridge's id (default: bridge)")
    for flag, what in FLAGS[:2]:
        p.add_argument(flag, action="store_true", help=what)
    p.add_argument("--mocap", choices=["vicon", "optitrack", "qualisys", "vrpn"],
                   help="pose from a motion-capture system (rigid bodies named as the robots)")
    p.add_argument("--mocap-host", help="motion-capture server host")
    p.add_argument("--mode", choices=["position", "rates"], default="position",
                   help="position: the firmware's PID flies position setpoints (default); "
                        "rates: the scenario's LQR or MPC here, thrust and body rates to the "
                        "firmware's rate loop at --pose-hz")
    p.add_argument("--assume-firmware", metavar="RELEASE",
                   help="rates mode: fly a vehicle whose firmware version is no release tag "
                        "(a build of your own) with the thrust constants of RELEASE, e.g. "
                        "2026.08")
    p.add_argument("--pose-hz", type=float, default=100.0, help="pose rate (default 100)")
    p.add_argument("--setpoint-hz", type=float, default=50.0,
                   help="setpoint streaming rate (default 50; the firmware's watchdog is 500 ms)")
    p.add_argument("--takeoff-s", type=float, default=2.0, help="take-off duration (default 2)")
    p.add_argument("--min-vbat", type=float, default=3.6,
                   help="refuse to take off below this battery voltage (default 3.6 V)")
    p.add_argument("--connect-timeout", type=float, default=10.0, help="per robot, seconds")
    p.add_argument("--answer-timeout", type=float, default=ANSWER_TIMEOUT_S,
                   help="the start waits at most this long for a robot that has not answered "
                        f"at all (default {ANSWER_TIMEOUT_S:g} s); it is tried on, and "
                        "reported lost at its --connect-timeout, while the others fly")
    p.add_argument("--cache-dir", default=None,
                   help="cflib's TOC cache, warmed on first contact (default "
                        "$XDG_CACHE_HOME/feswarm/cflib, else ~/.cache/feswarm/cflib)")
    for flag, what in FLAGS[2:]:
        p.add_argument(flag, action="store_true", help=what)
    crazyswarm2_process.add_arguments(p)
    add_zenoh_arguments(p)
    add_ros2_arguments(p)


def link_options(args: argparse.Namespace) -> LinkOptions:
    return LinkOptions(dry_run=args.dry_run, connect_timeout_s=args.connect_timeout,
                       pose_hz=args.pose_hz, takeoff_s=args.takeoff_s, min_vbat=args.min_vbat,
                       mocap=args.mocap, mocap_host=args.mocap_host, mode=args.mode,
                       cache_dir=args.cache_dir or str(default_cache_dir()),
                       answer_timeout_s=args.answer_timeout,
                       assume_firmware=args.assume_firmware)


class TickReports:
    """What the bridge reports on every setpoint tick (the fleet's ``on_tick``): the
    stragglers whose connect ended after the start, and the vehicles left on the ground at
    take-off, each once. Made before the fleet, it reports once ``follow`` gave it the host
    and the run's clock."""

    def __init__(self) -> None:
        self.connector: Connector | None = None
        self.host: VehicleHost | None = None
        self.fleet: CrazyflieFleet | None = None
        self.clock: Callable[[], float] = lambda: 0.0
        self.said: set[str] = set()

    def follow(self, host: VehicleHost, fleet: CrazyflieFleet, connector: Connector,
               clock: Callable[[], float]) -> None:
        self.host, self.fleet, self.connector, self.clock = host, fleet, connector, clock

    def on_tick(self) -> None:
        if self.host is None or self.fleet is None or self.connector is None:
            return
        t = self.clock()
        report_late(self.host, self.connector, t)
        report_grounded(self.host, self.fleet, t, self.said)


def report_grounded(host: VehicleHost, fleet: CrazyflieFleet, t: float, said: set[str]) -> None:
    """The vehicles left out at take-off (not armed, or not up), each said once."""
    for uav, why in fleet.grounded.items():
        if uav not in said:
            said.add(uav)
            host.vehicle_status(uav, wire.Mode.REFUSED, wire.Cause.PREFLIGHT, t,
                                f"no take-off: {why}")


def report_late(host: VehicleHost, connector: Connector, t: float) -> None:
    """The stragglers whose connect ended after the start (feswarm.bridge.connect)."""
    for uav, connected, why in connector.late():
        if uav not in host.sc.ids:  # a spare: no slot of its own to report on
            log.warning("spare %s: %s", uav.partition(":")[2],
                        "connected after the start: no spare" if connected
                        else f"unreachable: {why}")
        elif connected:
            host.vehicle_status(uav, wire.Mode.REFUSED, wire.Cause.PREFLIGHT, t,
                                "no take-off: connected after the start")
        else:
            host.vehicle_status(uav, wire.Mode.LOST, wire.Cause.UNREACHABLE, t,
                                f"unreachable: {why}")


def prepare(host: VehicleHost, fleet: CrazyflieFleet, failed: dict[str, str]) -> bool:
    """Report the unreachable, measure, refuse who fails the pre-flight check: whether any
    vehicle may take off."""
    for uav, why in failed.items():
        if uav not in host.sc.ids:
            log.warning("spare %s: unreachable at connect: %s", uav.partition(":")[2], why)
            continue
        host.vehicle_status(uav, wire.Mode.LOST, wire.Cause.UNREACHABLE, 0.0,
                            f"unreachable at connect: {why}")
    for uav, why in fleet.set_mode().items():
        host.vehicle_status(uav, wire.Mode.REFUSED, wire.Cause.PREFLIGHT, 0.0,
                            f"no take-off: {why}")
    fleet.start_measuring()
    for uav, why in fleet.preflight().items():
        host.vehicle_status(uav, wire.Mode.REFUSED, wire.Cause.PREFLIGHT, 0.0,
                            f"no take-off: {why}")
    if fleet.rates:
        log.info("rates mode: local controllers %s off-board, thrust and body rates to the "
                 "firmware's rate loop", host.local_controllers() or "of no vehicle")
    else:
        log.info("local controller of %s: %s (the firmware's, not the thesis' LQR/MPC)",
                 fleet.ids or "no vehicle", LOCAL_CONTROLLER)
    return bool(fleet.ids)


def run_bridge(sc: Scenario, session: zenoh.Session, fleet: CrazyflieFleet,
               connector: Connector, reports: TickReports,
               args: argparse.Namespace) -> ExitStatus:
    # Its claim (feswarm.host.claims): the robots of its crazyflies.yaml, reachable or not.
    flies = [i for i in connector.attempts if i in sc.ids]
    with VehicleHost(session, sc, args.id, "bridge", qos=qos.STREAM, fleet=fleet,
                     counters=fleet.counters, flies=flies,
                     ros2=ros2_publishing(session, sc, args.id, ros2_options(args))) as host:
        # The session and the host were made while the robots connected.
        links, failed, _pending = connector.wait_for_start()
        fleet.add_links(links)
        host.counters.connected = fleet.links_open
        host.counters.robots = len(connector.attempts)
        if not fleet.links_open:
            log.error("no Crazyflie reachable")
        if not fleet.links_open or not prepare(host, fleet, failed):
            log.error("no vehicle may take off; nothing to do")
            connector.close()
            report_late(host, connector, 0.0)
            host.status("done", 0.0)
            return ExitStatus.ERROR
        host.run_state("waiting", 0.0)
        if not host.wait_for_start(set(fleet.ids), wait_monitor=not args.no_wait_monitor):
            return ExitStatus.STARTUP_TIMEOUT
        run = RealtimeRun(host, fleet, period=1.0 / args.pose_hz,
                          setpoint_every=(1 if fleet.rates else
                                          max(1, int(round(args.pose_hz / args.setpoint_hz)))),
                          wall_time=True, kill_on_estop=args.kill)
        reports.follow(host, fleet, connector, lambda: run.t)
        run.run()
        fleet.close()
        connector.close()
        report_late(host, connector, run.t)
        log.info("done after %.1f s; %d rejected messages", run.t, host.rejects.total)
        host.end(run.t)
    if run.start_failed:  # the other hosts of the run were not up in time
        return ExitStatus.STARTUP_TIMEOUT
    return ExitStatus.INTERRUPTED if run.interrupted else ExitStatus.SUCCESS


def read_robots(args: argparse.Namespace, sc: Scenario) -> list[Robot]:
    """The robots to fly: crazyflies.yaml's (``--crazyflies``, ``--map``, ``--spare``), or
    in a dry run one per scenario vehicle."""
    names = parse_map(args.map)
    if args.crazyflies:
        cfs = read_crazyflies(args.crazyflies, sc, names, args.spare)
        for r in cfs.robots:
            if r.name != r.id:
                log.info("robot %s flies %s", r.name, r.id)
        for note in cfs.notes:
            log.warning("%s: %s", args.crazyflies, note)
        if cfs.ignored:  # read, and not used by the bridge: said once, not silently dropped
            log.info("%s: ignored: %s", args.crazyflies, ", ".join(cfs.ignored))
        return cfs.robots
    for given, flag in ((names, "--map"), (args.spare, "--spare")):
        if given:
            raise ScenarioError(f"`{flag}`: needs --crazyflies")
    if args.dry_run:
        return [Robot(v.id, "dry://", None) for v in sc.vehicles]
    raise ScenarioError("`--crazyflies`: required unless --dry-run")


def check_arguments(args: argparse.Namespace) -> None:
    """The command line's values the scenario does not check: a ScenarioError naming the
    bad option."""
    if args.mocap and not args.mocap_host:
        raise ScenarioError("`--mocap-host`: required with --mocap")
    if not 1.0 <= args.pose_hz <= 1000.0:
        raise ScenarioError(f"`--pose-hz`: {args.pose_hz} is not in [1, 1000]")
    if not 2.0 <= args.setpoint_hz <= args.pose_hz:
        raise ScenarioError(f"`--setpoint-hz`: {args.setpoint_hz} is not in [2, --pose-hz]: "
                            "the firmware's setpoint watchdog needs one every 500 ms")
    if args.mode == "rates" and not 50.0 <= args.pose_hz <= 500.0:
        raise ScenarioError(f"`--pose-hz`: {args.pose_hz} is not in [50, 500]: rates mode "
                            "flies the off-board controller at the pose rate (100-200 Hz in "
                            "the thesis' lab)")
    if args.assume_firmware is not None and args.assume_firmware not in known_releases():
        raise ScenarioError(f"`--assume-firmware`: {args.assume_firmware!r} is not a release "
                            f"the bridge knows ({', '.join(known_releases())})")
    if args.takeoff_s <= 0:
        raise ScenarioError("`--takeoff-s`: must be positive")


def main(args: argparse.Namespace) -> int:
    sc, zenoh_opts = begin_process("bridge", args.id, args)
    if sc.clock != "realtime":
        log.info("real vehicles fly in real time: using the realtime clock")
        sc = msgspec.structs.replace(sc, clock="realtime")
    if args.crazyswarm2 is not None:
        return main_crazyswarm2(sc, zenoh_opts, args)
    robots = read_robots(args, sc)
    check_arguments(args)
    # In position mode the firmware's controller flies: the game's checks only. In rates
    # mode the scenario's LQR or MPC flies, designed on the Crazyflie's nominal model:
    # their checks too (Lemma 5, Assumption 5), as a plant would run them.
    # Rates mode flies from poses that are already old: the sampled, delayed loop's delay
    # margin against the declared latency (feswarm.control.delay_margin), and in flight the
    # measured command latency held to half that margin.
    checks = game_checks(sc) + (controller_checks(sc) + rates_checks(sc, 1.0 / args.pose_hz)
                                if args.mode == "rates" else [])
    refused = refuse_failing(certificate(sc.name, checks, static_only=True), args.force)
    if refused is not None:
        return refused
    # The fleet (and in rates mode its controllers) before any link: a scenario they cannot
    # be built from fails naming its field, with nothing to close.
    opts = link_options(args)
    if args.mode == "rates":
        limit_s = latency_limit_s(sc, 1.0 / args.pose_hz)
        opts = dataclasses.replace(opts, latency_limit_s=limit_s)
        log.info("rates mode: a vehicle whose command latency passes %.1f ms (half the "
                 "certified delay margin) is handed back to position hold", limit_s * 1e3)
    reports = TickReports()
    # The process' one counter object: the fleet writes its fields, the host the others.
    counters = HostCounters()
    fleet = CrazyflieFleet(sc, {}, opts, robots, counters=counters, on_tick=reports.on_tick)
    connector = Connector(robots, link_opener(sc, dry_run=opts.dry_run,
                                              cache_dir=Path(opts.cache_dir)),
                          connect_timeout_s=opts.connect_timeout_s,
                          answer_timeout_s=opts.answer_timeout_s).start()
    try:
        with open_client(zenoh_opts) as session:
            return run_bridge(sc, session, fleet, connector, reports, args)
    finally:
        fleet.close()
        connector.close()


def main_crazyswarm2(sc: Scenario, zenoh_opts: ZenohOptions, args: argparse.Namespace) -> int:
    """``--crazyswarm2``: the lab's Crazyswarm2 server flies the vehicles
    (feswarm.bridge.crazyswarm2_process); the firmware's controller: the game's checks."""
    crazyswarm2_process.check_arguments(args)
    check_arguments(args)
    refused = refuse_failing(certificate(sc.name, game_checks(sc), static_only=True),
                             args.force)
    if refused is not None:
        return refused
    robots = crazyswarm2_process.robot_names(args, sc)
    ros2 = ros2_options(args)
    crazyswarm2_process.check_ros2(robots, ros2)
    with open_client(zenoh_opts) as session:
        return crazyswarm2_process.run(sc, session, args, robots,
                                       ros2_publishing(session, sc, args.id, ros2))
