"""The lockstep clock of a simulated fleet (DESIGN.md, Clock): the host is the run's clock.

It publishes the poses of tick k, waits until every live agent has answered tick k, then
flies the answers to tick k + 1. With a one-tick setpoint delay, tick k flies the answer to
tick k - 1 while the agents compute the answer to tick k: planning and physics overlap, as
in the lab, where the setpoint computed from the measurement at t_k reaches the vehicle
during the next period. The result depends on nothing but the scenario: not on load, not on
the processes' timing.

Who is waited for: every agent whose liveliness token is up. An agent stops being waited
for when it dies (its token goes: at once when its process is killed, after the lease when
it hangs whole) or when it has not answered one tick for ``timing.step_timeout_s`` of wall
clock (``timing.startup_timeout_s`` for tick 0, whose answers carry every agent's warm-up;
alive but stuck: it is then given up on, logged and counted as ``step_timeouts``,
and waited for again as soon as it answers anything new). Either way its vehicle flies its
last setpoint into the safety layer's lease. A step timeout is the one way wall-clock
timing enters a lockstep run: a run with ``step_timeouts`` > 0 is not the reproducible run,
and says so. While a tick waits longer than WAITING_SAY_S, the host logs who it waits for.

A lost message costs time, never a tick. Every message is sent without blocking
(feswarm.kernel.qos: a slow subscriber must not stall the router), so a queue that a
starved process let fill drops what does not fit; and a link closed and opened again loses
what was in flight. So while a tick waits, the host sends its poses again
(``ticks_sent_again``): after SEND_AGAIN_FIRST_S, then after twice as long each time, up
to SEND_AGAIN_S between sends (tick 0, which waits for every agent's warm-up, from
SEND_AGAIN_TICK0_FIRST_S up to SEND_AGAIN_TICK0_S). An agent that has answered a tick
answers its poses again with the same setpoint (same sequence number, so the intake keeps
one); the others count the repeats as duplicates. The result stays the run's.
A lost router is not every agent's death: the clock stops until it and every agent alive
before it are back.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable

import numpy as np

from feswarm.host.backend import Fleet
from feswarm.host.host import VehicleHost
from feswarm.host.intake import answers
from feswarm.kernel import wire
from feswarm.kernel.clock import tick_count, tick_period
from feswarm.kernel.inbox import Members
from feswarm.kernel.safety import initial_guard

log = logging.getLogger("host")

STATUS_EVERY_TICKS = 200
RUNSTATE_EVERY_TICKS = 100
ROUTER_POLL_S = 0.02
#: How long a tick on which agents' tokens went waits to see whether the router went with
#: them [s]: a router's loss takes every token, and its session may say so after the
#: tokens' losses (an outage once flew a tick, and left an agent behind, so).
TOKEN_LOSS_GRACE_S = 0.25
#: After a router outage, resend this many ticks (1 s at 200 Hz): a lagging monitor's queue
#: in the router is lost with it.
RESEND_TICKS = 200
#: While one tick waits longer than this [s of wall clock], say whom it waits for.
WAITING_SAY_S = 5.0
#: A tick that waits this long [s of wall clock] is sent again, then after twice as long,
#: up to SEND_AGAIN_S (see the module's docstring). A seed tick takes ~1 ms; 64 agents on
#: 2 cores answer one in ~0.1 s, and the answers sent again count as duplicates.
SEND_AGAIN_FIRST_S = 1.0
SEND_AGAIN_S = 5.0
#: Tick 0 carries every agent's warm-up (10-15 s for 64 agents on a crowded 2-core
#: machine): sent again less often while the agents are still warming up.
SEND_AGAIN_TICK0_FIRST_S = 5.0
SEND_AGAIN_TICK0_S = 30.0
#: After an outage, how long the clock waits at most for a recorder alive before it
#: (feswarm.tools.record) to be back [s of wall clock]: a client's reconnection to a
#: restarted router took up to 1.9 s here, and a recorder has no history to ask for what
#: it missed (a monitor does: feswarm.host.history), so the replay of its file lost 286
#: ticks. A recorder stopped for good during the outage costs this once.
RECORDER_BACK_S = 10.0


def timeout_of(sc, k: int) -> float:
    """How long tick ``k`` waits for a live agent's answer [s of wall clock]."""
    return sc.timing.startup_timeout_s if k == 0 else sc.timing.step_timeout_s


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
        self.sent: dict[int, tuple[list, wire.Poses]] = {}  # the last ticks, for a resend
        # The agents alive when the router was last up: at first, the ones the host waited
        # for at start-up (every vehicle's), so that an outage on the first tick waits for
        # them too, instead of for nobody.
        self.alive_before_outage: set[str] = set(self.ids)
        self.recorders = Members()  # the recorders' tokens, waited for after an outage
        self.recorders_before_outage: set[str] = set()
        self._recorder_sub = host.session.liveliness().declare_subscriber(
            wire.key_alive(sc.name, "recorder"), self.recorders.on_sample, history=True)
        #: Agents given up on after a step timeout: id -> the newest tick it had answered.
        self.unresponsive: dict[str, int] = {}
        self.sends_of_tick = 0  # how often the tick waited for now was sent again
        self.timing = {"wait": 0.0, "physics": 0.0, "publish": 0.0}  # where the wall goes

    def run(self) -> None:
        try:
            self.publish_poses(0)
            for k in range(self.ticks):
                self.tick(k)
            if self.delay == 1:
                # The last pose is answered too, though no tick flies the answer: every
                # agent then ends having stepped on every pose, not on all but the last.
                self.await_answers(self.ticks, self.ticks)
        finally:
            self._recorder_sub.undeclare()

    def tick(self, k: int) -> None:
        host, t = self.host, k * self.period
        if k % RUNSTATE_EVERY_TICKS == 0:
            host.run_state("running", t)
        if k % STATUS_EVERY_TICKS == 0:
            host.status("running", t)
        if self.delay == 0:
            self.await_answers(k, k)
        # The planners' answers, already clamped onto FR by the intake.
        fresh = host.intake.take(k - self.delay, self.index, self.planned, self.yaw, self.last_seq)
        self.guard_state, sp_pos = host.safety.guarded(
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
        _, ys, payloads = self.host.encode_poses(self.fleet.measure(), k, k * self.period)
        self.host.publish_poses(self.ids, ys, payloads)
        self.sent[k] = (ys, payloads)
        self.sent.pop(k - RESEND_TICKS, None)
        self.timing["publish"] += time.perf_counter() - tq

    def router_up(self) -> bool:
        return bool(list(self.host.session.info.routers_zid()))

    def router_goes(self) -> bool:
        """Whether the router is found gone within TOKEN_LOSS_GRACE_S (agents' tokens went:
        with it, or they died)."""
        deadline = time.monotonic() + TOKEN_LOSS_GRACE_S
        while self.router_up():
            if time.monotonic() > deadline:
                return False
            time.sleep(ROUTER_POLL_S)  # polling a condition, with a deadline
        return True

    def waited_for(self) -> set[str]:
        """The agents the clock waits for now: alive, and not given up on."""
        alive = self.host.agents.current()
        return alive - self.unresponsive.keys() if self.unresponsive else alive

    def await_answers(self, k: int, pose_tick: int) -> None:
        """Until every agent waited for has answered tick k (see the module's docstring);
        a lost router is ridden out, not taken for every agent's death."""
        host, intake = self.host, self.host.intake
        # The first answers carry every agent's warm-up (first solver calls, caches), all at
        # once: 64 agents took 10-15 s for tick 0 on a crowded 2-core machine. It is part of
        # the start-up, and waits as long.
        timeout = timeout_of(self.sc, k)
        tw = time.perf_counter()
        self.sends_of_tick = 0
        if self.unresponsive:
            self.take_back_answering(intake.recent.snapshot())
        t0 = time.monotonic()
        alive_at_start = host.agents.current()
        first, most = ((SEND_AGAIN_TICK0_FIRST_S, SEND_AGAIN_TICK0_S) if k == 0
                       else (SEND_AGAIN_FIRST_S, SEND_AGAIN_S))
        again_after, sent_at, said_at = first, t0, t0
        while True:
            now = time.monotonic()
            wake = min(t0 + timeout, sent_at + again_after, said_at + WAITING_SAY_S)
            ok = intake.recent.wait_for(
                lambda recent: intake.answered(recent, k, self.waited_for()),
                max(0.0, wake - now))
            vanished = alive_at_start - host.agents.current()
            if not self.router_up() or (vanished and self.router_goes()):
                self.alive_before_outage |= vanished  # they went with the router
                self.ride_out_outage(pose_tick)
                t0 = sent_at = said_at = time.monotonic()  # the agents' full time after it
                again_after = first
                alive_at_start = host.agents.current() | vanished
                continue
            if ok:
                self.alive_before_outage = host.agents.current()
                self.recorders_before_outage = self.recorders.current()
                break
            now = time.monotonic()
            if now - t0 >= timeout:
                self.give_up_on(k, self.missing(k))
                break
            if now - said_at >= WAITING_SAY_S:
                log.info("tick %d: waited %.0f s so far for %s (alive, no answer yet; the "
                         "tick was sent again %d times)", k, now - t0,
                         ", ".join(self.missing(k)), self.sends_of_tick)
                said_at = now
            if now - sent_at >= again_after:
                self.send_again(k, pose_tick)
                sent_at = now
                again_after = min(2 * again_after, most)
        self.timing["wait"] += time.perf_counter() - tw

    def send_again(self, k: int, pose_tick: int) -> None:
        """The poses of ticks k and ``pose_tick`` once more, oldest first (see the module's
        docstring)."""
        log.info("tick %d: sending the tick again", k)
        self.publish_again({k, pose_tick})
        self.host.counters.ticks_sent_again += 1
        self.sends_of_tick += 1

    def missing(self, k: int) -> list[str]:
        """The agents waited for that have not answered tick k."""
        recent = self.host.intake.recent.snapshot()
        return sorted(u for u in self.waited_for() & set(self.ids)
                      if not answers(recent.get(u, ()), k))

    def give_up_on(self, k: int, missing: list[str]) -> None:
        """A step timeout: fly tick k without ``missing``'s answers, and stop waiting for
        them until they answer again (a stuck agent costs one timeout, not one per tick)."""
        recent = self.host.intake.recent.snapshot()
        for u in missing:
            self.unresponsive[u] = recent[u][-1].tick if u in recent else -1
        self.host.counters.step_timeouts += 1
        log.warning("tick %d: step timeout (%.1f s): no answer from %s, alive; flying their "
                    "last setpoints and no longer waiting for them until they answer again. "
                    "This run now depends on timing: it is not the reproducible lockstep run",
                    k, timeout_of(self.sc, k), ", ".join(missing))

    def take_back_answering(self, recent: dict) -> None:
        """Wait again for every agent given up on that has answered a new tick since."""
        for u, tick in list(self.unresponsive.items()):
            if u in recent and recent[u][-1].tick > tick:
                del self.unresponsive[u]
                log.info("%s answers again (tick %d): waited for again", u,
                         recent[u][-1].tick)

    def ride_out_outage(self, pose_tick: int) -> None:
        """The router is gone: every agent's token went with it, and a lockstep clock that
        ran on would fly the whole swarm on stale setpoints into the lease. Stop the clock
        until the router and every agent (and recorder) alive before are back, then send the last
        RESEND_TICKS ticks again: what the router held for a slower subscriber (the monitor)
        died with it. Agents count the ones they already had as stale or duplicate."""
        host, timeout = self.host, self.sc.timing.startup_timeout_s
        was_alive = set(self.alive_before_outage)
        t0 = time.monotonic()
        host.counters.router_outages += 1
        log.warning("lost the router at tick %d: the lockstep clock stops until it is back",
                    pose_tick)
        deadline = t0 + timeout
        while not self.router_up():
            if time.monotonic() > deadline:
                raise RuntimeError(f"no router for {timeout:.0f} s")
            time.sleep(ROUTER_POLL_S)  # polling a condition, with a deadline
        host.agents.wait_for(lambda alive: was_alive <= alive,
                             max(0.0, deadline - time.monotonic()))
        recorders = self.recorders_before_outage
        if not self.recorders.wait_for(lambda alive: recorders <= alive, RECORDER_BACK_S):
            log.warning("recorder(s) %s not back %.0f s after the router: going on without",
                        ", ".join(sorted(recorders - self.recorders.current())),
                        RECORDER_BACK_S)
        outage = time.monotonic() - t0
        host.counters.router_outage_ms += int(outage * 1e3)
        log.info("router back after %.2f s, agents %s alive; resending ticks %d..%d", outage,
                 sorted(host.agents.current()), min(self.sent), max(self.sent))
        self.publish_again(self.sent.keys())

    def publish_again(self, ticks: Iterable[int]) -> None:
        """The poses of ``ticks`` (those still kept) once more, oldest first."""
        for t in sorted(self.sent.keys() & set(ticks)):
            self.host.publish_poses(self.ids, *self.sent[t])

    def count_timing(self, wall_s: float) -> None:
        """Where the loop's ``wall_s`` went, in the counters (ms)."""
        c, timing = self.host.counters, self.timing
        c.wall_ms, c.wait_ms = int(wall_s * 1e3), int(timing["wait"] * 1e3)
        c.physics_ms, c.publish_ms = int(timing["physics"] * 1e3), int(timing["publish"] * 1e3)
