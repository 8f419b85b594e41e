"""The vehicle host: what every process that publishes poses and flies setpoints does.

A simulated plant and a Crazyflie bridge differ only in their fleet (feswarm.host.backend);
around it the host owns, once: the setpoint intake (strict decoding, sender and sequence
checks, the flying region), the emergency stop, the liveliness token and the start
condition, one sequence number per key, the pose publishers (by vehicle, by tile for
coverage, one frame of all for the monitors, and into ROS 2 with ``--ros2``), the safety
reports, the status and run-state messages, the scenario the joiners check theirs against,
and the wait for the monitors at the end.

Several hosts may fly one swarm, each its own vehicles (``flies``): who flies which vehicle,
the start they wait for together and the run's one clock are feswarm.host.claims' rule.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import Counter
from typing import TYPE_CHECKING, Literal, TypeVar

import zenoh
from numpy.typing import NDArray

from feswarm.host import ownership
from feswarm.host.backend import Fleet, HasLinks, Measurement
from feswarm.host.claims import Claims, run_start
from feswarm.host.commands import LOCKSTEP_REFUSAL, CommandDesk
from feswarm.host.guard import SafetyLayer, count_mode
from feswarm.host.history import History
from feswarm.host.intake import SetpointInbox
from feswarm.host.ownership import check_ownership, refuse_second_host
from feswarm.kernel import qos, wire
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.inbox import Members
from feswarm.kernel.joining import (
    START_SLACK_S,
    TOKEN_SETTLE_S,
    answer_scenario_queries,
    scenario_digest,
)
from feswarm.kernel.procargs import cpu_ms, peak_rss_kb
from feswarm.kernel.qos import Publishing
from feswarm.kernel.safety import describe
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.session import has_subscribers
from feswarm.kernel.space import SpacePoses

if TYPE_CHECKING:
    from feswarm.ros2.publisher import Ros2Publishing
log = logging.getLogger("host")

#: While waiting at start-up, say who is still missing this often.
MISSING_EVERY_S = 5.0
#: While waiting at start-up, say the status (the claim) again this often (a running host:
#: every second, feswarm.host.realtime; feswarm.host.ownership.claims_unheard).
SAY_STATUS_EVERY_S = 0.5
#: A run clock agreed to start further ahead than this is a clock that disagrees.
CLOCK_AHEAD_S = 5.0

E = TypeVar("E")


def entered(declared: E | None) -> E:
    """What ``VehicleHost.__enter__`` declares, used only inside its ``with`` block."""
    if declared is None:
        raise RuntimeError("VehicleHost used outside its `with` block")
    return declared


class VehicleHost:
    """The Zenoh side of a fleet. Use as a context manager: every declaration is undone on
    exit, whatever the exit path."""

    def __init__(self, session: zenoh.Session, sc: Scenario, ident: str, role: wire.Role, *,
                 qos: Publishing, fleet: Fleet, counters: HostCounters,
                 flies: list[str] | None = None, ros2: Ros2Publishing | None = None) -> None:
        """``fleet``: what the host flies, whose word says which vehicles it flies now and
        which local controller flies each; ``counters``: the process' one counter Struct,
        the fleet's too (the host, its runs and the fleet write their own fields);
        ``flies``: the vehicles this host flies (default: every vehicle of ``sc``), its
        claim for the run (feswarm.host.claims); ``ros2``: its poses into ROS 2, or None."""
        self.session, self.sc, self.ident, self.role, self.ros2 = session, sc, ident, role, ros2
        self.flies = sorted(set(sc.ids if flies is None else flies))
        self.swarm = sc.name
        self.digest = scenario_digest(sc)
        self.rejects = wire.Rejects(logging.getLogger(role))
        self.fleet, self.counters = fleet, counters
        self._links = fleet.links if isinstance(fleet, HasLinks) else None
        # An agent's death, or a dispute about its id (two sessions' tokens), can complete
        # a lockstep tick: it is no longer waited for, and a disputed one is not flown.
        self.agents = Members(on_change=self._poke_intake)
        self.intake = SetpointInbox(sc, self.rejects, flies=self.flies, counters=counters,
                                    disputed=self.agents.disputed)
        #: Who flies which vehicle (feswarm.host.claims): ours bound first; another host's
        #: claim wakes a start-up wait.
        self.claims = Claims(sc.ids, self.rejects, on_change=self.agents.poke)
        self.claims.own(ident, self.flies)
        self.hosts = Members(on_change=self.agents.poke)  # every plant's and bridge's token
        self.up_wall: float | None = None  # realtime: when the vehicles were up (Unix)
        self.start_wall: float | None = None  # realtime: the run clock's zero (Unix)
        self._listening_since = time.monotonic()
        # A monitor's arrival wakes a start-up wait on the agents too.
        self.monitors = Members(on_change=self.agents.poke)
        self.estop, self.estop_kill = threading.Event(), threading.Event()
        self._seq: Counter[str] = Counter()  # the next sequence number, per key
        self._reply_pubs: dict[str, zenoh.Publisher] = {}
        #: One vehicle's commands; a realtime run judges and acts on them. A vehicle this
        #: host flies is one of its fleet's now (a bridge's: connected).
        self.commands = CommandDesk(
            self.swarm, ident, sc.ids, self.rejects, self._reply,
            lambda: self._next_seq("command/reply"), counters=counters,
            flown=lambda uav: uav in fleet.ids,
            **({"refused_why": LOCKSTEP_REFUSAL} if sc.clock == "lockstep" else {}))
        #: The safety layer between the intake and the fleet, saying what it does here.
        self.safety = SafetyLayer(sc, estop=self.estop, counters=counters,
                                  report=self.vehicle_status)
        self._qos, self._stack = qos, contextlib.ExitStack()
        self.space: SpacePoses | None = None
        self._pose_pubs: dict[str, zenoh.Publisher] = {}
        self._uav_pubs: dict[str, zenoh.Publisher] = {}
        self._frame_pub: zenoh.Publisher | None = None
        self.history = History(self.swarm, role, ident)
        #: Whether every vehicle's own pose key is put whoever listens: formation agents
        #: read their neighbours there, from the first tick on.
        self._by_id = sc.kind != "coverage"

    # -- declarations ------------------------------------------------------------------------
    def __enter__(self) -> VehicleHost:
        s, swarm, hold = self.session, self.swarm, self._stack.enter_context
        refuse_second_host(s, swarm, self.ident)  # before anything is said
        self._pose_pubs = {i: hold(s.declare_publisher(wire.key_pose(swarm, i), **self._qos))
                           for i in self.sc.ids}
        self.space = SpacePoses(s, self.sc, **self._qos)  # coverage: the poses by tile
        self._stack.callback(self.space.close)
        self._frame_pub = hold(s.declare_publisher(wire.key_space_frame(swarm), **self._qos))
        hold(self.ros2 if self.ros2 is not None else contextlib.nullcontext())
        self._run_pub = hold(s.declare_publisher(wire.key_run(swarm), **qos.STATE))
        self._status_pub = hold(s.declare_publisher(
            wire.key_status(swarm, self.role, self.ident), **qos.STATE))
        self._uav_pubs = {i: hold(s.declare_publisher(wire.key_uav_status(swarm, i),
                                                      **qos.STATE))
                          for i in self.sc.ids}
        hold(s.declare_subscriber(wire.key_setpoint(swarm), self.intake.on_sample))
        hold(s.declare_subscriber(wire.key_estop(swarm), self._on_estop))
        self._reply_pubs = {i: hold(s.declare_publisher(wire.key_command_reply(swarm, i),
                                                        **qos.STATE))
                            for i in self.sc.ids}
        hold(s.declare_subscriber(wire.key_command(swarm), self.commands.on_sample))
        hold(s.liveliness().declare_subscriber(wire.key_alive(swarm, "agent"),
                                               self.agents.on_sample, history=True))
        hold(s.liveliness().declare_subscriber(wire.key_alive(swarm, "monitor"),
                                               self.monitors.on_sample, history=True))
        for role in wire.POSE_PUBLISHERS:  # the other hosts of the run: their claims
            hold(s.declare_subscriber(wire.key_status(swarm, role), self._on_host_status))
            hold(s.liveliness().declare_subscriber(wire.key_alive(swarm, role),
                                                   self.hosts.on_sample, history=True))
        self._listening_since = time.monotonic()
        hold(answer_scenario_queries(s, self.sc))  # before the token: joiners ask at once
        hold(s.declare_queryable(f"{self.history.base}/**", self.history.answer))
        hold(s.liveliness().declare_token(wire.key_token(swarm, self.role, self.ident, s)))
        ownership.ask_for_hosts(s, swarm, self.hosts)  # after the token: see there
        return self

    def __exit__(self, *exc) -> None:
        self._stack.close()

    def _poke_intake(self) -> None:
        """Wake the lockstep wait for answers (Members calls it once the intake is made:
        tokens come only after ``__enter__``)."""
        self.intake.recent.poke()

    def _on_estop(self, sample: zenoh.Sample) -> None:
        cmd = wire.decode(wire.EStop, sample.payload.to_bytes(), str(sample.key_expr),
                          self.rejects)
        if cmd is not None:
            if cmd.kill:
                self.estop_kill.set()
            self.estop.set()

    def _on_host_status(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        st = wire.decode(wire.Status, sample.payload.to_bytes(), key, self.rejects)
        if st is None or st.sender == self.ident or not wire.status_from_its_sender(key, st):
            return
        self.claims.take(key, st)

    def _reply(self, uav: str, payload: bytes) -> None:
        self._reply_pubs[uav].put(payload)

    def _next_seq(self, key: str) -> int:
        self._seq[key] += 1
        return self._seq[key] - 1

    # -- what the host says ------------------------------------------------------------------
    def run_state(self, phase: wire.Phase, t: float) -> None:
        self._run_pub.put(wire.encode(wire.RunState(
            sender=self.ident, seq=self._next_seq("run"), t=t, phase=phase,
            duration=self.sc.duration_s, clock=self.sc.clock, digest=self.digest)))

    def local_controllers(self) -> dict[str, str]:
        """Which local controller flies each vehicle of the fleet now (the fleet's word)."""
        return {i: self.fleet.local_controller(i) for i in self.fleet.ids}

    def status(self, state: Literal["starting", "running", "done"], t: float) -> None:
        """The status: the counters (with what other objects count: impostor tokens, tile
        queries, the process' CPU and memory), the rejects by kind and the fleet's links."""
        c = self.counters
        c.impostor_tokens = self.agents.impostors + self.monitors.impostors
        c.disputed_agents = self.agents.disputes
        c.host_conflicts = self.hosts.impostors + self.hosts.rebinds
        c.cpu_ms, c.rss_peak_kb = cpu_ms(), peak_rss_kb()
        c.space_queries = entered(self.space).queries
        self._status_pub.put(wire.encode(wire.Status(
            sender=self.ident, seq=self._next_seq("status"), t=t, role=self.role,
            state=state, rejected=self.rejects.total, digest=self.digest,
            controllers=self.local_controllers(), host=wire.HOST, flies=self.flies,
            up_wall=self.up_wall, start_wall=self.start_wall, host_counters=c,
            rejects=dict(self.rejects.by_kind),
            links=self._links() if self._links is not None else {})))

    def vehicle_status(self, uav: str, mode: wire.Mode, cause: wire.Cause, t: float,
                       reason: str = "") -> None:
        """A mode change of one vehicle: counted, logged, published on its status key."""
        reason = reason or describe(cause, self.sc.safety)
        count_mode(self.counters, mode)
        routine = mode in (wire.Mode.FLY, wire.Mode.LANDED) or cause == wire.Cause.END_OF_RUN
        (log.info if routine else log.warning)("%s: %s (%s)", uav, mode.value, reason)
        payload = wire.encode(wire.UavStatus(
            sender=self.ident, seq=self._next_seq(f"uav/{uav}"), t=t, mode=mode,
            reason=reason, cause=cause))
        self.history.event(uav, payload)
        self._uav_pubs[uav].put(payload)

    def encode_poses(self, m: Measurement, k: int, t: float,
                     rows: NDArray | None = None) -> tuple[list[str], list, wire.Poses]:
        """Tick ``k``'s measurement ``m`` of the fleet (its ``rows``, default all), the
        positions as its sensor reports them: (uavs, positions as lists, the tick's poses in
        one ``Poses``). Three list conversions per tick, not three per vehicle."""
        y, ids = m.published, self.fleet.ids
        if rows is not None:
            y, vel, rpy, uavs = y[rows], m.vel[rows], m.rpy[rows], [ids[j] for j in rows]
        else:
            vel, rpy, uavs = m.vel, m.rpy, ids
        ys, vs, rs = y.tolist(), vel.tolist(), rpy.tolist()
        entries = [wire.VehiclePose(uav, tuple(p), tuple(v), tuple(r))
                   for uav, p, v, r in zip(uavs, ys, vs, rs)]
        return uavs, ys, wire.Poses(sender=self.ident, seq=k, t=t, tick=k, poses=entries)

    def publish_poses(self, uavs: list[str], positions: list, frame: wire.Poses) -> None:
        """One tick of poses (``frame.poses[j]`` is ``uavs[j]``'s): by tile first (see
        feswarm.kernel.space on the ordering), then on each vehicle's own key, then the
        whole frame. In coverage a vehicle's own key is for outside observers (the bridge's
        tools, a density driver, a person's subscriber): put only while one listens, as the
        monitor's frame is. Formation agents subscribe to their neighbours by id."""
        self.intake.publishing(frame.tick)
        puts = entered(self.space).publish(positions, frame)
        for uav, entry in zip(uavs, frame.poses):
            pub = self._pose_pubs[uav]
            if self._by_id or has_subscribers(pub):
                pub.put(wire.encode(frame.pose(entry)))
                puts += 1
        # Kept for a monitor ever seen: one cut off by a router outage asks for them after.
        frame_pub = entered(self._frame_pub)
        if self.monitors.seen or has_subscribers(frame_pub):
            payload = wire.encode(frame)
            self.history.frame(frame.tick, payload)
            if self.monitors.current() or has_subscribers(frame_pub):
                frame_pub.put(payload)
                puts += 1
        self.counters.pose_puts += puts
        if self.ros2 is not None:
            self.ros2.publish(frame, self.intake.for_tick)

    # -- start and end -----------------------------------------------------------------------
    def wait_for_start(self, wanted: set[str], *, wait_monitor: bool) -> bool:
        """Until every agent of ``wanted`` (and a monitor) is alive and every vehicle whose
        agent is alive is claimed by a host (feswarm.host.claims: another bridge of the run
        is waited for, not flown without), saying every MISSING_EVERY_S who is still
        missing; False at the start-up timeout. Raises ScenarioError if another live host
        claims one of this host's vehicles."""
        timeout = self.sc.timing.startup_timeout_s
        deadline = time.monotonic() + timeout
        ids = set(self.sc.ids)

        def missing() -> list[str]:
            alive = self.agents.current()
            out = sorted(wanted - alive)
            out += [f"a plant or bridge for {v} (its agent is up)"
                    for v in sorted(alive & ids) if self.claims.host_of(v) is None]
            if wait_monitor and not self.monitors.current():
                out.append("a monitor")
            if unheard := ownership.claims_unheard(
                    self.hosts, self.claims, self.ident, time.monotonic() - self._listening_since):
                out.append(f"the claims of {', '.join(unheard)}")
            return out

        log.info("waiting for agents %s%s", sorted(wanted),
                 " and a monitor" if wait_monitor else "")
        said = time.monotonic()
        status_said = -SAY_STATUS_EVERY_S
        while True:
            self.check_claims()
            if time.monotonic() - status_said >= SAY_STATUS_EVERY_S:
                status_said = time.monotonic()
                self.status("starting", 0.0)  # this host's claim, for the others
            if not missing():
                break
            left = deadline - time.monotonic()
            if left <= 0:
                log.error("start-up timeout after %.0f s: still missing %s", timeout,
                          ", ".join(missing()))
                return False
            self.agents.wait_for(lambda _alive: not missing(), min(SAY_STATUS_EVERY_S, left))
            if missing() and time.monotonic() - said >= MISSING_EVERY_S:
                said = time.monotonic()
                log.info("still waiting (%.0f s left) for %s", deadline - time.monotonic(),
                         ", ".join(missing()))
                self.run_state("waiting", 0.0)  # for joiners that came after the first
        if self.sc.clock == "realtime":
            # The agents' own duplicate check runs after their tokens are up (see
            # TOKEN_SETTLE_S): a clock started before it ends would outrun the lease.
            settle = TOKEN_SETTLE_S + START_SLACK_S - (time.monotonic()
                                                       - self.agents.changed_at)
            if settle > 0:
                time.sleep(settle)  # a bounded wait for the agents' check, not a poll
        self.check_claims()
        others = sorted(self.claims.hosts() - {self.ident})
        if others:
            log.info("flying %s; the other hosts of the run: %s", self.flies,
                     ", ".join(f"{h} ({', '.join(sorted(self.claims.vehicles_of(h)))})"
                               for h in others))
        return True

    def check_claims(self) -> None:
        """feswarm.host.ownership.check_ownership: one host per vehicle and per id."""
        check_ownership(self.session, self.hosts, self.claims, self.swarm, self.ident)

    def peers(self) -> dict[str, wire.Status | None]:
        """The other live hosts of the run (bound to a vehicle), with their newest status."""
        alive = self.hosts.current()
        return {h: self.claims.status(h) for h in self.claims.hosts() - {self.ident}
                if h in alive}

    def agree_start(self, stop: threading.Event) -> float | None:
        """Realtime, the vehicles up: say so, and wait until every other host of the run is
        up too (feswarm.host.claims, ``run_start``); the run clock's zero (Unix time), or
        None if ``stop`` was set or the start-up timeout passed first."""
        self.up_wall = time.time()
        deadline = time.monotonic() + self.sc.timing.startup_timeout_s
        waiting_said = False
        while (start := run_start(self.up_wall, self.peers())) is None:
            if stop.is_set():
                return None
            if time.monotonic() > deadline:
                log.error("the other hosts of the run were not up within %.0f s: %s",
                          self.sc.timing.startup_timeout_s, ", ".join(
                              h for h, st in self.peers().items()
                              if st is None or st.up_wall is None))
                return None
            if not waiting_said:
                waiting_said = True
                log.info("up; waiting for %s to be up", ", ".join(sorted(self.peers())))
            self.status("starting", 0.0)
            self.claims.wait(qos.SAY_AGAIN_S)
        if start > time.time() + CLOCK_AHEAD_S:
            log.error("the run's clock would start %.1f s from now: the machines' clocks "
                      "disagree (synchronize them: NTP or PTP)", start - time.time())
            return None
        self.start_wall = start
        return start

    def end(self, t: float) -> None:
        """Say that the run is over (the status "done" with the final counters, then the run
        state), and again every qos.SAY_AGAIN_S until the monitors, having seen it, have
        gone (at most qos.LINGER_S): a message that ends a process is sent without
        blocking, and may be lost (feswarm.kernel.qos)."""
        def say() -> None:
            self.status("done", t)
            self.run_state("done", t)

        cut_off = [False]  # the router was lost while saying it: see a monitor again first

        def monitors_gone(timeout: float) -> bool:
            # Without a router nobody has heard "done", and a monitor that the outage cost
            # frames and safety actions asks this host's history when it is back (a
            # realtime run ticks on through a cut): stay for it, not leave with what only
            # this host holds. Back, the monitors' tokens come again before they can go.
            if not list(self.session.info.routers_zid()):
                cut_off[0] = True
                time.sleep(timeout)  # waiting for the router, within LINGER_S
                return False
            if cut_off[0]:
                cut_off[0] = not self.monitors.wait_for(bool, timeout)
                return False
            return self.monitors.wait_for(lambda alive: not alive, timeout)

        qos.say_until(say, monitors_gone)
