"""The density driver process: publishes the demand rho(q, t) of the scenario (Sec. 5.4).

It reads the run's clock from the poses of one vehicle (simulation time in lockstep, run
time in realtime), and publishes the density on ``density`` whenever its parameters change,
with a growing ``version``; it repeats the current one every HEARTBEAT_S so that a process
that joins late (an agent restarted mid-run) has it at once. Agents use the newest version
they hold: in lockstep that is the density of the previous tick or two.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import msgspec
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.demand import demand_message
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.inbox import Members
from feswarm.kernel.joining import check_host_scenario
from feswarm.kernel.procargs import add_scenario_arguments, start_process
from feswarm.kernel.scenario import ScenarioError, Scenario
from feswarm.kernel.session import add_zenoh_arguments, open_client

log = logging.getLogger("density")

HEARTBEAT_S = 0.5


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--id", default="density", help="this driver's id (default: density)")
    add_zenoh_arguments(p)


class Clock:
    """The run's time as the newest pose says, and whether the run is over."""

    def __init__(self, rejects: wire.Rejects) -> None:
        self.t = 0.0
        self.rejects = rejects
        self.changed = threading.Event()
        self.done = False

    def on_pose(self, sample: zenoh.Sample) -> None:
        pose = wire.decode(wire.Pose, sample.payload.to_bytes(), str(sample.key_expr),
                           self.rejects)
        if pose is not None and pose.t > self.t:
            self.t = pose.t
            self.changed.set()

    def on_run(self, sample: zenoh.Sample) -> None:
        run = wire.decode(wire.RunState, sample.payload.to_bytes(), str(sample.key_expr),
                          self.rejects)
        if run is not None and run.phase == "done":
            self.done = True
            self.changed.set()


def run_driver(sc: Scenario, session: zenoh.Session, ident: str) -> ExitStatus:
    swarm = sc.name
    rejects = wire.Rejects(log)
    clock = Clock(rejects)
    hosts = Members()
    # Zenoh undeclares a subscriber or token when its handle is dropped: hold them.
    held = [session.declare_subscriber(wire.key_pose(swarm, sc.ids[0]), clock.on_pose),
            session.declare_subscriber(wire.key_run(swarm), clock.on_run)]
    held += [session.liveliness().declare_subscriber(wire.key_alive(swarm, role),
                                                     hosts.on_sample, history=True)
             for role in wire.POSE_PUBLISHERS]
    pub = session.declare_publisher(wire.key_density(swarm),
                                    congestion_control=zenoh.CongestionControl.BLOCK,
                                    priority=zenoh.Priority.DATA_HIGH)
    # A demand for another scenario's run must not reach its agents.
    check_host_scenario(session, sc, hosts, sc.timing.startup_timeout_s)
    held.append(session.liveliness().declare_token(wire.key_alive(swarm, "density", ident)))
    seq = version = 0
    last = None
    last_sent = 0.0
    log.info("driving the demand of %s (%d components, until t = %.1f s)", swarm,
             len(sc.density.components), sc.t_max_s)
    while not clock.done:
        clock.changed.wait(HEARTBEAT_S)
        clock.changed.clear()
        msg = demand_message(sc.density, clock.t, sender=ident, seq=seq, version=version)
        params = (msg.components, msg.uniform)
        if params != last:
            version += 1
            msg = msgspec.structs.replace(msg, version=version)
            last = params
        elif time.monotonic() - last_sent < HEARTBEAT_S:
            continue
        pub.put(wire.encode(msg))
        last_sent = time.monotonic()
        seq += 1
    log.info("run over: %d densities published, last version %d; %d rejected messages",
             seq, version, rejects.total)
    return ExitStatus.SUCCESS


def main(args: argparse.Namespace) -> int:
    sc = start_process("density", args)
    if sc.kind != "coverage":
        raise ScenarioError(f"scenario `{sc.name}` is {sc.kind}: it has no demand density")
    with open_client(args) as session:
        return run_driver(sc, session, args.id)
