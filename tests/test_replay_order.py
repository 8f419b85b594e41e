"""What makes a replay of a faulted run evaluate as the run did, in process: the recorder
writes a look's samples before its token changes, as a monitor takes them (a monitor of
the replay then dates an agent's loss by the same frame), a frame that comes again byte
for byte is a repeat and no rejection (how many come again after a router cut depends on
what the router's queue to each consumer lost), and a replay does not put a consumer's own
status back. The multiprocess check: tests/test_replay.py's faulted run."""

from __future__ import annotations

import logging

from feswarm.kernel import wire
from feswarm.tools.record import Intake
from feswarm.tools.replay import consumer_status
from tests.test_conflicts import SWARM, Ring, drain, frame, recorder, sample, token


class Written:
    """A recorder's file, as the order it is written in."""

    def __init__(self) -> None:
        self.order: list[str] = []
        self.rejects = wire.Rejects(logging.getLogger("test"))
        self.ros2 = None  # no `--ros2` domain recorded

    def sample(self, key: str, payload: bytes, arrival_ns: int) -> None:
        self.order.append(key)

    def liveliness(self, key: str, alive: bool, arrival_ns: int) -> None:
        self.order.append(f"{key} {'up' if alive else 'gone'}")


def test_the_recorder_writes_the_samples_of_a_look_before_its_token_changes():
    """Frames of ticks 400 and 401 came, then f3's token went (a kill), all within one of
    the recorder's looks: written in that order, the token last, as the monitor's drain
    takes them (poses, then tokens). Written token first, a replay put the loss before
    those frames and its monitor dated it two ticks earlier than the run's had."""
    written, samples, tokens = Written(), Ring(), Ring()
    samples.samples += [frame(400), frame(401)]
    tokens.samples.append(token("agent", "f3", "z3", put=False))
    intake = Intake(written, samples, tokens)  # type: ignore[arg-type]
    assert intake.take() == 3
    intake.flush()
    assert written.order == [wire.key_space_frame(SWARM), wire.key_space_frame(SWARM),
                             f"fes/v1/{SWARM}/alive/agent/f3/z3 gone"]


def test_the_recorder_leaves_out_the_tokens_a_routers_loss_took_and_gave_back():
    """A scripted router cut took every token, and f1 was paused then: its monitor said
    "f1 seen gone" at the cut, and a replay of the recording dated that loss by another
    frame than the run's monitor had. Tokens lost in a look after which the router is
    found gone, and their return, are the router's: not written; a real loss is."""
    written, samples, tokens = Written(), Ring(), Ring()
    up = [True]
    intake = Intake(written, samples, tokens, router_up=lambda: up[0])  # type: ignore[arg-type]
    samples.samples.append(frame(200))
    tokens.samples += [token("agent", "f1", "z1", put=False), token("agent", "f2", "z2",
                                                                     put=False)]
    up[0] = False
    intake.take()  # the router found gone before the grace was over
    up[0] = True
    tokens.samples += [token("agent", "f1", "z1"), token("agent", "f2", "z2")]
    samples.samples.append(frame(201))
    tokens.samples.append(token("agent", "f3", "z3", put=False))  # a kill, router up
    intake.flush()
    assert written.order == [wire.key_space_frame(SWARM), wire.key_space_frame(SWARM),
                             f"fes/v1/{SWARM}/alive/agent/f3/z3 gone"]


def test_a_frame_again_byte_for_byte_is_a_repeat_and_no_rejection():
    """After a router cut a lockstep plant sends its last 200 ticks again: those the monitor
    has recorded are repeats (counted in ``frames.again``, monitor.json), not rejections,
    so the count no longer depends on what the router's queue to the monitor lost in the
    cut. A frame of a tick not recorded, below the newest, is stale as before (the host's
    history brings it), and a different frame for a tick recorded is still rejected."""
    rec, rings = recorder()
    rings["poses"].samples += [frame(k) for k in range(300) if k not in (150, 151)]
    drain(rec, rings)
    assert rec.rejects.by_kind == {} and len(rec.host_ticks["plant"]) == 298
    rings["poses"].samples += [frame(k) for k in range(100, 300)] + [frame(50, x=0.5)]
    drain(rec, rings)
    assert rec.frames.again == 198
    assert rec.rejects.by_kind == {"Poses: stale": 3}  # 150, 151, and the other tick 50
    assert {s[3][0] for s in rec.kept_samples() if s[0] == 50} == {0.0}


def test_a_monitor_status_is_no_part_of_the_record_and_a_replay_leaves_it_out():
    """The monitor says its own status (feswarm.monitor.status); a monitor's record leaves
    every monitor's out (it would add its rejections to the run's twice), and a replay does
    not put a recorded consumer's status back (its own consumers say theirs)."""
    rec, _ = recorder()
    st = wire.Status(sender="monitor", seq=0, t=0.0, role="monitor", state="running",
                     rejected=5)
    rec.on_status(sample(wire.key_status(SWARM, "monitor", "monitor"), st))
    assert "monitor/monitor" not in rec.statuses.snapshot()
    assert consumer_status(wire.key_status(SWARM, "monitor", "monitor"))
    assert consumer_status(wire.key_status(SWARM, "recorder", "recorder"))
    assert not consumer_status(wire.key_status(SWARM, "agent", "f1"))
    assert not consumer_status(wire.key_status(SWARM, "plant", "plant"))
