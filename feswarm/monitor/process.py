"""The monitor process: records every pose, and at the end of the run evaluates the thesis'
measure (Sec. 5.2) and writes ``summary.json``, ``timeseries.csv`` and the plots.

It is the only process that subscribes to every pose; it does so for evaluation only and
takes no part in the control loop.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from feswarm.kernel import wire
from feswarm.monitor.coverage_eval import coverage_series, coverage_summary
from feswarm.monitor.coverage_plots import plot_cells, plot_cost
from feswarm.monitor.evaluation import formation_summary, tracking_errors
from feswarm.kernel.inbox import Latest, Members
from feswarm.monitor.plots import plot_tracking_error, plot_trajectories
from feswarm.kernel.procargs import (add_scenario_arguments, scenario_from_args, setup_logging,
                              unwind_on_sigterm)
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.session import add_zenoh_arguments, open_client

log = logging.getLogger("monitor")

FINAL_STATUS_TIMEOUT_S = 5.0
DRAIN_PERIOD_S = 0.05
PLANT_LOSS_GRACE_S = 3.0
#: Agents leave when the run is over; a token loss this close to the end may be that.
END_S = 0.5
#: Room for 20 s of 5 vehicles at 2000 ticks/s: far more than one drain period ever holds.
POSE_QUEUE_DEPTH = 200_000


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--id", default="monitor", help="this monitor's id (default: monitor)")
    p.add_argument("--out", default=None, help="results folder (default: results/<scenario>)")
    add_zenoh_arguments(p)


class Recorder:
    """Callback side: every decoded pose, the run state, and the newest status per process."""

    def __init__(self, sc: Scenario, rejects: wire.Rejects) -> None:
        self.ids = set(sc.ids)
        self.rejects = rejects
        self.samples: list[tuple[int, str, float, tuple[float, float, float]]] = []
        self.statuses: Latest[wire.Status] = Latest()
        self.safety_events: list[dict] = []
        #: (t, uav, alive?) per agent liveliness change, t the newest recorded pose time:
        #: coverage evaluates the survivors of a lost agent among themselves.
        self.agent_events: list[tuple[float, str, bool]] = []
        self.reports: list[dict] = []  # status notes: what a process had to tell
        self.done = threading.Event()
        self.progress = 0.0
        self.last_t = 0.0

    def drain_poses(self, channel) -> None:
        """Decode every pose queued in the subscriber's channel (main thread, in batches:
        the monitor stays off the control loop's critical path)."""
        while (sample := channel.try_recv()) is not None:
            got = wire.decode_for_uav(wire.Pose, sample.payload.to_bytes(),
                                      str(sample.key_expr), self.ids, self.rejects)
            if got is None:
                continue
            uav, pose = got
            self.samples.append((pose.tick, uav, pose.t, pose.pos))
            self.last_t = max(self.last_t, pose.t)

    def forget_finished_leaving(self, end_s: float) -> None:
        """Drop the token losses, in the run's last ``end_s``, of agents whose last status
        is "done": they finished (a killed agent never says "done")."""
        done = {name.split("/", 1)[1] for name, st in self.statuses.snapshot().items()
                if name.startswith("agent/") and st.state == "done"}
        self.agent_events = [e for e in self.agent_events
                             if e[2] or e[1] not in done or e[0] < self.last_t - end_s]

    def events(self) -> dict[str, list[dict]]:
        return {"safety_events": sorted(self.safety_events, key=lambda e: e["t_s"]),
                "reports": sorted(self.reports, key=lambda e: e["t_s"])}

    def on_agent_token(self, sample: zenoh.Sample) -> None:
        if self.done.is_set():
            return  # agents leaving because the run is over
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
        self.safety_events.append({"t_s": st.t, "uav": uav, "mode": st.mode,
                                   "reason": st.reason, "by": st.sender})

    def on_status(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        st = wire.decode(wire.Status, sample.payload.to_bytes(), key, self.rejects)
        if st is not None:
            self.statuses.put(f"{st.role}/{st.sender}", st)
            if st.note:
                self.reports.append({"t_s": st.t, "from": f"{st.role}/{st.sender}",
                                     "note": st.note})


def assemble(sc: Scenario, samples: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def common_summary(sc: Scenario, t, y, statuses: dict, own_rejects: int, wall_s: float,
                   events: dict[str, list[dict]]) -> dict:
    """What every kind of run reports, before and after its own measure."""
    rejected = own_rejects + sum(s.rejected for s in statuses.values())
    return {
        "scenario": sc.name,
        "kind": sc.kind,
        "controller": sc.controller_label,
        "clock": sc.clock,
        "duration_s": sc.duration_s,
        "t_max_s": sc.t_max_s,
        "evaluated": True,
        "samples": int(len(t)),
        "rejected_messages": int(rejected),
        "region": {"lo": list(sc.region.lo), "hi": list(sc.region.hi)},
        "final_positions": [
            {"id": v.id, "role": v.role, "controller": sc.controller_of(v),
             "pos": y[-1, k].tolist()}
            for k, v in enumerate(sc.vehicles)
        ],
        "mpc_fallbacks": sum(int(st.counters.get("mpc_fallbacks", 0))
                             for name, st in statuses.items() if name.startswith("plant/")),
        **events,  # safety_events (plant or bridge), reports (status notes)
        "noise_std_m": sc.plant.noise_std_m,
        "inner_loop": sc.plant.inner_loop,
        "monitor_wall_s": round(wall_s, 3),
        "processes": {name: {"state": s.state, "rejected": s.rejected, **s.counters}
                      for name, s in sorted(statuses.items())},
    }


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


def write_results(sc: Scenario, out: Path, ticks, t, y, statuses: dict, own_rejects: int,
                  wall_s: float, events: dict[str, list[dict]], alive: np.ndarray) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    if sc.kind == "coverage":
        return write_coverage_results(sc, out, ticks, t, y, statuses, own_rejects, wall_s,
                                      events, alive)
    nums, err = formation_summary(sc, t, y)
    _, h = tracking_errors(sc, y)
    summary = common_summary(sc, t, y, statuses, own_rejects, wall_s, events)
    summary.update(followers=sc.followers, **nums)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    with open(out / "timeseries.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["tick", "t_s"]
                   + [f"{v}_{a}_m" for v in sc.ids for a in "xyz"]
                   + [f"{f}_opt_{a}_m" for f in sc.followers for a in "xyz"]
                   + [f"{f}_error_m" for f in sc.followers])
        for n in range(len(t)):
            w.writerow([int(ticks[n]), f"{t[n]:.6f}"]
                       + [f"{c:.6f}" for c in y[n].ravel()]
                       + [f"{c:.6f}" for c in h[n].ravel()]
                       + [f"{e:.6f}" for e in err[n]])
    plot_trajectories(sc, y, h[-1], out / "trajectories.png")
    plot_tracking_error(sc, t, err, out / "tracking_error.png")
    return summary


def inbound_pose_rates(sc: Scenario, statuses: dict) -> dict[str, float]:
    """Neighbours' poses each agent received per second of the run (its final status)."""
    out = {}
    for v in sc.vehicles:
        st = statuses.get(f"agent/{v.id}")
        if st is not None and st.t > 0 and "inbound_poses" in st.counters:
            out[v.id] = st.counters["inbound_poses"] / st.t
    return out


def write_coverage_results(sc: Scenario, out: Path, ticks, t, y, statuses: dict,
                           own_rejects: int, wall_s: float, events: dict[str, list[dict]],
                           alive: np.ndarray) -> dict:
    series = coverage_series(sc, t, y, alive)
    summary = common_summary(sc, t, y, statuses, own_rejects, wall_s, events)
    summary.update(coverage_summary(sc, series))
    rates = inbound_pose_rates(sc, statuses)
    pose_hz = 1.0 / sc.planner.tau_s if sc.clock == "lockstep" else sc.plant.pose_rate_hz
    summary.update(
        inbound_pose_msgs_per_agent_per_s=(float(np.mean(list(rates.values())))
                                           if rates else None),
        inbound_pose_msgs_per_s_by_agent=rates,
        all_to_all_pose_msgs_per_agent_per_s=(len(sc.ids) - 1) * pose_hz)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    d = sc.coverage.dims
    idx = series["index"]
    with open(out / "timeseries.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["tick", "t_s"]
                   + [f"{v}_{a}_m" for v in sc.ids for a in "xyz"]
                   + [f"{v}_truth_{a}_m" for v in sc.ids for a in "xyz"[:d]]
                   + [f"{v}_error_m" for v in sc.ids]
                   + [f"{v}_centroid_gap_m" for v in sc.ids] + ["cost"])
        for n, k in enumerate(idx):
            w.writerow([int(ticks[k]), f"{t[k]:.6f}"]
                       + [f"{c:.6f}" for c in y[k].ravel()]
                       + [f"{c:.6f}" for c in series["truth"][n].ravel()]
                       + [f"{e:.6f}" for e in series["error"][n]]
                       + [f"{e:.6f}" for e in series["gap"][n]]
                       + [f"{series['cost'][n]:.8g}"])
    plot_tracking_error(sc, series["t"], series["error"], out / "tracking_error.png",
                        truth="ten Lloyd updates of the outputs", stop="demand stops")
    plot_cost(sc, series["t"], series["cost"], out / "cost.png")
    picks = sorted({0, int(np.searchsorted(t, sc.t_max_s / 2)),
                    int(np.searchsorted(t, sc.t_max_s)), len(t) - 1} & set(range(len(t))))
    plot_cells(sc, t, y, alive, picks, out / "cells.png")
    return summary


def write_unevaluated(sc: Scenario, out: Path, rec: Recorder, missing: list[str],
                      own_rejects: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    last: dict[str, list] = {}
    for _, uav, _, pos in rec.samples:
        last[uav] = list(pos)
    statuses = rec.statuses.snapshot()
    summary = {
        "scenario": sc.name, "controller": sc.controller_label, "clock": sc.clock,
        "duration_s": sc.duration_s, "evaluated": False, "missing_vehicles": missing,
        "final_error_m": None, "max_error_after_settle_m": None, "settle_time_s": None,
        "samples": len(rec.samples),
        "rejected_messages": own_rejects + sum(st.rejected for st in statuses.values()),
        "region": {"lo": list(sc.region.lo), "hi": list(sc.region.hi)},
        "final_positions": [{"id": v.id, "role": v.role, "pos": last[v.id]}
                            for v in sc.vehicles if v.id in last],
        **rec.events(),
        "processes": {name: {"state": st.state, "rejected": st.rejected, **st.counters}
                      for name, st in sorted(statuses.items())},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


def record(session: zenoh.Session, rec: Recorder, poses: zenoh.Subscriber,
           plants: Members) -> bool:
    """Record until the run's end (True), or until the plant or bridge is gone before it
    (False)."""
    router_lost = False
    while not rec.done.wait(DRAIN_PERIOD_S):
        rec.drain_poses(poses)
        if not list(session.info.routers_zid()):
            # Every token vanishes with the router; that is not the plant's death. Clients
            # reconnect by themselves: wait.
            if not router_lost:
                log.warning("lost the router; waiting for it to come back")
            router_lost = True
            continue
        if router_lost:
            log.info("router back")
            router_lost = False
            plants.wait_for(bool, PLANT_LOSS_GRACE_S)
        # The plant's last RunState and its liveliness loss travel separately; give the
        # former a moment before calling the run aborted.
        if plants.seen and not plants.current() and not rec.done.wait(PLANT_LOSS_GRACE_S):
            if not list(session.info.routers_zid()):
                continue
            log.error("the plant or bridge is gone before the run ended; writing what was "
                      "recorded")
            return False
    return True


def wait_for_final_statuses(rec: Recorder, agents: Members) -> None:
    """Each live agent publishes a final status when it sees the end; wait for those
    (bounded). An agent that left on "done" may have had its token loss overtake the run's
    "done" here: wait for its status too, and its final "done" says it finished, not died."""
    at_end = {u for t_e, u, up in rec.agent_events if not up and t_e >= rec.last_t - END_S}
    rec.statuses.wait_for(
        lambda st: all(f"agent/{i}" in st and st[f"agent/{i}"].state == "done"
                       for i in agents.current() | at_end),
        FINAL_STATUS_TIMEOUT_S)


def run_monitor(sc: Scenario, session: zenoh.Session, ident: str, out: Path) -> int:
    swarm = sc.name
    rejects = wire.Rejects(log)
    rec = Recorder(sc, rejects)
    plants = Members()
    # Zenoh undeclares a subscriber or token when its handle is dropped: hold them.
    held = []
    # A deep channel, drained every DRAIN_PERIOD_S, instead of a Python callback per pose.
    poses = session.declare_subscriber(wire.key_pose(swarm),
                                       zenoh.handlers.FifoChannel(POSE_QUEUE_DEPTH))
    held.append(poses)
    held.append(session.declare_subscriber(wire.key_run(swarm), rec.on_run))
    held.append(session.declare_subscriber(wire.key_status(swarm), rec.on_status))
    held.append(session.declare_subscriber(wire.key_uav_status(swarm), rec.on_uav_status))
    agents = Members()

    def on_agent_token(sample: zenoh.Sample) -> None:
        agents.on_sample(sample)
        rec.on_agent_token(sample)

    held.append(session.liveliness().declare_subscriber(wire.key_alive(swarm, "agent"),
                                                        on_agent_token, history=True))
    for role in wire.POSE_PUBLISHERS:
        held.append(session.liveliness().declare_subscriber(wire.key_alive(swarm, role),
                                                            plants.on_sample, history=True))
    held.append(session.liveliness().declare_token(wire.key_alive(swarm, "monitor", ident)))
    log.info("recording swarm %s; results go to %s", swarm, out)
    wall0 = time.monotonic()
    try:
        aborted = not record(session, rec, poses, plants)
        if not aborted:  # without a plant the agents end only after PLANT_GONE_S: not waited
            wait_for_final_statuses(rec, agents)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: what was recorded is still written
        log.warning("interrupted before the run ended; writing what was recorded")
        aborted = True
    rec.forget_finished_leaving(END_S)
    rec.drain_poses(poses)
    seen = {uav for _, uav, _, _ in rec.samples}
    if seen and seen != set(sc.ids):
        # A bridge flying part of the swarm (a first flight with one Crazyflie): there is no
        # optimum to measure against, but the record and the safety events still count.
        missing = sorted(set(sc.ids) - seen)
        log.warning("no pose of %s: the %s is not evaluated", missing, sc.kind)
        write_unevaluated(sc, out, rec, missing, rejects.total)
        return 1 if aborted else 0
    ticks, t, y = assemble(sc, rec.samples)
    if len(t) == 0:
        log.error("no complete pose sample was recorded; nothing to evaluate")
        return 1
    summary = write_results(sc, out, ticks, t, y, rec.statuses.snapshot(), rejects.total,
                            time.monotonic() - wall0, rec.events(),
                            agents_alive(sc, t, rec.agent_events))
    log.info("final error %.4f m, settle %s s, %d samples; wrote %s",
             summary["final_error_m"], summary["settle_time_s"], summary["samples"], out)
    return 1 if aborted else 0


def main(args: argparse.Namespace) -> int:
    setup_logging(f"monitor[{args.id}]")
    unwind_on_sigterm()
    sc = scenario_from_args(args)
    out = Path(args.out or Path("results") / sc.name)
    with open_client(args) as session:
        return run_monitor(sc, session, args.id, out)
