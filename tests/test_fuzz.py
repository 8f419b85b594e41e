"""Bad-input fuzz during real runs: every key the processes subscribe to receives random,
truncated, wrongly typed and extreme messages, 10 000 in all per run; no process dies, the run
still converges, and every rejection is counted, exactly, by whoever received it."""

from __future__ import annotations

import logging
import queue
import threading
from collections import Counter
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.clock import tick_count
from feswarm.kernel.results import Summary
from feswarm.kernel.scenario import (
    Scenario,
    load_scenario,
    resolve_scenario,
    with_overrides,
)
from feswarm.kernel.session import ZenohOptions, open_session, router_config
from tests.conftest import ROOT, Swarm, client_session, finish, free_port, wait_for_port

pytestmark = pytest.mark.multiprocess

N_MESSAGES = 10_000
# A tick's quota is small: a burst much faster than the receivers read overflows the queue
# in front of a Python callback in zenoh-python, which drops samples before any code of
# ours sees them (24 of 2000 setpoints, blasted as fast as a put returns); those could not
# be counted by anyone.
EXTREMES = [float("nan"), float("inf"), -float("inf"), 1e300, -1e300, 2**64 - 1, -(2**63), -1,
            "", "x" * 5000, "a/b", "*", None, True, [], {}, b"\x00" * 100]
