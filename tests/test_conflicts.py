"""On an open router anyone may say anything under any name (issue 25): what can be detected
is two different contents for one thing. Each detection here is the shells' logic fed
decoded messages, as the multiprocess lies (tests/test_lies.py) feed it through Zenoh:

- a "done" at a run time not reached: ignored and counted (agents, monitor);
- a second, different pose or frame for a tick taken: counted; the agent keeps its last
  setpoint near that tick, the monitor leaves the tick out of the record; an identical
  repeat (the plant sending a tick again) is no conflict;
- two sessions holding one agent's id: the host holds that vehicle (its setpoints refused,
  counted, a lockstep tick not waiting for it);
- a second host under one id: refused at its start, naming the holder.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Any

import pytest
import zenoh
from feswarm.agents.loop import AgentLoop
from feswarm.agents.pace import LockstepPace
from feswarm.agents.poses import CONFLICT_HOLD_TICKS, Conflicts, NeighbourPoses, PoseInbox
from feswarm.agents.run_end import DONE_SLACK_S, POSES_STOPPED_S, RunEnd
from feswarm.agents.sensing import NeighbourSensing

from feswarm.host.claims import Claims
from feswarm.host.intake import SetpointInbox
from feswarm.host.ownership import (
    CLAIMS_HEARD_S,
    HostConflict,
    ask_for_hosts,
    check_ownership,
    claims_unheard,
    refuse_second_host,
)
from feswarm.kernel import wire
from feswarm.kernel.counters import AgentCounters, HostCounters
from feswarm.kernel.inbox import Members
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.kernel.session import ZenohOptions, flush, open_session, router_config
from feswarm.monitor.conflicts import conflict_note
from feswarm.monitor.recorder import Recorder
from tests.conftest import client_session, free_port

SC = load_scenario(resolve_scenario("formation"))
SWARM = SC.name
PERIOD = SC.planner.tau_s
DURATION = SC.duration_s


@dataclass
class Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


class Sample:
    """What the shells read of a zenoh.Sample (which Python code cannot construct)."""

    def __init__(self, key_expr: str, payload: Payload,
                 kind: zenoh.SampleKind = zenoh.SampleKind.PUT) -> None:
        self.key_expr, self.payload, self.kind = key_expr, payload, kind


def sample(key: str, msg: wire.Msg) -> Any:
    return Sample(key, Payload(wire.encode(msg)))


def token(role: str, ident: str, zid: str, *, put: bool = True) -> Any:
    kind = zenoh.SampleKind.PUT if put else zenoh.SampleKind.DELETE
    return Sample(f"fes/v1/{SWARM}/alive/{role}/{ident}/{zid}", Payload(b""), kind)


def rejects() -> wire.Rejects:
    return wire.Rejects(logging.getLogger("test"))


def pose(tick: int, x: float = 0.0, uav: str = "f1") -> Any:
    return sample(wire.key_pose(SWARM, uav), wire.Pose(
        sender="plant", seq=tick, t=tick * PERIOD, tick=tick, pos=(x, 0.0, 1.0)))


def run_state(seq: int, t: float, phase: wire.Phase = "done") -> Any:
    return sample(wire.key_run(SWARM), wire.RunState(
        sender="plant", seq=seq, t=t, phase=phase, duration=DURATION, clock="lockstep"))


def host_status(seq: int, t: float, state: str = "done") -> Any:
    return sample(wire.key_status(SWARM, "plant", "plant"), wire.Status(
        sender="plant", seq=seq, t=t, role="plant", state=state, flies=SC.ids))


# -- agents: the run's end -------------------------------------------------------------------

def run_end() -> tuple[RunEnd, AgentCounters, wire.Rejects]:
    plants = Members()
    plants.on_sample(token("plant", "plant", "aaaa"))
    counters, r = AgentCounters(), rejects()
    return RunEnd(r, plants, DURATION, "f1", Claims(SC.ids, r), counters, PERIOD), counters, r


def test_an_agent_ignores_a_done_at_a_time_its_own_poses_have_not_reached():
    """Issue 25, row 1: one RunState "done" at the run's duration ended every agent at
    t = 2 s. Now it is counted and ignored; the host's real "done", at the time the agent's
    own poses reached, ends the run."""
    end, counters, _ = run_end()
    end.reach(2.0)
    end.on_run(run_state(10**6, DURATION))  # the lie: the run's end, 23 s ahead
    end.on_host_status(host_status(10**6, DURATION))  # with the host's Status "done" too
    assert not end.done.is_set() and counters.early_dones == 2
    end.reach(DURATION)
    end.on_run(run_state(10**6 + 1, DURATION))
    assert end.done.is_set()


def test_a_done_just_ahead_of_the_own_poses_waits_for_them_and_an_early_end_needs_the_status():
    end, counters, _ = run_end()
    end.reach(DURATION - 0.3)
    end.on_run(run_state(5, DURATION))  # within DONE_SLACK_S: the last poses are coming
    assert not end.done.is_set() and counters.early_dones == 0
    end.reach(DURATION - PERIOD)  # the host's last poses may be a tick before its "done"
    assert end.done.is_set()
    # An early end (every vehicle landed by an emergency stop) needs the host's status too.
    end, counters, _ = run_end()
    end.reach(8.0)
    end.on_run(run_state(5, 8.0))
    assert not end.done.is_set()
    end.on_host_status(host_status(3, 8.0))
    assert end.done.is_set() and counters.early_dones == 0
    assert DONE_SLACK_S < DURATION


def test_a_done_is_believed_once_the_own_poses_have_stopped_coming():
    """A vehicle whose pose is lost for the rest of a realtime run: its agent's own poses
    stopped; the host's "done" is then believed without its time reached (before the
    first own pose, it never is)."""
    end, counters, _ = run_end()
    end.pose_at -= POSES_STOPPED_S + 1  # long before the first own pose: nothing reached
    end.on_run(run_state(1, DURATION))
    assert not end.done.is_set() and counters.early_dones == 1
    end.reach(5.0)
    end.pose_at -= POSES_STOPPED_S + 1  # its own poses stopped at 5 s
    end.on_run(run_state(2, DURATION))
    assert end.done.is_set() and counters.early_dones == 1


def test_a_realtime_step_on_the_same_stale_pose_is_not_a_pose_coming():
    """A realtime agent steps every tau on its newest own pose, the same one again while
    none comes (a lost vehicle; a bridge whose last pose is a pose period before its
    "done"). Those steps kept the own poses "coming": the lost vehicle's agent ignored the
    bridge's "done" and ended PLANT_GONE_S after the bridge had gone, and every agent
    waited for the bridge's tokens to go."""
    end, counters, _ = run_end()
    end.reach(5.0)
    end.pose_at -= POSES_STOPPED_S + 1  # the last new own pose, at 5 s, long ago
    for _ in range(3):
        end.reach(5.0)  # steps on that pose again
    end.on_run(run_state(1, DURATION))
    assert end.done.is_set() and counters.early_dones == 0
    # A new own pose is a pose coming: the "done" ahead of it is not believed.
    end, counters, _ = run_end()
    end.reach(5.0)
    end.pose_at -= POSES_STOPPED_S + 1
    end.reach(5.0 + PERIOD)
    end.on_run(run_state(1, DURATION))
    assert not end.done.is_set() and counters.early_dones == 1


