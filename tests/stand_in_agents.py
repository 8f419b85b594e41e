"""Stand-in agents for the bridge's radio tests and bench: one session holds the liveliness
token of every agent id given and answers each vehicle's newest pose with a setpoint at its
scenario's initial position, ``hz`` times a second. Many vehicles cost one process, not one
each: what is measured is the bridge and its links, not planners. At the host's "done" each
says its final Status "done", as a real agent does: the monitor waits for those (up to its
30 s) before it writes the run.

Run alone: ``python -m tests.stand_in_agents --scenario S --ids a01 a02 ... --connect EP``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.scenario import Scenario, load_scenario, resolve_scenario
from feswarm.kernel.session import ZenohOptions, client_config, open_session


class StandInAgents:
    def __init__(self, session: zenoh.Session, sc: Scenario, ids: list[str], hz: float = 20.0
                 ) -> None:
        self.session, self.sc, self.ids, self.period = session, sc, list(ids), 1.0 / hz
        self.rejects = wire.Rejects(logging.getLogger("stand-in-agents"))
        self.tick: dict[str, int] = {}
        self.seq = 0
        self.sent = 0
        self.stop = threading.Event()
        self._held: list = []
        self._pubs = {}
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.ended = threading.Event()  # the host's "done" came and was answered

    def __enter__(self) -> StandInAgents:
        s, swarm = self.session, self.sc.name
        for i in self.ids:
            self._held.append(s.liveliness().declare_token(wire.key_token(swarm, "agent", i, s)))
            self._pubs[i] = s.declare_publisher(wire.key_setpoint(swarm, i))
        # The frame of every pose of a tick: one message a tick, not one per vehicle.
        self._held.append(s.declare_subscriber(wire.key_space_frame(swarm), self._on_frame))
        self._held.append(s.declare_subscriber(wire.key_run(swarm), self._on_run))
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(2)
        for h in self._held + list(self._pubs.values()):
            h.undeclare()

    def _on_frame(self, sample: zenoh.Sample) -> None:
        frame = wire.decode(wire.Poses, sample.payload.to_bytes(), str(sample.key_expr),
                            self.rejects)
        if frame is not None:
            for p in frame.poses:
                self.tick[p.uav] = max(self.tick.get(p.uav, -1), frame.tick)

    def _on_run(self, sample: zenoh.Sample) -> None:
        run = wire.decode(wire.RunState, sample.payload.to_bytes(), str(sample.key_expr),
                          self.rejects)
        if run is None or run.phase != "done" or self.ended.is_set():
            return
        self.ended.set()
        for i in self.ids:
            self.seq += 1
            self.session.put(wire.key_status(self.sc.name, "agent", i), wire.encode(
                wire.Status(sender=i, seq=self.seq, t=run.t, role="agent", state="done")))

    def _run(self) -> None:
        while not self.stop.wait(self.period):
            for i in self.ids:
                if i in self.tick:
                    self.seq += 1
                    self._pubs[i].put(wire.encode(wire.Setpoint(
                        sender=i, seq=self.seq, t=0.0, tick=self.tick[i],
                        pos=tuple(self.sc.vehicle(i).initial), yaw=self.sc.vehicle(i).yaw)))
                    self.sent += 1


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--ids", nargs="+", required=True)
    ap.add_argument("--hz", type=float, default=20.0)
    ap.add_argument("--connect", required=True)
    args = ap.parse_args()
    sc = load_scenario(resolve_scenario(args.scenario) if "/" not in args.scenario
                       else args.scenario)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    with (open_session(client_config(ZenohOptions(endpoints=(args.connect,)))) as session,
          StandInAgents(session, sc, args.ids, args.hz)):
        print(f"stand-in agents {args.ids[0]}..{args.ids[-1]}: ready", flush=True)
        done.wait()


if __name__ == "__main__":
    main()
