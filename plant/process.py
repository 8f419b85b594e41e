"""The simulated plant process: the pre-stabilized fleet of Fig. 2.3 behind Zenoh keys.

Reads setpoints u_i, integrates every vehicle's nonlinear EoMs in closed loop with its local
controller, publishes each vehicle's pose y_i. In ``lockstep`` it is the run's clock: it
publishes the poses of tick k, waits until every live agent has answered tick k (or the step
timeout passes), then integrates to tick k + 1. In ``realtime`` it paces ticks by the wall
clock and flies whatever setpoint is newest.

A setpoint outside the flying region is clamped onto it, never flown, and counted.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import msgspec
import numpy as np
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.clock import WallTicker, tick_count, tick_period
from feswarm.kernel.inbox import Members
from feswarm.kernel.safety import (FLY, LANDED, MODE_NAMES, SafetyLimits, describe_change, guard,
                            initial_guard)
from feswarm.kernel.procargs import (add_scenario_arguments, cpu_ms, scenario_from_args,
                              setup_logging, unwind_on_sigterm)
from feswarm.kernel.scenario import Scenario, physics_steps
from feswarm.host.intake import SetpointInbox
from feswarm.kernel.space import SpacePoses
from feswarm.kernel.session import add_zenoh_arguments, open_client
from feswarm.plant.dynamics import hover_state
from feswarm.plant.controllers import build_controllers
from feswarm.plant.fleet import advance
from feswarm.plant.params import CRAZYFLIE_2

log = logging.getLogger("plant")

STATUS_EVERY_TICKS = 200
RUNSTATE_EVERY_TICKS = 100
DONE_LINGER_S = 10.0
ROUTER_POLL_S = 0.02
#: After a router outage, resend this many ticks (1 s at 200 Hz): a lagging monitor's queue
#: in the router is lost with it.
RESEND_TICKS = 200


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--id", default="plant", help="this plant's id (default: plant)")
    p.add_argument("--no-wait-monitor", action="store_true",
                   help="start without waiting for a monitor to be alive (its record would "
                        "then miss the start)")
    add_zenoh_arguments(p)


def run_plant(sc: Scenario, session: zenoh.Session, ident: str, *, wait_monitor: bool) -> int:
    swarm = sc.name
    rejects = wire.Rejects(log)
    counters: dict[str, int] = {"step_timeouts": 0, "overruns": 0}
    params = CRAZYFLIE_2
    period, ticks = tick_period(sc), tick_count(sc)
    controller, _, mpc = build_controllers(sc, params, period)
    ids = sc.ids
    index = {v: j for j, v in enumerate(ids)}
    x = hover_state(np.array([v.initial for v in sc.vehicles]),
                    np.array([v.yaw for v in sc.vehicles]))
    planned = x[:, 0:3].copy()  # the planners' newest setpoints; hover until told otherwise
    last_seq = [-1] * len(ids)
    box = sc.box
    limits = SafetyLimits(**msgspec.structs.asdict(sc.safety))
    safety_state = initial_guard(planned, 0.0)
    estop = threading.Event()
    sp_yaw = np.array([v.yaw for v in sc.vehicles])
    rng = np.random.default_rng(sc.plant.seed)
    steps = physics_steps(sc, period)
    ideal = sc.plant.inner_loop == "ideal"
    lockstep = sc.clock == "lockstep"

    inbox = SetpointInbox(sc, rejects)
    # An agent's death can complete a lockstep tick: it is no longer waited for.
    agents, monitors = Members(on_change=inbox.recent.poke), Members()
    block = dict(congestion_control=zenoh.CongestionControl.BLOCK,
                 priority=zenoh.Priority.DATA_HIGH, express=False)
    pose_pubs = [session.declare_publisher(wire.key_pose(swarm, i), **block) for i in ids]
    space = SpacePoses(session, sc, **block)  # coverage: the poses again, by tile
    run_pub = session.declare_publisher(wire.key_run(swarm),
                                        congestion_control=zenoh.CongestionControl.BLOCK)
    status_pub = session.declare_publisher(wire.key_status(swarm, "plant", ident))
    uav_status_pubs = {i: session.declare_publisher(wire.key_uav_status(swarm, i)) for i in ids}
    # Zenoh undeclares a subscriber or token when its handle is dropped: hold them.
    held = []
    held.append(session.declare_subscriber(wire.key_setpoint(swarm), inbox.on_sample))

    def on_estop(sample: zenoh.Sample) -> None:
        cmd = wire.decode(wire.EStop, sample.payload.to_bytes(), str(sample.key_expr), rejects)
        if cmd is not None:  # the simulator lands on kill too: there is nothing to disarm
            estop.set()

    held.append(session.declare_subscriber(wire.key_estop(swarm), on_estop))
    held.append(session.liveliness().declare_subscriber(wire.key_alive(swarm, "agent"),
                                                        agents.on_sample, history=True))
    held.append(session.liveliness().declare_subscriber(wire.key_alive(swarm, "monitor"),
                                            monitors.on_sample, history=True))
    held.append(session.liveliness().declare_token(wire.key_alive(swarm, "plant", ident)))
    seq = {"run": 0, "status": 0}

    def publish_run(phase: str, t: float) -> None:
        run_pub.put(wire.encode(wire.RunState(sender=ident, seq=seq["run"], t=t, phase=phase,
                                              duration=sc.duration_s, clock=sc.clock)))
        seq["run"] += 1

    def mpc_counters() -> dict[str, int]:
        if mpc is None:
            return {}
        return {"mpc_solves": sum(p.solves for p in mpc.problems),
                "mpc_fallbacks": mpc.fallbacks, "mpc_terminal_outside": mpc.terminal_outside}

    def report_safety(uav: str, old: int, new: int, t: float) -> None:
        reason = describe_change(old, new, limits, estop=estop.is_set())
        counters[f"safety_{MODE_NAMES[new]}"] = counters.get(f"safety_{MODE_NAMES[new]}", 0) + 1
        (log.info if new in (FLY, LANDED) else log.warning)("%s: %s -> %s (%s)", uav,
                                                            MODE_NAMES[old], MODE_NAMES[new],
                                                            reason)
        uav_status_pubs[uav].put(wire.encode(wire.UavStatus(
            sender=ident, seq=seq["status"], t=t, mode=MODE_NAMES[new], reason=reason)))
        seq["status"] += 1

    def publish_status(state: str, t: float) -> None:
        status_pub.put(wire.encode(wire.Status(
            sender=ident, seq=seq["status"], t=t, role="plant", state=state,
            rejected=rejects.total,
            counters={**counters, "setpoints_clamped": inbox.clamped, "cpu_ms": cpu_ms(),
                      "space_queries": space.queries,
                      **mpc_counters(), **rejects.by_kind})))
        seq["status"] += 1

    publish_status("starting", 0.0)
    publish_run("waiting", 0.0)
    # Start condition: every vehicle's agent (and a monitor) alive, found by liveliness.
    wanted = set(ids)
    log.info("waiting for agents %s%s", sorted(wanted), " and a monitor" if wait_monitor else "")
    ok = agents.wait_for(lambda alive: wanted <= alive, sc.timing.startup_timeout_s)
    if ok and wait_monitor:
        ok = monitors.wait_for(bool, sc.timing.startup_timeout_s)
    if not ok:
        missing = sorted(wanted - agents.current())
        log.error("start-up timeout after %.0f s: missing agents %s%s",
                  sc.timing.startup_timeout_s, missing,
                  "" if monitors.current() or not wait_monitor else " and no monitor")
        return 3
    log.info("all agents alive; running %s for %.2f s (%d ticks of %.1f ms, %s clock)",
             sc.name, sc.duration_s, ticks, period * 1e3, sc.clock)
    publish_run("running", 0.0)
    ticker = None if lockstep else WallTicker(period)
    # With a one-tick delay, tick k flies the answer to tick k - 1 while the agents compute
    # the answer to tick k: planning and physics overlap, as in the lab, where the setpoint
    # computed from the measurement at t_k reaches the vehicle during the next period.
    delay = sc.timing.setpoint_delay_ticks if lockstep else 0
    timing = {"wait": 0.0, "physics": 0.0, "publish": 0.0}  # where the wall time goes

    def publish_poses(k: int) -> None:
        tq = time.perf_counter()
        y = x[:, 0:3]
        if sc.plant.noise_std_m > 0:
            y = y + rng.normal(0.0, sc.plant.noise_std_m, size=y.shape)
        ys, xs = y.tolist(), x.tolist()  # two conversions per tick, not three per vehicle
        payloads = [wire.encode(wire.Pose(sender=ident, seq=k, t=k * period, tick=k,
                                          pos=tuple(ys[j]), vel=tuple(xs[j][3:6]),
                                          rpy=tuple(xs[j][6:9])))
                    for j in range(len(ids))]
        send_poses(ys, payloads)
        sent[k] = (ys, payloads)
        sent.pop(k - RESEND_TICKS, None)
        timing["publish"] += time.perf_counter() - tq

    sent: dict[int, tuple[list, list[bytes]]] = {}  # the last ticks, for a resend

    def send_poses(ys: list, payloads: list[bytes]) -> None:
        space.publish(ids, ys, payloads)  # first: see feswarm.kernel.space on the ordering
        for pub, payload in zip(pose_pubs, payloads):
            pub.put(payload)

    def router_up() -> bool:
        return bool(list(session.info.routers_zid()))

    def ride_out_outage(pose_tick: int) -> None:
        """The router is gone: every agent's token went with it, and a lockstep clock that
        ran on would fly the whole swarm on stale setpoints into the lease. Stop the clock
        until the router and every agent alive before are back, then send the last
        RESEND_TICKS ticks again: what the router held for a slower subscriber (the monitor)
        died with it. Agents count the ones they already had as stale or duplicate."""
        was_alive = set(alive_before_outage)
        t0 = time.monotonic()
        counters["router_outages"] = counters.get("router_outages", 0) + 1
        log.warning("lost the router at tick %d: the lockstep clock stops until it is back",
                    pose_tick)
        deadline = t0 + sc.timing.startup_timeout_s
        while not router_up():
            if time.monotonic() > deadline:
                raise RuntimeError(f"no router for {sc.timing.startup_timeout_s:.0f} s")
            time.sleep(ROUTER_POLL_S)  # polling a condition, with a deadline
        agents.wait_for(lambda alive: was_alive <= alive, max(0.0, deadline - time.monotonic()))
        outage = time.monotonic() - t0
        counters["router_outage_ms"] = counters.get("router_outage_ms", 0) + int(outage * 1e3)
        log.info("router back after %.2f s, agents %s alive; resending ticks %d..%d", outage,
                 sorted(agents.current()), min(sent), max(sent))
        for k in sorted(sent):
            send_poses(*sent[k])

    alive_before_outage: set[str] = set()

    def await_answers(k: int, pose_tick: int) -> None:
        """Until every agent alive now has answered tick k; a dead agent is not waited for
        (its vehicle keeps its last setpoint). A lost router is ridden out, not taken for
        every agent's death."""
        tw = time.perf_counter()
        while True:
            ok = inbox.recent.wait_for(
                lambda recent: inbox.answered(recent, k, agents.current()),
                sc.timing.step_timeout_s)
            if router_up():
                alive_before_outage.clear()
                alive_before_outage.update(agents.current())
                break
            ride_out_outage(pose_tick)
        timing["wait"] += time.perf_counter() - tw
        if not ok:
            counters["step_timeouts"] += 1
            log.warning("tick %d: step timeout, flying the newest setpoints", k)

    wall0 = time.monotonic()
    publish_poses(0)
    for k in range(ticks):
        if k % RUNSTATE_EVERY_TICKS == 0:
            publish_run("running", k * period)
        if k % STATUS_EVERY_TICKS == 0:
            publish_status("running", k * period)
        if lockstep and delay == 0:
            await_answers(k, k)
        # The planners' answers, already clamped onto FR by the inbox.
        fresh = inbox.take(k - delay if lockstep else None, index, planned, sp_yaw, last_seq)
        # The safety layer: margin, speed limit, setpoint lease, emergency stop.
        safety_state, sp_pos, changes = guard(
            safety_state, t=k * period, dt=period, wanted=planned, fresh=fresh,
            measured=x[:, 0:3], lo=box.lo, hi=box.hi, limits=limits, estop=estop.is_set())
        for j, old, new in changes:
            report_safety(ids[j], old, new, k * period)
        tp = time.perf_counter()
        x = advance(x, sp_pos, sp_yaw, duration=period, steps=steps, controller=controller,
                    p=params, ideal_inner=ideal)
        timing["physics"] += time.perf_counter() - tp
        publish_poses(k + 1)
        if lockstep and delay == 1:
            await_answers(k, k + 1)
        if ticker is not None:
            ticker.wait()
            counters["overruns"] = ticker.overruns
    if lockstep and delay == 1:
        # The last pose is answered too, though no tick flies the answer: every agent then
        # ends having stepped on every pose, not on all but the last if run=done overtook it.
        await_answers(ticks, ticks)
    wall = time.monotonic() - wall0
    log.info("done: %d ticks in %.2f s wall (%.0f ticks/s; %.2f s integrating, %.2f s "
             "waiting for setpoints, %.2f s publishing); %d rejected messages", ticks, wall,
             ticks / max(wall, 1e-9), timing["physics"], timing["wait"], timing["publish"],
             rejects.total)
    counters.update(wall_ms=int(wall * 1e3), **{f"{k}_ms": int(v * 1e3)
                                                for k, v in timing.items()})
    publish_status("done", ticks * period)
    publish_run("done", ticks * period)
    # Closing the session drops what is still queued for a slow or lossy link: stay until
    # the monitors, having seen the end, have gone (or DONE_LINGER_S passed).
    monitors.wait_for(lambda alive: not alive, DONE_LINGER_S)
    return 0


def main(args: argparse.Namespace) -> int:
    setup_logging(f"plant[{args.id}]")
    unwind_on_sigterm()
    sc = scenario_from_args(args)
    with open_client(args) as session:
        return run_plant(sc, session, args.id, wait_monitor=not args.no_wait_monitor)
