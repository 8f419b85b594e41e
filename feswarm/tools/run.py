"""``feswarm run SCENARIO``: a whole experiment on one machine, nothing else needed.

Opens an embedded Zenoh router in this process, then starts the monitor, one agent process
per UAV and the plant as separate OS processes through the same CLI a user would type
(``feswarm agent --scenario ... --id ...``), shows the run's progress, and prints the results
table. It owns no logic of the run: every number comes from the monitor's ``summary.json``.

It applies the run's scripted faults (feswarm.tools.faults): it kills and pauses its children
and, for a router cut, runs the router as a child process of its own; an agent with a drop or
a delay connects through a ``feswarm fault-relay`` it starts.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.certificate import refuse_failing
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import (
    add_scenario_arguments,
    override_flags,
    scenario_from_args,
    setup_logging,
    unwind_on_sigterm,
)
from feswarm.kernel.results import (
    CoverageMeasure,
    FormationMeasure,
    Summary,
    new_run_dir,
    read_summary,
)
from feswarm.kernel.scenario import Scenario, resolve_scenario
from feswarm.kernel.session import (
    LEASE_HELP,
    ZenohOptions,
    client_config,
    lease_arg,
    lease_for_clock,
    open_session,
    router_config,
)
from feswarm.tools.check import static_certificate
from feswarm.tools.faults import SYNTAX, Supervisor, Teller, check_faults, relayed, spec_of

log = logging.getLogger("run")

CHILD_EXIT_GRACE_S = 10.0
#: A SIGTERMed monitor still evaluates and writes what it recorded (coverage: seconds).
MONITOR_WRITE_S = 60.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p, positional=True)
    p.add_argument("--out", help="results folder (default: a new results/<scenario>/<UTC "
                   "time>/, linked as results/<scenario>/latest)")
    p.add_argument("--listen", metavar="ENDPOINT",
                   help="endpoint of the embedded router (default: a free 127.0.0.1 port)")
    p.add_argument("--lease-ms", type=lease_arg, metavar="MS",
                   help=LEASE_HELP + "; given to every process of the run and its router")
    p.add_argument("--no-progress", action="store_true", help="do not draw the progress bar")
    p.add_argument("--force", action="store_true",
                   help="run a scenario whose pre-flight certificate fails (feswarm check)")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="record every message of the run into this MCAP file (feswarm record)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help=f"a scripted fault, besides the scenario's [[faults]] (repeatable): "
                        f"{SYNTAX}; T on the run's clock [s], D of a pause or cut in wall "
                        f"seconds")


def free_local_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class Progress:
    """A one-line progress bar fed by the plant's RunState messages."""

    def __init__(self, sc: Scenario, enabled: bool) -> None:
        self.duration = sc.duration_s
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t = 0.0
        self.phase = "waiting"
        self.wall0 = time.monotonic()
        self._last_line = -1
        self.rejects = wire.Rejects(log)
        self.on_time = None  # the run's clock, for the scripted faults (a callable of t)

    def on_run(self, sample: zenoh.Sample) -> None:
        run = wire.decode(wire.RunState, sample.payload.to_bytes(), str(sample.key_expr),
                          self.rejects)
        if run is None:
            return
        if run.phase == "running" and self.phase == "waiting":
            self.wall0 = time.monotonic()
        self.t, self.phase = run.t, run.phase
        if self.on_time is not None:
            self.on_time(run.t)

    def draw(self, final: bool = False) -> None:
        if not self.enabled:
            return
        frac = min(1.0, self.t / self.duration) if self.phase != "done" else 1.0
        width = 30
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        wall = time.monotonic() - self.wall0 if self.phase != "waiting" else 0.0
        line = (f"[{bar}] {frac * self.duration:6.2f}/{self.duration:.2f} s simulated, "
                f"{wall:5.1f} s wall ({self.phase})")
        if self.tty:
            sys.stderr.write("\r" + line + ("\n" if final else ""))
            sys.stderr.flush()
        else:
            quarter = int(frac * 4)
            if quarter != self._last_line:
                self._last_line = quarter
                sys.stderr.write(line + "\n")


def child_command(kind: str, scenario: Path, endpoint: str, lease_ms: int,
                  args: argparse.Namespace, *extra: str) -> list[str]:
    return [sys.executable, "-m", "feswarm", kind, "--scenario", str(scenario),
            "--connect", endpoint, "--lease-ms", str(lease_ms), *override_flags(args), *extra]


