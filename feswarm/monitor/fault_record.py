"""What the monitor knows of the run's scripted faults (feswarm.tools.faults): the newest
saying of each, by (applier, index) (``wire.Fault``), and when each agent's token went, by
this machine's clock: a kill's or pause's detection. Its ``events`` are the summary's
``faults``; its ``detections`` go to ``monitor.json``."""

from __future__ import annotations

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.summary import FaultEvent

#: How far before a fault's time a loss of its target may be dated and still be its loss [s]:
#: the monitor dates a loss by the newest frame it has taken.
END_LAG_S = 0.5
#: How far past a pause's end a loss of its target may be dated and still be the pause's [s]:
#: a loss while the process was stopped comes as soon as its lease runs out, dated by the
#: frame then; the monitor's frames may be a few ticks ahead of the applier's clock.
PAUSE_END_LAG_S = 0.1
#: Scripted faults kept, by (applier, index): more than a run's list holds (wire.Fault's
#: index is at most 4096).
FAULTS_KEPT = 4096

#: (t, uav, alive?) per agent liveliness change, t on the run's clock (the recorder's).
AgentEvent = tuple[float, str, bool]


class FaultRecord:
    """The faults heard, and the Unix time of every agent's token loss as it came."""

    def __init__(self, ids: set[str], rejects: wire.Rejects) -> None:
        self.ids = ids
        self.rejects = rejects
        self.faults: dict[tuple[str, int], wire.Fault] = {}
        self.token_loss_walls: list[tuple[float, str]] = []

    def token_lost(self, wall: float, agent: str) -> None:
        self.token_loss_walls.append((wall, agent))

    def on_fault(self, sample: zenoh.Sample) -> None:
        """A fault applier's saying of a fault: the newest per (applier, index) counts."""
        key = str(sample.key_expr)
        f = wire.decode(wire.Fault, sample.payload.to_bytes(), key, self.rejects)
        if f is None:
            return
        if f.sender != "run" and not (f.sender.startswith("fault-relay-")
                                      and f.sender.removeprefix("fault-relay-") in self.ids):
            # Only feswarm run and the relays it starts apply faults.
            self.rejects.reject("Fault: not from a fault applier", key,
                                f"`{f.sender}` applies no faults")
            return
        old = self.faults.get((f.sender, f.index))
        if old is None and len(self.faults) >= FAULTS_KEPT:
            self.rejects.reject("Fault: too many", key, f"more than {FAULTS_KEPT} faults")
            return
        if old is None or f.seq > old.seq:
            self.faults[(f.sender, f.index)] = f

    def loss(self, f: wire.Fault, agent_events: list[AgentEvent]
             ) -> tuple[float | None, float | None]:
        """A kill's or pause's target's first token loss dated on the run's clock at or
        after the fault (less END_LAG_S: a loss is dated by the newest frame taken, which may
        lag the applier's clock), a pause's no later than its end (plus PAUSE_END_LAG_S): the Unix
        time it came here, and its run-clock time (its entry in ``agent_events``). On the
        run's clock, not by wall clocks: a replay, or the applier's and the monitor's
        machines, must not change which loss it is. A loss after a pause ended is not the
        pause's (a router cut later took every token, the resumed agent's among them)."""
        if f.kind not in ("kill", "pause") or f.begin_t is None:
            return None, None
        dated = [t for t, uav, alive in agent_events if uav == f.target and not alive]
        walls = [w for w, uav in self.token_loss_walls if uav == f.target]
        n = next((k for k, t in enumerate(dated) if t >= f.begin_t - END_LAG_S), None)
        if n is None:
            return None, None
        if f.kind == "pause" and f.end_t is not None and dated[n] > f.end_t + PAUSE_END_LAG_S:
            return None, None
        return (walls[n] if n < len(walls) else None), dated[n]

    def detections(self, agent_events: list[AgentEvent]) -> dict[str, float]:
        """By fault index: the ms from a kill or pause to its target's token loss here (by
        the applier's wall clock and this machine's: none where the two disagree by more
        than a minute, as in a replay)."""
        out = {}
        for f in self.faults.values():
            lost_wall, _ = self.loss(f, agent_events)
            if lost_wall is not None and f.begin_wall is not None \
                    and 0 <= lost_wall - f.begin_wall <= 60:
                out[str(f.index)] = round((lost_wall - f.begin_wall) * 1e3, 3)
        return out

    def events(self, agent_events: list[AgentEvent]) -> list[FaultEvent]:
        """The faults by index, as their appliers said them last; a kill's or pause's with
        its target's token loss on the run's clock."""
        out = []
        for (by, _), f in sorted(self.faults.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            _, lost_t = self.loss(f, agent_events)
            out.append(FaultEvent(
                index=f.index, kind=f.kind, spec=f.spec, target=f.target, key=f.key, by=by,
                at_s=f.begin_t, until_s=f.end_t, applied_wall_s=f.begin_wall,
                ended_wall_s=f.end_wall, seen=f.seen, affected=f.affected,
                held_mean_ms=f.held_mean_ms, held_max_ms=f.held_max_ms,
                token_lost_at_s=lost_t, note=f.note))
        return out
