"""The runtime end to end: router, plant, one agent per UAV and the monitor as separate OS
processes through the CLI, over real Zenoh sessions on loopback. Assertions are the thesis'
measure (Sec. 5.2): the followers' tracking error to the optimal formation (4.6)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import msgspec
import numpy as np
import pytest
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.results import TIME, error_column, formation_columns
from feswarm.kernel.scenario import load_scenario, resolve_scenario, with_overrides
from feswarm.kernel.session import flush
from tests.conftest import (
    ROOT,
    Swarm,
    client_session,
    finish,
    free_port,
    read_summary,
    wait_for_port,
    when_time_reaches,
)
from tests.observe import LastSetpoint
from tests.test_fuzz import gated_run

pytestmark = pytest.mark.multiprocess

RUN_TIMEOUT_S = 240


def test_formation_converges_below_1cm_lqr_lockstep_no_noise(swarm, tmp_path):
    out = tmp_path / "out"
    swarm.formation(out, plots=True)
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    assert s.clock == "lockstep" and s.controller == "lqr"
    assert s.samples == 5001  # every tick of 25 s at 200 Hz, measured by the monitor
    m = s.formation
    assert s.evaluated and not s.interrupted
    assert m.settle_time_s is not None and m.settle_time_s < s.duration_s - s.t_max_s
    assert m.final_error_m < 0.01
    assert m.max_error_after_settle_m < 0.01
    assert s.rejected_messages == 0
    for name, p in s.processes.items():
        if name.startswith("agent/"):
            assert p.agent.steps == 5001, (name, p)  # one step per pose, the last too
    # The followers end on the segment between the masters, equally spaced (Sec. 5.3).
    pos = {p.id: np.array(p.pos) for p in s.final_positions}
    for k, f in enumerate(["f1", "f2", "f3"], start=1):
        expect = pos["m1"] + (pos["m2"] - pos["m1"]) * k / 4
        assert np.linalg.norm(pos[f] - expect) < 0.01
    for f in ("trajectories.png", "tracking_error.png", "timeseries.csv"):
        assert (out / f).stat().st_size > 0


def test_formation_with_1mm_noise_stays_within_3cm(swarm, tmp_path):
    out = tmp_path / "out"
    swarm.formation(out, "--noise", "0.001")
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    assert s.noise_std_m == 0.001
    assert s.formation.final_error_m < 0.03
    sc = load_scenario(resolve_scenario("formation"))
    cols = formation_columns(sc.ids, sc.followers).read(out / "timeseries.csv")
    err = np.column_stack([cols[error_column(f)] for f in sc.followers])
    assert err[cols[TIME.name] >= s.t_max_s + 5.0].max() < 0.03


def test_bad_input_is_rejected_counted_and_the_run_still_converges(swarm, tmp_path):
    """Garbage on the keys the processes subscribe to, during the run: nobody dies."""
    out = tmp_path / "out"
    good = msgspec.msgpack.encode({"sender": "f1", "seq": 0, "t": 0.0, "tick": 0,
                                   "pos": [0.0, 0.0, 1.0]})
    bad_payloads = [b"", b"\xc1\xc1", good[:-4],
                    msgspec.msgpack.encode({"sender": "f1", "seq": 1, "t": 0.0, "tick": 1,
                                            "pos": [float("nan"), 0.0, 0.0]}),
                    msgspec.msgpack.encode({"sender": "f1", "seq": 1, "t": 0.0, "tick": 1,
                                            "pos": [1e9, 0.0, 0.0]}),
                    msgspec.msgpack.encode([1, "two", None])]
    wrong_sender = msgspec.msgpack.encode({"sender": "f2", "seq": 10**9, "t": 0.0,
                                           "tick": 10**9, "pos": [1.9, 1.9, 1.9]})
    f = "formation"
    one_round = [(key, payload) for payload in bad_payloads
                 for key in (wire.key_setpoint(f, "f1"), wire.key_pose(f, "f2"),
                             wire.key_run(f), wire.key_status(f, "agent", "f1"))]
    one_round.append((wire.key_setpoint(f, "f1"), wrong_sender))
    batch = one_round * 300
    n_setpoint_garbage = sum(key == wire.key_setpoint(f, "f1") for key, _ in batch)
    # Paced by the run's ticks (test_fuzz's TickGate, m1 behind it): a round a tick, out by
    # tick 300 of 1080 however fast the run or the sender is.
    sc = with_overrides(load_scenario(resolve_scenario(f)), duration=18.0)
    s, _ = gated_run(swarm, out, f, sc, ("--duration", "18"), "m1", batch,
                     per_tick=len(one_round))
    plant = s.processes["plant/plant"]
    # Every garbage setpoint, and the real answers sent again: the garbage fills the plant's
    # queue in the router, which drops (feswarm.kernel.qos) what does not fit, real answers
    # too; the plant then sends the tick again, and the agents answer again.
    again = sum(p.agent.setpoints_again for n, p in s.processes.items()
                if n.startswith("agent/"))
    repeats = plant.rejects.get("Setpoint: stale", 0) + plant.rejects.get("Setpoint: duplicate", 0)
    assert repeats <= again
    assert plant.rejected - repeats == n_setpoint_garbage, plant.rejects
    assert plant.rejects["Setpoint: wrong sender"] == 300
    assert s.processes["agent/f2"].rejected > 0
    assert s.rejected_messages > n_setpoint_garbage
    assert s.formation.final_error_m < 0.01


def test_a_flood_on_a_neighbours_key_while_an_agent_waits_never_blocks_it(swarm, tmp_path):
    """Far more garbage on f2's pose key than a channel holds, sent while f1 and f3 sit
    waiting for their own next pose (the plant waits for a stopped master): neither agent
    may stop receiving. With blocking (FIFO) channels the full neighbour channel stalled
    the agent's whole session, its own pose included, and the plant then waited
    ``step_timeout_s`` for it (seen in CI: 120 s at tick 0, then a landed vehicle)."""
    out = tmp_path / "out"
    swarm.formation(out, "--duration", "14")  # the masters stop at 12.5 s
    flood = 3 * 1024  # three channels' worth
    with client_session(swarm.endpoint) as session:
        reached, sub = when_time_reaches(session, "formation", "m1", 1.0)
        assert reached.wait(120), swarm.logs()
        sub.undeclare()
        master = swarm.procs["agent-m2"]
        os.kill(master.pid, signal.SIGSTOP)  # the lockstep plant now waits for m2
        try:
            # The poses' own priority: the router queues the flood ahead of the plant's next
            # poses, so what a full channel drops is garbage, never the pose after it. DROP,
            # or a blocked agent would block this put too.
            for k in range(flood):
                session.put(wire.key_pose("formation", "f2"), b"\xc1" * (k % 7 + 1),
                            priority=zenoh.Priority.DATA_HIGH)
            flush(session, wire.key_alive("formation", "plant", "plant"))
        finally:
            os.kill(master.pid, signal.SIGCONT)
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    assert s.processes["plant/plant"].host.step_timeouts == 0
    assert s.samples == 2801 and s.formation.final_error_m < 0.01
    for a in ("f1", "f3"):
        agent = s.processes[f"agent/{a}"]
        assert agent.agent.steps == 2801, agent
        # What the channel held was decoded and counted; what a full ring let go was not.
        assert 0 < agent.rejects["Pose: malformed"] <= flood, agent.rejects


def test_a_tick_that_waits_is_sent_again_and_answered_again_without_changing_the_run(
        swarm, tmp_path):
    """A master stopped for longer than the plant's patience (1 s, then 2, 4, 5, 5...): the
    plant sends the tick again (a link closed and opened again loses what was in flight,
    and nobody sees it die),
    every agent that had answered answers again with the same setpoint, and the plant counts
    those as duplicates: the run is the same as without the wait."""
    out = tmp_path / "out"
    # Leases longer than the stop, so that the stopped master is not taken for dead and does
    # not take the router for dead when it wakes (its link would then be closed and opened
    # again, losing what was in flight: the case this sending again is for, but not this
    # test's).
    swarm.formation(out, "--duration", "14", "--lease-ms", "60000",
                    router_args=("--lease-ms", "60000"))
    with client_session(swarm.endpoint) as session:
        reached, sub = when_time_reaches(session, "formation", "m1", 1.0)
        assert reached.wait(120), swarm.logs()
        sub.undeclare()
    master = swarm.procs["agent-m2"]
    os.kill(master.pid, signal.SIGSTOP)
    try:
        deadline = time.monotonic() + 60
        plant_log = tmp_path / "plant.log"
        while "sending the tick again" not in plant_log.read_text():
            assert time.monotonic() < deadline, swarm.logs()
            time.sleep(0.1)  # polling the plant's log for a condition, with a deadline
    finally:
        os.kill(master.pid, signal.SIGCONT)
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    plant = s.processes["plant/plant"]
    assert plant.host.ticks_sent_again >= 1 and plant.host.step_timeouts == 0
    again = {a: s.processes[f"agent/{a}"].agent.setpoints_again
             for a in ("f1", "f2", "f3", "m1", "m2")}
    assert all(again[a] >= 1 for a in ("f1", "f2", "f3", "m1")), again  # they had answered
    # Every answer sent again reached a plant that had it already: the answer to the last
    # tick as a duplicate, the one to the tick before it as stale (a newer one is in).
    repeats = (plant.rejects.get("Setpoint: duplicate", 0)
               + plant.rejects.get("Setpoint: stale", 0))
    assert repeats == sum(again.values()) == plant.rejected, plant.rejects
    assert s.samples == 2801 and s.formation.final_error_m < 0.01
    for a in ("f1", "f2", "f3", "m1", "m2"):
        assert s.processes[f"agent/{a}"].agent.steps == 2801


def test_feswarm_run_prints_the_table_and_writes_results(swarm, tmp_path):
    """Also: lockstep is deterministic. The same scenario started by hand, with other
    processes' start order and timing, records the same run to the last digit."""
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "feswarm", "run", "formation", "--duration", "2",
                          "--out", str(out), "--no-progress"], cwd=ROOT, capture_output=True,
                         text=True, timeout=RUN_TIMEOUT_S)
    assert res.returncode == 0, res.stdout + res.stderr
    for word in ("follower", "final error", "settle time", "f1", "f2", "f3", str(out)):
        assert word in res.stdout
    s = read_summary(out)
    assert s.samples == 401 and s.duration_s == 2.0
    # The static certificate is in the summary: the game's checks and the plant's.
    assert s.certificate.passed and s.certificate.static_only
    assert {"Lemma 9", "Assumption 6 (ii)", "Lemma 5"} <= {
        c.assumption for c in s.certificate.checks}
    swarm.formation(tmp_path / "by-hand", "--duration", "2")
    by_hand = finish(swarm, tmp_path / "by-hand", timeout=RUN_TIMEOUT_S)
    # The same run only while no wall-clock timeout fired: every tick was answered in time.
    for run in (s, by_hand):
        for name, p in run.processes.items():
            counted = p.host.step_timeouts if p.host else p.agent.waits_timed_out
            assert counted == 0, (name, p)
    assert ((tmp_path / "by-hand" / "timeseries.csv").read_bytes()
            == (out / "timeseries.csv").read_bytes())


