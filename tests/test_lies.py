"""Trust nothing (issue 12): well-formed messages that lie, sent into real multiprocess
runs. Each costs at most a bounded, counted degradation: no lock-out, no hang, no crash, no
falsified result, no vehicle outside the region."""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.results import AXES, formation_columns, pos_column
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.kernel.session import flush
from tests.conftest import ROOT, client_session, finish, read_summary, when_time_reaches
from tests.observe import NewestPose

pytestmark = pytest.mark.multiprocess

RUN_TIMEOUT_S = 240


def tell(session: zenoh.Session, swarm_name: str, lies: list[tuple[str, bytes]]) -> None:
    """Put each (key, payload), delivered (BLOCK), and return once the router has them all
    (closing the session could drop what is still queued)."""
    for key, payload in lies:
        session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    flush(session, wire.key_alive(swarm_name, "plant", "plant"))


def test_one_message_that_lies_about_its_counter_costs_at_most_itself(swarm, tmp_path):
    """Rows 1 and 2: a setpoint with seq 2^62 locked its vehicle's agent out for good (the
    lockstep plant then waited a step timeout on every tick); a pose with tick 2^62 made the
    neighbours reject every real pose after it, and the vehicle landed. Now each lie is
    refused, or undone by the next real message, and the run is the unattacked one within
    1 cm (unattacked: 0.3 mm), without a step timeout or a safety event."""
    out = tmp_path / "out"
    f = "formation"
    swarm.formation(out, "--duration", "16")
    with client_session(swarm.endpoint) as session:
        f1 = NewestPose(session, f, "f1")
        reached, sub = when_time_reaches(session, f, "m1", 2.0)
        assert reached.wait(120), swarm.logs()
        now = f1.get()
        k, t, pos = now.tick, now.t, now.pos

        def pose(tick: int) -> bytes:
            return wire.encode(wire.Pose(sender="plant", seq=tick, t=t, tick=tick, pos=pos))

        lies = [
            # Row 1: f1's own answer to tick k, with a sequence number no agent reaches.
            (wire.key_setpoint(f, "f1"),
             wire.encode(wire.Setpoint(sender="f1", seq=2**62, t=t, tick=k, pos=pos))),
            # An answer to a tick that no pose has had yet.
            (wire.key_setpoint(f, "f1"),
             wire.encode(wire.Setpoint(sender="f1", seq=1, t=t, tick=2**62, pos=pos))),
            # Row 2: f2's pose (read by f2, f1 and f3) beyond any tick the run reaches, then
            # one far ahead within it; f1's own pose far ahead.
            (wire.key_pose(f, "f2"), pose(2**62)),
            (wire.key_pose(f, "f2"), pose(k + 1000)),
            (wire.key_pose(f, "f1"), pose(k + 1000)),
        ]
        tell(session, f, lies)
        sub.undeclare()
        f1.sub.undeclare()
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    procs = s.processes
    plant = procs["plant/plant"]
    assert plant.rejects["Setpoint: tick ahead"] == 1, plant
    # f1's real answers up to tick k may come after the lie (stale then), or before it.
    # With the one-tick setpoint delay the plant publishes tick k while agents still answer
    # k - 1, so a lie about tick k can come before f1's answers to k - 1 and k: two stale
    # (seen once in CI on a loaded machine), never an answer to a later tick.
    stale = plant.rejects.get("Setpoint: stale", 0)
    assert plant.rejected - stale == 1 and stale <= 2, plant
    assert plant.host.step_timeouts == 0
    # Whose pose lied: f2's (read by f2, f1 and f3) and f1's (read by f1 and f2).
    expected = {"f1": {"Pose: beyond the run": 1, "Pose: jump undone": 2},
                "f2": {"Pose: beyond the run": 1, "Pose: jump undone": 2},
                "f3": {"Pose: beyond the run": 1, "Pose: jump undone": 1}}
    for uav, kinds in expected.items():
        agent = procs[f"agent/{uav}"]
        assert dict(agent.rejects) == kinds, (uav, agent)
    # An own pose ahead of the neighbours' is not planned on (the wait for them would never
    # end): f1's, and f2's.
    assert procs["agent/f1"].agent.own_ahead_of_neighbours == 1
    assert procs["agent/f2"].agent.own_ahead_of_neighbours == 1
    assert not s.safety_events
    assert s.formation.final_error_m < 0.01
    assert s.formation.max_error_after_settle_m < 0.01


