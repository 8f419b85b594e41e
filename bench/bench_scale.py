"""Scale benchmark: cost per tick and per agent step against N, beside the messaging floor.

For formation chains (2 masters, n followers on a path) and coverage swarms (2D and 3D) of N
vehicles it writes each scenario (bench/scale_scenarios.py) to TOML, runs it with
``feswarm run`` as a user would (one OS process per agent, the plant, the monitor), and
reads the run's ``summary.json``:

- ms per tick: the plant's lockstep loop, first tick to last (``wall_ms``), per tick;
- CPU per agent step: the CPU of the agent's loop per step, median over the agents: its
  ``loop_cpu_ms`` counter where it keeps one, else its ``cpu_ms`` less what it had spent
  when its loop began (the benchmark records every status through the run's router,
  bench/scale_status.py; an agent publishes ``starting`` as its loop begins). The whole
  process' ``cpu_ms / steps`` is in scale.json as ``agent_cpu_ms_per_step_process``;
- plant CPU per tick (``loop_cpu_ms``, or from its first tick's status the same way) and
  physics per tick (``physics_ms``);
- messages per agent per tick (in / out) and plant puts per tick, where the summary counts
  them ("n/a" where it does not);
- realtime: overruns and holds; every run: step timeouts and router outages;
- peak resident memory (``rss_peak_kb``): the median agent against the floor's agent, the
  agents summed, the plant and the monitor (its status, recorded through the router);
- the result: formation, the worst follower's final error against the optimum (4.6) the
  monitor computes, and the spacing along the chain; coverage, the centroid gap and error.

The floor (bench/scale_floor.py) is measured in the same invocation at the same N, just
before the first run at that N: N minimal agent processes that receive a pose on a FIFO
channel, decode it, encode and put an answer, and a minimal host that publishes N poses per
tick and waits for N answers, through one router. It prints a markdown table and writes
``scale.png`` (cost against N, real against floor), ``scale.md`` and ``scale.json`` in
``--out``.

    .venv/bin/python bench/bench_scale.py [--sizes 5,10,...] [--kinds formation,coverage]
        [--clock lockstep,realtime] [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import msgspec
import numpy as np

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
sys.path.insert(0, str(BENCH))

from scale_floor import measure_floor  # noqa: E402
from scale_scenarios import TAU_S, chain_duration_s, chain_order, coverage_swarm, formation_chain  # noqa: E402
from scale_status import StatusRecorder, recording  # noqa: E402

from feswarm.kernel.results import ProcessStatus, Summary, read_summary  # noqa: E402
from feswarm.tools.run import free_local_endpoint  # noqa: E402

FORMATION_SIZES = (5, 10, 18, 34, 66)
COVERAGE_2D_SIZES = (4, 16, 36, 64)
COVERAGE_3D_SIZES = (4, 16)
#: Simulated seconds of a coverage run: long enough for the centroid gap to close below 1 cm
#: from the jittered grid (bench/scale_scenarios.py). Centralized Lloyd from these starts
#: needs 8 (N = 16), 32 (36) and 44 (64) updates to a 1 cm gap; with the vehicles' lag the
#: run takes about 0.36 s per update (16 agents: below 1 cm at 2.9 s), plus a margin.
COVERAGE_DURATION_S = {2: {4: 3.0, 16: 6.0, 36: 14.0, 64: 20.0}, 3: {4: 3.0, 16: 6.0}}


def coverage_duration_s(n: int, dims: int) -> float:
    """The table's duration for the smallest listed N >= n; beyond the largest, its
    duration grown in proportion to N."""
    table = COVERAGE_DURATION_S[dims]
    above = [k for k in sorted(table) if k >= n]
    top = max(table)
    return table[above[0]] if above else math.ceil(table[top] * n / top)


#: Realtime runs: the wall clock is the run's, so only sizes the machine may keep up with
#: (unless --sizes names others).
REALTIME_MAX_N = {"formation": 34, "coverage 2D": 16, "coverage 3D": 4}
REALTIME_DURATION_S = 3.0
QUICK = {"formation": (5,), "coverage2": (4,), "coverage3": (4,), "duration_s": 0.5,
         "floor_ticks": 200}
FLOOR_TICKS = 600
RUN_TIMEOUT_S = 3600.0

#: Message counters: (agent in, agent out, plant puts), the first of each tuple that the
#: summary holds. Other work adds them; absent ones print "n/a".
AGENT_IN = ("msgs_in", "messages_in", "msgs_received", "received", "inbound_msgs")
AGENT_OUT = ("msgs_out", "messages_out", "msgs_sent", "puts", "sent", "outbound_msgs")
PLANT_PUTS = ("pose_puts", "puts", "msgs_out", "messages_out", "msgs_sent")


@dataclass
class Case:
    kind: str  # "formation" or "coverage"
    dims: int  # coverage: 2 or 3; formation: 3
    n: int  # vehicles, one agent process each
    clock: str
    duration_s: float
    components: int = 1  # coverage: the demand's Gaussians (scale_scenarios.demand_components)

    @property
    def label(self) -> str:
        if self.kind == "formation":
            return "formation"
        k = f", {self.components} components" if self.components > 1 else ""
        return f"coverage {self.dims}D{k}"

    @property
    def name(self) -> str:
        if self.kind == "formation":
            return f"chain{self.n}"
        k = f"k{self.components}" if self.components > 1 else ""
        return f"cov{self.dims}d{self.n}{k}"

    def toml(self) -> str:
        if self.kind == "formation":
            return formation_chain(self.n, self.duration_s, self.name)
        return coverage_swarm(self.n, self.dims, self.duration_s, self.name, self.components)


@dataclass
class Row:
    case: Case
    ok: bool
    exit_code: int
    wall_s: float  # the whole command
    ticks: int = 0
    ms_per_tick: float | None = None
    agent_cpu_ms_per_step: float | None = None
    agent_cpu_ms_per_step_process: float | None = None  # start-up included
    loop_cpu_missing: int = 0  # processes whose loop start the recorder missed
    plant_cpu_ms_per_tick: float | None = None
    physics_ms_per_tick: float | None = None
    msgs_in_per_agent_tick: float | None = None
    msgs_out_per_agent_tick: float | None = None
    plant_puts_per_tick: float | None = None
    overruns: int | None = None
    holds: int = 0
    step_timeouts: int = 0
    router_outages: int = 0
    agents_short: int = 0  # agents that stepped fewer times than there were ticks
    final_error_m: float | None = None
    centroid_gap_m: float | None = None
    spacing_m: float | None = None
    spacing_spread_m: float | None = None  # max - min of the spacings along the chain
    #: Peak resident memory [MB] (each process' ``rss_peak_kb`` at its last status): the
    #: median agent, the agents summed, the plant and the monitor.
    agent_rss_mb: float | None = None
    agents_rss_sum_mb: float | None = None
    plant_rss_mb: float | None = None
    monitor_rss_mb: float | None = None
    floor: dict = field(default_factory=dict)


def counters(ps: ProcessStatus) -> dict[str, int]:
    """Every counter of a process, typed and not yet typed, by name."""
    typed = ps.agent if ps.agent is not None else ps.host
    return {**(msgspec.structs.asdict(typed) if typed is not None else {}), **ps.unknown}


def first(cs: dict[str, int], names: tuple[str, ...]) -> int | None:
    return next((cs[k] for k in names if k in cs), None)


def agents_of(s: Summary) -> dict[str, ProcessStatus]:
    return {k.split("/", 1)[1]: p for k, p in s.processes.items() if k.startswith("agent/")}


def plant_id(s: Summary) -> str | None:
    return next((k.split("/", 1)[1] for k in s.processes if k.startswith("plant/")), None)


def plant_of(s: Summary) -> ProcessStatus | None:
    return s.processes.get(f"plant/{plant_id(s)}")


def run_feswarm(case: Case, workdir: Path) -> tuple[int, float, Path, StatusRecorder | None]:
    """``feswarm run`` of the case's scenario, its statuses recorded through its router; its
    exit code, wall time, results folder and the recorder (None if it never listened)."""
    workdir.mkdir(parents=True, exist_ok=True)
    path = workdir / f"{case.name}.toml"
    path.write_text(case.toml())
    out = workdir / f"{case.name}-{case.clock}"
    out.mkdir(parents=True, exist_ok=True)
    endpoint = free_local_endpoint()
    cmd = [sys.executable, "-m", "feswarm", "run", str(path), "--out", str(out),
           "--no-progress", "--clock", case.clock, "--listen", endpoint]
    t0 = time.monotonic()
    with open(out / "run.log", "w") as log:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        rec = None
        try:
            rec = recording(endpoint, case.name, alive=lambda: proc.poll() is None)
            code = proc.wait(timeout=RUN_TIMEOUT_S)
        finally:
            if rec is not None:
                rec[0].close()
            if proc.poll() is None:
                proc.terminate()  # feswarm run stops its children on SIGTERM
                proc.wait()
    return code, time.monotonic() - t0, out, rec[1] if rec is not None else None


def chain_spacing(s: Summary, n: int) -> tuple[float, float]:
    """Mean spacing along the chain and its spread (max - min) at the end [m]."""
    pos = {p.id: np.array(p.pos) for p in s.final_positions}
    order = chain_order(n)
    d = [float(np.linalg.norm(pos[b] - pos[a])) for a, b in zip(order, order[1:])]
    return float(np.mean(d)), max(d) - min(d)


def loop_cpu(cs: dict[str, int], rec: StatusRecorder | None, who: str) -> int | None:
    """CPU of a process' loop [ms]: its own ``loop_cpu_ms`` counter where it keeps one, else
    its final ``cpu_ms`` less the one its loop started with (the recorded statuses), else
    None (not known)."""
    if cs.get("loop_cpu_ms"):
        return cs["loop_cpu_ms"]
    recorded = rec.loop_counters(who) if rec is not None else None
    return recorded.get("cpu_ms") if recorded is not None else None  # None: never reported


def per(num: int | None, den: int) -> float | None:
    return None if num is None or den <= 0 else num / den


def measure(case: Case, workdir: Path) -> Row:
    code, wall, out, rec = run_feswarm(case, workdir)
    row = Row(case=case, ok=code == 0, exit_code=code, wall_s=wall,
              ticks=round(case.duration_s / TAU_S))
    if not (out / "summary.json").is_file():
        row.ok = False
        return row
    s = read_summary(out)
    agents = {a: counters(p) for a, p in agents_of(s).items()}
    loops = {a: loop_cpu(c, rec, f"agent/{a}") for a, c in agents.items()}
    row.loop_cpu_missing = sum(1 for a in agents if loops[a] is None)
    steps = {a: c["steps"] for a, c in agents.items() if c.get("steps")}
    if steps:
        # The loop's CPU where it is known; else the whole process' (start-up too).
        row.agent_cpu_ms_per_step = statistics.median(
            (agents[a]["cpu_ms"] if loops[a] is None else loops[a]) / steps[a] for a in steps)
        row.agent_cpu_ms_per_step_process = statistics.median(
            agents[a]["cpu_ms"] / steps[a] for a in steps)
        ins = [per(first(agents[a], AGENT_IN), steps[a]) for a in steps]
        outs = [per(first(agents[a], AGENT_OUT), steps[a]) for a in steps]
        if None not in ins:
            row.msgs_in_per_agent_tick = statistics.median(ins)
        if None not in outs:
            row.msgs_out_per_agent_tick = statistics.median(outs)
    rss = [c["rss_peak_kb"] / 1024 for c in agents.values() if c.get("rss_peak_kb")]
    if rss:
        row.agent_rss_mb, row.agents_rss_sum_mb = statistics.median(rss), sum(rss)
    row.monitor_rss_mb = rec.monitor_rss_mb() if rec is not None else None
    if case.clock == "lockstep":  # every agent steps on every tick (realtime: on its clock)
        row.agents_short = sum(1 for a in agents if steps.get(a, 0) < row.ticks)
    if (plant := plant_of(s)) is not None:
        pc = counters(plant)
        loop = loop_cpu(pc, rec, f"plant/{plant_id(s)}")
        row.loop_cpu_missing += loop is None
        row.plant_cpu_ms_per_tick = (pc["cpu_ms"] if loop is None else loop) / row.ticks
        row.physics_ms_per_tick = pc["physics_ms"] / row.ticks if pc["physics_ms"] else None
        if case.clock == "lockstep":
            row.ms_per_tick = pc["wall_ms"] / row.ticks
        else:
            row.overruns = pc["overruns"]
        row.plant_puts_per_tick = per(first(pc, PLANT_PUTS), row.ticks)
        row.plant_rss_mb = pc["rss_peak_kb"] / 1024 if pc.get("rss_peak_kb") else None
        row.holds = pc["safety_hold"]
        row.step_timeouts = pc["step_timeouts"]
        row.router_outages = pc["router_outages"]
    if s.formation is not None:
        row.final_error_m = s.formation.final_error_m
        row.spacing_m, row.spacing_spread_m = chain_spacing(s, case.n)
    if s.coverage is not None:
        row.final_error_m = s.coverage.final_error_m
        row.centroid_gap_m = s.coverage.centroid_gap_m
    return row


# --- output -------------------------------------------------------------------------------

def fmt(v: float | None, spec: str = ".2f") -> str:
    return "n/a" if v is None else format(v, spec)


def result_text(r: Row) -> str:
    if r.case.kind == "formation" and r.final_error_m is not None:
        return (f"error {r.final_error_m * 1e3:.2f} mm; spacing {r.spacing_m:.4f} m, spread "
                f"{r.spacing_spread_m * 1e3:.3f} mm")
    if r.centroid_gap_m is not None:
        return (f"gap {r.centroid_gap_m * 1e3:.2f} mm; error {r.final_error_m * 1e3:.2f} mm")
    return "not evaluated"


def markdown(rows: list[Row]) -> str:
    head = ("| run | N | clock | simulated | ms per tick (floor) | CPU per agent step, ms "
            "(floor) | plant CPU per tick, ms | physics per tick, ms | msgs in / out per "
            "agent-tick | plant puts per tick | overruns | holds / timeouts / outages | "
            "peak RSS, MB: agent (floor) / agents summed / plant / monitor | result |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        c, f = r.case, r.floor
        status = "" if r.ok else f" **exit {r.exit_code}**"
        tick = (f"{fmt(r.ms_per_tick)} ({fmt(f.get('ms_per_tick'))})" if c.clock == "lockstep"
                else "-")
        over = (f"{r.overruns} of {r.ticks}" if r.overruns is not None else "-")
        msgs = ("n/a" if r.msgs_in_per_agent_tick is None and r.msgs_out_per_agent_tick is None
                else f"{fmt(r.msgs_in_per_agent_tick)} / {fmt(r.msgs_out_per_agent_tick)}")
        short = f", {r.agents_short} agents short" if r.agents_short else ""
        if r.loop_cpu_missing:  # their CPU counts their start-up too
            short += f", {r.loop_cpu_missing} loop starts unseen"
        lines.append(
            f"| {c.label}{status} | {c.n} | {c.clock} | {c.duration_s:g} s | {tick} | "
            f"{fmt(r.agent_cpu_ms_per_step, '.3f')} ({fmt(f.get('agent_cpu_ms_per_step'), '.3f')})"
            f" | {fmt(r.plant_cpu_ms_per_tick)} | {fmt(r.physics_ms_per_tick)} | {msgs} | "
            f"{fmt(r.plant_puts_per_tick)} | {over} | {r.holds} / {r.step_timeouts} / "
            f"{r.router_outages}{short} | {fmt(r.agent_rss_mb, '.0f')} "
            f"({fmt(f.get('agent_rss_mb'), '.0f')}) / {fmt(r.agents_rss_sum_mb, '.0f')} / "
            f"{fmt(r.plant_rss_mb, '.0f')} / {fmt(r.monitor_rss_mb, '.0f')} | "
            f"{result_text(r)} |")
    return "\n".join(lines)


def plot(rows: list[Row], floors: dict[int, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    panels = (("ms_per_tick", "ms_per_tick", "ms per lockstep tick"),
              ("agent_cpu_ms_per_step", "agent_cpu_ms_per_step", "CPU per agent step [ms]"),
              ("plant_cpu_ms_per_tick", "host_cpu_ms_per_tick",
               "plant CPU per tick [ms] (floor: its host)"))
    for ax, (key, floor_key, title) in zip(axes, panels):
        for label in dict.fromkeys(r.case.label for r in rows):
            pts = sorted((r.case.n, getattr(r, key)) for r in rows
                         if r.case.label == label and r.case.clock == "lockstep"
                         and getattr(r, key) is not None)
            if pts:
                ax.plot(*zip(*pts), "o-", label=label)
        fl = sorted((n, f[floor_key]) for n, f in floors.items() if floor_key in f)
        if fl:
            ax.plot(*zip(*fl), "k--s", label="messaging floor")
        ax.set_xscale("log", base=2)
        ns = sorted({r.case.n for r in rows} | set(floors))
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_ylim(bottom=0.0)
        ax.set_xlabel("N (agent processes)")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_results(out: Path, rows: list[Row], floors: dict[int, dict], command: str,
                  load: tuple[float, float]) -> str:
    """scale.md, scale.json and scale.png in ``out``; the markdown."""
    out.mkdir(parents=True, exist_ok=True)
    table = (markdown(rows) + f"\n\n`{command}` on {os.cpu_count()} cores; load average "
             f"(1 min) {load[0]:.1f} at the start, {load[1]:.1f} at the end")
    (out / "scale.md").write_text(table + "\n")
    (out / "scale.json").write_text(json.dumps(
        {"command": command, "cpus": os.cpu_count(), "load_average": load,
         "floors": floors, "rows": [asdict(r) for r in rows]}, indent=2) + "\n")
    plot(rows, floors, out / "scale.png")
    return table


# --- the benchmark ------------------------------------------------------------------------

def cases(args: argparse.Namespace) -> list[Case]:
    kinds = args.kinds.split(",")
    clocks = args.clock.split(",")
    for k in kinds:
        if k not in ("formation", "coverage"):
            raise SystemExit(f"--kinds: `{k}` is neither formation nor coverage")
    for d in args.dims.split(","):
        if d not in ("2", "3"):
            raise SystemExit(f"--dims: `{d}` is neither 2 nor 3")
    for c in clocks:
        if c not in ("lockstep", "realtime"):
            raise SystemExit(f"--clock: `{c}` is neither lockstep nor realtime")
    only = {int(s) for s in args.sizes.split(",")} if args.sizes else None
    sizes = {"formation": QUICK["formation"] if args.quick else FORMATION_SIZES,
             "coverage2": QUICK["coverage2"] if args.quick else COVERAGE_2D_SIZES,
             "coverage3": QUICK["coverage3"] if args.quick else COVERAGE_3D_SIZES}
    if only is not None:
        sizes = {k: tuple(sorted(only)) for k in sizes}
    out: list[Case] = []
    for clock in clocks:
        for kind in kinds:
            groups = [("formation", 3)] if kind == "formation" else [
                (f"coverage{d}", d) for d in (2, 3) if str(d) in args.dims.split(",")]
            for key, dims in groups:
                for n in sizes[key]:
                    label = "formation" if kind == "formation" else f"coverage {dims}D"
                    if clock == "realtime" and n > REALTIME_MAX_N[label] and only is None:
                        continue
                    if args.duration is not None:
                        dur = args.duration
                    elif args.quick:
                        dur = QUICK["duration_s"]
                    elif clock == "realtime":
                        dur = REALTIME_DURATION_S
                    elif kind == "formation":
                        dur = chain_duration_s(n)
                    else:
                        dur = coverage_duration_s(n, dims)
                    if kind == "formation" and n < 3:
                        raise SystemExit(f"--sizes: a formation chain needs 3 vehicles, not {n}")
                    out.append(Case(kind, dims, n, clock, dur,
                                    1 if kind == "formation" else args.components))
    return out


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", help="only these N, comma-separated (default: formation "
                    f"{FORMATION_SIZES}, coverage 2D {COVERAGE_2D_SIZES}, 3D "
                    f"{COVERAGE_3D_SIZES})")
    ap.add_argument("--kinds", default="formation,coverage")
    ap.add_argument("--dims", default="2,3", help="coverage in 2D, 3D or both (default 2,3)")
    ap.add_argument("--clock", default="lockstep,realtime",
                    help="lockstep, realtime or both; realtime runs formation up to N = "
                         f"{REALTIME_MAX_N['formation']}, coverage up to "
                         f"{REALTIME_MAX_N['coverage 2D']} (2D) and "
                         f"{REALTIME_MAX_N['coverage 3D']} (3D) unless --sizes names larger N")
    ap.add_argument("--components", type=int, default=1,
                    help="coverage: the demand's Gaussians (default 1; e.g. 32: the coverage "
                         "core's cost per component)")
    ap.add_argument("--duration", type=float, metavar="S",
                    help="simulated seconds of every run (default: long enough for each "
                         "run's result; a shorter one measures the cost per tick and step)")
    ap.add_argument("--quick", action="store_true",
                    help=f"smallest sizes, {QUICK['duration_s']} s simulated (a smoke test)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "bench_scale",
                    help="where scale.md, scale.json and scale.png go")
    ap.add_argument("--replot", type=Path, metavar="SCALE.JSON",
                    help="run nothing: redraw the table and the PNG of an earlier scale.json "
                         "into --out")
    ap.add_argument("--keep-runs", action="store_true",
                    help="keep every run's results folder under OUT/runs")
    return ap


def floor_at(n: int, ticks: int, workdir: Path) -> dict:
    """The floor at N, printed; empty if it could not be measured."""
    try:
        f = measure_floor(n, ticks, workdir / f"floor{n}")
    except (RuntimeError, SystemExit, subprocess.TimeoutExpired, OSError,
            ValueError) as e:  # the floor is a reference: the runs still count
        print(f"floor at N = {n} failed: {e}", flush=True)
        return {}
    print(f"floor at N = {n}: {f['ms_per_tick']:.2f} ms per tick, agent "
          f"{f['agent_cpu_ms_per_step']:.3f} ms CPU per step, host "
          f"{f['host_cpu_ms_per_tick']:.2f} ms CPU per tick; agent {f['agent_rss_mb']:.0f} MB "
          "peak RSS", flush=True)
    return f


def replot(path: Path, out: Path) -> str:
    """The table and the PNG of an earlier ``scale.json``, written into ``out``."""
    data = json.loads(path.read_text())
    rows = [Row(**{**r, "case": Case(**r["case"])}) for r in data["rows"]]
    floors = {int(n): f for n, f in data["floors"].items()}
    return write_results(out, rows, floors, data["command"], tuple(data["load_average"]))


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.replot is not None:
        print(replot(args.replot, args.out))
        return 0
    if args.duration is not None and not args.duration > 0:
        raise SystemExit(f"--duration: a positive number of seconds, not {args.duration}")
    if args.components < 1:
        raise SystemExit(f"--components: at least 1, not {args.components}")
    todo = cases(args)
    args.out.mkdir(parents=True, exist_ok=True)
    floor_ticks = QUICK["floor_ticks"] if args.quick else FLOOR_TICKS
    rows: list[Row] = []
    load_before = os.getloadavg()[0]
    command = " ".join([".venv/bin/python bench/bench_scale.py",
                        *(sys.argv[1:] if argv is None else argv)])
    with tempfile.TemporaryDirectory() as tmp:
        workdir = args.out / "runs" if args.keep_runs else Path(tmp)
        floors: dict[int, dict] = {}
        for c in todo:
            if c.n not in floors:  # just before its first run: the same load, as far as can be
                floors[c.n] = floor_at(c.n, floor_ticks, workdir)
            try:
                row = measure(c, workdir)
            except subprocess.TimeoutExpired:  # feswarm run was stopped: the next runs count
                row = Row(case=c, ok=False, exit_code=-1, wall_s=RUN_TIMEOUT_S)
            row.floor = floors[c.n]
            rows.append(row)
            print(f"{c.label} N = {c.n} {c.clock} {c.duration_s:g} s: "
                  f"{'ok' if row.ok else f'exit {row.exit_code}'} in {row.wall_s:.0f} s wall; "
                  f"{fmt(row.ms_per_tick)} ms per tick, {fmt(row.agent_cpu_ms_per_step, '.3f')}"
                  f" ms per agent step; {result_text(row)}", flush=True)
            # What is done so far is on disk: a long benchmark stopped midway keeps it.
            write_results(args.out, rows, floors, command, (load_before, os.getloadavg()[0]))
    table = write_results(args.out, rows, floors, command, (load_before, os.getloadavg()[0]))
    print()
    print(table)
    print(f"\nwrote {args.out}/scale.md, scale.json, scale.png")
    return 0 if all(r.ok for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
