"""``feswarm replay FILE.mcap``: a recording (``feswarm record``) put back onto Zenoh, so
that a monitor, a live view or ``feswarm echo`` attached to it sees the run again.

The raw layer is republished in the order it was recorded, each message on its own key with
its bytes unchanged, at the recording's pace (its arrival times, ``--speed`` times as fast)
or, with ``--fast``, as fast as the consumers take it. The replay also plays the part of the
run's processes towards a monitor: it declares their liveliness tokens when the recording
saw them come and undeclares them when it saw them go, answers the host's scenario (the one
attached to the file) and the host's history (the frames and safety actions replayed so far,
feswarm.host.history). The tokens are its own session's (its Zenoh id as their last chunk):
a monitor believes a history reply only from the session that holds the host's token.

A monitor started with the recorded run's scenario and overrides writes, for a lockstep
recording, the same ``summary.json`` as the monitor of the run did, byte for byte
(tests/test_replay.py). Before it starts, the replay waits for the monitors the recording
names (``--wait-for``), and it refuses a router where the swarm has a live plant or bridge:
the recording's setpoints and emergency stops are not for a flying swarm.
"""

from __future__ import annotations

import argparse
import logging
import struct
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import zenoh
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Statistics
from mcap.summary import Summary as McapSummary

from feswarm.host.history import History
from feswarm.kernel import qos, wire
from feswarm.kernel import recording as rf
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.joining import answer_scenario_queries
from feswarm.kernel.procargs import setup_logging, unwind_on_sigterm
from feswarm.kernel.scenario import Scenario, ScenarioError
from feswarm.kernel.session import add_zenoh_arguments, open_client
from feswarm.tools.run_progress import Bar, add_progress_argument, progress_wanted

log = logging.getLogger("replay")

#: The processes a replay stands in for are the ones the recording heard; these it does
#: not: they are the consumers a replay is for (a monitor or recorder of the replay).
CONSUMER_ROLES = ("monitor", "recorder")
#: How long the replay waits for the consumers named by ``--wait-for`` [s].
WAIT_TIMEOUT_S = 60.0
#: Every message of a replay: BLOCK, unlike a run's (feswarm.kernel.qos): a replay has no
#: control loop to keep going, and a consumer that reads slowly slows it, not loses it.
#: How long a replay waits for a monitor to take what came before a token change [s], and
#: how often it asks.
SYNC_TIMEOUT_S, SYNC_POLL_S = 30.0, 0.01
REPLAY_QOS: qos.Publishing = dict(congestion_control=zenoh.CongestionControl.BLOCK,
                                  priority=zenoh.Priority.DATA, express=False)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="the MCAP file `feswarm record` wrote")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0,
                      help="times the recording's pace (default 1: as recorded)")
    pace.add_argument("--fast", action="store_true",
                      help="as fast as the consumers take it (every message is delivered)")
    p.add_argument("--wait-for", action="append", metavar="ROLE/ID",
                   help="a consumer to wait for before the first message (repeatable; "
                        "default: every monitor the recording names)")
    p.add_argument("--no-wait", action="store_true", help="start at once")
    p.add_argument("--id", default="replay", help="this process' name in its log")
    add_progress_argument(p)
    add_zenoh_arguments(p)


class TokenChange(msgspec.Struct, frozen=True):
    """A liveliness change as the recording holds it (feswarm.kernel.recording)."""

    alive: bool


class Recording(msgspec.Struct, frozen=True):
    """What a replay needs to know of a file before its first message."""

    scenario: Scenario
    #: Recorded token key -> (role, id), for every token the recording saw.
    tokens: dict[str, tuple[str, str]]
    #: The pose publishers' tokens, (role, id), in the order they first came.
    hosts: list[tuple[str, str]]
    #: The consumers' tokens the recording saw, (role, id): monitors and recorders.
    consumers: list[tuple[str, str]]
    #: The file's messages, every channel's, as its summary counts them (0: not counted).
    messages: int = 0


