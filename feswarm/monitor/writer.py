"""What the monitor leaves in a run's folder: ``summary.json`` (one builder for every run,
evaluated or not), ``timeseries.csv`` (from the column spec of ``feswarm.kernel.columns``)
and the plots. The measure itself is computed by ``evaluation`` and ``coverage_eval``."""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np

from feswarm.control.assumptions import controller_checks
from feswarm.kernel import wire
from feswarm.kernel.assumptions import game_checks
from feswarm.kernel.certificate import Certificate, certificate
from feswarm.kernel.columns import coverage_columns, formation_columns
from feswarm.kernel.measures import CoverageMeasure, FormationMeasure
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.summary import (
    FaultEvent,
    FinalPosition,
    Region,
    Report,
    SafetyEvent,
    Summary,
    process_status,
    write_summary,
)
from feswarm.monitor.coverage_eval import coverage_series, coverage_summary
from feswarm.monitor.evaluation import formation_summary, tracking_errors

#: The figures' module (matplotlib), imported only by a run that draws them.
FIGURES = "feswarm.monitor.run_figures"


class RunRecord(msgspec.Struct, kw_only=True):
    """What the monitor knows of a run at its end, whatever the measure."""

    statuses: dict[str, wire.Status]
    own_rejects: int  # the monitor's own rejections
    safety_events: list[SafetyEvent]
    reports: list[Report]
    interrupted: bool
    faults: list[FaultEvent] = []  # the scripted faults, as their appliers said them
    router: Literal["open", "authenticated", "unknown"] = "unknown"  # session.router_of


def flown_by(sc: Scenario, statuses: Mapping[str, wire.Status]) -> dict[str, str]:
    """The local controller of each vehicle: as its plant's or bridge's fleet reported it,
    else as the scenario asks (a run whose host said nothing)."""
    said = {uav: c for st in statuses.values() if st.role in wire.POSE_PUBLISHERS
            for uav, c in st.controllers.items()}
    return {v.id: said.get(v.id, sc.controller_of(v)) for v in sc.vehicles}


def build_summary(sc: Scenario, rec: RunRecord, *, samples: int,
                  final: Mapping[str, Sequence[float]], missing: Sequence[str] = (),
                  formation: FormationMeasure | None = None,
                  coverage: CoverageMeasure | None = None,
                  recorded_s: float | None = None) -> Summary:
    """The summary of every run: ``final`` the last position per vehicle recorded, the
    measure if one was computed (``evaluated``), the run's clock at the last sample."""
    statuses = rec.statuses
    procs = {name: process_status(st)
             for name, st in sorted(statuses.items())}
    flown = flown_by(sc, statuses)
    kinds = set(flown.values())
    return Summary(
        scenario=sc.name, kind=sc.kind, clock=sc.clock,
        controller=kinds.pop() if len(kinds) == 1 else "mixed",
        duration_s=sc.duration_s, t_max_s=sc.t_max_s,
        evaluated=formation is not None or coverage is not None,
        interrupted=rec.interrupted, missing_vehicles=list(missing), samples=samples,
        recorded_s=recorded_s,
        rejected_messages=rec.own_rejects + sum(s.rejected for s in statuses.values()),
        region=Region(lo=list(sc.region.lo), hi=list(sc.region.hi)),
        final_positions=[FinalPosition(id=v.id, role=v.role, controller=flown[v.id],
                                       pos=[float(c) for c in final[v.id]])
                         for v in sc.vehicles if v.id in final],
        mpc_fallbacks=sum(p.host.mpc_fallbacks for name, p in procs.items()
                          if name.startswith("plant/") and p.host is not None),
        safety_events=rec.safety_events, reports=rec.reports,
        noise_std_m=sc.plant.noise_std_m, inner_loop=sc.plant.inner_loop,
        processes=procs,
        formation=formation, coverage=coverage,
        certificate=run_certificate(sc, procs, flown),
        faults=rec.faults, router=rec.router)


#: Certificates computed, by (scenario, a plant flew): a checkpoint every 2 s would
#: otherwise rebuild the controllers each time (46 ms with an MPC).
_CERTIFICATES: dict[tuple[bytes, bool], Certificate] = {}