def test_a_hijacked_setpoint_stream_steering_one_vehicle_onto_another_stops_at_the_separation(
        swarm, tmp_path):
    """Row 10: valid setpoints for f1, one per tick, each aimed at f2's pose, brought f1 to
    6.0 cm from f2 (the safety layer had no separation rule). Here f1's agent is stopped
    (SIGSTOP) and a forger answers every tick for it in lockstep: f1 now stops at
    ``min_separation_m`` (0.3 m), counted, f2 flies on undisturbed, and once the agent is
    back the formation converges again."""
    out = tmp_path / "out"
    f = "formation"
    swarm.formation(out, "--duration", "16")
    block = zenoh.CongestionControl.BLOCK
    hijacked = 0
    agent = swarm.procs["agent-f1"]
    with client_session(swarm.endpoint) as session:
        f2 = session.declare_subscriber(wire.key_pose(f, "f2"), zenoh.handlers.RingChannel(64))
        reached, sub = when_time_reaches(session, f, "m1", 1.0)
        assert reached.wait(120), swarm.logs()
        agent.send_signal(signal.SIGSTOP)
        try:
            rejects = wire.Rejects(logging.getLogger("test"))
            while True:  # every tick's f2 pose: the forged answer of f1 to that tick
                pose = wire.decode(wire.Pose, f2.handler.recv().payload.to_bytes(), "",
                                   rejects)
                if pose is None or pose.t < 1.0:
                    continue
                if pose.t >= 3.0:
                    break
                # Sequence numbers above the real agent's, and growing: each answer fresh.
                session.put(wire.key_setpoint(f, "f1"), wire.encode(wire.Setpoint(
                    sender="f1", seq=2**61 + pose.tick, t=pose.t, tick=pose.tick,
                    pos=pose.pos)), congestion_control=block)
                hijacked += 1
        finally:
            agent.send_signal(signal.SIGCONT)
        f2.undeclare()
        sub.undeclare()
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    plant = s.processes["plant/plant"]
    sc = load_scenario(resolve_scenario(f))
    cols = formation_columns(sc.ids, sc.followers).read(out / "timeseries.csv")
    pos = {v: np.column_stack([cols[pos_column(v, a)] for a in AXES]) for v in ("f1", "f2")}
    gap = np.linalg.norm(pos["f1"] - pos["f2"], axis=1)
    print(f"{hijacked} forged setpoints; closest f1 came to f2: {gap.min() * 1e3:.1f} mm; "
          f"separation stops {plant.host.separation_stops}")
    assert hijacked >= 390  # 2 s of ticks
    assert plant.host.separation_stops > 0
    # The commanded points stay 0.3 m apart; the vehicles track them within millimetres.
    assert gap.min() > 0.3 - 0.01
    assert not s.safety_events  # every tick was answered: no lease ran out
    assert s.formation.final_error_m < 0.01


