"""The results table ``feswarm run`` prints: every number from the monitor's summary."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from feswarm.kernel.results import CoverageMeasure, FormationMeasure, Summary
from feswarm.kernel.summary import SafetyEvent
from feswarm.kernel.wire import Cause, Mode

#: What a run's folder can hold, in the order the table names it.
RESULT_FILES = ("summary.json", "timeseries.csv", "poses.csv", "trajectories.png",
                "tracking_error.png", "cost.png", "cells.png", "logs/")


def results_line(out: Path) -> str:
    """The folder and what is in it (no figures after ``--no-plots``)."""
    present = [n for n in RESULT_FILES if (out / n.rstrip("/")).exists()]
    return f"results: {out}/ ({', '.join(present)})"


#: Modes that end a vehicle's flight before the run's end, as the table names them.
ENDED = {Mode.LAND: "landing", Mode.LANDED: "landed", Mode.LOST: "lost",
         Mode.REFUSED: "never took off"}
LATE_SHARE = 0.01  # realtime ticks started late beyond this share: the run is not as asked
KINDS_SHOWN = 4  # rejection kinds named in the table (all are in summary.json)


def simulated(s: Summary) -> str:
    """How much of the run's clock was flown: all of it, or where an interrupted run
    stopped."""
    if s.interrupted and s.recorded_s is not None:
        return f"{s.recorded_s:.1f} of {s.duration_s:.1f} s simulated"
    return f"{s.duration_s:.1f} s simulated"


def what_happened(s: Summary) -> list[str]:
    """The lines that say how the run went beyond its measure: realtime ticks started late,
    vehicles that stopped flying before the end and why, the scripted faults, and what was
    rejected, by kind."""
    rows = []
    if s.clock == "realtime":
        for name, p in s.processes.items():
            late = p.host.overruns if p.host is not None else 0
            if not late:
                continue
            share = late / s.samples if s.samples else 1.0
            rows.append(f"realtime: {name} started {late} ticks late"
                        + (f" ({100 * share:.1f} % of {s.samples} recorded)" if s.samples
                           else "")
                        + (": the machine did not keep up, so this is not the run the "
                           "scenario asks for" if share > LATE_SHARE else ""))
    first: dict[str, SafetyEvent] = {}
    for e in s.safety_events:
        if e.mode in ENDED and e.uav not in first:
            first[e.uav] = e
    rows += [f"{uav}: {ENDED[e.mode]} at t = {e.t_s:.2f} s ({e.reason})"
             for uav, e in first.items() if e.cause is not Cause.END_OF_RUN]
    for f in s.faults:
        at = "" if f.at_s is None else f" at t = {f.at_s:.2f} s"
        gone = ("" if f.token_lost_at_s is None
                else f", {f.target} seen gone at t = {f.token_lost_at_s:.2f} s")
        rows.append(f"fault {f.index}: {f.spec}{at}{gone}")
    kinds: Counter[str] = Counter()
    for p in s.processes.values():
        kinds.update(p.rejects)
    if kinds:
        named = ", ".join(f"{k} {n}" for k, n in kinds.most_common(KINDS_SHOWN))
        more = len(kinds) - KINDS_SHOWN
        rows.append(f"rejected by kind: {named}" + (f", and {more} more kinds" if more > 0
                                                     else "")
                    + " (processes.*.rejects in summary.json)")
    return rows


def format_coverage_table(s: Summary, m: CoverageMeasure, out: Path, wall: float) -> str:
    rows = [f"{s.scenario} · coverage {m.dims}D · {s.controller.upper()} · {s.clock} · "
            f"{simulated(s)} in {wall:.1f} s wall",
            "",
            f"{'agent':<10}{'final error [mm]':>18}{'settle time [s]':>17}"
            f"{'centroid gap [mm]':>19}{'inbound poses/s':>17}"]
    rates = m.inbound_pose_msgs_per_s_by_agent
    for a, d in m.per_agent.items():
        rate = f"{rates[a]:.0f}" if a in rates else "-"
        # Both are None together: an agent lost before the end (AgentMeasure).
        if d.final_error_m is None or d.final_centroid_gap_m is None:
            lost = f"agent lost at t = {d.lost_at_s:.2f} s"
            rows.append(f"{a:<10}{lost:>35}")
            continue
        settle = "not settled" if d.settle_time_s is None else f"{d.settle_time_s:.2f}"
        rows.append(f"{a:<10}{d.final_error_m * 1e3:>18.3f}{settle:>17}"
                    f"{d.final_centroid_gap_m * 1e3:>19.3f}{rate:>17}")
    settled = ("did not settle within 1 cm" if m.settle_time_s is None else
               f"within 1 cm {m.settle_time_s:.2f} s after the demand stopped "
               f"(t_max = {s.t_max_s} s)")
    mean_rate = m.inbound_pose_msgs_per_agent_per_s
    rows += ["",
             f"all agents: final error {m.final_error_m * 1e3:.3f} mm; {settled}",
             f"centroid gap {m.centroid_gap_m * 1e3:.3f} mm, final cost H {m.final_cost:.6g}",
             "inbound neighbour poses per agent: "
             + (f"{mean_rate:.0f}/s" if mean_rate is not None else "-")
             + f" (all-to-all would be {m.all_to_all_pose_msgs_per_agent_per_s:.0f}/s)",
             f"samples {s.samples}, rejected messages {s.rejected_messages}",
             results_line(out)]
    return "\n".join(rows)


def format_formation_table(s: Summary, m: FormationMeasure, out: Path, wall: float) -> str:
    rows = [f"{s.scenario} · {s.controller.upper()} · {s.clock} · "
            f"{simulated(s)} in {wall:.1f} s wall "
            f"(noise {s.noise_std_m * 1e3:.1f} mm)",
            "",
            f"{'follower':<10}{'final error [mm]':>18}{'settle time [s]':>17}"]

    def settle(v: float | None) -> str:
        return "not settled" if v is None else f"{v:.2f}"

    for f, d in m.per_follower.items():
        rows.append(f"{f:<10}{d.final_error_m * 1e3:>18.3f}{settle(d.settle_time_s):>17}")
    if m.settle_time_s is None:
        settled = "did not settle within 1 cm"
    else:
        # Settled means samples after the settling, so a max error over them (evaluation).
        after = ("-" if m.max_error_after_settle_m is None
                 else f"{m.max_error_after_settle_m * 1e3:.2f}")
        settled = (f"within 1 cm {m.settle_time_s:.2f} s after the masters stopped "
                   f"(t_max = {s.t_max_s} s), max error after that {after} mm")
    rows += ["",
             f"all followers: final error {m.final_error_m * 1e3:.3f} mm; {settled}",
             f"samples {s.samples}, rejected messages {s.rejected_messages}"
             + (f", MPC fallbacks {s.mpc_fallbacks}" if s.controller != "lqr" else ""),
             results_line(out)]
    return "\n".join(rows)


def format_table(s: Summary, out: Path, wall: float) -> str:
    """The results table of a run's summary; an unevaluated or interrupted run says so."""
    if s.coverage is not None:
        table = format_coverage_table(s, s.coverage, out, wall)
    elif s.formation is not None:
        table = format_formation_table(s, s.formation, out, wall)
    else:
        why = (f"no pose of {', '.join(s.missing_vehicles)}" if s.missing_vehicles
               else "no complete pose sample")
        table = (f"{s.scenario}: not evaluated ({why}); samples {s.samples}, rejected "
                 f"messages {s.rejected_messages}\n{results_line(out)}")
    if happened := what_happened(s):
        table += "\n" + "\n".join(happened)
    if s.interrupted:
        stop = "" if s.recorded_s is None else f" (stopped at t = {s.recorded_s:.2f} s)"
        table = (f"INTERRUPTED: the run did not reach its end{stop}; these are the numbers "
                 "of what was recorded\n" + table)
    if timeouts := lockstep_timeouts(s):
        table += ("\nNOT REPRODUCIBLE: " + ", ".join(f"{n} {what}" for what, n in timeouts)
                  + " (a process waited longer than timing.step_timeout_s, and the run went on "
                  "without what it waited for: this lockstep run depends on timing)")
    return table


def lockstep_timeouts(s: Summary) -> list[tuple[str, int]]:
    """The wall-clock timeouts a lockstep run counted (none in a reproducible one): the
    plant's step timeouts and the agents' waits, by what timed out."""
    if s.clock != "lockstep":
        return []
    steps = sum(p.host.step_timeouts for p in s.processes.values() if p.host)
    waits = sum(p.agent.waits_timed_out for p in s.processes.values() if p.agent)
    return [(what, n) for what, n in (("step timeouts of the plant", steps),
                                      ("waits of agents timed out", waits)) if n]