# -- agents: a second pose for a tick ----------------------------------------------------------

def test_a_second_different_pose_for_a_tick_is_a_conflict_and_an_identical_one_is_not():
    """Issue 25, row 5: a pose of tick k + 1 on f1's own key after each real pose of tick k
    was taken (the first per tick won); now the real one, second, is compared with it."""
    counters = AgentCounters()
    conflicts = Conflicts(counters)
    inbox = PoseInbox(rejects(), 10**6, conflicts)
    order = inbox.order()
    assert inbox.take(pose(10), order).pose is not None
    own = inbox.take(pose(10), order)  # the plant sending tick 10 again: the same pose
    assert own.pose is None and own.again == 10 and counters.pose_conflicts == 0
    assert inbox.take(pose(11, x=0.5), order).pose is not None  # the lie, first
    assert not conflicts.near(11)
    inbox.take(pose(11), order)  # the plant's, second: different
    assert counters.pose_conflicts == 1
    assert conflicts.near(11) and conflicts.near(11 + CONFLICT_HOLD_TICKS)
    assert not conflicts.near(12 + CONFLICT_HOLD_TICKS)


class NoSession:
    def declare_subscriber(self, key: str, handler: object) -> object:
        return object()


def test_a_neighbours_second_different_pose_is_a_conflict_of_the_agent():
    counters = AgentCounters()
    conflicts = Conflicts(counters)
    poses = NeighbourPoses(NoSession(), SWARM, ["f2"], PoseInbox(rejects(), 10**6, conflicts),
                           [], counters)
    poses.store("f2", pose(7, uav="f2"))
    poses.store("f2", pose(7, uav="f2"))  # again, the same: a resend
    poses.store("f2", pose(7, x=1.0, uav="f2"))
    assert counters.pose_conflicts == 1 and conflicts.near(7)


