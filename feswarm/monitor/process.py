"""The monitor process: records every pose (one frame per tick), and at the end of the run
evaluates the thesis' measure (Sec. 5.2) and writes ``summary.json``, ``timeseries.csv``
and the plots.

It is the only process that subscribes to every pose; it does so for evaluation only and
takes no part in the control loop.

One record across hosts: with several plants or bridges flying one swarm (feswarm.host.claims)
the monitor records each vehicle from the host that flies it, ends when every host of the
run has said "done" (or is gone: then the run counts as interrupted), and its summary holds
every host's status, counters and vehicles (``processes["bridge/<id>"]``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import zenoh

from feswarm.kernel import qos, wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.inbox import Members
from feswarm.kernel.joining import check_host_scenario, scenario_digest
from feswarm.kernel.procargs import add_scenario_arguments, begin_process
from feswarm.kernel.run_dirs import new_run_dir
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.session import add_zenoh_arguments, open_client, router_of
from feswarm.kernel.summary import MonitorReport, Report, Summary, write_monitor_report
from feswarm.monitor.assemble import agents_alive, assemble
from feswarm.monitor.checkpoint import Checkpoint
from feswarm.monitor.conflicts import conflict_note
from feswarm.monitor.history_fill import fill_from_history
from feswarm.monitor.recorder import Recorder
from feswarm.monitor.status import MonitorStatus
from feswarm.monitor.table import format_table

if TYPE_CHECKING:
    from feswarm.monitor.writer import RunRecord

log = logging.getLogger("monitor")

#: The wait for the live agents' final statuses ends as soon as they are in; on a crowded
#: machine 64 agents took more than 5 s after the end to send theirs.
FINAL_STATUS_TIMEOUT_S = 30.0
DRAIN_PERIOD_S = 0.05
PLANT_LOSS_GRACE_S = 3.0
#: How long a query of the hosts' history (feswarm.host.history) may take: after an outage,
#: and at the end, for every frame a queue dropped (a few thousand, on a crowded machine).
HISTORY_TIMEOUT_S = 5.0
FINAL_HISTORY_TIMEOUT_S = 30.0
#: Agents leave when the run is over; a token loss this close to the end may be that.
END_S = 0.5
#: Frames (one per tick): room for 100 s at 2000 ticks/s, far more than one drain period holds.
POSE_QUEUE_DEPTH = 200_000
#: Run states and statuses: far more than a drain period brings, even under a flood.
STATE_QUEUE_DEPTH = 65_536
#: The evaluation and the plots (scipy, matplotlib) take seconds to import on a busy machine,
#: and the plant waits for a monitor before its first tick: the monitor joins without them
#: and imports them beside the run (see ``import_writer_aside``).
WRITER = "feswarm.monitor.writer"
FIGURES = "feswarm.monitor.run_figures"


def import_writer_aside(plots: bool) -> None:
    """Start importing the writer (and the figures' module if ``plots``) in a thread; a
    later import of either waits for this one."""
    modules = [WRITER, FIGURES] if plots else [WRITER]

    def load() -> None:
        for name in modules:
            importlib.import_module(name)

    threading.Thread(target=load, name="import-writer", daemon=True).start()


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--id", default="monitor", help="this monitor's id (default: monitor)")
    p.add_argument("--out", default=None,
                   help="results folder (default: a new results/<scenario>/<UTC time>/, "
                        "linked as results/<scenario>/latest)")
    p.add_argument("--no-plots", action="store_true",
                   help="write no figures (summary.json and the CSVs only): saves matplotlib's "
                        "import and drawing, about 1.5 s of CPU per run")
    add_zenoh_arguments(p)


class Subscriptions:
    """The monitor's declarations: every pose, the run state, the statuses (deep channels,
    drained every DRAIN_PERIOD_S by ``drain``), the pose publishers' and the agents'
    liveliness, its own status (feswarm.monitor.status) and its own token. Each drain
    saves the ``checkpoint`` and says the status when they are due."""

    def __init__(self, session: zenoh.Session, sc: Scenario, rec: Recorder,
                 ident: str, checkpoint: Checkpoint) -> None:
        swarm = self.swarm = sc.name
        self.session, self.rec = session, rec
        self.checkpoint = checkpoint  # the record as it grows
        self.plants, self.agents = rec.plants, Members()
        # One frame of every vehicle's pose per tick, not one message per vehicle: the
        # vehicles' own keys then have no listener here, and a coverage plant skips them.
        self.poses = session.declare_subscriber(wire.key_space_frame(swarm),
                                                zenoh.handlers.FifoChannel(POSE_QUEUE_DEPTH))
        # Rings, not callbacks: zenoh-python puts a 256-deep queue in front of a Python
        # callback and drops what does not fit (a CI run lost one of 769 malformed statuses
        # the monitor should have counted), and each callback runs on a thread of its own,
        # so a "done" could overtake the status sent before it. The session's receive
        # thread fills the channels in arrival order; ``drain`` keeps the plant's order.
        ring = zenoh.handlers.RingChannel
        self.runs = session.declare_subscriber(wire.key_run(swarm), ring(STATE_QUEUE_DEPTH))
        self.faults = session.declare_subscriber(wire.key_fault(swarm), ring(STATE_QUEUE_DEPTH))
        self.statuses = session.declare_subscriber(wire.key_status(swarm),
                                                   ring(STATE_QUEUE_DEPTH))
        self.uav_statuses = session.declare_subscriber(wire.key_uav_status(swarm),
                                                       ring(STATE_QUEUE_DEPTH))
        live = session.liveliness()
        # Zenoh undeclares a subscriber or token when its handle is dropped: hold them.
        self.held: list[object] = [
            live.declare_subscriber(wire.key_alive(swarm, "agent"), self._on_agent(rec),
                                    history=True),
            *(live.declare_subscriber(wire.key_alive(swarm, role), self.plants.on_sample,
                                      history=True) for role in wire.POSE_PUBLISHERS)]
        # A record of another scenario's run would report the wrong settings: refuse to
        # join a host whose scenario differs (the token comes after the check).
        check_host_scenario(session, sc, self.plants, sc.timing.startup_timeout_s)
        taken_key = wire.key_taken(swarm, "monitor", ident)

        def on_taken_query(query: zenoh.Query) -> None:
            frames, tokens = rec.taken
            query.reply(taken_key, wire.encode(wire.Taken(
                sender=ident, seq=frames + tokens, t=rec.last_t, frames=frames, tokens=tokens)))

        self.held.append(session.declare_queryable(taken_key, on_taken_query))
        status_pub = session.declare_publisher(wire.key_status(swarm, "monitor", ident),
                                               **qos.STATE)
        self.held.append(status_pub)
        self.status = MonitorStatus(status_pub, ident, scenario_digest(sc), rec.rejects, rec)
        self.status.every()
        self.held.append(live.declare_token(wire.key_token(swarm, "monitor", ident, session)))

    def drain(self) -> None:
        self.rec.drain(self.statuses.handler, self.uav_statuses.handler, self.runs.handler,
                       self.poses.handler, self.faults.handler, self.router_up())
        if self.checkpoint.due():
            self.checkpoint.save(self.rec.held_for_good())
        self.status.every()

    def router_up(self) -> bool:
        return bool(list(self.session.info.routers_zid()))

    def _on_agent(self, rec: Recorder) -> Callable[[zenoh.Sample], None]:
        def on_agent_token(sample: zenoh.Sample) -> None:
            if self.agents.on_sample(sample):  # an impostor's token changes nothing
                rec.agent_tokens.on_sample(sample)
        return on_agent_token


def record(session: zenoh.Session, subs: Subscriptions) -> bool:
    """Record until the run's end (True), or until every host of the run is done or gone,
    one gone before its end (False)."""
    rec, plants = subs.rec, subs.plants
    router_lost = False
    while not drained_until(subs, rec.done.is_set, DRAIN_PERIOD_S):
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
            fill_from_history(rec, session, subs.swarm, HISTORY_TIMEOUT_S, frames=True)
        # A host's last RunState and its liveliness loss travel separately; give the
        # former a moment before calling its part of the run aborted.
        def gone() -> set[str]:
            return (rec.unfinished() & plants.seen) - plants.current()

        if gone() and not drained_until(subs, lambda: rec.done.is_set() or not gone(),
                                        PLANT_LOSS_GRACE_S):
            if not list(session.info.routers_zid()):
                continue
            for host in sorted(gone()):
                log.error("the plant or bridge %s is gone before its end%s", host,
                          "" if rec.unfinished() - {host} else
                          "; writing what was recorded")
                rec.host_gone(host)
            if not rec.unfinished():
                return False
    return not rec.hosts_gone


def drained_until(subs: Subscriptions, done: Callable[[], bool], timeout: float) -> bool:
    """Drain every DRAIN_PERIOD_S until ``done()`` (True) or ``timeout`` s (False)."""
    deadline = time.monotonic() + timeout
    while True:
        subs.drain()
        if done():
            return True
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        time.sleep(min(DRAIN_PERIOD_S, left))  # polling the channels, with a deadline


def wait_for_final_statuses(subs: Subscriptions) -> None:
    """Each live agent publishes a final status when it sees the end; wait for those
    (bounded). An agent that left on "done" may have had its token loss overtake the run's
    "done" here: wait for its status too, and its final "done" says it finished, not died.
    So for an agent whose token went after the end: its status may still be on its way."""
    rec, agents = subs.rec, subs.agents
    rec.tokens_through(subs.router_up())
    at_end = {u for t_e, u, up in rec.agent_events if not up and t_e >= rec.last_t - END_S}

    def all_in() -> bool:
        st = rec.statuses.snapshot()
        return all(f"agent/{i}" in st and st[f"agent/{i}"].state == "done"
                   for i in agents.current() | at_end | rec.left_after_done)

    drained_until(subs, all_in, FINAL_STATUS_TIMEOUT_S)


def write_run(sc: Scenario, rec: Recorder, out: Path, run: RunRecord, plots: bool) -> Summary:
    """Evaluate what was recorded and write the run's folder."""
    writer = importlib.import_module(WRITER)
    samples = rec.kept_samples()  # less the ticks two different frames came for
    seen = {uav for _, uav, _, _ in samples}
    missing = sorted(set(sc.ids) - seen)
    if seen and missing:
        # A bridge flying part of the swarm (a first flight with one Crazyflie): there is no
        # optimum to measure against, but the record and the safety events still count.
        log.warning("no pose of %s: the %s is not evaluated", missing, sc.kind)
        unevaluated: Summary = writer.write_unevaluated(sc, out, run, len(samples),
                                                        rec.last_positions(), missing)
        return unevaluated
    ticks, t, y = assemble(sc, samples, rec.claims.host_of)
    if len(t) == 0:
        log.error("no complete pose sample was recorded; nothing to evaluate")
        nothing: Summary = writer.write_unevaluated(sc, out, run, len(samples),
                                                    rec.last_positions(), missing)
        return nothing
    summary: Summary = writer.write_results(sc, out, run, ticks, t, y,
                                            agents_alive(sc, t, rec.agent_events), plots=plots)
    measure = summary.formation or summary.coverage
    if measure is not None:  # an evaluated run has one
        settle = ("not settled" if measure.settle_time_s is None
                  else f"settled {measure.settle_time_s:.2f} s after t_max")
        log.info("final error %.4f m, %s, %d samples; wrote %s",
                 measure.final_error_m, settle, summary.samples, out)
    return summary