def test_a_monitor_is_not_lied_to_by_a_done_a_frame_of_poses_or_a_status(swarm, tmp_path):
    """Row 7: one RunState "done" made the monitor write a "valid" result of 402 of 3201
    samples; a frame of poses after the end gave a final error of 7.7e-16 with fake
    positions. Row 6: a status claiming to be the plant's, on an agent's key, replaced the
    plant's entry in summary.json. Now the run ends on the plant's own "done" (its own
    status says so too), a frame counts only within the run's ticks and in tick order, and
    a status only for the process its key names: the record is the unattacked one, every
    sample of it, and the plant's entry the plant's."""
    out = tmp_path / "out"
    f = "formation"
    swarm.formation(out, "--duration", "16")
    sc = load_scenario(resolve_scenario(f))
    with client_session(swarm.endpoint) as session:
        m1 = NewestPose(session, f, "m1")
        reached, sub = when_time_reaches(session, f, "m1", 2.0)
        assert reached.wait(120), swarm.logs()
        k, t = m1.get().tick, m1.get().t

        def frame(tick: int) -> bytes:
            return wire.encode(wire.Poses(sender="plant", seq=tick, t=t, tick=tick, poses=[
                wire.VehiclePose(v, (0.0, 0.0, 0.5)) for v in sc.ids]))

        lies = [(wire.key_run(f), wire.encode(wire.RunState(
                    sender="plant", seq=10**6, t=t, phase="done", duration=16.0,
                    clock="lockstep"))),
                (wire.key_space_frame(f), frame(10**6)),  # beyond the run's ticks
                (wire.key_space_frame(f), frame(k + 500)),  # within them, ahead
                # Row 6: the plant's status, on an agent's key (which the ACL gives f2).
                (wire.key_status(f, "agent", "f2"), wire.encode(wire.Status(
                    sender="plant", seq=10**6, t=t, role="plant", state="done",
                    counters={"step_timeouts": 99})))]
        tell(session, f, lies)
        sub.undeclare()
        m1.sub.undeclare()
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    assert s.samples == 16 * 200 + 1
    monitor_own = s.rejected_messages - sum(p.rejected for p in s.processes.values())
    assert monitor_own == 4
    plant = s.processes["plant/plant"]
    assert plant.host.step_timeouts == 0 and plant.host.wall_ms > 0  # the plant's own
    assert s.formation.final_error_m < 0.01


def test_a_rogue_token_for_an_agent_does_not_hide_the_real_agents_death(swarm, tmp_path):
    """Row 3: a liveliness token for f1 from another client kept f1 "alive" after the real
    agent's SIGKILL, and the plant waited a step timeout per tick. Tokens are bound to the
    session that declared them first: the rogue one is ignored and counted, and the real
    agent's death is seen at once."""
    out = tmp_path / "out"
    f = "formation"
    swarm.formation(out, "--duration", "8")
    with client_session(swarm.endpoint) as session:
        reached, sub = when_time_reaches(session, f, "m1", 2.0)
        assert reached.wait(120), swarm.logs()
        # After the real agent's (one before it would hold the id, and the real agent
        # would refuse to start: the first holder is the only one the swarm can tell).
        rogue = session.liveliness().declare_token(wire.key_token(f, "agent", "f1", session))
        flush(session, wire.key_alive(f, "agent", "f1"))
        swarm.procs["agent-f1"].kill()
        swarm.procs["agent-f1"].wait(10)
        del swarm.procs["agent-f1"]
        s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
        rogue.undeclare()
        sub.undeclare()
    plant = s.processes["plant/plant"]
    assert plant.host.impostor_tokens == 1
    # Two sessions for f1 (issue 25): a dispute, f1 held from then on.
    assert plant.host.disputed_agents == 1
    assert plant.host.step_timeouts == 0
    assert [e.mode.value for e in s.safety_events if e.uav == "f1"] == ["hold", "land",
                                                                          "landed"]