class Channel:
    """The own-pose channel: what is in it, taken without waiting."""

    def __init__(self, samples: list[Any]) -> None:
        self.samples = samples

    def try_recv(self) -> Any:
        return self.samples.pop(0) if self.samples else None

    def recv(self) -> Any:
        return self.samples.pop(0)


class Planner:
    """A formation planner's conflict side: its inbox and its own pose's order."""

    def __init__(self, counters: AgentCounters) -> None:
        self.conflicts = Conflicts(counters)
        self.inbox = PoseInbox(rejects(), 10**6, self.conflicts)
        self.order = self.inbox.order()

    def take(self, s: Any) -> Any:
        return self.inbox.take(s, self.order)

    def conflicted(self, tick: int) -> bool:
        return self.conflicts.near(tick)


def test_the_agent_keeps_its_last_setpoint_on_a_tick_whose_plant_pose_came_after_a_lie():
    """Lockstep: the lie of tick 11 came first and was planned on; the plant's own pose of
    tick 11, already in the channel, is taken before the answer goes: the conflict is seen,
    and the answer to tick 11 is the last setpoint (counted), not the step on the lie."""
    counters = AgentCounters()
    planner = Planner(counters)
    sent: list[bytes] = []
    pace = LockstepPace(SC, counters, sent.append)
    reached: list[tuple[float, bool]] = []
    channel = Channel([pose(10), pose(11, x=0.5), pose(11)])

    def reach(t: float, *, counts: bool = True) -> None:
        reached.append((t, counts))

    loop = AgentLoop(SC, "f1", planner, pace, Any, counters, channel, Any,  # type: ignore[arg-type]
                     threading.Event(), reach)
    own = pace.own_pose(channel, planner.take, None)
    assert own is not None and own.tick == 10
    assert loop.unless_conflicted(own, (1.0, 1.0, 1.0)) == (1.0, 1.0, 1.0)
    lie = pace.own_pose(channel, planner.take, own)
    assert lie is not None and lie.pos[0] == 0.5
    assert loop.unless_conflicted(lie, (9.0, 9.0, 9.0)) == (1.0, 1.0, 1.0)  # held
    assert counters.conflict_holds == 1 and counters.pose_conflicts == 1
    # The conflicted tick is no time reached: its pose came, that is all.
    assert reached == [(10 * PERIOD, True), (11 * PERIOD, False)]


# -- the host: who flies a vehicle ---------------------------------------------------------------

def test_two_sessions_holding_one_agents_id_hold_its_vehicle():
    """Issue 25, rows 3 and 6: the first token for an id won. Now a second session's token
    for a held id is a dispute: the host refuses its setpoints (counted), a lockstep tick
    does not wait for it, and the vehicle holds (the setpoint lease); once one session is
    left the dispute is over."""
    agents = Members()
    inbox = SetpointInbox(SC, rejects(), counters=(c := HostCounters()),
                          disputed=agents.disputed)
    agents.on_sample(token("agent", "f1", "real"))
    agents.on_sample(token("agent", "f2", "real2"))
    inbox.publishing(3)
    inbox.on_sample(sample(wire.key_setpoint(SWARM, "f1"), wire.Setpoint(
        sender="f1", seq=1, t=0.0, tick=3, pos=(0.0, 0.0, 1.0))))
    agents.on_sample(token("agent", "f1", "rogue"))
    assert agents.disputed() == {"f1"} and agents.disputes == 1 and agents.impostors == 1
    inbox.on_sample(sample(wire.key_setpoint(SWARM, "f1"), wire.Setpoint(
        sender="f1", seq=2, t=0.0, tick=3, pos=(1.0, 0.0, 1.0))))
    assert c.disputed_setpoints == 1
    assert [sp.seq for sp in inbox.recent.get("f1")] == [1]
    recent = inbox.recent.snapshot()
    assert inbox.answered(recent, 3, {"f1"})  # not waited for
    assert not inbox.answered(recent, 3, {"f1", "f2"})  # f2 is
    agents.on_sample(token("agent", "f1", "rogue", put=False))
    assert agents.disputed() == set() and "f1" in agents.alive


