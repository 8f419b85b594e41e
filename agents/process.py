"""The agent process of one UAV: measurements in, Algorithm 1 (or a master's trajectory),
setpoint out.

A follower learns its neighbours N_i from the scenario's graph, watches their liveliness,
subscribes to its own and its neighbours' poses only, and every planner period runs one
projected pseudo-gradient step at the *measured* positions. A master is a UAV too: its agent
publishes the scenario's trajectory w_j(t), with t the plant's clock as read from the poses.

In ``lockstep`` the agent answers each pose tick with one setpoint carrying the same tick; in
``realtime`` it steps every tau on the wall clock with the newest poses it has.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import threading
import time

import zenoh
from feswarm.agents.formation import ppgd_step_floats

from feswarm.host.claims import Claims
from feswarm.kernel import qos, wire
from feswarm.kernel.clock import WallTicker, tick_limit
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.inbox import Members
from feswarm.kernel.joining import TOKEN_SETTLE_S, check_host_scenario, scenario_digest
from feswarm.kernel.order import CounterOrder, Verdict, admit
from feswarm.kernel.procargs import add_scenario_arguments, cpu_ms, start_process
from feswarm.kernel.results import AgentCounters
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.session import add_zenoh_arguments, flush, open_client
from feswarm.math.trajectory import trajectory_point_floats

log = logging.getLogger("agent")

STATUS_EVERY_STEPS = 400
#: Lockstep: our answers to the last few ticks, to send again when the plant sends a tick
#: again (its poses of tick k and k + 1: both may have been answered).
RECENT_ANSWERS = 4
OWN_POSE_QUEUE = 1024
PLANT_GONE_S = 10.0
DUPLICATE_CHECK_S = 2.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--id", required=True, help="the UAV this agent plans for")
    add_zenoh_arguments(p)


#: Poses kept per neighbour. With the one-tick setpoint delay the plant publishes tick k + 1
#: while agents still answer tick k, so a neighbour's newest pose may be a tick ahead.
RECENT_POSES = 4
#: Per neighbour channel: drained every step, so it holds a tick or two. A ring, not a FIFO
#: (here and for the own pose): a full FIFO blocks the session's receive thread, and with it
#: the pose the planning thread waits for on another channel. 1,800 garbage messages on a
#: neighbour's key while the agent waited for its own pose deadlocked it for good. A ring
#: drops its oldest instead: only what a flood pushes out is lost, never the whole agent.
NEIGHBOUR_POSE_QUEUE = 1024


class PoseInbox:
    """Strict decode and per-stream tick order of poses (feswarm.kernel.order: one pose
    that lies about its tick costs at most itself); the run's end (RunState ``done``)."""

    def __init__(self, rejects: wire.Rejects, tick_limit: int) -> None:
        self.rejects = rejects
        self.tick_limit = tick_limit
        self.done = threading.Event()
        self.run_states = 0  # RunState messages received
        #: The tick of the last pose refused as a repeat (a tick sent again), else None.
        self.replayed: int | None = None

    def order(self) -> CounterOrder:
        """The tick order of one more stream of poses."""
        return CounterOrder(self.tick_limit)

    def accept(self, sample: zenoh.Sample, order: CounterOrder) -> wire.Pose | None:
        key = str(sample.key_expr)
        pose = wire.decode(wire.Pose, sample.payload.to_bytes(), key, self.rejects)
        if pose is None:
            return None
        verdict = admit(order, pose.tick, self.rejects, "Pose", key)
        if verdict in (Verdict.STALE, Verdict.DUPLICATE):
            # A replay, or the plant sending a tick again: never planned on twice, counted.
            self.replayed = pose.tick
        return pose if verdict.accepted else None

    def watch_the_end(self, plants: Members, duration_s: float, me: str,
                      claims: Claims) -> None:
        """Believe a "done" only from a pose publisher (``plants``), at the run's end or
        with that publisher's own status saying so too: one forged RunState used to end
        every agent mid-run. With several hosts (feswarm.host.claims) only from the one
        that flies ``me`` (``claims``, fed by ``on_host_status``): another host's end is
        not this vehicle's."""
        self.plants, self.duration_s = plants, duration_s
        self.me, self.claims = me, claims
        self._claimed: str | None = None  # an early "done" from this pose publisher
        self._host_done: set[str] = set()  # pose publishers whose own status says "done"
        self._end_lock = threading.Lock()

    def my_host(self, sender: str) -> bool:
        """Whether ``sender`` is the host that flies this vehicle (any, while none claims
        it: a host that says nothing of what it flies)."""
        host = self.claims.host_of(self.me)
        return host is None or host == sender

    def on_run(self, sample: zenoh.Sample) -> None:
        self.run_states += 1
        key = str(sample.key_expr)
        run = wire.decode(wire.RunState, sample.payload.to_bytes(), key, self.rejects)
        if run is None or run.phase != "done":
            return
        if run.sender not in self.plants.seen:
            self.rejects.reject("RunState: not from a pose publisher", key,
                                f"`{run.sender}` holds no plant or bridge token")
            return
        if not self.my_host(run.sender):
            return  # another host's end: its vehicles', not this one's
        with self._end_lock:
            # An early end (an emergency stop that landed every vehicle) is the host's own
            # only if its status says so; the two come on separate callback threads.
            if run.t >= self.duration_s - 1e-6 or run.sender in self._host_done:
                self.done.set()
            else:
                self._claimed = run.sender

    def on_host_status(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        st = wire.decode(wire.Status, sample.payload.to_bytes(), key, self.rejects)
        if st is None or not wire.status_from_its_sender(key, st):
            return
        self.claims.take(key, st)
        if st.state != "done" or not self.my_host(st.sender):
            return
        with self._end_lock:
            self._host_done.add(st.sender)
            if self._claimed == st.sender:
                self.done.set()


class NeighbourPoses:
    """The neighbours' poses, each on a channel of its own, read by the planning thread
    itself: no Python callback thread, lock or wake-up per pose (a callback per pose cost
    an agent more than its whole step). Each neighbour's last RECENT_POSES poses, oldest
    first."""

    def __init__(self, session: zenoh.Session, swarm: str, nbrs: list[str], inbox: PoseInbox,
                 held: list) -> None:
        self.inbox = inbox
        self.subs = {j: session.declare_subscriber(wire.key_pose(swarm, j),
                                                   zenoh.handlers.RingChannel(
                                                       NEIGHBOUR_POSE_QUEUE))
                     for j in nbrs}
        held.extend(self.subs.values())
        self.recent: dict[str, tuple[wire.Pose, ...]] = {j: () for j in nbrs}
        self.orders = {j: inbox.order() for j in nbrs}
        self.received = 0  # poses taken from the channels, rejected ones included
        # Closed from the closer thread and again on the way out: one undeclare per
        # subscriber (two at once fail in Zenoh's bindings: "Already borrowed").
        self._close_lock = threading.Lock()

    def store(self, j: str, sample: zenoh.Sample) -> None:
        self.received += 1
        pose = self.inbox.accept(sample, self.orders[j])
        if pose is not None:
            recent = self.recent[j]
            if recent and pose.tick < recent[-1].tick:
                # A pose accepted below the newest undoes the jump to it.
                recent = tuple(p for p in recent if p.tick < pose.tick)
            self.recent[j] = recent[-(RECENT_POSES - 1):] + (pose,)

    def drain(self) -> None:
        """Store what the channels hold, without waiting."""
        for j, sub in self.subs.items():
            handler = sub.handler
            while (sample := handler.try_recv()) is not None:
                self.store(j, sample)

    def wait_for(self, tick: int) -> bool:
        """Lockstep: until every neighbour's pose of ``tick`` or later is in. The plant
        publishes a tick's poses in one burst, so this wait ends with the burst the own pose
        came in, and, like the wait for the own pose, has no timeout of its own (a result
        that depended on how long a wait took would not be the lockstep run). The run's end
        ends it: ``close`` undeclares the channels, and a blocking recv() raises ZError.

        False, without waiting, for an own pose more than a tick ahead of a neighbour's
        newest: the session receives a burst in order, so every neighbour's pose of the tick
        before is in by then. Such an own pose is a lie, and the wait for it would never end.
        """
        self.drain()
        for j, sub in self.subs.items():
            while not self.recent[j]:
                self.store(j, sub.handler.recv())
        if any(tick > self.recent[j][-1].tick + 1 for j in self.subs):
            return False
        for j, sub in self.subs.items():
            while self.recent[j][-1].tick < tick:
                self.store(j, sub.handler.recv())
        return True

    def close(self) -> None:
        with self._close_lock:
            subs, self.subs = self.subs, {}
            for sub in subs.values():
                with contextlib.suppress(zenoh.ZError):
                    sub.undeclare()


def pose_at(recent: tuple[wire.Pose, ...], tick: int | None) -> wire.Pose:
    """The pose measured at ``tick``, else the newest one before it, else the oldest kept;
    with ``tick`` None the newest (realtime: plan on what is freshest)."""
    if tick is None:
        return recent[-1]
    for pose in reversed(recent):
        if pose.tick <= tick:
            return pose
    return recent[0]


class FormationPlanner:
    """Formation (Sec. 4.1): the graph's neighbours, subscribed to by id. A follower runs
    Algorithm 1 (``ppgd_step_floats``), a master its trajectory w_j(t)."""

    def __init__(self, sc: Scenario, session: zenoh.Session, me: str, inbox: PoseInbox,
                 alive: Members, counters: dict[str, int], held: list) -> None:
        self.alive, self.counters = alive, counters
        self.session, self.me = session, me
        self.report = ""  # something the monitor should hear about now, in a status note
        self.vehicle = v = sc.vehicle(me)
        # What a step needs, as plain floats once, not every 5 ms.
        self.mu, self.nu = sc.planner.mu, sc.planner.nu
        self.lo, self.hi = tuple(map(float, sc.region.lo)), tuple(map(float, sc.region.hi))
        self.waypoints = [tuple(map(float, w)) for w in v.trajectory or ()]
        self.smooth = v.interp == "smooth"
        self.initial = tuple(map(float, v.initial))
        # A master follows its trajectory and needs no neighbour's pose: subscribe to none.
        self.nbrs = sc.neighbours(me) if v.role == "follower" else []
        self.poses = NeighbourPoses(session, sc.name, self.nbrs, inbox, held)
        self.alive_before: set[str] = set()
        self.alive_changes = -1  # the Members change count last looked at
        counters["neighbour_losses"] = 0
        counters["own_ahead_of_neighbours"] = 0
        log.info("%s (%s) neighbours %s", me, v.role, self.nbrs)

    def step(self, own: wire.Pose, lockstep: bool) -> tuple[float, ...] | None:
        if self.vehicle.role == "master":
            if not self.waypoints:
                return self.initial
            return trajectory_point_floats(self.waypoints, own.t, smooth=self.smooth)
        nbrs, poses = self.nbrs, self.poses
        if lockstep:
            if not poses.wait_for(own.tick):
                self.counters["own_ahead_of_neighbours"] += 1
                log.warning("own pose of tick %d is ahead of the neighbours': not planned on "
                            "(a pose that lies about its tick)", own.tick)
                return None
        else:
            poses.drain()
        recent = poses.recent
        if not all(recent[j] for j in nbrs):
            return None  # no measurement of a neighbour yet: nothing to plan from
        if self.alive.changes != self.alive_changes:
            self.watch_liveliness()
        # Lockstep: every neighbour as measured at the own pose's tick (Algorithm 1's
        # synchronous y^k), so a run is the same whatever the processes' timing.
        at = own.tick if lockstep else None
        return ppgd_step_floats(own.pos, [pose_at(recent[j], at).pos for j in nbrs],
                                mu=self.mu, nu=self.nu, lo=self.lo, hi=self.hi)

    def watch_liveliness(self) -> None:
        """On a change of the agents' tokens: a neighbour lost is counted and reported."""
        self.alive_changes = self.alive.changes
        alive_now = self.alive.current() & set(self.nbrs)
        lost = self.alive_before - alive_now
        # Every token vanishes with the router too: only a loss with the router up is one.
        if lost and list(self.session.info.routers_zid()):
            self.counters["neighbour_losses"] += len(lost)
            # The formation's optimum (4.6) needs every follower's path to a master: say
            # that it is broken, instead of converging quietly to something else.
            self.report = (f"neighbour(s) {', '.join(sorted(lost))} lost (liveliness): the "
                           f"path through {self.me} is broken; planning on their last poses")
            log.warning("%s", self.report)
        self.alive_before = alive_now
        self.counters["neighbours_alive"] = len(alive_now)

    def counters_now(self) -> dict[str, int]:
        return {}

    def messages(self) -> dict[str, int]:
        """The planner's own messages in and out, by kind (the shell counts its own)."""
        return {"poses_in": self.poses.received}

    def take_report(self) -> str:
        report, self.report = self.report, ""
        return report

    def interrupt(self) -> None:
        """End a blocking wait for the neighbours' poses (the run is over)."""
        self.poses.close()

    def close(self) -> None:
        self.poses.close()


class AgentShell:
    """One agent's Zenoh side and step loop; ``run`` returns its exit status."""

    def __init__(self, sc: Scenario, session: zenoh.Session, me: str,
                 stack: contextlib.ExitStack) -> None:
        self.sc, self.session, self.me, self.swarm = sc, session, me, sc.name
        self.alive_key = wire.key_alive(sc.name, "agent", me)  # our token's, any session's
        self.rejects = wire.Rejects(log)
        self.vehicle = sc.vehicle(me)
        self.inbox = PoseInbox(self.rejects, tick_limit(sc))
        self.own_order = self.inbox.order()
        self.accept_own = self.inbox.accept  # coverage: the sensing's tick marker instead
        self.replays = self.inbox  # whose ``replayed`` says a refused own pose's tick
        self.answers: dict[int, bytes] = {}  # tick -> our setpoint to it, as sent
        self.neighbours = Members()
        self.plants = Members()  # whoever publishes the poses: a plant or a bridge
        self.inbox.watch_the_end(self.plants, sc.duration_s, me,
                                 Claims(sc.ids, self.rejects))
        self.counters = {"steps": 0, "waits_timed_out": 0, "setpoints_again": 0,
                         "step_failures": 0}
        self.lockstep = sc.clock == "lockstep"
        self.ticker = None if self.lockstep else WallTicker(sc.planner.tau_s)
        self.status_seq = 0
        self.loop_cpu0: int | None = None  # cpu_ms at the first own pose
        self.own_in = 0  # samples on the own-pose channel
        self.setpoints_out = 0
        self.own_close_lock = threading.Lock()
        self.own_closed = False
        self.digest = scenario_digest(sc)
        self.stack, self.hold = stack, stack.enter_context
        # Zenoh undeclares what is dropped: ``held`` keeps what the planners declare.
        self.held: list = []
        stack.callback(self.held.clear)

    def declare(self) -> None:
        """Subscriptions first, publishers next; the token comes last (``join``)."""
        s, swarm, hold = self.session, self.swarm, self.hold
        # Our own pose comes through a channel read by this thread: one pose, one wake-up,
        # no Python callback thread in between. Neighbours' poses are stored by a callback.
        # A coverage agent's own pose comes with its tile; the tick marker after the tiles
        # is its clock (agents/sensing.py, accept_tick).
        own_key = (wire.key_space_tick(swarm) if self.sc.kind == "coverage"
                   else wire.key_pose(swarm, self.me))
        self.own_sub = s.declare_subscriber(own_key, zenoh.handlers.RingChannel(OWN_POSE_QUEUE))
        self.stack.callback(self.close_own_poses)
        hold(s.declare_subscriber(wire.key_run(swarm), self.inbox.on_run))
        for role in wire.POSE_PUBLISHERS:
            hold(s.declare_subscriber(wire.key_status(swarm, role), self.inbox.on_host_status))
        for role in wire.POSE_PUBLISHERS:
            hold(s.liveliness().declare_subscriber(wire.key_alive(swarm, role),
                                                   self.plants.on_sample, history=True))
        hold(s.liveliness().declare_subscriber(wire.key_alive(swarm, "agent"),
                                               self.neighbours.on_sample, history=True))
        self.sp_pub = hold(s.declare_publisher(wire.key_setpoint(swarm, self.me), **qos.STREAM))
        self.status_pub = hold(s.declare_publisher(wire.key_status(swarm, "agent", self.me),
                                                   **qos.STATE))

    def make_planner(self) -> bool:
        """The formation or coverage planner; False if coverage has no demand in time."""
        sc = self.sc
        if sc.kind == "coverage":
            # Imported here: a formation agent need not load scipy's geometry at start-up.
            from feswarm.agents.coverage_planner import CoveragePlanner

            self.planner = CoveragePlanner(sc, self.session, self.me, self.rejects,
                                           self.neighbours, self.counters, self.held)
            self.accept_own = self.planner.sensing.accept_tick
            self.replays = self.planner.sensing
            if not self.planner.wait_for_density(sc.timing.startup_timeout_s):
                log.error("no demand density on %s after %.0f s: is the density driver "
                          "running?", wire.key_density(self.swarm), sc.timing.startup_timeout_s)
                return False
        else:
            self.planner = FormationPlanner(sc, self.session, self.me, self.inbox,
                                            self.neighbours, self.counters, self.held)
        return True

    def run(self) -> ExitStatus:
        self.declare()
        # Refuse a host whose scenario differs (raises ScenarioMismatch), before the token.
        check_host_scenario(self.session, self.sc, self.plants,
                            self.sc.timing.startup_timeout_s)
        if not self.make_planner():
            return ExitStatus.STARTUP_TIMEOUT
        # The token last: once others see it, this agent's subscriptions are declared.
        self.hold(self.session.liveliness().declare_token(
            wire.key_token(self.swarm, "agent", self.me, self.session)))
        if not self.only_holder():
            return ExitStatus.CONFIG
        log.info("%s up (%s)", self.me, self.sc.kind)
        threading.Thread(target=self.close_on_done, daemon=True, name="close-on-done").start()
        own = self.loop()
        self.linger(own.t if own is not None else 0.0)
        # The final status and its counters must not die with the session.
        flush(self.session, self.alive_key)
        log.info("%s done after %d steps; %d rejected messages", self.me,
                 self.counters["steps"], self.rejects.total)
        return ExitStatus.SUCCESS

    def linger(self, t: float) -> None:
        """The final status, and again every qos.SAY_AGAIN_S until the plant or bridge has
        gone (at most qos.LINGER_S): it stays until the monitors, which wait for this
        status, have left, and a status is sent without blocking (feswarm.kernel.qos)."""
        def gone(timeout: float) -> bool:  # without a router nobody hears it: leave
            return (not list(self.session.info.routers_zid())
                    or self.plants.wait_for(lambda alive: not self.my_hosts(alive),
                                            timeout))

        qos.say_until(lambda: self.publish_status("done", t), gone)

    def only_holder(self) -> bool:
        """Whether ours is the one token for our id: the check before the token
        (``run_agent``) misses an agent for the same vehicle started at the same instant
        (both ran, 3 times in 6 trials). After declaring, wait up to TOKEN_SETTLE_S for
        another session's token for our id: one seen, both withdraw (the stack undeclares
        the token) and exit, and neither flies. A session sees its own token at once, before
        the router's order of the two, so which came first cannot be told here; an agent
        started later still sees the running one's token (held, or from the check before)
        and is the one that exits."""
        me, zid = self.me, str(self.session.info.zid())
        others = self.neighbours.wait_for_tokens(me, lambda zids: bool(zids - {zid}),
                                                 TOKEN_SETTLE_S)
        if others or self.neighbours.holder(me) not in (zid, None):
            log.error("another agent for %s is running in swarm %s (sessions %s hold its "
                      "token): not starting", me, self.swarm,
                      ", ".join(sorted(self.neighbours.holders(me) - {zid})) or "?")
            return False
        return True

    def close_on_done(self) -> None:
        """Undeclaring closes the channel, which ends a blocking recv() with ZError: how the
        run's end reaches a thread that waits for a pose that will never come. A plant or
        bridge that vanished for good (its last RunState lost with it) ends the run too."""
        gone_since = None
        inbox, plants = self.inbox, self.plants
        while not inbox.done.wait(0.5):
            # Without a router every token is gone: a lost router is not a lost plant.
            if (plants.seen and not self.my_hosts(plants.current())
                    and list(self.session.info.routers_zid())):
                gone_since = gone_since or time.monotonic()
                if time.monotonic() - gone_since > PLANT_GONE_S:
                    log.error("no plant or bridge for %.0f s: ending", PLANT_GONE_S)
                    inbox.done.set()
            else:
                gone_since = None
        self.close_own_poses()
        self.planner.interrupt()

    def my_hosts(self, alive: set[str]) -> set[str]:
        """Of the live pose publishers ``alive``, the one that flies this vehicle
        (feswarm.host.claims), or all of them while none claims it."""
        host = self.inbox.claims.host_of(self.me)
        return alive if host is None else alive & {host}

    def close_own_poses(self) -> None:
        """Once, from whichever thread comes first (the run's end, or the exit): two threads
        undeclaring one subscriber at once fail with "Already borrowed"."""
        with self.own_close_lock:
            if self.own_closed:
                return
            self.own_closed = True
            with contextlib.suppress(zenoh.ZError):
                self.own_sub.undeclare()

    def publish_status(self, state: str, t: float, note: str = "") -> None:
        cpu = cpu_ms()
        loop_cpu = 0 if self.loop_cpu0 is None else cpu - self.loop_cpu0
        self.status_pub.put(wire.encode(wire.Status(
            sender=self.me, seq=self.status_seq, t=t, role="agent", state=state,
            rejected=self.rejects.total,
            counters=AgentCounters(**{**self.counters, **self.planner.counters_now(),
                                      **self.message_counts(), "cpu_ms": cpu,
                                      "loop_cpu_ms": loop_cpu}
                                   ).to_wire(self.rejects.by_kind),
            note=note, digest=self.digest, host=wire.HOST)))
        self.status_seq += 1

    def message_counts(self) -> dict[str, int]:
        """Messages in and out by kind, this status included: what grows with the
        neighbours, not with the swarm."""
        mine = self.planner.messages()
        counts = {
            "poses_in": self.own_in + mine.get("poses_in", 0),
            "densities_in": mine.get("densities_in", 0),
            "others_in": (self.inbox.run_states + self.neighbours.samples + self.plants.samples
                          + mine.get("others_in", 0)),
            "setpoints_out": self.setpoints_out,
            "statuses_out": self.status_seq + 1,
            "queries_out": mine.get("queries_out", 0)}
        return {**counts, "msgs_in": sum(counts[k] for k in counts if k.endswith("_in")),
                "msgs_out": sum(counts[k] for k in counts if k.endswith("_out"))}

    def next_own_pose(self, prev: wire.Pose | None) -> wire.Pose | None:
        """Lockstep: block for the next pose. Realtime: at the period, the newest one."""
        channel = self.own_sub.handler
        if self.lockstep:
            sample = channel.recv()
            self.own_in += 1
            self.replays.replayed = None
            own = self.accept_own(sample, self.own_order)
            if own is None and self.replays.replayed is not None:
                self.answer_again(self.replays.replayed)
            return own or prev
        self.ticker.wait()
        newest = prev
        while (sample := channel.try_recv()) is not None:
            self.own_in += 1
            newest = self.accept_own(sample, self.own_order) or newest
        return newest

    def step(self, own: wire.Pose) -> tuple[float, ...] | None:
        """The planner's step; a step that raises (a bug, or a state no test foresaw) holds
        the vehicle where it was measured (so that a lockstep plant is answered and goes
        on), is counted as ``step_failures``, logged and reported once: the agent lives
        on, and plans again on the next pose."""
        try:
            return self.planner.step(own, self.lockstep)
        except zenoh.ZError:
            raise  # the run's end closing a channel a wait was blocked on
        except Exception as e:
            self.counters["step_failures"] += 1
            if self.counters["step_failures"] == 1:
                log.exception("step at tick %d failed; holding at the measured position "
                              "(further failures counted as step_failures)", own.tick)
                self.publish_status("running", own.t, f"step failed at tick {own.tick}: "
                                    f"{type(e).__name__}: {e}; holding")
            lo, hi = self.sc.region.lo, self.sc.region.hi
            return tuple(min(max(float(v), a), b) for v, a, b in zip(own.pos, lo, hi))

    def answer_again(self, tick: int) -> None:
        """The plant sent a tick again that we answered: our answer may have been lost with
        a link that was closed and opened again. The same bytes, so the same sequence
        number: a plant that has it counts a duplicate, one that lost it flies it."""
        payload = self.answers.get(tick)
        if payload is not None:
            self.sp_pub.put(payload)
            self.counters["setpoints_again"] += 1

    def loop(self) -> wire.Pose | None:
        """Until the run is over: one setpoint per own pose (lockstep) or period; the last
        own pose."""
        own: wire.Pose | None = None
        planned: wire.Pose | None = None  # the own pose last planned on
        # Sequence numbers from the wall clock: a restarted agent continues above its
        # previous life's, so the plant does not reject it as stale.
        seq = time.time_ns() // 1000
        self.publish_status("starting", 0.0)
        try:
            while not self.inbox.done.is_set():
                own = self.next_own_pose(own)
                # Lockstep: each pose once. Not "a tick above the last": a pose that undoes a
                # lying jump (feswarm.kernel.order) is older than the lie, and new.
                if own is None or (self.lockstep and own is planned):
                    continue
                if self.loop_cpu0 is None:
                    self.loop_cpu0 = cpu_ms()  # the first pose: the start-up is over
                target = self.step(own)
                if target is None:
                    continue
                payload = wire.encode(wire.Setpoint(
                    sender=self.me, seq=seq, t=own.t, tick=own.tick,
                    pos=target, yaw=self.vehicle.yaw))
                self.sp_pub.put(payload)
                if self.lockstep:
                    self.answers[own.tick] = payload
                    if len(self.answers) > RECENT_ANSWERS:  # the oldest: dicts keep order
                        del self.answers[next(iter(self.answers))]
                self.setpoints_out += 1
                seq += 1
                planned = own
                self.counters["steps"] += 1
                if report := self.planner.take_report():
                    self.publish_status("running", own.t, report)
                elif self.counters["steps"] % STATUS_EVERY_STEPS == 0:
                    self.publish_status("running", own.t)
        except zenoh.ZError:
            pass  # the own-pose channel was closed: the run is over
        finally:
            self.inbox.done.set()  # releases the closer thread on every exit path
            self.planner.close()
        return own


def run_agent(sc: Scenario, session: zenoh.Session, me: str) -> ExitStatus:
    # One agent per UAV: a second one would fight the first for the vehicle. Asked before
    # anything else is declared (seen here: a get issued after this session's liveliness
    # subscribers with history missed a token that was up).
    up = [r.ok for r in session.liveliness().get(wire.key_alive(sc.name, "agent", me),
                                                 timeout=DUPLICATE_CHECK_S) if r.ok]
    if up:
        # Without access control any client may hold an id's token: name the holder's
        # session, for an operator to find (every feswarm process logs its Zenoh id).
        log.error("another agent for %s is already running in swarm %s (session %s holds "
                  "its liveliness token): not starting a second one", me, sc.name,
                  ", ".join(sorted(wire.token_of(str(s.key_expr))[1] for s in up)))
        return ExitStatus.CONFIG
    with contextlib.ExitStack() as stack:
        return AgentShell(sc, session, me, stack).run()


def main(args: argparse.Namespace) -> int:
    sc = start_process("agent", args)
    sc.vehicle(args.id)  # fail early, naming the id, if it is not in the scenario
    with open_client(args) as session:
        return run_agent(sc, session, args.id)