def run_certificate(sc: Scenario, procs: Mapping[str, object],
                    flown: Mapping[str, str] | None = None) -> Certificate:
    """The scenario's static certificate: the local controllers' checks only if they flew
    it: a plant flew it, or a bridge in rates mode (its vehicles report the LQR or MPC:
    ``lqr+crazyflie-rate-loop``); in position mode the firmware's controller flies."""
    ours = any(name.startswith("plant/") for name in procs) or any(
        c.split("+", 1)[0] in ("lqr", "mpc") for c in (flown or {}).values()
        if "+" in c)
    key = (msgspec.msgpack.encode(sc), ours)
    if key not in _CERTIFICATES:
        checks = game_checks(sc) + (controller_checks(sc) if ours else [])
        _CERTIFICATES[key] = certificate(sc.name, checks, static_only=True)
    return _CERTIFICATES[key]


def write_unevaluated(sc: Scenario, out: Path, rec: RunRecord, samples: int,
                      final: Mapping[str, Sequence[float]], missing: Sequence[str]) -> Summary:
    """The summary of a run without a measure: part of the swarm flown, or nothing
    complete recorded."""
    out.mkdir(parents=True, exist_ok=True)
    summary = build_summary(sc, rec, samples=samples, final=final, missing=missing)
    write_summary(out / "summary.json", summary)
    return summary


def final_of(sc: Scenario, y: np.ndarray) -> dict[str, list[float]]:
    """Positions at the last complete sample, by vehicle: ``y`` (T, V, 3)."""
    return {v: y[-1, k].tolist() for k, v in enumerate(sc.ids)}


def write_results(sc: Scenario, out: Path, rec: RunRecord, ticks: np.ndarray, t: np.ndarray,
                  y: np.ndarray, alive: np.ndarray, *, plots: bool = True) -> Summary:
    """Evaluate the run (``y`` (T, V, 3) at ``ticks``, ``t``) and write its folder (its
    figures unless ``plots`` is False)."""
    out.mkdir(parents=True, exist_ok=True)
    if sc.kind == "coverage":
        return write_coverage_results(sc, out, rec, ticks, t, y, alive, plots=plots)
    nums, err = formation_summary(sc, t, y)
    _, h = tracking_errors(sc, y)
    measure = msgspec.convert({**nums, "followers": sc.followers}, FormationMeasure)
    summary = build_summary(sc, rec, samples=len(t), final=final_of(sc, y), formation=measure,
                            recorded_s=float(t[-1]))
    write_summary(out / "summary.json", summary)
    n = len(t)
    table = np.column_stack([ticks, t, y.reshape(n, -1), h.reshape(n, -1), err])
    formation_columns(sc.ids, sc.followers).write(out / "timeseries.csv", table.tolist())
    if plots:
        importlib.import_module(FIGURES).write_formation_figures(sc, out, t, y, h[-1], err)
    return summary


def inbound_pose_rates(sc: Scenario, statuses: Mapping[str, wire.Status]) -> dict[str, float]:
    """Neighbours' poses each agent received per second of the run (its final status)."""
    out = {}
    for v in sc.vehicles:
        st = statuses.get(f"agent/{v.id}")
        if st is not None and st.t > 0 and st.agent_counters is not None:
            out[v.id] = st.agent_counters.inbound_poses / st.t
    return out


def write_coverage_results(sc: Scenario, out: Path, rec: RunRecord, ticks: np.ndarray,
                           t: np.ndarray, y: np.ndarray, alive: np.ndarray, *,
                           plots: bool = True) -> Summary:
    series = coverage_series(sc, t, y, alive)
    rates = inbound_pose_rates(sc, rec.statuses)
    pose_hz = 1.0 / sc.planner.tau_s if sc.clock == "lockstep" else sc.plant.pose_rate_hz
    measure = msgspec.convert({
        **coverage_summary(sc, series),
        "inbound_pose_msgs_per_agent_per_s": (float(np.mean(list(rates.values())))
                                              if rates else None),
        "inbound_pose_msgs_per_s_by_agent": rates,
        "all_to_all_pose_msgs_per_agent_per_s": (len(sc.ids) - 1) * pose_hz}, CoverageMeasure)
    summary = build_summary(sc, rec, samples=len(t), final=final_of(sc, y), coverage=measure,
                            recorded_s=float(t[-1]))
    write_summary(out / "summary.json", summary)
    idx = series["index"]
    s = len(idx)
    table = np.column_stack([ticks[idx], t[idx], y[idx].reshape(s, -1),
                             series["truth"].reshape(s, -1), series["error"], series["gap"],
                             series["cost"]])
    coverage_columns(sc.ids, sc.coverage.dims).write(out / "timeseries.csv", table.tolist())
    if plots:
        importlib.import_module(FIGURES).write_coverage_figures(sc, out, series, t, y, alive)
    return summary