def open_recording(path: Path) -> Recording:
    """The scenario attached to the file and its tokens, or a ScenarioError naming what is
    missing: a file that ``feswarm record`` did not write is refused before anything is
    published."""
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            attached = {a.name: a.data for a in reader.iter_attachments()}
            if rf.SCENARIO_ATTACHMENT not in attached:
                raise ScenarioError(f"`{path}`: no `{rf.SCENARIO_ATTACHMENT}` attachment; "
                                    "not a recording of `feswarm record`")
            try:
                sc = msgspec.msgpack.decode(attached[rf.SCENARIO_ATTACHMENT], type=Scenario)
            except (msgspec.DecodeError, msgspec.ValidationError) as e:
                raise ScenarioError(f"`{path}`: its `{rf.SCENARIO_ATTACHMENT}` is not a "
                                    f"scenario of this feswarm: {e}") from None
            summary = reader.get_summary()
            stats = summary.statistics if summary is not None else None
            schemas = summary.schemas if summary is not None else {}
            live_topics = [c.topic for c in (summary.channels.values() if summary else [])
                           if c.schema_id in schemas
                           and schemas[c.schema_id].name == rf.LIVELINESS_SCHEMA]
            tokens: dict[str, tuple[str, str]] = {}
            for _, channel, _ in reader.iter_messages(topics=live_topics,
                                                      log_time_order=False):
                parts = channel.topic.split("/")
                if len(parts) == 7 and parts[3] == "alive":
                    tokens.setdefault(channel.topic, (parts[4], parts[5]))
    except (OSError, McapError, RuntimeError, ValueError, struct.error) as e:
        # A damaged chunk is the decompressor's RuntimeError or a record's struct.error.
        raise ScenarioError(f"`{path}`: cannot be read as MCAP: {e}") from None
    firsts = list(dict.fromkeys(tokens.values()))
    return Recording(scenario=sc, tokens=tokens, messages=raw_messages(stats, summary),
                     hosts=[t for t in firsts if t[0] in wire.POSE_PUBLISHERS],
                     consumers=[t for t in firsts if t[0] in CONSUMER_ROLES])


def raw_messages(stats: Statistics | None, summary: McapSummary | None) -> int:
    """The raw layer's messages (what a replay puts) of a file's summary, 0 if unknown."""
    if stats is None or summary is None:
        return 0
    return sum(n for cid, n in stats.channel_message_counts.items()
               if cid in summary.channels
               and summary.channels[cid].topic.startswith(f"{wire.PREFIX}/"))


def recorded(path: Path) -> Iterator[tuple[str, str, bytes, int]]:
    """(topic, schema name, bytes, arrival ns) of every raw-layer message, in the order it
    was written, which is the order it arrived (the visual layer is left out: it is the
    recorder's own)."""
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            if channel.topic.startswith(f"{wire.PREFIX}/"):
                yield (channel.topic, schema.name if schema is not None else rf.RAW_SCHEMA,
                       message.data, message.log_time)


def intact(messages: Iterator[tuple[str, str, bytes, int]], path: Path
           ) -> Iterator[tuple[str, str, bytes, int]]:
    """``messages`` until the file is found damaged (a chunk that does not decompress):
    then a ScenarioError that says how far the replay got."""
    n = 0
    try:
        for m in messages:
            yield m
            n += 1
    except (OSError, McapError, RuntimeError, ValueError, struct.error) as e:
        raise ScenarioError(f"`{path}`: damaged after {n} messages ({e}); those were "
                            "replayed") from None