def run_monitor(sc: Scenario, session: zenoh.Session, ident: str, out: Path,
                plots: bool = True) -> int:
    rejects = wire.Rejects(log)
    rec = Recorder(sc, rejects, Members())

    def summary_so_far() -> None:
        writer = importlib.import_module(WRITER)
        safety_events, reports = rec.events()
        run = writer.RunRecord(statuses=rec.statuses.snapshot(), own_rejects=rejects.total,
                               safety_events=safety_events, reports=reports, interrupted=True,
                               faults=rec.fault_events(),
                               router=router_of(session))
        final = rec.last_positions()
        writer.write_unevaluated(sc, out, run, len(rec.kept_samples()), final,
                                 sorted(set(sc.ids) - final.keys()))

    subs = Subscriptions(session, sc, rec, ident, Checkpoint(out, summary_so_far))
    import_writer_aside(plots)
    log.info("recording swarm %s; results go to %s", sc.name, out)
    wall0 = time.monotonic()
    status = ExitStatus.SUCCESS
    try:
        if not record(session, subs):
            status = ExitStatus.ERROR
        else:  # without a plant the agents end only after PLANT_GONE_S: not waited for
            wait_for_final_statuses(subs)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: what was recorded is still written
        log.warning("interrupted before the run ended; writing what was recorded")
        status = ExitStatus.INTERRUPTED
    subs.drain()
    rec.tokens_through(subs.router_up())
    fill_from_history(rec, session, sc.name, FINAL_HISTORY_TIMEOUT_S, frames=True)
    if any(rec.from_history.values()):
        log.info("from the hosts' history: %d frames and %d safety actions the "
                 "subscriptions had missed", rec.from_history["frames"],
                 rec.from_history["events"])
    rec.forget_finished_leaving(END_S)
    safety_events, reports = rec.events()
    note = conflict_note(rejects, rec.plants, subs.agents)
    if note:
        log.warning("%s", note)
        reports.append(Report(t_s=rec.last_t, sender=f"monitor/{ident}", note=note))
    writer = importlib.import_module(WRITER)
    run = writer.RunRecord(statuses=rec.statuses.snapshot(), own_rejects=rejects.total,
                           safety_events=safety_events, reports=reports,
                           interrupted=status != ExitStatus.SUCCESS, faults=rec.fault_events(),
                           router=router_of(session))
    summary = write_run(sc, rec, out, run, plots)
    # The table `feswarm run` prints, also for a monitor started by hand (its log's wall).
    print(format_table(summary, out, time.monotonic() - wall0), flush=True)
    write_monitor_report(out / "monitor.json", MonitorReport(
        wall_s=round(time.monotonic() - wall0, 3),
        frames_from_history=rec.from_history["frames"],
        events_from_history=rec.from_history["events"],
        frames_again=rec.frames.again,
        fault_detection_ms=rec.fault_detections()))
    subs.checkpoint.append(rec.held_for_good(end=True))
    subs.status.publish("done")
    if not summary.evaluated and len(summary.missing_vehicles) in (0, len(sc.ids)):
        return ExitStatus.ERROR  # nothing, or no complete sample, was recorded
    return status


def main(args: argparse.Namespace) -> int:
    sc, opts = begin_process("monitor", args.id, args)
    out = Path(args.out) if args.out else new_run_dir(Path("results") / sc.name)
    with open_client(opts) as session:
        return run_monitor(sc, session, args.id, out, plots=not args.no_plots)
