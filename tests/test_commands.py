"""One vehicle's commands in process: the safety layer's per-vehicle landing, grounding and
revival (feswarm.kernel.safety), the refusals (feswarm.host.commands.refusal), the bounded
queue (feswarm.host.command_queue) and the desk between Zenoh's thread and the run's
(CommandDesk): strict decoding, one action per (sender, seq), every saying answered, a
flood judged at a bounded pace, counted and logged in a few lines."""

from __future__ import annotations

import logging
import threading
import time

import msgspec
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.host.command_queue import CommandQueue, Offer, Tally, said_of
from feswarm.host.commands import (
    JUDGED_PER_TICK,
    LOCKSTEP_REFUSAL,
    QUEUED_MOST,
    QUEUED_PER_SENDER,
    CommandDesk,
    refusal,
)
from feswarm.kernel import wire
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.safety import FLY, HOLD, LAND, LANDED, grounded, guard, initial_guard, revived
from feswarm.kernel.scenario import Safety
from feswarm.tools import command as tool

LO, HI = np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.0])
LIM = Safety()
DT = 0.01


def fly(state, ticks: int, wanted, t0: float = 0.0, land=None):
    t, log = t0, []
    for _ in range(ticks):
        t += DT
        state, sp, changes = guard(state, t=t, dt=DT, wanted=wanted,
                                   fresh=np.ones(len(wanted), dtype=bool),
                                   measured=state.commanded, lo=LO, hi=HI, limits=LIM,
                                   land=land)
        log += changes
    return state, sp, log


@settings(max_examples=100, deadline=None)
@given(st.lists(st.booleans(), min_size=2, max_size=6), st.data())
def test_a_land_mask_lands_its_rows_and_leaves_the_others_as_they_were(mask, data):
    n = len(mask)
    start = np.array([[-1.5 + 0.6 * j, 0.0, 1.0] for j in range(n)])
    wanted = start + np.array(data.draw(st.lists(
        st.tuples(*[st.floats(-0.1, 0.1)] * 3), min_size=n, max_size=n)))
    land = np.array(mask)
    with_mask, sp_m, log_m = fly(initial_guard(start, 0.0), 50, wanted, land=land)
    without, sp, _ = fly(initial_guard(start, 0.0), 50, wanted)
    # The masked rows are on their way down, straight down, never faster than the landing.
    assert np.all(with_mask.mode[land] >= LAND)
    assert np.allclose(sp_m[land, :2], start[land, :2])
    assert np.all(sp_m[land, 2] >= start[land, 2] - LIM.land_speed_mps * 50 * DT - 1e-9)
    assert all(new == LAND for j, old, new in log_m if land[j] and old == FLY)
    # The others fly exactly as without a mask (0.6 m apart, moved 0.1 m at most: no
    # separation stop).
    assert np.array_equal(with_mask.mode[~land], without.mode[~land])
    assert np.allclose(sp_m[~land], sp[~land])