def format_coverage_table(s: Summary, m: CoverageMeasure, out: Path, wall: float) -> str:
    rows = [f"{s.scenario} · coverage {m.dims}D · {s.controller.upper()} · {s.clock} · "
            f"{s.duration_s:.1f} s simulated in {wall:.1f} s wall",
            "",
            f"{'agent':<10}{'final error [mm]':>18}{'settle time [s]':>17}"
            f"{'centroid gap [mm]':>19}{'inbound poses/s':>17}"]
    rates = m.inbound_pose_msgs_per_s_by_agent
    for a, d in m.per_agent.items():
        rate = f"{rates[a]:.0f}" if a in rates else "-"
        if d.final_error_m is None:
            rows.append(f"{a:<10}{'agent lost at t = %.2f s' % d.lost_at_s:>35}")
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
             f"results: {out}/ (summary.json, timeseries.csv, poses.csv, tracking_error.png, "
             f"cost.png, cells.png, logs/)"]
    return "\n".join(rows)


def format_formation_table(s: Summary, m: FormationMeasure, out: Path, wall: float) -> str:
    rows = [f"{s.scenario} · {s.controller.upper()} · {s.clock} · "
            f"{s.duration_s:.1f} s simulated in {wall:.1f} s wall "
            f"(noise {s.noise_std_m * 1e3:.1f} mm)",
            "",
            f"{'follower':<10}{'final error [mm]':>18}{'settle time [s]':>17}"]

    def settle(v):
        return "not settled" if v is None else f"{v:.2f}"

    for f, d in m.per_follower.items():
        rows.append(f"{f:<10}{d.final_error_m * 1e3:>18.3f}{settle(d.settle_time_s):>17}")
    if m.settle_time_s is None:
        settled = "did not settle within 1 cm"
    else:
        settled = (f"within 1 cm {m.settle_time_s:.2f} s after the masters stopped "
                   f"(t_max = {s.t_max_s} s), max error after that "
                   f"{m.max_error_after_settle_m * 1e3:.2f} mm")
    rows += ["",
             f"all followers: final error {m.final_error_m * 1e3:.3f} mm; {settled}",
             f"samples {s.samples}, rejected messages {s.rejected_messages}"
             + (f", MPC fallbacks {s.mpc_fallbacks}" if s.controller != "lqr" else ""),
             f"results: {out}/ (summary.json, timeseries.csv, poses.csv, trajectories.png, "
             f"tracking_error.png, logs/)"]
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
                 f"messages {s.rejected_messages}\nresults: {out}/ (summary.json, logs/)")
    if s.interrupted:
        table = ("INTERRUPTED: the run did not reach its end; these are the numbers of what "
                 "was recorded\n" + table)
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


def launch(sc: Scenario, scenario: Path, endpoint: str, lease_ms: int, args: argparse.Namespace,
           out: Path, env: dict[str, str], relays: dict[str, list] | None = None
           ) -> dict[str, subprocess.Popen]:
    """Start the run's processes, the monitor first, each with its log in ``out/logs``;
    an agent of ``relays`` (id: its (index, fault)s) behind a fault relay of its own."""
    def cmd(kind: str, *extra: str, at: str = endpoint) -> list[str]:
        return child_command(kind, scenario, at, lease_ms, args, *extra)

    specs = [("monitor", cmd("monitor", "--out", str(out)))]
    if sc.kind == "coverage":
        specs.append(("density", cmd("density")))
    via = {a: free_local_endpoint() for a in (relays or {})}
    for a, faults in (relays or {}).items():
        flags = [x for i, f in faults for x in ("--fault", spec_of(f), "--index", str(i))]
        specs.append((f"fault-relay-{a}", cmd("fault-relay", "--target", a, "--listen",
                                              via[a], *flags)))
    specs += [(f"agent-{i}", cmd("agent", "--id", i, at=via.get(i, endpoint)))
              for i in sc.ids]
    specs.append(("plant", cmd("plant")))
    children: dict[str, subprocess.Popen] = {}
    try:
        for name, cmd in specs:
            with open(out / "logs" / f"{name}.log", "w") as fh:
                children[name] = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT,
                                                  stdin=subprocess.DEVNULL, env=env,
                                                  start_new_session=True)
    except BaseException:
        stop_all(children, grace_s=0.0)
        raise
    return children


#: How long `--record` waits for its recorder to be subscribed before the run starts.
RECORDER_START_S = 60.0


def start_recorder(session: zenoh.Session, sc: Scenario, scenario: Path, endpoint: str,
                   lease_ms: int, args: argparse.Namespace, out: Path,
                   env: dict[str, str]) -> dict[str, subprocess.Popen]:
    """``feswarm record`` into ``args.record``, up (its token seen: its subscriptions are
    declared before its token) before anything else starts, so that it misses nothing."""
    cmd = child_command("record", scenario, endpoint, lease_ms, args, "--out", args.record)
    with open(out / "logs" / "record.log", "w") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env, start_new_session=True)
    children = {"record": proc}
    deadline = time.monotonic() + RECORDER_START_S
    key = wire.key_alive(sc.name, "recorder", "recorder")
    while not list(session.liveliness().get(key, timeout=1.0)):
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_all(children, grace_s=0.0)
            raise RuntimeError(f"the recorder did not start (exit {proc.poll()}); see "
                               f"{out}/logs/record.log")
        time.sleep(0.1)
    return children