def test_feswarm_run_writes_each_run_to_a_new_folder_and_marks_an_interrupted_one(tmp_path):
    """Without --out: results/<scenario>/<UTC time>/ and a `latest` link; SIGTERM on
    `feswarm run` mid-run stops the swarm, and the monitor writes what it recorded, marked
    interrupted."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    # --open: the test's own session below watches the run without credentials.
    run = subprocess.Popen([sys.executable, "-m", "feswarm", "run", "--no-plots",
                            "formation", "--duration", "25", "--listen", endpoint,
                            "--no-progress", "--open"], cwd=tmp_path,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_for_port(port, 60)
        with client_session(endpoint) as session:
            reached, sub = when_time_reaches(session, "formation", "m1", 2.0)
            assert reached.wait(120)
            sub.undeclare()
        run.terminate()
        output, _ = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == ExitStatus.INTERRUPTED, output
    runs = [p for p in (tmp_path / "results" / "formation").iterdir() if p.name != "latest"]
    assert len(runs) == 1 and (runs[0] / "logs" / "plant.log").is_file(), output
    assert (tmp_path / "results" / "formation" / "latest").resolve() == runs[0].resolve()
    assert f"results/formation/{runs[0].name}/" in output and "INTERRUPTED" in output, output
    s = read_summary(runs[0])
    assert s.interrupted and s.evaluated and 2.0 * 200 <= s.samples < 25 * 200


@pytest.mark.alone  # flies on the wall clock (pyproject's markers)
def test_realtime_clock_runs_at_the_motion_capture_rate(swarm, tmp_path):
    """Also: a process configured by a Zenoh config file instead of --connect."""
    out = tmp_path / "out"
    conf = (ROOT / "deploy/zenoh/client.json5").read_text().replace(
        "tcp/ROUTER_HOST:7447", swarm.endpoint)
    (tmp_path / "client.json5").write_text(conf)
    swarm.formation(out, "--clock", "realtime", "--duration", "3",
                    monitor_args=("--zenoh-config", str(tmp_path / "client.json5")))
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    assert s.clock == "realtime"
    # 3 s at 200 Hz: the monitor sees (almost) every tick.
    assert s.samples >= 0.95 * 601
    # Never ahead of the wall clock: the ticker sleeps to each deadline, so 600 ticks take
    # at least 3 s (a clock that did not pace would take what the CPU allows: about 1 s).
    # How close to 3 s it stays depends on the CPU left to it, so no upper bound: measured
    # 3.0 s idle, 7.9 s with 540 of 600 ticks late beside two CPU hogs on 2 cores.
    plant = s.processes["plant/plant"].host
    print(f"realtime loop: {plant.wall_ms} ms wall for 3 s, {plant.overruns} late ticks")
    assert plant.wall_ms >= 3000


@pytest.mark.parametrize("args,needle", [
    (["agent", "--scenario", "formation", "--id", "zz"], "no vehicle `zz`"),
    (["plant", "--scenario", "nope"], "no scenario `nope`"),
    (["monitor", "--scenario", "formation", "--noise", "-3"], "noise_std_m"),
])
def test_configuration_errors_name_the_bad_field_and_exit_2(args, needle):
    res = subprocess.run([sys.executable, "-m", "feswarm", *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert needle in res.stderr


def test_formation_with_mpc_converges_like_lqr(swarm, tmp_path):
    """The exact MPC (issue 13) ends where the LQR does, at round-off from the optimum; the
    inexact OSQP solves it replaced ended 0.17 mm away."""
    out = tmp_path / "out"
    swarm.formation(out, "--controller", "mpc")
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    assert s.controller == "mpc"
    assert s.formation.settle_time_s is not None
    assert s.formation.final_error_m < 1e-6
    assert s.formation.max_error_after_settle_m < 0.01
    plant = s.processes["plant/plant"]
    assert plant.host.mpc_solves == 5 * 5000
    assert s.mpc_fallbacks == plant.host.mpc_fallbacks == 0


def test_two_lockstep_mpc_runs_give_the_same_timeseries(tmp_path):
    """Issue 13: no wall-clock limit in lockstep, and a solver that always ends, so the
    result never depends on the machine's load; a 3 s run twice, the CSVs byte for byte."""
    runs = []
    for k in range(2):
        work = tmp_path / f"run{k}"
        work.mkdir()
        swarm = Swarm(work)
        try:
            swarm.formation(work / "out", "--controller", "mpc", "--duration", "3")
            s = finish(swarm, work / "out", timeout=RUN_TIMEOUT_S)
        finally:
            swarm.stop()
        assert s.mpc_fallbacks == 0
        runs.append((work / "out" / "timeseries.csv").read_bytes())
    assert len(runs[0]) > 10_000 and runs[0] == runs[1]


