"""``feswarm bridge``: real Crazyflies in place of the simulated plant, same keys.

Connects to every robot of ``crazyflies.yaml`` in parallel (an unreachable one is reported
and left out), checks each before take-off (pose updating, battery), takes off with the
high-level commander, then at ``--pose-hz`` publishes every vehicle's pose on the pose key and
at ``--setpoint-hz`` streams each agent's setpoint through the safety layer (feswarm.kernel.safety:
margin, speed limit, setpoint lease, emergency stop) to its Crazyflie. At the end, on a lease
expiry or an emergency stop it sends the notify-stop and lands with the high-level commander;
``--kill`` makes the emergency stop cut the motors instead.

Always realtime: the agents must run with ``--clock realtime``.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import msgspec
import numpy as np
import zenoh

from feswarm.bridge.crazyflies import Robot, load_crazyflies
from feswarm.bridge.link import CrazyflieLink, DryRunLink
from feswarm.bridge.mocap import MocapSource
from feswarm.kernel import wire
from feswarm.kernel.clock import WallTicker
from feswarm.kernel.inbox import Members
from feswarm.kernel.procargs import (add_scenario_arguments, cpu_ms, scenario_from_args,
                              setup_logging, unwind_on_sigterm)
from feswarm.kernel.safety import (FLY, HOLD, LAND, LANDED, MODE_NAMES, SafetyLimits,
                            describe_change, guard, initial_guard)
from feswarm.kernel.scenario import Scenario, ScenarioError
from feswarm.kernel.session import add_zenoh_arguments, open_client
from feswarm.host.intake import SetpointInbox
from feswarm.kernel.space import SpacePoses

log = logging.getLogger("bridge")

PREFLIGHT_S = 2.0  # to see the pose updating and read the battery
POSE_STALE_S = 0.5
DONE_LINGER_S = 10.0  # a vehicle whose pose stops for this long is lost: it lands
POSE_SAMPLES_NEEDED = 5


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--crazyflies", help="Crazyswarm2-style crazyflies.yaml (robots, URIs)")
    p.add_argument("--id", default="bridge", help="this bridge's id (default: bridge)")
    p.add_argument("--dry-run", action="store_true",
                   help="no radio: print what would be sent; poses echo the setpoints")
    p.add_argument("--kill", action="store_true",
                   help="an emergency stop cuts the motors instead of landing")
    p.add_argument("--mocap", choices=["vicon", "optitrack", "qualisys", "vrpn"],
                   help="pose from a motion-capture system (rigid bodies named as the robots)")
    p.add_argument("--mocap-host", help="motion-capture server host")
    p.add_argument("--pose-hz", type=float, default=100.0, help="pose rate (default 100)")
    p.add_argument("--setpoint-hz", type=float, default=50.0,
                   help="setpoint streaming rate (default 50; the firmware's watchdog is 500 ms)")
    p.add_argument("--takeoff-s", type=float, default=2.0, help="take-off duration (default 2)")
    p.add_argument("--min-vbat", type=float, default=3.6,
                   help="refuse to take off below this battery voltage (default 3.6 V)")
    p.add_argument("--connect-timeout", type=float, default=10.0, help="per robot, seconds")
    p.add_argument("--no-wait-monitor", action="store_true",
                   help="start without waiting for a monitor to be alive")
    add_zenoh_arguments(p)


@dataclass
class Measured:
    """The newest pose of each robot, written by cflib's (or the mocap's) thread."""

    pos: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    yaw: dict[str, float] = field(default_factory=dict)
    vbat: dict[str, float] = field(default_factory=dict)
    samples: dict[str, int] = field(default_factory=dict)

    updated: dict[str, float] = field(default_factory=dict)  # monotonic time of the last

    def on_pose(self, ident: str, t_ms: float, pos, yaw_rad: float, vbat: float | None) -> None:
        pos = tuple(float(c) for c in pos)
        if not all(math.isfinite(c) for c in (*pos, yaw_rad)):
            return  # not a measurement
        self.pos[ident] = pos
        self.yaw[ident] = yaw_rad
        self.updated[ident] = time.monotonic()
        if vbat is not None:
            self.vbat[ident] = vbat
        self.samples[ident] = self.samples.get(ident, 0) + 1


def connect_all(robots: list[Robot], sc: Scenario, args) -> dict[str, object]:
    """Open every link in parallel; the unreachable are logged and left out."""
    cache = tempfile.mkdtemp(prefix="feswarm-cflib-")
    if not args.dry_run:
        import cflib.crtp

        cflib.crtp.init_drivers()

    def open_one(r: Robot):
        if args.dry_run:
            start = r.initial_position or tuple(sc.vehicle(r.id).initial[:2]) + (0.0,)
            link = DryRunLink(r.id, start, sys.stdout)
        else:
            link = CrazyflieLink(r.id, r.uri, cache)
        link.open(args.connect_timeout)
        return link

    links = {}
    with ThreadPoolExecutor(max_workers=len(robots)) as pool:
        futures = {r.id: pool.submit(open_one, r) for r in robots}
        for ident, fut in futures.items():
            try:
                links[ident] = fut.result()
                log.info("%s connected", ident)
            except Exception as e:  # noqa: BLE001 - one bad robot must not stop the others
                log.error("%s left out: %s", ident, e)
    return links


def run_bridge(sc: Scenario, session: zenoh.Session, links: dict, robots: list[Robot],
               args) -> int:
    swarm, ident = sc.name, args.id
    rejects = wire.Rejects(log)
    counters: dict[str, int] = {"connected": len(links), "robots": len(robots)}
    limits = SafetyLimits(**msgspec.structs.asdict(sc.safety))
    box = sc.box
    inbox = SetpointInbox(sc, rejects)
    agents, monitors = Members(), Members()
    estop, estop_kill = threading.Event(), threading.Event()
    held = []  # Zenoh undeclares what is dropped: hold subscribers and the token
    held.append(session.declare_subscriber(wire.key_setpoint(swarm), inbox.on_sample))

    def on_estop(sample: zenoh.Sample) -> None:
        cmd = wire.decode(wire.EStop, sample.payload.to_bytes(), str(sample.key_expr), rejects)
        if cmd is not None:
            if cmd.kill:
                estop_kill.set()
            estop.set()

    held.append(session.declare_subscriber(wire.key_estop(swarm), on_estop))
    held.append(session.liveliness().declare_subscriber(wire.key_alive(swarm, "agent"),
                                                        agents.on_sample, history=True))
    held.append(session.liveliness().declare_subscriber(wire.key_alive(swarm, "monitor"),
                                                        monitors.on_sample, history=True))
    pose_pubs = {i: session.declare_publisher(wire.key_pose(swarm, i),
                                              congestion_control=zenoh.CongestionControl.BLOCK,
                                              priority=zenoh.Priority.DATA_HIGH)
                 for i in sc.ids}
    space = SpacePoses(session, sc, congestion_control=zenoh.CongestionControl.BLOCK,
                       priority=zenoh.Priority.DATA_HIGH)
    uav_pubs = {i: session.declare_publisher(wire.key_uav_status(swarm, i)) for i in sc.ids}
    run_pub = session.declare_publisher(wire.key_run(swarm),
                                        congestion_control=zenoh.CongestionControl.BLOCK)
    status_pub = session.declare_publisher(wire.key_status(swarm, "bridge", ident))
    held.append(session.liveliness().declare_token(wire.key_alive(swarm, "bridge", ident)))
    seq = {"uav": 0, "run": 0, "status": 0}

    def uav_status(uav: str, mode: str, reason: str, t: float) -> None:
        routine = mode in ("fly", "landed") or reason.startswith("end of the run")
        (log.info if routine else log.warning)("%s: %s (%s)", uav, mode, reason)
        counters[f"safety_{mode}"] = counters.get(f"safety_{mode}", 0) + 1
        uav_pubs[uav].put(wire.encode(wire.UavStatus(sender=ident, seq=seq["uav"], t=t,
                                                     mode=mode, reason=reason)))
        seq["uav"] += 1

    def run_state(phase: str, t: float) -> None:
        run_pub.put(wire.encode(wire.RunState(sender=ident, seq=seq["run"], t=t, phase=phase,
                                              duration=sc.duration_s, clock="realtime")))
        seq["run"] += 1

    def status(state: str, t: float) -> None:
        status_pub.put(wire.encode(wire.Status(
            sender=ident, seq=seq["status"], t=t, role="bridge", state=state,
            rejected=rejects.total, counters={**counters, "setpoints_clamped": inbox.clamped,
                                              "cpu_ms": cpu_ms(), **rejects.by_kind})))
        seq["status"] += 1

    for r in robots:
        if r.id not in links:
            uav_status(r.id, "lost", "unreachable at connect", 0.0)

    # Pose source: the on-board estimate by cflib logging, or the motion-capture system
    # (whose poses also go to the vehicles as external position).
    measured = Measured()
    period_ms = max(10, int(round(1000 / args.pose_hz)))
    mocap = None
    if args.mocap:
        mocap = MocapSource(args.mocap, args.mocap_host, list(links), measured.on_pose,
                            forward={i: link.send_extpos for i, link in links.items()})
        mocap.start()
    for link in links.values():
        link.start_pose_log(period_ms, measured.on_pose if mocap is None else
                            (lambda i, t, p, y, v: measured.vbat.__setitem__(i, v)))

    # Pre-flight: every vehicle's pose must be updating and its battery charged.
    deadline = time.monotonic() + PREFLIGHT_S
    while time.monotonic() < deadline and any(
            measured.samples.get(i, 0) < POSE_SAMPLES_NEEDED for i in links):
        time.sleep(0.05)  # polling cflib's log callbacks, bounded by the deadline
    for i in list(links):
        n = measured.samples.get(i, 0)
        vbat = measured.vbat.get(i)
        why = None
        if n < POSE_SAMPLES_NEEDED:
            why = f"pose not updating ({n} samples in {PREFLIGHT_S:.0f} s)"
        elif vbat is None:
            why = "no battery reading"
        elif vbat < args.min_vbat:
            why = f"battery low: {vbat:.2f} V < {args.min_vbat:.2f} V"
        if why:
            uav_status(i, "refused", f"no take-off: {why}", 0.0)
            if mocap is not None:
                mocap.drop(i)
            links.pop(i).close()
    counters["flying"] = len(links)
    if not links:
        log.error("no vehicle may take off; nothing to do")
        status("done", 0.0)
        return 1

    flying = list(links)
    run_state("waiting", 0.0)
    wanted_agents = set(flying)
    log.info("waiting for the agents of %s%s", sorted(wanted_agents),
             "" if args.no_wait_monitor else " and a monitor")
    ok = agents.wait_for(lambda alive: wanted_agents <= alive, sc.timing.startup_timeout_s)
    if ok and not args.no_wait_monitor:
        ok = monitors.wait_for(bool, sc.timing.startup_timeout_s)
    if not ok:
        log.error("start-up timeout: missing agents %s", sorted(wanted_agents - agents.current()))
        for link in links.values():
            link.close()
        return 3

    index = {v: k for k, v in enumerate(flying)}
    start = np.array([sc.vehicle(i).initial for i in flying])
    yaw = np.array([sc.vehicle(i).yaw for i in flying])
    land_deadline: dict[str, float] = {}  # monotonic time by which each landing is done
    t0 = time.monotonic()
    killed = False

    def land(i: str, reason: str | None = None) -> None:
        """Hand one vehicle back to the high-level commander to land, once."""
        if i in land_deadline or killed:
            return
        j = index[i]
        z = max(float(measured.pos.get(i, start[j])[2]), 0.0)
        duration = max(z / limits.land_speed_mps, 1.0)
        links[i].hand_back_and_land(duration)
        land_deadline[i] = time.monotonic() + duration + 0.5
        if reason:
            uav_status(i, "land", reason, time.monotonic() - t0)

    def kill_all(t: float) -> None:
        nonlocal killed
        for i in flying:
            links[i].stop_motors()
            uav_status(i, "landed", "emergency stop: motors cut", t)
        killed = True

    def wait_for_landings() -> None:
        """Close no link before its vehicle is down: cflib's close sends a zero-thrust
        setpoint, which would stop the motors mid-air. A second Ctrl-C cuts this short."""
        if land_deadline and not killed:
            time.sleep(max(0.0, max(land_deadline.values()) - time.monotonic()))

    def kill_requested() -> bool:
        return estop.is_set() and (args.kill or estop_kill.is_set())

    for i in flying:
        links[i].takeoff(float(sc.vehicle(i).initial[2]), args.takeoff_s)
    log.info("taking off %s in %.1f s", flying, args.takeoff_s)
    try:
        # The high-level commander's take-off; an emergency stop is heard meanwhile.
        if estop.wait(args.takeoff_s + 0.5):
            if kill_requested():
                kill_all(0.0)
            else:
                for i in flying:
                    land(i, "emergency stop during take-off: landing")
            wait_for_landings()
            return 0
        # The lease and speed limit start from where the vehicles are now, not from the
        # scenario's numbers: the first setpoint must not jump.
        now = np.array([measured.pos.get(i, tuple(start[index[i]])) for i in flying])
        state = initial_guard(now, 0.0)
        planned = now.copy()
        last_seq = [-1] * len(flying)
        lost: set[str] = set()
        every = max(1, int(round(args.pose_hz / args.setpoint_hz)))
        ticker = WallTicker(1.0 / args.pose_hz)
        t0 = time.monotonic()  # the run's clock starts when the vehicles are up
        run_state("running", 0.0)
        status("running", 0.0)
        k = 0
        while True:
            t = time.monotonic() - t0
            now_mono = time.monotonic()
            fresh_ids, fresh_pos, fresh_poses = [], [], []
            for i in flying:
                # A pose older than POSE_STALE_S is not re-published as if it were fresh.
                age = now_mono - measured.updated.get(i, -np.inf)
                if age <= POSE_STALE_S:
                    fresh_ids.append(i)
                    fresh_pos.append(measured.pos[i])
                    fresh_poses.append(wire.encode(wire.Pose(
                        sender=ident, seq=k, t=t, tick=k, pos=measured.pos[i],
                        rpy=(0.0, 0.0, measured.yaw.get(i, 0.0)))))
                elif i not in lost:
                    lost.add(i)
                    uav_status(i, "lost", f"no pose for {age:.1f} s: landing", t)
                    land(i)
            space.publish(fresh_ids, fresh_pos, fresh_poses)  # coverage: by tile, first
            for i, payload in zip(fresh_ids, fresh_poses):
                pose_pubs[i].put(payload)
            if k % every == 0:
                if kill_requested():
                    kill_all(t)
                    break
                fresh = inbox.take(None, index, planned, yaw, last_seq)
                meas = np.array([measured.pos.get(i, tuple(start[index[i]])) for i in flying])
                end = t >= sc.duration_s
                state, sp_pos, changes = guard(
                    state, t=t, dt=every / args.pose_hz, wanted=planned, fresh=fresh,
                    measured=meas, lo=box.lo, hi=box.hi, limits=limits,
                    estop=estop.is_set() or end)
                for j, old, new in changes:
                    if end and new == LAND and not estop.is_set():
                        reason = "end of the run: landing"
                    else:
                        reason = describe_change(old, new, limits, estop=estop.is_set())
                    uav_status(flying[j], MODE_NAMES[new], reason, t)
                for j, i in enumerate(flying):
                    if state.mode[j] in (FLY, HOLD) and i not in lost:
                        links[i].send_position(tuple(sp_pos[j]), float(yaw[j]))
                    else:
                        land(i)  # the high-level commander lands at the same speed
                if np.all(state.mode == LANDED) or len(land_deadline) == len(flying):
                    break
            if k % max(1, int(args.pose_hz)) == 0:
                run_state("running", t)
            k += 1
            ticker.wait()
        counters["overruns"] = ticker.overruns
    except BaseException as e:  # Ctrl-C, SIGTERM or a bug: never leave vehicles in the air
        if not isinstance(e, KeyboardInterrupt):
            log.exception("bridge failure")
        for i in flying:
            land(i, "interrupted: landing" if isinstance(e, KeyboardInterrupt)
                 else f"bridge failure ({type(e).__name__}): landing")
        wait_for_landings()
        if not isinstance(e, KeyboardInterrupt):
            raise
    wait_for_landings()
    t = time.monotonic() - t0
    status("done", t)
    run_state("done", t)
    for link in links.values():
        link.close()
    log.info("done after %.1f s; %d rejected messages", t, rejects.total)
    # Closing the session drops what is still queued: stay until the monitors are gone.
    monitors.wait_for(lambda alive: not alive, DONE_LINGER_S)
    return 0


def main(args: argparse.Namespace) -> int:
    setup_logging(f"bridge[{args.id}]")
    unwind_on_sigterm()
    sc = scenario_from_args(args)
    if sc.clock != "realtime":
        log.info("real vehicles fly in real time: using the realtime clock")
        sc = msgspec.structs.replace(sc, clock="realtime")
    if args.crazyflies:
        robots = load_crazyflies(args.crazyflies, sc)
    elif args.dry_run:
        robots = [Robot(v.id, "dry://", None) for v in sc.vehicles]
    else:
        raise ScenarioError("`--crazyflies`: required unless --dry-run")
    if args.mocap and not args.mocap_host:
        raise ScenarioError("`--mocap-host`: required with --mocap")
    if not 1.0 <= args.pose_hz <= 1000.0:
        raise ScenarioError(f"`--pose-hz`: {args.pose_hz} is not in [1, 1000]")
    if not 2.0 <= args.setpoint_hz <= args.pose_hz:
        raise ScenarioError(f"`--setpoint-hz`: {args.setpoint_hz} is not in [2, --pose-hz]: "
                            "the firmware's setpoint watchdog needs one every 500 ms")
    if args.takeoff_s <= 0:
        raise ScenarioError("`--takeoff-s`: must be positive")
    links = connect_all(robots, sc, args)
    if not links:
        log.error("no Crazyflie reachable")
        return 1
    try:
        with open_client(args) as session:
            return run_bridge(sc, session, links, robots, args)
    finally:
        for link in links.values():
            link.close()