class StandIn:
    """The run's processes towards the replay's consumers: their tokens, the host's
    scenario and history queryables, and a publisher per key."""

    def __init__(self, session: zenoh.Session, rec: Recording) -> None:
        self.session = session
        self.swarm = rec.scenario.name
        self.frame_key = wire.key_space_frame(self.swarm)
        self.roles = rec.tokens
        self.held: dict[str, list[zenoh.LivelinessToken]] = {}
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.histories = {ident: History(self.swarm, role, ident) for role, ident in rec.hosts}
        self.queryables = [answer_scenario_queries(session, rec.scenario)] + [
            session.declare_queryable(f"{h.base}/**", h.answer)
            for h in self.histories.values()]
        self.messages = self.frames = 0
        self.rejects = wire.Rejects(log)
        # The hosts are up from the start: a monitor waits for one before it declares the
        # token the replay waits for.
        self.early = {k for k, (role, _) in rec.tokens.items() if role in wire.POSE_PUBLISHERS}
        for key in self.early:
            self.token(key, True)

    def token(self, key: str, alive: bool) -> bool:
        """Declare or undeclare the stand-in of a recorded token; whether it was an agent's
        (the changes a monitor counts)."""
        role, ident = self.roles.get(key, ("", ""))
        if not role or role in CONSUMER_ROLES:
            return False
        held = self.held.setdefault(key, [])
        if alive:
            held.append(self.session.liveliness().declare_token(
                wire.key_token(self.swarm, role, ident, self.session)))
        elif held:
            held.pop().undeclare()
        else:
            return False
        return role == "agent"

    def run_ended_for(self, key: str) -> bool:
        """Whether ``key`` is a host's token and no agent's is held: its loss is then the
        run's end, where a run's host keeps its token until its monitors have gone."""
        role, _ = self.roles.get(key, ("", ""))
        return role in wire.POSE_PUBLISHERS and not any(
            held and self.roles.get(k, ("", ""))[0] == "agent" for k, held in self.held.items())

    def put(self, key: str, payload: bytes) -> None:
        pub = self.pubs.get(key)
        if pub is None:
            pub = self.pubs[key] = self.session.declare_publisher(key, **REPLAY_QOS)
        pub.put(payload)
        self.messages += 1
        if key == self.frame_key:  # what a monitor's frames are (it takes no other)
            self.frames += 1
        self.remember(key, payload)

    def remember(self, key: str, payload: bytes) -> None:
        """What the host's history holds by now: its frames and safety actions."""
        if key == self.frame_key:
            frame = wire.decode(wire.Poses, payload, key, self.rejects)
            if frame is not None and frame.sender in self.histories:
                self.histories[frame.sender].frame(frame.tick, payload)
        elif key.endswith("/status") and "/uav/" in key:
            st = wire.decode(wire.UavStatus, payload, key, self.rejects)
            if st is not None and st.sender in self.histories:
                self.histories[st.sender].event(wire.uav_of(key), payload)

    def close(self) -> None:
        for tokens in self.held.values():
            for t in tokens:
                t.undeclare()
        for pub in self.pubs.values():
            pub.undeclare()
        for q in self.queryables:
            q.undeclare()


def live_hosts(session: zenoh.Session, swarm: str) -> list[str]:
    return [str(r.ok.key_expr) for role in wire.POSE_PUBLISHERS
            for r in session.liveliness().get(wire.key_alive(swarm, role), timeout=2.0)
            if r.ok is not None]