def test_a_host_id_bound_to_another_session_after_its_holder_left_is_counted():
    hosts = Members()
    hosts.on_sample(token("plant", "plant", "first"))
    hosts.on_sample(token("plant", "plant", "first", put=False))
    hosts.on_sample(token("plant", "plant", "second"))  # restarted under the name
    assert hosts.rebinds == 1 and hosts.holder("plant") == "second"


@pytest.fixture(scope="module")
def endpoint():
    ep = f"tcp/127.0.0.1:{free_port()}"
    with open_session(router_config(ZenohOptions(endpoints=(ep,)))):
        yield ep


def test_a_host_that_said_done_and_left_ends_an_agent_whose_vehicle_never_flew(endpoint,
                                                                                caplog):
    """A vehicle the bridge refused at take-off has no own pose: its agent cannot believe
    the bridge's "done" by its poses (counted as early), and waited PLANT_GONE_S after the
    bridge had gone. A host that said "done" and whose token then went has ended the run."""
    end, counters, _ = run_end()
    end.on_run(run_state(1, DURATION))
    assert not end.done.is_set() and counters.early_dones == 1
    end.plants.on_sample(token("plant", "plant", "aaaa", put=False))  # the bridge leaves
    ended = threading.Event()
    with client_session(endpoint) as session, caplog.at_level(logging.INFO, "agent"):
        watcher = threading.Thread(target=end.watch, args=(session, ended.set), daemon=True)
        watcher.start()
        assert ended.wait(60)
        watcher.join(5)
    said = [r.getMessage() for r in caplog.records if r.name == "agent"]
    assert "plant said `done` and left: the run is over" in said, said
    assert not [m for m in said if "no plant or bridge" in m], said


def test_a_second_host_under_a_running_ones_id_refuses_to_start(endpoint):
    """Issue 25, item 6: a second plant on the same swarm name used to run beside the first
    (its "done" ended the record at 1847 of 3201 samples). A feswarm host asks for its id's
    token before it declares anything, and refuses, naming the holder; two started at the
    same instant each see the other's token and both refuse."""
    with client_session(endpoint) as first, client_session(endpoint) as second:
        held = first.liveliness().declare_token(wire.key_token(SWARM, "plant", "plant", first))
        flush(first, wire.key_alive(SWARM, "plant", "plant"))
        with pytest.raises(HostConflict, match=f"session {first.info.zid()} holds"):
            refuse_second_host(second, SWARM, "plant")
        refuse_second_host(second, SWARM, "bridge")  # another id: free
        hosts = Members()
        hosts.on_sample(token("plant", "plant", str(first.info.zid())))
        hosts.on_sample(token("plant", "plant", str(second.info.zid())))
        r = rejects()
        for me in (first, second):
            with pytest.raises(HostConflict, match="not starting a second one"):
                check_ownership(me, hosts, Claims(SC.ids, r), SWARM, "plant")
        held.undeclare()


def test_a_host_starts_once_it_has_heard_every_known_hosts_claim_not_after_a_window(endpoint):
    """Every start waited CLAIMS_HEARD_S (1.5 s) to hear other hosts' claims, alone or not.
    A host now asks the router for the hosts' tokens once its own is up, and waits for the
    claims of those it knows (at most that long): alone, it waits for nobody."""
    with client_session(endpoint) as bridge, client_session(endpoint) as plant:
        held = bridge.liveliness().declare_token(wire.key_token(SWARM, "bridge", "b1", bridge))
        flush(bridge, wire.key_alive(SWARM, "bridge", "b1"))
        hosts, claims = Members(), Claims(SC.ids, rejects())
        ask_for_hosts(plant, SWARM, hosts)
        assert hosts.current() == {"b1"}
        assert claims_unheard(hosts, claims, "plant", 0.0) == ["b1"]
        assert claims_unheard(hosts, claims, "plant", CLAIMS_HEARD_S) == []  # claims nothing
        st = wire.Status(sender="b1", seq=0, t=0.0, role="bridge", state="starting",
                         flies=["f1"])
        claims.take(wire.key_status(SWARM, "bridge", "b1"), st)
        assert claims_unheard(hosts, claims, "plant", 0.0) == []  # heard: no more waiting
        held.undeclare()
    alone = Members()
    alone.on_sample(token("plant", "plant", "aaaa"))  # its own token only
    assert claims_unheard(alone, Claims(SC.ids, rejects()), "plant", 0.0) == []


