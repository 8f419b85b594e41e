"""``feswarm plant``: the simulated plant, the pre-stabilized fleet of Fig. 2.3 behind Zenoh
keys.

Reads setpoints u_i, integrates every vehicle's nonlinear EoMs in closed loop with its local
controller (feswarm.plant.sim_fleet), publishes each vehicle's pose y_i. In ``lockstep`` it is
the run's clock (feswarm.host.lockstep); in ``realtime`` the wall clock paces the ticks and
it flies whatever setpoint is newest (feswarm.host.realtime). Everything around the fleet
(intake, e-stop, liveliness, status, start and end) is the vehicle host's (feswarm.host).

A setpoint outside the flying region is clamped onto it, never flown, and counted.
"""

from __future__ import annotations

import argparse
import logging
import time

import zenoh
from feswarm.plant.sim_fleet import IdealFleet, SimFleet, make_fleet

from feswarm.host.host import VehicleHost
from feswarm.host.lockstep import LockstepRun
from feswarm.host.realtime import RealtimeRun
from feswarm.kernel import qos
from feswarm.kernel.clock import tick_count, tick_period
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import add_scenario_arguments, begin_process, cpu_ms
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.session import add_zenoh_arguments, open_client
from feswarm.ros2.options import Ros2Options, add_ros2_arguments, ros2_options, ros2_publishing

log = logging.getLogger("plant")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--id", default="plant", help="this plant's id (default: plant)")
    p.add_argument("--no-wait-monitor", action="store_true",
                   help="start without waiting for a monitor to be alive (its record would "
                        "then miss the start)")
    add_zenoh_arguments(p)
    add_ros2_arguments(p)


def fly(host: VehicleHost, fleet: SimFleet | IdealFleet) -> None:
    """The run, lockstep or realtime, to its end; its timing in the host's counters."""
    sc, period, c = host.sc, tick_period(host.sc), host.counters
    fleet.ready()  # the compiled plant loaded: its start-up is not the loop's
    wall0, cpu0 = time.monotonic(), cpu_ms()
    if sc.clock == "lockstep":
        run = LockstepRun(host, fleet)
        run.run()
        run.count_timing(time.monotonic() - wall0)
        c.loop_cpu_ms = cpu_ms() - cpu0
        log.info("done: %d ticks in %.2f s wall (%.0f ticks/s; %.2f s integrating, %.2f s "
                 "waiting for setpoints, %.2f s publishing); %d rejected messages", run.ticks,
                 c.wall_ms / 1e3, run.ticks / max(c.wall_ms / 1e3, 1e-9),
                 run.timing["physics"], run.timing["wait"], run.timing["publish"],
                 host.rejects.total)
        return
    rt = RealtimeRun(host, fleet, period=period, ticks=tick_count(sc))
    rt.run()
    wall = time.monotonic() - wall0
    log.info("done: %d ticks in %.2f s wall (%d overruns); %d rejected messages",
             tick_count(sc), wall, rt.overruns, host.rejects.total)
    c.overruns, c.wall_ms, c.loop_cpu_ms = rt.overruns, int(wall * 1e3), cpu_ms() - cpu0


def run_plant(sc: Scenario, session: zenoh.Session, ident: str, *,
              wait_monitor: bool, ros2: Ros2Options | None = None) -> ExitStatus:
    """``ros2``: every vehicle's pose into ROS 2 too (feswarm.ros2.publisher), or None."""
    period = tick_period(sc)
    counters = HostCounters()  # the process' one: the fleet's and the host's
    fleet = make_fleet(sc, period, counters)
    worst = fleet.check_excursion()  # a ScenarioError before anyone is told the plant is up
    log.info("worst overshoot past a commanded point: %.1f mm (safety.margin_m: %.0f mm)",
             worst * 1e3, sc.safety.margin_m * 1e3)
    with VehicleHost(session, sc, ident, "plant", qos=qos.STREAM, fleet=fleet,
                     counters=counters, ros2=ros2_publishing(session, sc, ident, ros2)) as host:
        log.info("local controllers: %s", host.local_controllers())
        host.status("starting", 0.0)
        host.run_state("waiting", 0.0)
        if not host.wait_for_start(set(fleet.ids), wait_monitor=wait_monitor):
            return ExitStatus.STARTUP_TIMEOUT
        log.info("all agents alive; running %s for %.2f s (%d ticks of %.1f ms, %s clock)",
                 sc.name, sc.duration_s, tick_count(sc), period * 1e3, sc.clock)
        host.run_state("running", 0.0)
        fly(host, fleet)
        host.end(tick_count(sc) * period)
    return ExitStatus.SUCCESS


def main(args: argparse.Namespace) -> int:
    sc, opts = begin_process("plant", args.id, args)
    with open_client(opts) as session:
        return run_plant(sc, session, args.id, wait_monitor=not args.no_wait_monitor,
                         ros2=ros2_options(args))