class RouterChild:
    """The run's router as a child process (``feswarm router``), for a scripted router cut:
    killed and started again on the same endpoint, where every client reconnects."""

    START_S = 30.0

    def __init__(self, endpoint: str, lease_ms: int, out: Path, env: dict[str, str]) -> None:
        self.cmd = [sys.executable, "-m", "feswarm", "router", "--listen", endpoint,
                    "--lease-ms", str(lease_ms)]
        host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
        self.addr = (host, int(port))
        self.log, self.env = out / "logs" / "router.log", env
        self.lock = threading.Lock()
        self.cutting = self.stopped = False
        self.proc = self._start()

    def _start(self) -> subprocess.Popen:
        with open(self.log, "a") as fh:
            proc = subprocess.Popen(self.cmd, stdout=fh, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, env=self.env,
                                    start_new_session=True)
        deadline = time.monotonic() + self.START_S
        while True:  # until it listens (a condition, with a deadline)
            try:
                with socket.create_connection(self.addr, timeout=0.2):
                    return proc
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    code = proc.poll()
                    if code is None:  # not listening in time: no orphan router left behind
                        proc.kill()
                        proc.wait()
                    raise RuntimeError(f"the router did not start (exit {code}); see "
                                       f"{self.log}") from None
                time.sleep(0.02)

    def cut(self, duration_s: float) -> None:
        with self.lock:
            if self.stopped:
                return
            self.cutting = True
            self.proc.kill()
            self.proc.wait()
        time.sleep(duration_s)  # the fault itself: no router for this long
        with self.lock:
            try:
                if not self.stopped:  # the run may have ended meanwhile: no orphan router
                    self.proc = self._start()
            finally:  # a router that did not start again is the watch's failure
                self.cutting = False

    def failed(self) -> int | None:
        """The router's exit status if it ended by itself (not cut, not stopped)."""
        with self.lock:
            if self.cutting or self.stopped:
                return None
            return self.proc.poll()

    def stop(self) -> None:
        with self.lock:
            self.stopped = True
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def report_failure(out: Path, failed: tuple[str, int]) -> None:
    name, code = failed
    log_file = out / "logs" / f"{name}.log"
    print(f"error: process `{name}` exited with code {code}; its log ({log_file}) ends with:",
          file=sys.stderr)
    tail = log_file.read_text(errors="replace").splitlines()[-15:]
    print("\n".join("  " + ln for ln in tail), file=sys.stderr)
    if (out / "summary.json").is_file():
        print(f"what was recorded is in {out}/summary.json", file=sys.stderr)