# -- the monitor -------------------------------------------------------------------------------

def frame(tick: int, x: float = 0.0, sender: str = "plant") -> Any:
    return sample(wire.key_space_frame(SWARM), wire.Poses(
        sender=sender, seq=tick, t=tick * PERIOD, tick=tick,
        poses=[wire.VehiclePose(v, (x, 0.0, 1.0)) for v in SC.ids]))


class Ring:
    def __init__(self) -> None:
        self.samples: list[Any] = []

    def try_recv(self) -> Any:
        return self.samples.pop(0) if self.samples else None


def recorder() -> tuple[Recorder, dict[str, Ring]]:
    plants = Members()
    plants.on_sample(token("plant", "plant", "aaaa"))
    rec = Recorder(SC, rejects(), plants)
    rec.on_status(host_status(0, 0.0, "starting"))  # its claim: every vehicle
    return rec, {k: Ring() for k in ("statuses", "uav", "runs", "poses")}


def drain(rec: Recorder, rings: dict[str, Ring]) -> None:
    rec.drain(rings["statuses"], rings["uav"], rings["runs"], rings["poses"])


def test_the_monitor_leaves_out_a_tick_two_different_frames_came_for():
    """Issue 25, row 4: a frame of tick k + 1 sent on each plant frame of tick k: the first
    per tick won, and 1476 recorded ticks showed f1 0.5 m from where it flew. Now the
    plant's frame, second, conflicts with the lie: counted, and the tick is left out of the
    record whichever came first; a frame sent again, equal, is no conflict."""
    rec, rings = recorder()
    rings["poses"].samples += [frame(0), frame(1), frame(1), frame(2, x=0.5), frame(2),
                               frame(3), frame(2)]
    drain(rec, rings)
    # The equal frame(1) again is a repeat: no rejection (feswarm.monitor.conflicts).
    assert rec.rejects.by_kind == {"Poses: conflict": 2} and rec.frames.again == 1
    assert sorted({s[0] for s in rec.kept_samples()}) == [0, 1, 3]
    assert all(s[3][0] == 0.0 for s in rec.kept_samples())
    assert rec.missing_ticks("plant") == [(4, None)]  # not asked of the history either
    note = conflict_note(rec.rejects, rec.plants, Members())
    assert "Poses: conflict x2" in note and "left out of the record" in note


def assert_the_plants_done_ends_the_record(rec: Recorder, rings: dict[str, Ring],
                                           last: int) -> None:
    """The plant's own Status and RunState "done" (after its frames up to tick ``last``)
    end the record, with every sample kept."""
    rings["statuses"].samples.append(host_status(10**6 + 1, DURATION))
    rings["runs"].samples.append(run_state(10**6 + 1, DURATION))
    drain(rec, rings)
    assert rec.done.is_set() and rec.end_t == DURATION
    assert len(rec.kept_samples()) == (last + 1) * len(SC.ids)


def test_the_monitor_ignores_a_done_its_frames_have_not_reached():
    """Issue 25, row 2: a RunState "done" and a Status "done" on status/plant/plant made the
    monitor exit "evaluated" with 426 of 3201 samples. Both are counted and ignored; the
    plant's own, after its last frames, end the record."""
    rec, rings = recorder()
    rings["poses"].samples += [frame(k) for k in range(400)]
    rings["statuses"].samples.append(host_status(10**6, DURATION))
    rings["runs"].samples.append(run_state(10**6, DURATION))
    drain(rec, rings)
    assert not rec.done.is_set()
    assert rec.rejects.by_kind == {"Status: done not reached": 1,
                                   "RunState: done not reached": 1}
    last = round(DURATION / PERIOD)
    rings["poses"].samples += [frame(k) for k in range(400, last + 1)]
    assert_the_plants_done_ends_the_record(rec, rings, last)