def wait_for_consumers(session: zenoh.Session, swarm: str, wanted: list[tuple[str, str]],
                       timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    for role, ident in wanted:
        key = wire.key_alive(swarm, role, ident)
        while not [r for r in session.liveliness().get(key, timeout=1.0) if r.ok is not None]:
            if time.monotonic() > deadline:
                raise ScenarioError(f"no `{role}/{ident}` of swarm `{swarm}` came within "
                                    f"{timeout_s:.0f} s; start it, or replay with "
                                    "`--no-wait` or another `--wait-for`")
            time.sleep(0.1)  # polling the router for the token, with a deadline
        log.info("%s/%s is up", role, ident)


class Monitors:
    """The monitors a replay waits on: before a token changes, until they have taken every
    frame sent before it; after an agent's token changed, until they have taken that too.
    A monitor dates an agent's loss by the newest frame it has taken (its agents_alive), so
    a token change must reach it neither before nor after the frames around it, however
    fast the replay goes."""

    def __init__(self, session: zenoh.Session, swarm: str, idents: list[str]) -> None:
        self.session, self.swarm, self.idents = session, swarm, idents
        self.rejects = wire.Rejects(log)
        self.tokens = 0  # agents' token changes sent

    def taken(self) -> dict[str, wire.Taken]:
        out = {}
        for ident in self.idents:
            key = wire.key_taken(self.swarm, "monitor", ident)
            for reply in self.session.get(key, timeout=2.0):
                if reply.ok is not None:
                    got = wire.decode(wire.Taken, reply.ok.payload.to_bytes(), key,
                                      self.rejects)
                    if got is not None:
                        out[ident] = got
        return out

    def alive(self, ident: str) -> bool:
        key = wire.key_alive(self.swarm, "monitor", ident)
        return any(r.ok is not None for r in self.session.liveliness().get(key, timeout=2.0))

    def wait_gone(self, timeout_s: float = SYNC_TIMEOUT_S) -> None:
        """Until every monitor has ended (its token gone), for at most ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while any(self.alive(i) for i in self.idents) and time.monotonic() < deadline:
            time.sleep(SYNC_POLL_S * 10)  # polling the monitors' tokens, with a deadline

    def token_changed(self) -> None:
        """An agent's token change was sent: the monitors are waited on to take it too."""
        self.tokens += 1

    def wait(self, frames: int, timeout_s: float = SYNC_TIMEOUT_S) -> None:
        """Until every monitor has taken ``frames`` frames and ``self.tokens`` changes."""
        if not self.idents:
            return
        deadline = time.monotonic() + timeout_s
        while True:
            got = self.taken()
            for i in [i for i in self.idents if i not in got and not self.alive(i)]:
                log.info("monitor/%s has gone; not waiting for it any more", i)
                self.idents.remove(i)
            behind = [i for i in self.idents
                      if i not in got or got[i].frames < frames or got[i].tokens < self.tokens]
            if not behind:
                return
            if time.monotonic() > deadline:
                log.warning("monitor(s) %s still behind after %.0f s (%s); going on",
                            ", ".join(behind), timeout_s,
                            {i: (g.frames, g.tokens) for i, g in got.items()})
                return
            time.sleep(SYNC_POLL_S)  # polling the monitors' counts, with a deadline


def consumer_status(topic: str) -> bool:
    """Whether ``topic`` is a consumer's own status (a monitor's, feswarm.monitor.status):
    not the run's, and the replay's own consumers say theirs."""
    parts = topic.split("/")
    return len(parts) == 6 and parts[3] == "status" and parts[4] in CONSUMER_ROLES


def consumers_to_wait_for(args: argparse.Namespace, rec: Recording) -> list[tuple[str, str]]:
    if args.no_wait:
        return []
    if not args.wait_for:
        return [c for c in rec.consumers if c[0] == "monitor"]
    out = []
    for spec in args.wait_for:
        role, sep, ident = spec.partition("/")
        if not sep or not role or not ident:
            raise ScenarioError(f"`--wait-for {spec}`: give ROLE/ID, e.g. monitor/monitor")
        out.append((role, ident))
    return out


def main(args: argparse.Namespace) -> int:
    setup_logging(f"replay[{args.id}]")
    unwind_on_sigterm()
    if not args.fast and not args.speed > 0:
        raise ScenarioError(f"`--speed {args.speed}`: must be above 0 (or give --fast)")
    path = Path(args.file)
    rec = open_recording(path)
    swarm = rec.scenario.name
    wanted = consumers_to_wait_for(args, rec)
    with open_client(args) as session:
        flying = live_hosts(session, swarm)
        if flying:
            raise ScenarioError(f"swarm `{swarm}` has a live plant or bridge on this router "
                                f"({', '.join(flying)}); a replay goes to a router of its own")
        stand_in = StandIn(session, rec)
        try:
            wait_for_consumers(session, swarm, wanted, WAIT_TIMEOUT_S)
            monitors = Monitors(session, swarm, [i for role, i in wanted if role == "monitor"])
            log.info("replaying %s (swarm %s) %s", path, swarm,
                     "as fast as it is taken" if args.fast else f"at {args.speed:g}x its pace")
            t0_wall, t0_rec, ended = time.monotonic(), None, False
            bar = Bar("replaying", rec.messages, "messages", progress_wanted(args))
            for topic, schema, data, arrival in intact(recorded(path), path):
                bar.count(1)
                if not args.fast:
                    t0_rec = arrival if t0_rec is None else t0_rec
                    ahead = (arrival - t0_rec) / 1e9 / args.speed - (time.monotonic() - t0_wall)
                    if ahead > 0:
                        time.sleep(ahead)  # the recording's pace
                if schema == rf.LIVELINESS_SCHEMA:
                    try:
                        alive = msgspec.json.decode(data, type=TokenChange).alive
                    except (msgspec.DecodeError, msgspec.ValidationError) as e:
                        log.warning("a token change on %s that does not decode (%s): "
                                    "left out", topic, e)
                        continue
                    if not alive and stand_in.run_ended_for(topic):
                        ended = True  # held until the monitors have gone, as in a run
                    elif not (alive and topic in stand_in.early):
                        monitors.wait(stand_in.frames)
                        if stand_in.token(topic, alive):
                            monitors.token_changed()
                            monitors.wait(stand_in.frames)
                    stand_in.early.discard(topic)
                elif not consumer_status(topic):
                    stand_in.put(topic, data)
            bar.done(bar.at)
            log.info("done: %d messages in %.1f s", stand_in.messages,
                     time.monotonic() - t0_wall)
            if ended:
                monitors.wait_gone()
        finally:
            stand_in.close()
    return ExitStatus.SUCCESS
