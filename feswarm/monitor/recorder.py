"""What the monitor records: every pose, the run state, the newest status per process and
the events of the run, as received and checked; and the arrays the measure is computed on.

Nothing here believes a message for what it says of itself alone (issue 12): a status
counts for the process its key names, the run ends on the plant's or bridge's own "done",
and a frame of poses counts only from a pose publisher, within the run's ticks and time,
in tick order (feswarm.kernel.order: a frame that lies about its tick is undone by the
next real one).

On an open router a sender field proves nothing (issue 25): what the record checks is
what a lie cannot know (two frames for one tick, a "done" its frames have not reached),
each counted and ignored: feswarm.monitor.conflicts.

Several hosts may fly one swarm (feswarm.host.claims): each vehicle is bound to the first
host whose own status claims it, and a frame's entry counts only from the host that flies
that vehicle (another host's entry for it is refused, counted). Each host's frames have
their own tick order and end; a frame from a host whose claim has not come yet is left to
that host's history (asked for at the end). The run is over when every host of the run has
said "done" on its own status key too, or is gone; the measure pairs the hosts' frames by
the run's clock, which they share (feswarm.monitor.assemble). The scripted faults heard are
kept by feswarm.monitor.fault_record."""

from __future__ import annotations

import logging
import threading
from typing import Protocol

import zenoh

from feswarm.host.claims import Claims
from feswarm.host.history import TickRanges
from feswarm.kernel import wire
from feswarm.kernel.clock import tick_count, tick_limit
from feswarm.kernel.inbox import Latest, Members
from feswarm.kernel.order import CounterOrder, Verdict, admit
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.summary import FaultEvent, Report, SafetyEvent
from feswarm.monitor.agent_tokens import AgentTokens
from feswarm.monitor.assemble import Sample, assemble  # noqa: F401 - assemble: re-exported
from feswarm.monitor.conflicts import FrameConflicts
from feswarm.monitor.fault_record import FaultRecord

log = logging.getLogger("monitor")


class Channel(Protocol):
    """A subscriber's channel (zenoh.handlers.FifoChannel, RingChannel), drained here."""

    def try_recv(self) -> zenoh.Sample | None: ...