def test_two_agents_for_one_vehicle_started_at_once_never_both_fly(swarm, tmp_path):
    """Row 5: two agents with the same id started at the same instant both ran (3 of 6
    trials): the duplicate check ran before the token. Now each declares its token, then
    watches for another session's token for its id: seen, it withdraws and exits 2. Of a
    pair started at once, never both stay; three trials, each with a fresh pair."""
    swarm.router()
    swarm.spawn("plant", "plant", "--scenario", "formation", "--no-wait-monitor")
    for trial in range(3):
        names = [f"agent-f1-{trial}-{n}" for n in range(2)]
        pair = [swarm.spawn(name, "agent", "--scenario", "formation", "--id", "f1")
                for name in names]

        def settled(name: str, proc) -> bool:  # exited, or past its check ("up")
            return (proc.poll() is not None
                    or " up (formation)" in (tmp_path / f"{name}.log").read_text())

        deadline = time.monotonic() + 120
        while not all(settled(n, p) for n, p in zip(names, pair)):
            assert time.monotonic() < deadline, swarm.logs()
            time.sleep(0.05)  # polling the processes' state, with a deadline
        running = [p for p in pair if p.poll() is None]
        exited = [p for p in pair if p.poll() is not None]
        print(f"trial {trial}: {len(running)} running, {len(exited)} refused")
        assert len(running) <= 1, swarm.logs()
        assert all(p.returncode == ExitStatus.CONFIG for p in exited), swarm.logs()
        for p in running:
            p.terminate()
            p.wait(30)


def test_tokens_for_every_agent_and_the_monitor_before_the_start_cost_a_bounded_start(
        swarm, tmp_path):
    """Row 4: a client that declares the tokens of every agent and of the monitor before
    the run starts holds those ids (without access control, the first holder is the only
    one the swarm can tell; under it only an id's credentials may declare its token). The
    real agents refuse to start as duplicates (exit 2, naming the holder's session), and the
    plant used to run one tick per 5 s. Now it waits the start-up timeout once for the
    silent holders, flies on without them (their vehicles hold, then land, inside the
    region), ends, and every process exits; the summary says what happened: no agent
    status, one step timeout, the real monitor's second token counted."""
    sc_text = (ROOT / "deploy" / "scenarios" / "formation.toml").read_text()
    scenario = tmp_path / "formation.toml"
    scenario.write_text(sc_text + "\n[timing]\nstartup_timeout_s = 10.0\n")
    sc = load_scenario(resolve_scenario(str(scenario)))
    out = tmp_path / "out"
    f = "formation"
    swarm.router()
    with client_session(swarm.endpoint) as session:
        held = [session.liveliness().declare_token(wire.key_token(f, "agent", v, session))
                for v in sc.ids]
        held.append(session.liveliness().declare_token(
            wire.key_token(f, "monitor", "monitor", session)))
        flush(session, wire.key_alive(f, "monitor", "monitor"))
        swarm.experiment(out, "--duration", "4", scenario=str(scenario))
        for v in sc.ids:
            assert swarm.wait(f"agent-{v}", 120) == ExitStatus.CONFIG, swarm.logs()
            assert "another agent for" in (tmp_path / f"agent-{v}.log").read_text()
        assert swarm.wait("plant", 120) == 0, swarm.logs()
        assert swarm.wait("monitor", 120) == 0, swarm.logs()
        for token in held:
            token.undeclare()
    s = read_summary(out)
    plant = s.processes["plant/plant"]
    print(f"plant: {plant.host.step_timeouts} step timeout(s), {plant.host.impostor_tokens} "
          f"second tokens; {len(s.safety_events)} safety events")
    assert not [name for name in s.processes if name.startswith("agent/")]
    assert plant.host.step_timeouts == 1  # once, at tick 0; not once per tick
    # The real monitor's token, second for its id (the real agents never declare theirs:
    # they see the held ones first); the real monitor records all the same.
    assert plant.host.impostor_tokens == 1
    assert s.samples == 4 * 200 + 1  # the plant ran every tick
    modes = {v: [e.mode.value for e in s.safety_events if e.uav == v] for v in sc.ids}
    assert all(m[:2] == ["hold", "land"] for m in modes.values()), modes
    lo, hi = np.array(sc.region.lo), np.array(sc.region.hi)
    for p in s.final_positions:
        assert np.all(lo <= np.array(p.pos)) and np.all(np.array(p.pos) <= hi), p