def test_killed_agent_vehicle_is_held_then_landed_by_the_plant(swarm, tmp_path):
    out = tmp_path / "out"
    swarm.formation(out, "--duration", "9")
    with client_session(swarm.endpoint) as session:
        reached, sub = when_time_reaches(session, "formation", "m1", 2.0)
        last_sp = LastSetpoint(session, "formation", "f3")
        gone = threading.Event()

        def on_alive(sample):
            if sample.kind == zenoh.SampleKind.DELETE:
                gone.set()

        watch = session.liveliness().declare_subscriber(
            wire.key_alive("formation", "agent", "f3"), on_alive)
        assert reached.wait(120), swarm.logs()
        t_kill = time.monotonic()
        swarm.procs["agent-f3"].kill()  # SIGKILL: no goodbye, the socket just closes
        assert gone.wait(5), "f3's death never seen through liveliness"
        detection = time.monotonic() - t_kill
        print(f"SIGKILL of agent f3 seen through liveliness after {detection * 1e3:.1f} ms")
        # Wall clock, as the behaviour is: a closed socket reaches the subscribers at once
        # (no lease involved). Measured beside two CPU hogs on the 2-core machine: 15 ms
        # here, 100 ms for test_faults' coverage agent; 0.5 s is 5x the worst, and still
        # tells a socket close from a lease expiry (0.5 s and more even at `--lease-ms 500`).
        assert detection < 0.5
        watch.undeclare()
        sub.undeclare()
        t_last = last_sp.t()  # simulated time of the pose f3 answered last
        last_sp.sub.undeclare()
    swarm.procs["agent-f3"].wait(10)
    del swarm.procs["agent-f3"]  # its exit code is -9 by design
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    period = 1 / 200
    ev = [e for e in s.safety_events if e.uav == "f3"]
    modes = [e.mode.value for e in ev]
    assert modes == ["hold", "land", "landed"], ev
    t_hold, t_land = ev[0].t_s, ev[1].t_s
    print(f"f3's last setpoint answered t = {t_last:.3f} s; held at {t_hold:.3f} s")
    # Simulated time: the plant flies f3's last answer one tick later (setpoint delay 1) and
    # holds on the first tick past the 0.25 s lease after that, whenever the kill came.
    # Measured 0.260 s (idle and beside two CPU hogs): 0.25 s + 2 ticks.
    assert t_hold - t_last == pytest.approx(0.25 + 2 * period, abs=period)
    assert t_land - t_hold == pytest.approx(2.0 - 0.25, abs=0.02)
    final = {p.id: p.pos for p in s.final_positions}
    assert final["f3"][2] < 0.02  # on the floor
    assert not [e for e in s.safety_events if e.uav != "f3"]  # the others fly on
    # f3's graph neighbour says the path to m2 is broken instead of diverging quietly, within
    # a few ticks of the loss: the lockstep plant waits for f3's answer until the loss is
    # known, and f2 sees it at its next step after that. The poses of the tick after f3's
    # last answer were out before the plant knew (3 ticks, seen in CI), and f2's liveliness
    # callback thread races its planning thread for the interpreter (one more tick).
    # Measured: 2 ticks idle and beside two CPU hogs, 3 in a loaded CI run.
    reports = [r for r in s.reports if r.sender == "agent/f2"]
    assert len(reports) == 1 and "f3" in reports[0].note and "broken" in reports[0].note
    print(f"f2 reported the loss at t = {reports[0].t_s:.3f} s")
    assert 0 < reports[0].t_s - t_last <= 4 * period + 1e-9