def test_a_grounded_row_is_never_flown_and_a_revived_one_flies_from_where_it_is():
    start = np.array([[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    s = grounded(initial_guard(start, 0.0), [1])
    assert list(s.mode) == [FLY, LANDED]
    s, sp, log = fly(s, 20, start + 0.1)
    assert s.mode[1] == LANDED and not log
    here = np.array([1.5, -1.5, 0.5])
    s = revived(s, 1, here, 0.2)
    assert s.mode[1] == FLY and s.fresh_t[1] == 0.2 and np.allclose(s.commanded[1], here)
    # The speed limit leads it in from there, as at the start: no jump.
    _, sp, _ = fly(s, 1, np.array([[-1.0, 0.0, 1.0], [0.0, 0.0, 1.0]]), t0=0.2)
    assert np.linalg.norm(sp[1] - here) <= LIM.max_speed_mps * DT + 1e-9


def test_refusals_say_why():
    ok = dict(swapping=False, spare="", spares=[])
    assert refusal("land", mode=None, **ok).startswith("the run has not started")
    assert refusal("land", mode=FLY, **ok) is None
    assert refusal("land", mode=HOLD, **ok) is None
    assert refusal("estop", mode=LAND, **ok) == "it is landing or down already"
    assert refusal("kill", mode=LAND, **ok) is None  # cutting a landing vehicle: yes
    assert refusal("kill", mode=LANDED, **ok) == "its motors are off already"
    # A kill is taken whatever the vehicle is doing, a swap included.
    assert refusal("kill", mode=LANDED, swapping=True, spare="", spares=[]) is None
    assert refusal("land", mode=FLY, swapping=True, spare="", spares=[]) == \
        "a swap of this vehicle is in progress"
    assert refusal("swap", mode=FLY, **ok) == "swap: no spare named (--spare ROBOT)"
    assert "no spare `cf7` ready here (ready: cf9, cf8" in refusal(
        "swap", mode=FLY, swapping=False, spare="cf7", spares=["cf9", "cf8"])
    assert refusal("swap", mode=FLY, swapping=False, spare="cf9", spares=["cf9"]) is None


class Sample:
    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr, self.payload = key, self

    def to_bytes(self) -> bytes:
        return self._payload


def sample(uav: str, payload: bytes) -> Sample:
    s = Sample(wire.key_command("formation", uav), payload)
    s._payload = payload
    return s


def command(seq: int, action: str = "land", spare: str = "", sender: str = "operator") -> bytes:
    return wire.encode(wire.Command(sender=sender, seq=seq, t=0.0, action=action, spare=spare))


class Replies(list):
    """The desk's answers, (uav, CommandReply), as they are said (from any thread)."""

    def __init__(self) -> None:
        super().__init__()
        self.cond = threading.Condition()

    def __call__(self, uav: str, payload: bytes) -> None:
        with self.cond:
            self.append((uav, wire._DECODERS[wire.CommandReply].decode(payload)))
            self.cond.notify_all()

    def wait_for(self, n: int, desk: CommandDesk | None = None) -> None:
        """Until ``n`` answers are in (and ``desk``'s own thread has nothing left)."""
        def done() -> bool:
            return len(self) >= n and (desk is None or not desk._serving)

        deadline = time.monotonic() + 20
        with self.cond:  # the thread's end is not notified: looked at every 10 ms
            while not done():
                assert time.monotonic() < deadline, list(self)
                self.cond.wait(0.01)


def desk(flown=("f1", "f2"), **kw):
    replies = Replies()
    seq = iter(range(10**6))
    d = CommandDesk("formation", "bridge", ["f1", "f2", "f3"],
                    wire.Rejects(logging.getLogger("test")), replies,
                    lambda: next(seq), counters=HostCounters(),
                    flown=lambda uav: uav in flown, **kw)
    return d, replies


def test_the_desk_takes_each_command_once_and_answers_every_saying():
    d, replies = desk()
    t = [0.0]
    d.open(clock=lambda: t[0])
    d.on_sample(sample("f1", command(7)))
    d.on_sample(sample("f1", command(7)))  # said again before the run's tick: waits
    d.on_sample(sample("f2", command(8, "kill")))
    d.on_sample(sample("f2", command(8, "land")))  # the same seq, another action: its own
    assert replies == []  # the run answers, at its tick, on its own state
    taken = d.take()
    assert sorted((u, c.action) for u, c in taken) == [("f1", "land"), ("f2", "kill"),
                                                       ("f2", "land")]
    taken.sort(key=lambda uc: (uc[0], uc[1].action))
    for (uav, cmd), why in zip(taken, [None, "no", None]):
        t[0] += 0.5
        d.answer(uav, cmd, why)
    d.on_sample(sample("f1", command(7)))  # said again after: the same answer, not acted on
    d.on_sample(sample("f1", command(7)))  # (however often: one answer again per tick)
    assert d.take() == []
    d.answer_again()
    assert [(u, r.accepted, r.seq_of, r.action) for u, r in replies] == [
        ("f1", True, 7, "land"), ("f2", False, 8, "kill"), ("f2", True, 8, "land"),
        ("f1", True, 7, "land")]
    assert replies[0][1] == replies[3][1] and replies[1][1].reason == "no"
    assert [r.t for _, r in replies] == [0.5, 1.0, 1.5, 0.5]  # the run's clock, answered
    c = d.counters
    assert (c.commands_accepted, c.commands_refused, c.commands_repeated) == (2, 1, 3)


def test_the_desk_decodes_strictly_and_keeps_out_of_other_hosts_vehicles():
    d, replies = desk()
    d.on_sample(sample("f3", command(1)))  # flown by another host: it answers, not this one
    d.on_sample(sample("zz", command(2)))  # no such vehicle
    d.on_sample(sample("f1", b"\x93garbage"))
    d.on_sample(sample("f1", msgspec.msgpack.encode(
        {"sender": "op", "seq": 3, "t": 0.0, "action": "explode"})))
    d.on_sample(sample("f1", command(4, "swap", spare="a/b")))  # not a robot name
    assert replies == [] and d.take() == [] and not d._serving
    assert d.rejects.total == 4 and any("unknown uav" in k for k in d.rejects.by_kind)


def test_before_a_run_and_after_it_every_command_is_refused_with_the_hosts_reason():
    d, replies = desk()
    d.on_sample(sample("f1", command(1)))
    replies.wait_for(1, d)  # the desk's own thread answers outside a run
    assert not replies[0][1].accepted and replies[0][1].reason == "the host is not flying yet"
    assert replies[0][1].t == 0.0  # no run's clock yet
    lockstep, said = desk(refused_why=LOCKSTEP_REFUSAL)
    lockstep.on_sample(sample("f1", command(2)))
    said.wait_for(1, lockstep)
    assert said[0][1].reason == LOCKSTEP_REFUSAL and lockstep.take() == []
    d.open(clock=lambda: 7.25)
    d.on_sample(sample("f1", command(3)))
    d.close("the run is over")  # what was still queued is answered, not dropped
    d.on_sample(sample("f1", command(4)))
    replies.wait_for(3, d)
    assert [r.reason for _, r in replies[1:]] == ["the run is over"] * 2
    assert [r.t for _, r in replies[1:]] == [7.25] * 2  # the run's last time
    assert d.counters.commands_refused == 3


def test_a_flood_is_judged_a_few_a_tick_counted_in_full_and_logged_in_a_few_lines(caplog):
    """20 000 commands (a swap with no spare: refused) on one vehicle under one claimed
    sender, one honest command of another sender, then 2 000 under 100 senders: each tick
    judges at most JUDGED_PER_TICK, the honest one within the first tick, every saying is
    counted once (taken, refused, said again or dropped), and the log has a line per kind."""
    d, replies = desk()
    d.open(clock=lambda: 1.0)
    caplog.set_level(logging.WARNING, logger="host")
    flood = 20_000
    for seq in range(flood):  # 10 000 commands, each said twice (as a tool says again)
        d.on_sample(sample("f1", command(seq // 2, "swap", spare="cf7")))
    d.on_sample(sample("f2", command(5, sender="alice")))
    many = 2_000  # under 100 claimed senders: the whole queue fills, the rest is not decoded
    for seq in range(many):
        d.on_sample(sample("f3" if seq % 2 else "f1", command(seq, sender=f"s{seq % 100}")))
    ticks, judged = 0, []
    while taken := d.take():
        assert len(taken) <= JUDGED_PER_TICK
        if ticks == 0:
            assert ("f2", "alice") in [(u, c.sender) for u, c in taken]
        for uav, cmd in taken:
            d.answer(uav, cmd, None if cmd.sender == "alice" else "no spare")
        judged += taken
        d.answer_again()
        ticks += 1
    c = d.counters
    assert c.commands_accepted == 1 and c.commands_refused == len(judged) - 1
    # What waited was judged (the whole queue: f3 is another host's vehicle, not queued);
    # the rest was dropped or said again.
    assert len(judged) == QUEUED_MOST and ticks == QUEUED_MOST // JUDGED_PER_TICK
    assert (c.commands_accepted + c.commands_refused + c.commands_repeated
            + c.commands_dropped) == flood + 1 + many // 2
    assert c.commands_dropped > flood * 0.8 and c.commands_repeated >= QUEUED_PER_SENDER
    assert len(replies) == len(judged)
    assert len(caplog.records) <= 10, [r.getMessage() for r in caplog.records]
    d.close("over")
    said = [r.getMessage() for r in caplog.records]
    assert any("more f1 swap commands dropped" in line for line in said), said
    assert any("more commands dropped undecoded" in line for line in said), said


def test_outside_a_run_a_flood_is_refused_at_the_desks_pace():
    d, replies = desk(refused_why=LOCKSTEP_REFUSAL)
    for seq in range(5_000):
        d.on_sample(sample("f1" if seq % 2 else "f2", command(seq, sender=f"s{seq % 7}")))
    replies.wait_for(1, d)
    c = d.counters
    assert c.commands_refused == len(replies) <= QUEUED_MOST + 5_000 // 10
    assert c.commands_refused + c.commands_dropped == 5_000 and c.commands_accepted == 0
    assert {r.reason for _, r in replies} == {LOCKSTEP_REFUSAL}


Op = st.tuples(st.sampled_from(["f1", "f2", "f3"]), st.sampled_from(["a", "b", "c"]),
               st.integers(0, 6), st.sampled_from(["land", "kill"]))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(Op, st.integers(1, 9)), max_size=120),
       st.integers(1, 3), st.integers(3, 8))
def test_the_queue_stays_bounded_fair_and_accounts_for_every_saying(ops, per, most):
    """Sayings (vehicle, sender, seq, action) interleaved with ticks that take and answer
    at most n: never more waiting than the bounds, one turn per (vehicle, sender) in a
    tick, each command judged once, every saying counted once."""
    q = CommandQueue(per_sender=per, most=most, kept=1000)
    outcomes: dict[Offer, int] = dict.fromkeys(Offer, 0)
    judged: list = []
    for op in ops:
        if isinstance(op, int):
            taken = q.take(op)
            assert len(taken) <= op
            keys = [(u, c.sender) for u, c in taken]
            # A sender takes a second turn only after every other waiting one had its own.
            first_repeat = next((i for i, k in enumerate(keys) if k in keys[:i]), len(keys))
            assert len(set(keys[:first_repeat])) == first_repeat
            for uav, cmd in taken:
                answer, new = q.answered(uav, cmd, lambda c=cmd: wire.CommandReply(
                    sender="h", seq=0, t=0.0, to=c.sender, seq_of=c.seq, action=c.action,
                    accepted=True))
                assert new and said_of(uav, cmd) not in judged
                judged.append(said_of(uav, cmd))
            continue
        uav, sender, seq, action = op
        cmd = wire.Command(sender=sender, seq=seq, t=0.0, action=action)
        outcomes[q.offer(uav, cmd)] += 1
        assert q.queued <= most
        assert all(len(v) <= per for v in q._pending.values())
        assert q.queued == sum(len(v) for v in q._pending.values())
    assert outcomes[Offer.QUEUED] == len(judged) + q.queued
    assert sum(outcomes.values()) == sum(not isinstance(op, int) for op in ops)


def test_the_tally_logs_a_kind_once_an_interval_with_the_count_of_the_others():
    said, now = [], [0.0]
    tally = Tally(said.append, 5.0, lambda: now[0])
    for k in range(100):
        now[0] = k * 0.1  # 10 s of a flood, ten a second
        tally.note(("f1", "refusals"), "refused %d", k)
        tally.note(("f2", "refusals"), "other %d", k)
    tally.flush()
    assert said == ["refused 0", "other 0",
                    "refused 50 (and 49 more f1 refusals in the last 5 s)",
                    "other 50 (and 49 more f2 refusals in the last 5 s)",
                    "49 more f1 refusals in the last 5 s", "49 more f2 refusals in the last 5 s"]


class Answering:
    """The router as the tool's session sees it: each put of the command reaches every
    answerer (the host, a forger), and each answer comes back on Zenoh's thread."""

    def __init__(self, follow: tool.Follow, *answerers) -> None:
        self.follow, self.answerers, self.puts = follow, answerers, 0

    def put(self, key: str, payload: bytes, **_qos) -> None:
        self.puts += 1
        cmd = wire._DECODERS[wire.Command].decode(payload)
        for answer in self.answerers:
            for reply in answer(cmd):
                s = Sample(wire.key_command_reply("formation", "f2"), wire.encode(reply))
                s._payload = wire.encode(reply)
                threading.Thread(target=self.follow.on_reply, args=(s,)).start()


def host_answer(accepted: bool, sender: str = "plant", reason: str = ""):
    def answer(cmd: wire.Command) -> list[wire.CommandReply]:
        return [wire.CommandReply(sender=sender, seq=1, t=2.0, to=cmd.sender, seq_of=cmd.seq,
                                  action=cmd.action, accepted=accepted, reason=reason)]
    return answer


def test_the_tool_believes_one_answer_and_no_answer_when_two_differ(monkeypatch):
    monkeypatch.setattr(tool, "CONFIRM_S", 0.2)
    monkeypatch.setattr(tool, "ANSWER_TIMEOUT_S", 0.6)
    cmd = command(77, sender="operator")
    key = wire.key_command("formation", "f2")

    def answers(*answerers) -> tuple[list[wire.CommandReply], int]:
        follow = tool.Follow("operator", 77, logging.getLogger("test"))
        router = Answering(follow, *answerers)
        return follow.answer(router, key, cmd), router.puts

    taken = host_answer(True)
    # The host alone, its answer said again (the same answer): believed, said once.
    (got,), puts = answers(taken, taken)
    assert got.accepted and puts == 1
    # A forger's copy of the true answer is no lie; a forged refusal is a conflict.
    assert len(answers(taken, host_answer(True))[0]) == 1
    both, _ = answers(taken, host_answer(False, reason="it is landing or down already"))
    assert sorted(r.accepted for r in both) == [False, True]
    # Answers to another command or commander are not this command's.
    def elsewhere(cmd):
        return [msgspec.structs.replace(r, seq_of=r.seq_of + 1) for r in taken(cmd)] + [
            msgspec.structs.replace(r, to="alice") for r in taken(cmd)]
    assert answers(taken, elsewhere)[0] == [got]
    # Nobody answers: said until the timeout, every SAY_AGAIN_S.
    none, puts = answers()
    assert none == [] and puts >= 2
    # A flood of different forgeries is held to ANSWERS_HELD.
    def forgeries(cmd):
        return [host_answer(False, reason=f"lie {i}")(cmd)[0] for i in range(100)]
    flood, _ = answers(taken, forgeries)
    assert 1 < len(flood) <= tool.ANSWERS_HELD


# The bridge fleet's swap and a spare's battery: tests/test_bridge_fleet.py.