def test_a_forged_history_adds_no_safety_event_and_no_frame(swarm, tmp_path):
    """The monitor asks the plant's history (feswarm.host.history) at the end for the safety
    actions and frames it missed. Without access control anyone may declare a queryable on
    those keys: here a forger answers with a landing of f1 and a frame of every vehicle at a
    corner. Replies count only from the session that holds the plant's token: the summary
    has neither, and counts the forger's replies."""
    out = tmp_path / "out"
    f = "formation"
    swarm.formation(out, "--duration", "4")
    base = wire.key_history(f, "plant", "plant")
    forged_event = wire.encode(wire.UavStatus(
        sender="plant", seq=10**6, t=1.0, mode=wire.Mode.LAND, reason="forged",
        cause=wire.Cause.ESTOP))

    def answer(query: zenoh.Query) -> None:
        query.reply(f"{base}/uav/f1/status", forged_event)
        query.reply(f"{base}/frame/{4 * 200}", wire.encode(wire.Poses(
            sender="plant", seq=4 * 200, t=4.0, tick=4 * 200,
            poses=[wire.VehiclePose(v, (1.8, 1.8, 1.8), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
                   for v in ("m1", "m2", "f1", "f2", "f3")])))

    with client_session(swarm.endpoint) as session:
        forger = session.declare_queryable(f"{base}/**", answer)
        s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
        forger.undeclare()
    assert not [e for e in s.safety_events if e.reason == "forged"], s.safety_events
    monitor_rejects = s.rejected_messages - sum(p.rejected for p in s.processes.values())
    assert monitor_rejects >= 2, s  # the forged event and frame, at least once each
    pos = {p.id: p.pos for p in s.final_positions}
    assert pos["f1"] != [1.8, 1.8, 1.8]
    assert s.samples == 4 * 200 + 1  # every tick, each the plant's


# -- issue 25: on the open router, what cannot be prevented is detected and counted ----------

FORGED = (0.123, 0.456, 0.789)  # where the forged frames put every vehicle


def forge_each(session: zenoh.Session, key: str, kind: type[wire.Msg], until_t: float,
               forge: Callable[[Any], tuple[str, bytes]]) -> threading.Thread:
    """A thread that, on each message of ``kind`` on ``key`` from t = 2 s until ``until_t``
    (its own lies, which come back on that key, left aside), puts what ``forge`` makes of
    it (the run's clock: lockstep waits for nobody here)."""
    sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(256))
    rejects = wire.Rejects(logging.getLogger("test"))
    told: set[bytes] = set()

    def loop() -> None:
        try:
            while True:
                payload = sub.handler.recv().payload.to_bytes()
                msg = wire.decode(kind, payload, key, rejects)
                if msg is None or msg.t < 2.0 or payload in told:
                    continue
                if msg.t >= until_t:
                    break
                lie = forge(msg)
                told.add(lie[1])
                session.put(*lie, congestion_control=zenoh.CongestionControl.BLOCK)
        finally:
            sub.undeclare()

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    return thread