def test_emergency_stop_lands_every_vehicle_of_the_plant(swarm, tmp_path):
    out = tmp_path / "out"
    # The lockstep clock runs on while the stop's own process starts: under load it came at
    # 7.07 s of an 8 s run, too late to land. 20 s leaves every vehicle time to land.
    swarm.formation(out, "--duration", "20")
    swarm.wait_for_time("formation", "m1", 1.0)
    res = subprocess.run([sys.executable, "-m", "feswarm", "estop", "--scenario", "formation",
                          "--connect", swarm.endpoint], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "acknowledged: 5 vehicle(s) f1, f2, f3, m1, m2" in res.stderr, res.stderr
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    for v in ("m1", "m2", "f1", "f2", "f3"):
        modes = [e.mode.value for e in s.safety_events if e.uav == v]
        assert modes == ["land", "landed"], (v, s.safety_events)
    assert all(e.cause == wire.Cause.ESTOP for e in s.safety_events if e.mode == wire.Mode.LAND)
    assert max(p.pos[2] for p in s.final_positions) < 0.02


def test_an_emergency_stop_nobody_acts_on_says_so(swarm):
    """No plant or bridge: the operator is told the stop was not acted on (exit 1), as when
    access control drops it, instead of "sent"."""
    swarm.router()
    res = subprocess.run([sys.executable, "-m", "feswarm", "estop", "--scenario", "formation",
                          "--connect", swarm.endpoint], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 1, res.stderr
    assert "no vehicle of swarm formation reported landing" in res.stderr, res.stderr


def test_idealised_lockstep_without_setpoint_delay_converges(swarm, tmp_path):
    """timing.setpoint_delay_ticks = 0: the plant waits for every answer before it flies."""
    scenario = tmp_path / "no_delay.toml"
    scenario.write_text((ROOT / "deploy/scenarios/formation.toml").read_text()
                        + "\n[timing]\nsetpoint_delay_ticks = 0\n")
    out = tmp_path / "out"
    swarm.formation(out, "--duration", "16", scenario=str(scenario))
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    assert s.samples == 3201
    assert s.formation.final_error_m < 0.01


def test_a_second_agent_for_the_same_uav_refuses_to_start(swarm, tmp_path):
    swarm.router()
    # An agent joins once a plant (here one waiting for the rest of its agents) has
    # confirmed their scenarios agree: only then is its token up.
    swarm.spawn("plant", "plant", "--scenario", "formation", "--no-wait-monitor")
    first = swarm.spawn("agent-f1", "agent", "--scenario", "formation", "--id", "f1")
    with client_session(swarm.endpoint) as session:
        up = threading.Event()
        watch = session.liveliness().declare_subscriber(
            wire.key_alive("formation", "agent", "f1"), lambda s: up.set(), history=True)
        assert up.wait(60), swarm.logs()
        watch.undeclare()
    second = swarm.spawn("agent-f1-again", "agent", "--scenario", "formation", "--id", "f1")
    assert second.wait(60) == ExitStatus.CONFIG
    assert "already running" in (tmp_path / "agent-f1-again.log").read_text()
    assert first.poll() is None  # the first one flies on


def test_stale_and_duplicated_poses_and_setpoints_are_ignored_and_counted(swarm, tmp_path):
    """Replays of real messages: old sequence numbers and exact duplicates, on f1's setpoint
    key (read by the plant) and m1's pose key (read by m1 and f1): nobody acts on them, and
    each is counted by kind."""
    out = tmp_path / "out"
    swarm.formation(out, "--duration", "16")
    captured = {"sp": [], "pose": []}

    def keep(kind):
        return lambda s: len(captured[kind]) < 50 and captured[kind].append(
            s.payload.to_bytes())

    block = zenoh.CongestionControl.BLOCK
    with client_session(swarm.endpoint) as session:
        subs = [session.declare_subscriber(wire.key_setpoint("formation", "f1"), keep("sp")),
                session.declare_subscriber(wire.key_pose("formation", "m1"), keep("pose"))]
        reached, sub = when_time_reaches(session, "formation", "m1", 3.0)
        assert reached.wait(120), swarm.logs()
        for s_ in subs:
            s_.undeclare()
        sub.undeclare()
        assert len(captured["sp"]) == 50 and len(captured["pose"]) == 50
        for payload in captured["sp"]:  # all older than the plant's newest by now
            session.put(wire.key_setpoint("formation", "f1"), payload, congestion_control=block)
        for payload in captured["pose"]:
            session.put(wire.key_pose("formation", "m1"), payload, congestion_control=block)
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    plant, f1, m1 = (s.processes[k] for k in ("plant/plant", "agent/f1", "agent/m1"))
    assert plant.rejects["Setpoint: stale"] == 50 and plant.rejected == 50
    assert f1.rejects["Pose: stale"] == 50 and f1.rejected == 50
    assert m1.rejects["Pose: stale"] == 50 and m1.rejected == 50
    assert s.formation.final_error_m < 0.01 and not s.safety_events