SAMPLES = {
    wire.Pose: {"sender": "plant", "seq": 1, "t": 0.1, "tick": 1, "pos": [0.0, 0.0, 1.0],
                "vel": [0.0, 0.0, 0.0], "rpy": [0.0, 0.0, 0.0]},
    wire.Poses: {"sender": "plant", "seq": 1, "t": 0.1, "tick": 1,
                 "poses": [["c2", [0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]},
    wire.Setpoint: {"sender": "f1", "seq": 2**61, "t": 0.1, "tick": 1, "pos": [0.0, 0.0, 1.0],
                    "yaw": 0.0},
    wire.RunState: {"sender": "plant", "seq": 1, "t": 0.1, "phase": "done", "duration": 1.0,
                    "clock": "lockstep"},
    wire.Status: {"sender": "f1", "seq": 1, "t": 0.1, "role": "agent", "state": "done"},
    wire.UavStatus: {"sender": "plant", "seq": 1, "t": 0.1, "mode": "land"},
    wire.EStop: {"sender": "x", "seq": 1, "t": 0.1, "kill": True},
    wire.Density: {"sender": "density", "seq": 1, "t": 0.1, "version": 2**40,
                   "components": [[1.0, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 1.0, 0.0, 1.0]]]},
}


def random_structure(rng: np.random.Generator, depth: int = 0):
    pick = rng.integers(0, 7 if depth < 3 else 4)
    if pick == 0:
        return int(rng.integers(-2**40, 2**40))
    if pick == 1:
        return float(rng.normal() * 10 ** rng.integers(0, 300))
    if pick == 2:
        return "".join(chr(int(c)) for c in rng.integers(32, 127, size=rng.integers(0, 12)))
    if pick == 3:
        return EXTREMES[rng.integers(len(EXTREMES))]
    if pick == 4:
        return [random_structure(rng, depth + 1) for _ in range(rng.integers(0, 5))]
    if pick == 5:
        return {str(random_structure(rng, 3)): random_structure(rng, depth + 1)
                for _ in range(rng.integers(0, 5))}
    return bytes(rng.integers(0, 256, size=rng.integers(0, 16), dtype=np.uint8))


def garbage(cls: type, rng: np.random.Generator) -> bytes:
    """One message that ``cls``'s strict decoder must reject."""
    good = dict(SAMPLES[cls])
    kind = rng.integers(4)
    if kind == 0:  # random bytes
        return bytes(rng.integers(0, 256, size=rng.integers(0, 80), dtype=np.uint8))
    if kind == 1:  # a valid message, truncated
        raw = msgspec.msgpack.encode(good)
        return raw[: int(rng.integers(0, len(raw)))]
    if kind == 2:  # the right shape, one field of a wrong type or an extreme value
        field = list(good)[rng.integers(len(good))]
        good[field] = random_structure(rng)
        return msgspec.msgpack.encode(good)
    return msgspec.msgpack.encode(random_structure(rng))  # any structure at all


def is_rejected(cls: type, payload: bytes) -> bool:
    rejects = wire.Rejects(logging.getLogger("fuzz"))
    return wire.decode(cls, payload, "fuzz", rejects) is None


def fuzz_batch(targets: list[tuple[str, type]], seed: int) -> list[tuple[str, bytes]]:
    """N_MESSAGES rejected-by-construction messages on ``targets`` (key, the type its
    subscribers decode), round robin."""
    rng = np.random.default_rng(seed)
    batch: list[tuple[str, bytes]] = []
    while len(batch) < N_MESSAGES:
        key, cls = targets[len(batch) % len(targets)]
        payload = garbage(cls, rng)
        if is_rejected(cls, payload):  # valid by chance: not garbage (an EStop would land all)
            batch.append((key, payload))
    return batch


REMOTE = zenoh.Locality.REMOTE
BLOCK = zenoh.CongestionControl.BLOCK  # delivered, so that the counts can be exact


class TickGate:
    """One agent's link to the swarm, through the test, that fuzzes the run in its own
    ticks: the agent connects to this gate's router instead of the run's, and the gate
    bridges the swarm's samples, liveliness tokens and queries both ways (as
    feswarm.tools.fault_relay does). Before it passes on the agent's answer to tick k
    (first time), it puts tick k's quota of fuzz (PER_TICK of the batch) on the run's router
    and on its own. The lockstep plant waits for that answer, so the run cannot outpace the
    fuzzer, and a slow fuzzer only slows the run: neither depends on the machine's speed.

    Every sample the gate sends upstream leaves on one session, so the router receives each
    tick's fuzz before the answer that lets the run go on, and forwards it ahead of
    anything the run sends later; the last fuzz goes out at tick len(batch) / PER_TICK,
    hundreds of ticks before the run's end and its final counts."""

    def __init__(self, up_endpoint: str, listen: str, swarm_name: str, agent: str,
                 batch: list[tuple[str, bytes]], per_tick: int) -> None:
        self.swarm_name, self.batch, self.per_tick = swarm_name, batch, per_tick
        self.answers = wire.key_setpoint(swarm_name, agent)
        self.sent = 0
        self.fuzzed_tick = -1
        self.last_fuzz_tick: int | None = None  # the tick whose answer waited for the last
        self.rejects = wire.Rejects(logging.getLogger("gate"))
        self.up = client_session(up_endpoint)
        self.down = open_session(router_config(ZenohOptions(endpoints=(listen,))))
        self.upward: queue.Queue[zenoh.Sample | None] = queue.Queue()
        self.downward: queue.Queue[zenoh.Sample | None] = queue.Queue()
        self.token_jobs: queue.Queue[tuple[str, bool, zenoh.Session] | None] = queue.Queue()
        self.tokens: dict[str, zenoh.LivelinessToken] = {}
        self.declared_on: dict[str, zenoh.Session] = {}  # the side a token was declared on
        keys, alive = f"{wire.PREFIX}/{swarm_name}/**", wire.key_alive(swarm_name, "*", "*")
        self.threads = [threading.Thread(target=self._pump, args=(q, out), daemon=True)
                        for q, out in ((self.upward, self.up), (self.downward, self.down))]
        self.threads.append(threading.Thread(target=self._tokens, daemon=True))
        for t in self.threads:
            t.start()
        self.held = [
            self.down.declare_subscriber(keys, self.upward.put, allowed_origin=REMOTE),
            self.up.declare_subscriber(keys, self.downward.put, allowed_origin=REMOTE),
            self.down.liveliness().declare_subscriber(
                alive, lambda s: self._on_token(s, self.down), history=True),
            self.up.liveliness().declare_subscriber(
                alive, lambda s: self._on_token(s, self.up), history=True),
            self.down.declare_queryable(keys, self._forward_query, complete=False,
                                        allowed_origin=REMOTE)]

    def _on_token(self, sample: zenoh.Sample, source: zenoh.Session) -> None:
        self.token_jobs.put((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, source))

    def _tokens(self) -> None:
        """Each side's tokens declared on the other (no Zenoh call inside a callback); a
        token this gate declared, seen again on the side it declared it on, is its own."""
        while (job := self.token_jobs.get()) is not None:
            key, up, source = job
            if self.declared_on.get(key) is source:
                continue
            out = self.up if source is self.down else self.down
            if up and key not in self.tokens:
                self.declared_on[key] = out
                self.tokens[key] = out.liveliness().declare_token(key)
            elif not up and key in self.tokens:
                self.tokens.pop(key).undeclare()
                del self.declared_on[key]

    def _forward_query(self, query: zenoh.Query) -> None:
        threading.Thread(target=self._answer, args=(query,), daemon=True).start()

    def _answer(self, query: zenoh.Query) -> None:
        """Every reply, as feswarm.tools.fault_relay.forward_query gives them (a coverage
        agent's sensing query wants each host's answer, not one consolidated)."""
        try:
            payload = query.payload.to_bytes() if query.payload is not None else None
            for reply in self.up.get(query.selector, target=zenoh.QueryTarget.ALL,
                                     consolidation=zenoh.ConsolidationMode.NONE,
                                     timeout=10.0, payload=payload):
                if reply.ok is not None:
                    query.reply(reply.ok.key_expr, reply.ok.payload.to_bytes())
                elif reply.err is not None:
                    query.reply_err(reply.err.payload.to_bytes())
        finally:
            query.drop()

    def _pump(self, samples: queue.Queue[zenoh.Sample | None], out: zenoh.Session) -> None:
        while (sample := samples.get()) is not None:
            key = str(sample.key_expr)
            if out is self.up and key == self.answers:
                self._fuzz_before(sample)
            try:
                if sample.kind == zenoh.SampleKind.DELETE:
                    out.delete(key, allowed_destination=REMOTE)
                else:
                    out.put(key, sample.payload.to_bytes(), congestion_control=BLOCK,
                            allowed_destination=REMOTE)
            except zenoh.ZError:
                return  # a session closing at the end

    def _fuzz_before(self, sample: zenoh.Sample) -> None:
        sp = wire.decode(wire.Setpoint, sample.payload.to_bytes(), "", self.rejects)
        if sp is None or sp.tick <= self.fuzzed_tick or self.sent == len(self.batch):
            return  # a resend of an answer fuzzed already, or the fuzz is out
        self.fuzzed_tick = sp.tick
        for key, payload in self.batch[self.sent:self.sent + self.per_tick]:
            # Both routers: the run's subscribers, and the agent behind the gate (its
            # router does not get what this test's upstream session put).
            self.up.put(key, payload, congestion_control=BLOCK)
            self.down.put(key, payload, congestion_control=BLOCK, allowed_destination=REMOTE)
        self.sent = min(len(self.batch), self.sent + self.per_tick)
        if self.sent == len(self.batch):
            self.last_fuzz_tick = sp.tick

    def close(self) -> None:
        for h in self.held:
            h.undeclare()
        for q in (self.upward, self.downward, self.token_jobs):
            q.put(None)
        for t in self.threads:
            t.join(timeout=10)
        for tok in self.tokens.values():
            tok.undeclare()
        self.down.close()
        self.up.close()


def gated_run(swarm: Swarm, out: Path, scenario: str, sc: Scenario,
              overrides: tuple[str, ...], agent: str, batch: list[tuple[str, bytes]],
              per_tick: int, plots: bool = False) -> tuple[Summary, TickGate]:
    """The run of ``feswarm run`` (Swarm.experiment: ``scenario`` with the command-line
    ``overrides``, which make ``sc``), with ``agent`` behind a TickGate that puts ``batch``
    on the run ``per_tick`` at a time (the monitor draws figures if ``plots``); its summary,
    and the gate."""
    swarm.router()
    port = free_port()
    gate_endpoint = f"tcp/127.0.0.1:{port}"
    gate = TickGate(swarm.endpoint, gate_endpoint, sc.name, agent, batch, per_tick)
    try:
        wait_for_port(port, 30)
        common = ("--scenario", scenario, *overrides)
        swarm.spawn("monitor", "monitor", *common, "--out", str(out), plots=plots)
        if sc.kind == "coverage":
            swarm.spawn("density", "density", *common)
        for v in sc.ids:
            if v == agent:
                swarm.spawn(f"agent-{v}", "agent", *common, "--id", v,
                            "--connect", gate_endpoint, connect=False)
            else:
                swarm.spawn(f"agent-{v}", "agent", *common, "--id", v)
        swarm.spawn("plant", "plant", *common)
        summary = finish(swarm, out)
    finally:
        gate.close()
    assert gate.sent == len(batch), swarm.logs()
    # The fuzz was out long before the run's end (and its final counts).
    assert gate.last_fuzz_tick is not None
    assert gate.last_fuzz_tick < 0.8 * tick_count(sc), gate.last_fuzz_tick
    plant = summary.processes["plant/plant"].host
    assert plant is not None and plant.step_timeouts == 0  # the gate held; no one was lost
    return summary, gate


def test_formation_survives_10000_fuzzed_messages_and_counts_each(swarm, tmp_path):
    out = tmp_path / "out"
    f = "formation"
    targets = ([(wire.key_pose(f, v), wire.Pose) for v in ("m1", "m2", "f1", "f2", "f3")]
               + [(wire.key_setpoint(f, v), wire.Setpoint) for v in ("m1", "f1", "f3")]
               + [(wire.key_run(f), wire.RunState), (wire.key_estop(f), wire.EStop),
                  (wire.key_status(f, "agent", "f2"), wire.Status),
                  (wire.key_uav_status(f, "f2"), wire.UavStatus),
                  (wire.key_space_frame(f), wire.Poses)])
    batch = fuzz_batch(targets, seed=1)
    # 10 a tick: the fuzz is out at tick 1000 of the run's 1500 (25 s at 60 ticks/s).
    sc = load_scenario(resolve_scenario(f))
    s, gate = gated_run(swarm, out, f, sc, (), "m1", batch, per_tick=10)
    sent = Counter(key for key, _ in batch)
    procs = s.processes
    setpoints = sum(n for k, n in sent.items() if k.endswith("/setpoint"))
    assert procs["plant/plant"].rejected == setpoints + sent[wire.key_estop(f)]
    run = sent[wire.key_run(f)]
    pose = {v: sent[wire.key_pose(f, v)] for v in ("m1", "m2", "f1", "f2", "f3")}
    # An agent decodes its own pose, its graph neighbours' poses and the run state.
    for agent, keys in {"f1": ("f1", "m1", "f2"), "f2": ("f2", "f1", "f3"),
                        "f3": ("f3", "f2", "m2"), "m1": ("m1",), "m2": ("m2",)}.items():
        assert procs[f"agent/{agent}"].rejected == run + sum(pose[k] for k in keys), agent
    monitor_own = (s.rejected_messages
                   - sum(p.rejected for p in procs.values()))
    # The monitor records the frames of all poses, not the vehicles' own keys.
    assert monitor_own == (sent[wire.key_space_frame(f)] + run
                           + sent[wire.key_status(f, "agent", "f2")]
                           + sent[wire.key_uav_status(f, "f2")])
    assert s.formation.final_error_m < 0.01
    assert not s.safety_events
    print(f"{N_MESSAGES} fuzzed messages on {len(targets)} keys by tick "
          f"{gate.last_fuzz_tick}: {s.rejected_messages} rejections counted; final error "
          f"{s.formation.final_error_m * 1e3:.3f} mm")


def test_coverage_survives_10000_fuzzed_messages_and_counts_each(swarm, tmp_path):
    out = tmp_path / "out"
    short = str(ROOT / "tests" / "scenarios" / "cov_short.toml")
    c = "covshort"
    targets = [(wire.key_density(c), wire.Density),
               (wire.key_space(c, "1/1/2"), wire.Poses),
               (wire.key_space(c, "6/6/1"), wire.Poses),
               (wire.key_space_tick(c), wire.Poses),
               (wire.key_setpoint(c, "c3"), wire.Setpoint)]
    batch = fuzz_batch(targets, seed=2)
    # 10 a tick: out at tick 1000 of the run's 2400 (12 s at 200 ticks/s; the demand stops
    # at 4 s, and the swarm has converged well before the end, fuzzed or not).
    sc = with_overrides(load_scenario(resolve_scenario(short)), dims=2)
    s, _ = gated_run(swarm, out, short, sc, ("--dims", "2"), "c1", batch, per_tick=10)
    sent = Counter(key for key, _ in batch)
    procs = s.processes
    assert procs["plant/plant"].rejected == sent[wire.key_setpoint(c, "c3")]
    for a in ("c1", "c2", "c3", "c4"):
        p = procs[f"agent/{a}"]
        # Every agent reads the density, its clock (the tick marker) and (four agents:
        # everyone is in range) the tiles.
        assert p.rejected >= sent[wire.key_density(c)] + sent[wire.key_space_tick(c)], (a, p)
    assert s.coverage.centroid_gap_m < 0.01
    assert s.samples == 2401