def test_on_the_open_router_a_done_a_frame_a_pose_and_a_second_plant_are_detected(
        swarm, tmp_path):
    """Issue 25, rows 1, 2, 4, 5 and 9 in one lockstep run, each on its own keys:

    - a RunState "done" at the run's duration and a Status "done" on status/plant/plant,
      at t = 2 s (every agent ended, and the monitor wrote 426 of 3201 samples "evaluated"):
      each agent and the monitor count both and ignore them;
    - from 2 to 3 s, a frame of tick k + 1 (every vehicle at one forged point) on each
      plant frame of tick k (1476 recorded ticks showed f1 where it was not): the monitor
      counts the conflicts and leaves those ticks out; no forged position is in the record;
    - from 2 to 3 s, a pose of tick k + 1, 0.5 m off, on f1's own key on each real f1 pose
      of tick k (f1 and f2 took the lie: final error 2.47 m): f1 and f2 count the conflicts
      and keep their last setpoints on those ticks, then converge again;
    - a second plant started on the swarm name (its "done" ended the run at 1847 of 3201
      samples): it refuses to start (exit 2, naming the holder), and the record is the first
      plant's."""
    out = tmp_path / "out"
    f = "formation"
    swarm.formation(out, "--duration", "16")
    sc = load_scenario(resolve_scenario(f))
    period = sc.planner.tau_s

    def pose_lie(p: wire.Pose) -> tuple[str, bytes]:
        x, y, z = p.pos
        return wire.key_pose(f, "f1"), wire.encode(wire.Pose(
            sender="plant", seq=p.tick + 1, t=(p.tick + 1) * period, tick=p.tick + 1,
            pos=(x + 0.5, y, z)))

    def frame_lie(fr: wire.Poses) -> tuple[str, bytes]:
        k = fr.tick + 1
        return wire.key_space_frame(f), wire.encode(wire.Poses(
            sender="plant", seq=k, t=k * period, tick=k,
            poses=[wire.VehiclePose(v, FORGED) for v in sc.ids]))

    with client_session(swarm.endpoint) as session:
        forgers = [forge_each(session, wire.key_pose(f, "f1"), wire.Pose, 3.0, pose_lie),
                   forge_each(session, wire.key_space_frame(f), wire.Poses, 3.0, frame_lie)]
        reached, sub = when_time_reaches(session, f, "m1", 2.0)
        assert reached.wait(120), swarm.logs()
        tell(session, f, [
            (wire.key_run(f), wire.encode(wire.RunState(
                sender="plant", seq=10**6, t=16.0, phase="done", duration=16.0,
                clock="lockstep"))),
            (wire.key_status(f, "plant", "plant"), wire.encode(wire.Status(
                sender="plant", seq=10**6, t=16.0, role="plant", state="done",
                flies=sc.ids)))])
        second = swarm.spawn("plant-2", "plant", "--scenario", f, "--duration", "16")
        assert second.wait(120) == ExitStatus.CONFIG, swarm.logs()
        del swarm.procs["plant-2"]
        for thread in forgers:
            thread.join(120)
            assert not thread.is_alive(), swarm.logs()
        sub.undeclare()
    assert "another plant or bridge `plant` is running" in (tmp_path / "plant-2.log"
                                                            ).read_text()
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S)
    procs = s.processes
    agents = {v: procs[f"agent/{v}"].agent for v in sc.ids}
    print({v: (a.early_dones, a.pose_conflicts, a.conflict_holds) for v, a in agents.items()})
    print(s.reports[-1].note if s.reports else "no report", s.samples)
    assert all(a.early_dones == 2 for a in agents.values()), agents
    for v in ("f1", "f2"):  # f1's pose is read by f1 and f2
        assert agents[v].pose_conflicts > 0 and agents[v].conflict_holds > 0, agents[v]
    assert agents["f3"].pose_conflicts == 0
    (note,) = [r.note for r in s.reports if r.sender == "monitor/monitor"]
    assert "RunState: done not reached x1" in note and "Status: done not reached x1" in note
    assert "Poses: conflict" in note
    plant = procs["plant/plant"]
    assert plant.host.step_timeouts == 0 and plant.host.wall_ms > 0  # the plant's own
    assert 16 * 200 + 1 - 300 < s.samples < 16 * 200 + 1  # the conflicted ticks left out
    cols = formation_columns(sc.ids, sc.followers).read(out / "timeseries.csv")
    for v in sc.ids:
        xyz = np.column_stack([cols[pos_column(v, a)] for a in AXES])
        assert not np.any(np.all(np.isclose(xyz, FORGED), axis=1)), v
    assert s.formation.final_error_m < 0.01
