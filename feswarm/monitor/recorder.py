"""The monitor's callback side: every pose, the run state, the newest status per process and
the events of the run, as received; and the arrays the measure is computed on."""

from __future__ import annotations

import logging
import threading

import numpy as np
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.inbox import Latest
from feswarm.kernel.results import Report, SafetyEvent
from feswarm.kernel.scenario import Scenario

log = logging.getLogger("monitor")

#: (tick, uav, t, pos) of one recorded pose.
Sample = tuple[int, str, float, tuple[float, float, float]]


class Recorder:
    """Callback side: every decoded pose, the run state, and the newest status per process."""

    def __init__(self, sc: Scenario, rejects: wire.Rejects) -> None:
        self.ids = set(sc.ids)
        self.rejects = rejects
        self.samples: list[Sample] = []
        self.statuses: Latest[wire.Status] = Latest()
        self.safety_events: list[SafetyEvent] = []
        #: (t, uav, alive?) per agent liveliness change, t the newest recorded pose time:
        #: coverage evaluates the survivors of a lost agent among themselves.
        self.agent_events: list[tuple[float, str, bool]] = []
        self.reports: list[Report] = []  # status notes: what a process had to tell
        self.done = threading.Event()
        #: Agents whose token went after the run's end: they finished (an agent leaves only
        #: then), and their final status may still be on its way (a token loss can
        #: overtake a status in the router).
        self.left_after_done: set[str] = set()
        self.progress = 0.0
        self.last_t = 0.0

    def drain_poses(self, channel) -> None:
        """Decode every frame of poses queued in the subscriber's channel (main thread, in
        batches: the monitor stays off the control loop's critical path)."""
        while (sample := channel.try_recv()) is not None:
            key = str(sample.key_expr)
            frame = wire.decode(wire.Poses, sample.payload.to_bytes(), key, self.rejects)
            if frame is None:
                continue
            for v in frame.poses:
                if v.uav not in self.ids:
                    self.rejects.reject("Poses: unknown uav", key, f"no vehicle `{v.uav}` here")
                    continue
                self.samples.append((frame.tick, v.uav, frame.t, v.pos))
            self.last_t = max(self.last_t, frame.t)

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
        return {uav: list(pos) for _, uav, _, pos in self.samples}

    def on_agent_token(self, sample: zenoh.Sample) -> None:
        if self.done.is_set():  # agents leaving because the run is over
            if sample.kind == zenoh.SampleKind.DELETE:
                self.left_after_done.add(wire.last_chunk(str(sample.key_expr)))
            return
        self.agent_events.append((self.last_t, wire.last_chunk(str(sample.key_expr)),
                                  sample.kind == zenoh.SampleKind.PUT))

    def on_run(self, sample: zenoh.Sample) -> None:
        run = wire.decode(wire.RunState, sample.payload.to_bytes(), str(sample.key_expr),
                          self.rejects)
        if run is None:
            return
        self.progress = run.t
        if run.phase == "done":
            self.done.set()

    def on_uav_status(self, sample: zenoh.Sample) -> None:
        got = wire.decode_for_uav(wire.UavStatus, sample.payload.to_bytes(),
                                  str(sample.key_expr), self.ids, self.rejects)
        if got is None:
            return
        uav, st = got
        self.safety_events.append(SafetyEvent(t_s=st.t, uav=uav, mode=st.mode,
                                              reason=st.reason, by=st.sender,
                                              cause=st.cause))

    def on_status(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        st = wire.decode(wire.Status, sample.payload.to_bytes(), key, self.rejects)
        if st is not None and not wire.status_from_its_sender(key, st):
            self.rejects.reject("Status: wrong sender", key,
                                f"`{st.role}/{st.sender}` may not report on this key")
        elif st is not None:
            self.statuses.put(f"{st.role}/{st.sender}", st)
            if st.note:
                self.reports.append(Report(t_s=st.t, sender=f"{st.role}/{st.sender}",
                                           note=st.note))


def assemble(sc: Scenario, samples: list[Sample]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ticks at which every vehicle was measured: (ticks (T,), t (T,), y (T, V, 3))."""
    index = {v: k for k, v in enumerate(sc.ids)}
    by_tick: dict[int, dict] = {}
    times: dict[int, float] = {}
    for tick, uav, t, pos in samples:
        by_tick.setdefault(tick, {})[uav] = pos
        times[tick] = t
    full = sorted(k for k, row in by_tick.items() if len(row) == len(index))
    if len(full) < len(by_tick):
        log.warning("%d of %d ticks lack some vehicle's pose and are left out",
                    len(by_tick) - len(full), len(by_tick))
    if by_tick:
        log.info("recorded ticks %d..%d", min(by_tick), max(by_tick))
    y = np.empty((len(full), len(index), 3))
    for n, k in enumerate(full):
        for uav, pos in by_tick[k].items():
            y[n, index[uav]] = pos
    return np.array(full, dtype=int), np.array([times[k] for k in full]), y


def agents_alive(sc: Scenario, t: np.ndarray, events: list[tuple[float, str, bool]]
                 ) -> np.ndarray:
    """(T, N) whether vehicle n's agent was alive at sample t[k], from the liveliness
    events in arrival order (alive until its first loss; the last event at a time wins)."""
    index = {v: n for n, v in enumerate(sc.ids)}
    alive = np.ones((len(t), len(index)), dtype=bool)
    for t_e, uav, up in events:  # later events overwrite earlier ones from their time on
        if uav in index:
            alive[t >= t_e, index[uav]] = up
    return alive