class Recorder:
    """Every decoded pose, the run state, and the newest status per process; ``drain`` takes
    them from the subscribers' channels, on the monitor's main thread."""

    def __init__(self, sc: Scenario, rejects: wire.Rejects, plants: Members) -> None:
        self.ids = set(sc.ids)
        self.rejects = rejects
        self.plants = plants  # the pose publishers' tokens: who may say the run is done
        #: Who flies which vehicle, from the hosts' own statuses (feswarm.host.claims).
        self.claims = Claims(sc.ids, rejects)
        # A lockstep run has exactly its ticks; a realtime one ticks on while it lands.
        self.tick_limit = tick_count(sc) if sc.clock == "lockstep" else tick_limit(sc)
        #: Per host: its frames' tick order, and the ticks recorded.
        self.orders: dict[str, CounterOrder] = {}
        self.host_ticks: dict[str, set[int]] = {}
        #: Two different frames for one tick, per host, and the time of each host's frames,
        #: which its "done" is judged against (feswarm.monitor.conflicts).
        self.frames = FrameConflicts(rejects)
        #: Per host: a "done" from it, until its own status (on its own key) says so; then
        #: its end on the run's clock. Hosts gone before their end.
        self.done_claimed: dict[str, wire.RunState] = {}
        self.hosts_done: dict[str, float] = {}
        self.hosts_gone: set[str] = set()
        self.end_t: float | None = None  # the run's end on its clock, once it is done
        #: Frames from a host whose claim had not come: left to its history.
        self.deferred = 0
        self._events_seen: dict[tuple[str, str, int], wire.UavStatus] = {}  # (uav, by, seq)
        #: What the hosts' history brought that the subscriptions had not (feswarm.host.history).
        self.from_history = {"frames": 0, "events": 0}
        self.samples: list[Sample] = []
        #: Samples not yet in the checkpoint's file (feswarm.monitor.checkpoint).
        self.pending: list[Sample] = []
        self.statuses: Latest[wire.Status] = Latest()
        self.safety_events: list[SafetyEvent] = []
        #: (t, uav, alive?) per agent liveliness change, t the newest recorded pose time:
        #: coverage evaluates the survivors of a lost agent among themselves.
        self.agent_events: list[tuple[float, str, bool]] = []
        self.reports: list[Report] = []  # status notes: what a process had to tell
        #: The scripted faults heard, and every agent's token loss as it came (its list,
        #: shared: a fault's detection).
        self.fault_record = FaultRecord(self.ids, rejects)
        self.token_loss_walls = self.fault_record.token_loss_walls
        self.done = threading.Event()
        self.progress = 0.0
        self.last_t = 0.0
        #: The agents' token changes: taken by ``drain`` after the frames before them, so
        #: that a loss is dated by the newest frame then.
        self.agent_tokens = AgentTokens(self.fault_record)
        self.left_after_done = self.agent_tokens.left_after_done
        #: What the last complete ``drain`` had taken: frames and agents' token changes
        #: (``wire.Taken``: what a replay waits on before it changes a token).
        self.frames_taken = 0
        self.taken = (0, 0)

    def drain(self, statuses: Channel, uav_statuses: Channel, runs: Channel, poses: Channel,
              faults: Channel | None = None, router_up: bool = True) -> None:
        """Take what the subscribers' channels hold, in the order that keeps the plant's
        own order: its final status before its "done", and that before its last frames;
        then the agents' token changes that came meanwhile (let through once the router
        is known to have stayed: ``router_up``, feswarm.kernel.router_flaps)."""
        dones: list[zenoh.Sample] = []  # the hosts' statuses "done", judged after the frames
        for channel, on in ((uav_statuses, self.on_uav_status),
                            (statuses, lambda s: self.on_status(s, defer=dones)),
                            (faults, self.on_fault)):
            while channel is not None and (sample := channel.try_recv()) is not None:
                on(sample)
        # The frames before the "done"s: one is judged against the frames that came before
        # it (the host's last ones; a lie's time is beyond them). A frame after the end in
        # this batch is taken out again once the end is known (``check_done``).
        states = []
        while (sample := runs.try_recv()) is not None:
            states.append(sample)
        self.drain_poses(poses)
        for sample in dones:
            self.on_status(sample)
        for sample in states:
            self.on_run(sample)
        self.check_done()
        self.agent_tokens.take(self.last_t, self.done.is_set())
        self.agent_events += self.agent_tokens.release(router_up)
        self.taken = (self.frames_taken, self.agent_tokens.taken)

    def drain_poses(self, channel: Channel) -> None:
        """Decode every frame of poses queued in the subscriber's channel (main thread, in
        batches: the monitor stays off the control loop's critical path)."""
        while (sample := channel.try_recv()) is not None:
            self.frames_taken += 1
            key, data = str(sample.key_expr), sample.payload.to_bytes()
            frame = wire.decode(wire.Poses, data, key, self.rejects)
            if frame is None or self.frames.repeated(frame, data):
                continue
            if frame.sender not in self.plants.seen:
                self.rejects.reject("Poses: not from a pose publisher", key,
                                    f"`{frame.sender}` holds no plant or bridge token")
                continue
            host = frame.sender
            mine = self.claims.vehicles_of(host)
            if not mine:  # its claim is not in yet: its history keeps the frame
                self.deferred += 1
                continue
            end = self.hosts_done.get(host)
            if end is not None and frame.t > end + 1e-6:
                self.rejects.reject("Poses: after the end", key,
                                    f"t {frame.t} after `{host}`'s end at {end}")
                continue
            ticks = self.host_ticks.setdefault(host, set())
            order = self.order_of(host)
            book = self.frames
            if book.conflicted(host, frame.tick) or (
                    not order.judge(frame.tick).accepted and book.differs(host, frame)):
                book.conflict(host, frame, key)
                ticks.discard(frame.tick)
                continue
            verdict = admit(order, frame.tick, self.rejects, "Poses", key)
            if verdict.accepted:
                book.keep(host, frame, verdict)
            if verdict is Verdict.BACK:
                self.samples = [s for s in self.samples
                                if s[0] < frame.tick or s[1] not in mine]
                self.pending = [s for s in self.pending
                                if s[0] < frame.tick or s[1] not in mine]
                self.host_ticks[host] = ticks = {k for k in ticks if k < frame.tick}
            if verdict.accepted and frame.tick not in ticks:  # not from the history
                self.record_frame(frame, key, mine, data)

    def order_of(self, host: str) -> CounterOrder:
        order = self.orders.get(host)
        if order is None:
            order = self.orders[host] = CounterOrder(self.tick_limit)
        return order

    def record_frame(self, frame: wire.Poses, key: str, mine: set[str], data: bytes) -> None:
        self.host_ticks.setdefault(frame.sender, set()).add(frame.tick)
        self.frames.recorded(frame, data)
        for v in frame.poses:
            if v.uav not in self.ids:
                self.rejects.reject("Poses: unknown uav", key, f"no vehicle `{v.uav}` here")
                continue
            if v.uav not in mine:
                self.rejects.reject("Poses: another host's vehicle", key,
                                    f"`{frame.sender}` does not fly `{v.uav}` "
                                    f"(`{self.claims.host_of(v.uav)}` does)")
                continue
            self.samples.append((frame.tick, v.uav, frame.t, v.pos))
            self.pending.append((frame.tick, v.uav, frame.t, v.pos))
        self.last_t = max(self.last_t, frame.t)

    def held_for_good(self, *, end: bool = False) -> list[Sample]:
        """Take the pending samples that no later frame can undo (all of them at the
        ``end``): those of ticks no higher than the frames' floor (feswarm.kernel.order)."""
        if end:
            out, self.pending = self.pending, []
            return out
        floors = {h: o.floor for h, o in self.orders.items()}

        def held(s: Sample) -> bool:
            return s[0] <= floors.get(self.claims.host_of(s[1]) or "", -1)

        out = [s for s in self.pending if held(s)]
        if out:
            self.pending = [s for s in self.pending if not held(s)]
        return self.kept_samples(out)

    def missing_ticks(self, host: str) -> TickRanges:
        """The ticks of ``host`` not recorded, as ranges from tick 0: the gaps, and every
        tick after the newest recorded (open-ended: a realtime run's last tick is not known
        ahead)."""
        out: TickRanges = []
        nxt = 0
        # A conflicted tick is not asked for: two different frames came for it already.
        for k in sorted(self.host_ticks.get(host, set()) | self.frames.ticks(host)):
            if k > nxt:
                out.append((nxt, k - 1))
            nxt = k + 1
        return out + [(nxt, None)]

    def forget_finished_leaving(self, end_s: float) -> None:
        """Drop the token losses, in the run's last ``end_s``, of agents whose last status
        is "done": they finished (a killed agent never says "done")."""
        done = {name.split("/", 1)[1] for name, st in self.statuses.snapshot().items()
                if name.startswith("agent/") and st.state == "done"}
        self.agent_events = [e for e in self.agent_events
                             if e[2] or e[1] not in done or e[0] < self.last_t - end_s]

    def events(self) -> tuple[list[SafetyEvent], list[Report]]:
        """The safety events and the reports, in the run's time order."""
        return (sorted(self.safety_events, key=lambda e: e.t_s),
                sorted(self.reports, key=lambda e: e.t_s))

    def last_positions(self) -> dict[str, list[float]]:
        """Each vehicle's last recorded position (of those recorded at all)."""
        return {uav: list(pos) for _, uav, _, pos in self.kept_samples()}

    def kept_samples(self, samples: list[Sample] | None = None) -> list[Sample]:
        """``samples`` (default: all recorded) less those of ticks two different frames
        came for (feswarm.monitor.conflicts)."""
        return self.frames.without_conflicts(self.samples if samples is None else samples,
                                             self.claims.host_of)

    @property
    def tokens_taken(self) -> int:
        return self.agent_tokens.taken

    def tokens_through(self, router_up: bool) -> None:
        """Every agent's token change held so far let through (the run's end)."""
        self.agent_events += self.agent_tokens.release(router_up, end=True)

    def on_run(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        run = wire.decode(wire.RunState, sample.payload.to_bytes(), key, self.rejects)
        if run is None:
            return
        if run.sender not in self.plants.seen:
            self.rejects.reject("RunState: not from a pose publisher", key,
                                f"`{run.sender}` holds no plant or bridge token")
            return
        self.progress = run.t
        claimed = self.done_claimed.get(run.sender)
        if run.phase == "done":
            if self.frames.reached_in_time("RunState", run.sender, run.t, key):
                self.done_claimed[run.sender] = run
        elif claimed is not None and run.sender not in self.hosts_done:
            # The plant runs on: the "done" before was not its own.
            self.rejects.reject("RunState: done before the plant's own", key,
                                f"`done` at t = {claimed.t}, then `{run.phase}` "
                                f"at t = {run.t}")
            del self.done_claimed[run.sender]

    def hosts_of_run(self) -> set[str]:
        """The hosts the run's end waits for: those bound to a vehicle (feswarm.host.claims);
        without any claim (an older host), every pose publisher seen."""
        return self.claims.hosts() or set(self.plants.seen)

    def unfinished(self) -> set[str]:
        """The hosts of the run that have neither said "done" nor gone."""
        return self.hosts_of_run() - set(self.hosts_done) - self.hosts_gone

    def host_gone(self, host: str) -> None:
        """``host`` is gone before its end (its token lost for good): not waited for."""
        self.hosts_gone.add(host)
        self.check_done()

    def check_done(self) -> None:
        """A host is done once it said so on ``run`` and on its own status key too (which
        access control gives to it alone; it sends that status first). The run is over once
        every host of the run is done or gone, and at least one is done; its end is the
        latest host's."""
        if self.done.is_set():
            return
        for host, run in list(self.done_claimed.items()):
            if host in self.hosts_done:
                continue
            own = [self.statuses.get(f"{role}/{host}") for role in wire.POSE_PUBLISHERS]
            if any(st is not None and st.state == "done" for st in own):
                self.hosts_done[host] = run.t
                self.drop_after(host, run.t)
        if self.hosts_done and not self.unfinished():
            self.end_t = max(self.hosts_done.values())
            self.done.set()

    def drop_after(self, host: str, end: float) -> None:
        """Take out ``host``'s samples after its ``end`` (frames taken in the drain its
        "done" came in, after it: not its own)."""
        mine = self.claims.vehicles_of(host)

        def after(s: Sample) -> bool:
            return s[2] > end + 1e-6 and s[1] in mine

        if any(after(s) for s in self.pending):
            self.samples = [s for s in self.samples if not after(s)]
            self.pending = [s for s in self.pending if not after(s)]

    def on_uav_status(self, sample: zenoh.Sample) -> bool:
        """Record a safety action once (the host's history brings it again); whether it was
        new."""
        got = wire.decode_for_uav(wire.UavStatus, sample.payload.to_bytes(),
                                  str(sample.key_expr), self.ids, self.rejects)
        if got is None:
            return False
        uav, st = got
        host = self.claims.host_of(uav)
        if host is not None and st.sender != host:
            self.rejects.reject("UavStatus: another host's vehicle", str(sample.key_expr),
                                f"`{st.sender}` does not fly `{uav}` (`{host}` does)")
            return False
        seen = self._events_seen.get((uav, st.sender, st.seq))
        if seen is not None:  # the history's copy; a different one is a conflict
            if seen != st:
                self.rejects.reject("UavStatus: conflict", str(sample.key_expr),
                                    f"`{st.sender}`'s action {st.seq} on `{uav}` came twice, "
                                    "different: the first kept")
            return False
        self._events_seen[(uav, st.sender, st.seq)] = st
        self.safety_events.append(SafetyEvent(t_s=st.t, uav=uav, mode=st.mode,
                                              reason=st.reason, by=st.sender,
                                              cause=st.cause))
        return True

    def on_status(self, sample: zenoh.Sample, defer: list[zenoh.Sample] | None = None) -> None:
        """A status, for the process its key names; a host's "done" only at a time its
        frames have reached (``defer``: put there instead, to be judged after them)."""
        key = str(sample.key_expr)
        st = wire.decode(wire.Status, sample.payload.to_bytes(), key, self.rejects)
        if st is not None and st.role == "monitor":
            return  # a monitor's own (feswarm.monitor.status): not part of the run
        if (defer is not None and st is not None and st.state == "done"
                and st.role in wire.POSE_PUBLISHERS):
            defer.append(sample)
            return
        if st is not None and not wire.status_from_its_sender(key, st):
            self.rejects.reject("Status: wrong sender", key,
                                f"`{st.role}/{st.sender}` may not report on this key")
        elif st is not None and (st.role not in wire.POSE_PUBLISHERS or st.state != "done"
                                 or self.frames.reached_in_time("Status", st.sender, st.t,
                                                                key)):
            name = f"{st.role}/{st.sender}"
            last = self.statuses.get(name)
            if st.state == "done" and last is not None and last.state == "done":
                # Its counters at its end: a process says "done" again until its listeners
                # have gone, each time with its CPU time since; the first is the run's
                # (and a summary then does not depend on when the monitor wrote it).
                return
            self.statuses.put(name, st)
            if st.role in wire.POSE_PUBLISHERS:
                self.claims.take(key, st)
            if st.note:
                self.reports.append(Report(t_s=st.t, sender=f"{st.role}/{st.sender}",
                                           note=st.note))

    def on_fault(self, sample: zenoh.Sample) -> None:
        self.fault_record.on_fault(sample)

    def fault_events(self) -> list[FaultEvent]:
        return self.fault_record.events(self.agent_events)

    def fault_detections(self) -> dict[str, float]:
        return self.fault_record.detections(self.agent_events)