def main(args: argparse.Namespace) -> int:
    setup_logging("run")
    unwind_on_sigterm()  # SIGTERM stops the swarm like Ctrl-C: the summary says interrupted
    sc = scenario_from_args(args)
    faults = check_faults(sc, args.fault)  # before anything starts: a bad spec is exit 2
    refused = refuse_failing(static_certificate(sc), args.force)
    if refused is not None:
        return refused
    scenario = resolve_scenario(args.scenario).resolve()
    out = Path(args.out) if args.out else new_run_dir(Path("results") / sc.name)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    endpoint = args.listen or free_local_endpoint()
    # One lease for every process and the router: the one a silent process announced counts.
    lease_ms = args.lease_ms or lease_for_clock(sc.clock)
    opts = ZenohOptions(endpoints=(endpoint,), lease_ms=lease_ms)
    progress = Progress(sc, enabled=not args.no_progress)
    who = (f"{len(sc.ids)} agents, coverage in {sc.coverage.dims}D" if sc.kind == "coverage"
           else f"{len(sc.masters)} masters, {len(sc.followers)} followers")
    print(f"feswarm run {sc.name}: {who}, {sc.controller_label.upper()}, {sc.clock} clock, "
          f"router at {endpoint}, lease {lease_ms} ms; results in {out}/", flush=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    for i, f in enumerate(faults):
        print(f"fault {i}: {spec_of(f)}", flush=True)
    t0 = time.monotonic()
    children: dict[str, subprocess.Popen] = {}
    # A router cut needs a router that can be killed and started again: a child process,
    # and this process one of its clients. Otherwise the router is embedded here.
    router = (RouterChild(endpoint, lease_ms, out, env)
              if any(f.kind == "cut" for f in faults) else None)
    try:
        with (open_session(client_config(opts)) if router else zenoh.open(router_config(opts))
              ) as session:
            applied = [(i, f) for i, f in enumerate(faults)
                       if f.kind in ("kill", "pause", "cut")]
            supervisor = Supervisor(applied, children, lambda target: child_of(sc, target),
                                    router.cut if router else None,
                                    Teller(session, sc.name, "run"))
            progress.on_time = supervisor.on_time
            # The fault clock follows a vehicle's pose each tick, only when there are faults
            # to apply: a callback per tick in the router's process costs every run, and a
            # coverage plant puts a vehicle's own pose key only while someone listens.
            with session.declare_subscriber(wire.key_run(sc.name), progress.on_run), \
                    (session.declare_subscriber(wire.key_pose(sc.name, sc.ids[0]),
                                                clock_of_poses(supervisor))
                     if applied else contextlib.nullcontext()):
                failed = supervise(sc, session, scenario, endpoint, lease_ms, args, out, env,
                                   children, progress, supervisor, faults, router)
            if failed == "interrupted":
                if (out / "summary.json").is_file():
                    print(format_table(read_summary(out), out, time.monotonic() - t0))
                return ExitStatus.INTERRUPTED
    finally:
        if router is not None:
            router.stop()
    progress.draw(final=True)
    if failed:
        report_failure(out, failed)
        return ExitStatus.ERROR
    print(format_table(read_summary(out), out, time.monotonic() - t0))
    return ExitStatus.SUCCESS


def child_of(sc: Scenario, target: str) -> str:
    """The process of a fault's target: a vehicle's agent, else the process of that name
    (the plant, the density driver)."""
    return f"agent-{target}" if target in sc.ids else target


def clock_of_poses(supervisor: Supervisor):
    """The run's clock for the faults from one vehicle's poses (every tick; a RunState
    comes every 0.5 s of run time)."""
    rejects = wire.Rejects(log)

    def on_pose(sample: zenoh.Sample) -> None:
        pose = wire.decode(wire.Pose, sample.payload.to_bytes(), str(sample.key_expr), rejects)
        if pose is not None:
            supervisor.on_time(pose.t)
    return on_pose


def supervise(sc: Scenario, session: zenoh.Session, scenario: Path, endpoint: str,
              lease_ms: int, args: argparse.Namespace, out: Path, env: dict[str, str],
              children: dict[str, subprocess.Popen], progress: Progress,
              supervisor: Supervisor, faults: list, router: RouterChild | None = None
              ) -> tuple[str, int] | str | None:
    """Start the processes and watch them to the end, applying the scripted faults: the
    first process that failed, None, or "interrupted" (Ctrl-C, SIGTERM)."""
    try:
        if args.record:
            children.update(start_recorder(session, sc, scenario, endpoint, lease_ms, args,
                                           out, env))
        children.update(launch(sc, scenario, endpoint, lease_ms, args, out, env,
                               relays=relayed(faults, sc.ids)))
        supervisor.start()
        failed = watch(children, progress, ignore=supervisor.killed, router=router)
        supervisor.stop()
        stop_all(children, grace_s=0.0 if failed else CHILD_EXIT_GRACE_S)
        return failed
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM (unwound as one)
        progress.draw(final=True)
        print("interrupted; stopping the swarm's processes (the monitor writes what was "
              "recorded)", file=sys.stderr)
        supervisor.stop()
        stop_all(children, grace_s=0.0)
        return "interrupted"
    except BaseException:
        supervisor.stop()
        stop_all(children, grace_s=0.0)
        raise


def watch(children: dict[str, subprocess.Popen], progress: Progress,
          ignore: set[str] = frozenset(), router: RouterChild | None = None
          ) -> tuple[str, int] | None:
    """Until the monitor has written its results: the first process that failed (but those
    of ``ignore``, killed by a scripted fault; a child router that ended outside a cut
    counts), or None."""
    while True:
        progress.draw()
        if router is not None and (code := router.failed()) is not None:
            return "router", code
        for name, proc in list(children.items()):
            if name in ignore:
                continue
            code = proc.poll()
            if code is not None and code != 0:
                return name, code
        if children["monitor"].poll() == 0:
            return None
        time.sleep(0.1)


def stop_all(children: dict[str, subprocess.Popen], grace_s: float) -> None:
    """Give processes ``grace_s`` to exit by themselves, then SIGTERM, then SIGKILL; the
    monitor gets MONITOR_WRITE_S after its SIGTERM to evaluate and write what it recorded."""
    deadline = time.monotonic() + grace_s
    for proc in children.values():
        if proc.poll() is None:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.terminate()
    for name, proc in children.items():
        try:
            proc.wait(timeout=MONITOR_WRITE_S if name == "monitor" else 5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