def test_a_done_after_frames_only_the_history_brought_ends_the_record():
    """A router cut near a realtime run's end took its last frames from the subscriptions;
    the host's history brings them (feswarm.monitor.history_fill), and the run has reached
    the plant's "done" by them: the plant's next one ends the record."""
    rec, rings = recorder()
    rings["poses"].samples += [frame(k) for k in range(400)]
    drain(rec, rings)
    last = round(DURATION / PERIOD)
    rings["runs"].samples.append(run_state(10**6, DURATION))
    drain(rec, rings)
    assert rec.rejects.by_kind == {"RunState: done not reached": 1}
    for k in range(400, last + 1):  # what history_fill does with each frame it brings
        f = wire.decode(wire.Poses, frame(k).payload.to_bytes(), "", rec.rejects)
        rec.record_frame(f, wire.key_space_frame(SWARM), set(SC.ids), frame(k).payload.to_bytes())
        rec.frames.reached_by_history("plant", f.t)
    assert_the_plants_done_ends_the_record(rec, rings, last)


def test_a_safety_action_said_twice_with_different_contents_keeps_the_first_counted():
    """The history brings each safety action again, the same; a different one under the
    same (vehicle, sender, seq) is a conflict: counted, the first kept."""
    rec, _ = recorder()
    key = wire.key_uav_status(SWARM, "f1")
    for mode in (wire.Mode.HOLD, wire.Mode.HOLD, wire.Mode.LAND):
        rec.on_uav_status(sample(key, wire.UavStatus(sender="plant", seq=0, t=1.0, mode=mode)))
    assert [e.mode for e in rec.safety_events] == [wire.Mode.HOLD]
    assert rec.rejects.by_kind == {"UavStatus: conflict": 1}


def test_a_forged_sequence_number_does_not_lock_out_the_hosts_own_messages():
    """Issue 12's lesson, kept: a host's status and run state are not ordered by their
    sequence numbers (one forged with seq 10^6 would make every real one look old); the
    plant's own "done" after a forged high seq still ends the record."""
    rec, rings = recorder()
    rings["statuses"].samples.append(host_status(10**6, 0.5, "running"))
    rings["runs"].samples.append(run_state(10**6, 0.5, "running"))
    rings["poses"].samples += [frame(k) for k in range(round(DURATION / PERIOD) + 1)]
    rings["statuses"].samples.append(host_status(7, DURATION))
    rings["runs"].samples.append(run_state(9, DURATION))
    drain(rec, rings)
    assert rec.done.is_set() and rec.rejects.total == 0


class TileSession:
    """Declares subscribers that never bring anything: tiles are handed to ``_store``."""

    def declare_subscriber(self, key: str, handler: object) -> object:
        return object()


def test_a_second_different_pose_in_a_coverage_tile_is_a_conflict_and_a_reply_is_not():
    """Issue 25, row 8: a pose of tick k + 1 in a space tile made a lockstep coverage run
    end 1.13 m off (baseline 8.2 cm): the first tile entry per tick won. Now a second,
    different entry for a vehicle's tick (its own or a sensed one's) is a conflict; the
    plant's queryable replying the same tile again is none."""
    cov = load_scenario(resolve_scenario("coverage2d"))
    me, other = cov.ids[0], cov.ids[1]
    counters = AgentCounters()
    conflicts = Conflicts(counters)
    sensing = NeighbourSensing(TileSession(), cov, me, rejects(), Members(),
                               LockstepPace(cov, counters, lambda b: None), counters, conflicts)
    key = wire.key_space(cov.name, "0/0/0")

    def tile(tick: int, dx: float = 0.0) -> Any:
        return sample(key, wire.Poses(sender="plant", seq=tick, t=tick * 0.005, tick=tick,
                                      poses=[wire.VehiclePose(me, (0.5 + dx, 0.5, 1.0)),
                                             wire.VehiclePose(other, (1.0, 0.5, 1.0))]))

    sensing._store(tile(4))
    sensing._store(tile(4))  # a query's reply: the same tile
    assert counters.pose_conflicts == 0
    sensing._store(tile(4, dx=0.5))  # a lie about our own pose of tick 4
    assert counters.pose_conflicts == 1 and conflicts.near(4)
    lie = wire.Poses(sender="plant", seq=5, t=0.025, tick=5,
                     poses=[wire.VehiclePose(other, (1.7, 0.5, 1.0))])
    sensing._store(sample(key, lie))  # a sensed vehicle's tick 5, first
    sensing._store(tile(5))  # the plant's: its entry for `other` differs
    assert counters.pose_conflicts == 2 and conflicts.near(5)
