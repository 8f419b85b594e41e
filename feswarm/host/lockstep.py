"""The lockstep clock of a simulated fleet (DESIGN.md, Clock): the host is the run's clock.

It publishes the poses of tick k, waits until every live agent has answered tick k (or the
step timeout passes), then flies the answers to tick k + 1. With a one-tick setpoint delay,
tick k flies the answer to tick k - 1 while the agents compute the answer to tick k:
planning and physics overlap, as in the lab, where the setpoint computed from the
measurement at t_k reaches the vehicle during the next period. The result depends on
nothing but the scenario: not on load, not on the processes' timing.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from feswarm.host.backend import Fleet
from feswarm.host.host import VehicleHost
from feswarm.kernel.clock import tick_count, tick_period
from feswarm.kernel.safety import initial_guard

log = logging.getLogger("host")

STATUS_EVERY_TICKS = 200
RUNSTATE_EVERY_TICKS = 100
ROUTER_POLL_S = 0.02
#: After a router outage, resend this many ticks (1 s at 200 Hz): a lagging monitor's queue
#: in the router is lost with it.
RESEND_TICKS = 200


class LockstepRun:
    """One lockstep run of ``fleet`` behind ``host``; ``run()`` flies it to the end."""

    def __init__(self, host: VehicleHost, fleet: Fleet) -> None:
        sc = host.sc
        self.host, self.fleet, self.sc = host, fleet, sc
        self.period, self.ticks = tick_period(sc), tick_count(sc)
        self.delay = sc.timing.setpoint_delay_ticks
        self.ids = fleet.ids
        self.index = {v: j for j, v in enumerate(self.ids)}
        m = fleet.measure()
        self.planned = m.pos.copy()  # the planners' newest setpoints; hover until told
        self.yaw = np.array([sc.vehicle(i).yaw for i in self.ids])
        self.last_seq = [-1] * len(self.ids)
        self.guard_state = initial_guard(self.planned, 0.0)
        self.sent: dict[int, tuple[list, list[bytes]]] = {}  # the last ticks, for a resend
        self.alive_before_outage: set[str] = set()
        self.timing = {"wait": 0.0, "physics": 0.0, "publish": 0.0}  # where the wall goes

    def run(self) -> None:
        self.publish_poses(0)
        for k in range(self.ticks):
            self.tick(k)
        if self.delay == 1:
            # The last pose is answered too, though no tick flies the answer: every agent
            # then ends having stepped on every pose, not on all but the last.
            self.await_answers(self.ticks, self.ticks)

    def tick(self, k: int) -> None:
        host, t = self.host, k * self.period
        if k % RUNSTATE_EVERY_TICKS == 0:
            host.run_state("running", t)
        if k % STATUS_EVERY_TICKS == 0:
            host.status("running", t, self.fleet.counters())
        if self.delay == 0:
            self.await_answers(k, k)
        # The planners' answers, already clamped onto FR by the intake.
        fresh = host.intake.take(k - self.delay, self.index, self.planned, self.yaw, self.last_seq)
        self.guard_state, sp_pos = host.guarded(
            self.guard_state, t=t, dt=self.period, ids=self.ids, wanted=self.planned,
            fresh=fresh, measured=self.fleet.measure().pos)
        tp = time.perf_counter()
        self.fleet.fly(sp_pos, self.yaw, np.ones(len(self.ids), dtype=bool), self.period)
        self.timing["physics"] += time.perf_counter() - tp
        self.publish_poses(k + 1)
        if self.delay == 1:
            self.await_answers(k, k + 1)

    def publish_poses(self, k: int) -> None:
        tq = time.perf_counter()
        _, ys, payloads = self.host.encode_poses(self.fleet, self.fleet.measure(), k,
                                                 k * self.period)
        self.host.publish_poses(self.ids, ys, payloads)
        self.sent[k] = (ys, payloads)
        self.sent.pop(k - RESEND_TICKS, None)
        self.timing["publish"] += time.perf_counter() - tq

    def router_up(self) -> bool:
        return bool(list(self.host.session.info.routers_zid()))

    def await_answers(self, k: int, pose_tick: int) -> None:
        """Until every agent alive now has answered tick k; a dead agent is not waited for
        (its vehicle keeps its last setpoint). A lost router is ridden out, not taken for
        every agent's death."""
        host, intake = self.host, self.host.intake
        tw = time.perf_counter()
        while True:
            ok = intake.recent.wait_for(
                lambda recent: intake.answered(recent, k, host.agents.current()),
                self.sc.timing.step_timeout_s)
            if self.router_up():
                self.alive_before_outage = host.agents.current()
                break
            self.ride_out_outage(pose_tick)
        self.timing["wait"] += time.perf_counter() - tw
        if not ok:
            host.counters["step_timeouts"] += 1
            log.warning("tick %d: step timeout, flying the newest setpoints", k)

    def ride_out_outage(self, pose_tick: int) -> None:
        """The router is gone: every agent's token went with it, and a lockstep clock that
        ran on would fly the whole swarm on stale setpoints into the lease. Stop the clock
        until the router and every agent alive before are back, then send the last
        RESEND_TICKS ticks again: what the router held for a slower subscriber (the monitor)
        died with it. Agents count the ones they already had as stale or duplicate."""
        host, timeout = self.host, self.sc.timing.startup_timeout_s
        was_alive = set(self.alive_before_outage)
        t0 = time.monotonic()
        host.counters["router_outages"] += 1
        log.warning("lost the router at tick %d: the lockstep clock stops until it is back",
                    pose_tick)
        deadline = t0 + timeout
        while not self.router_up():
            if time.monotonic() > deadline:
                raise RuntimeError(f"no router for {timeout:.0f} s")
            time.sleep(ROUTER_POLL_S)  # polling a condition, with a deadline
        host.agents.wait_for(lambda alive: was_alive <= alive,
                             max(0.0, deadline - time.monotonic()))
        outage = time.monotonic() - t0
        host.counters["router_outage_ms"] += int(outage * 1e3)
        log.info("router back after %.2f s, agents %s alive; resending ticks %d..%d", outage,
                 sorted(host.agents.current()), min(self.sent), max(self.sent))
        for k in sorted(self.sent):
            host.publish_poses(self.ids, *self.sent[k])

    def timing_counters(self, wall_s: float) -> dict[str, int]:
        return {"wall_ms": int(wall_s * 1e3),
                **{f"{k}_ms": int(v * 1e3) for k, v in self.timing.items()}}
