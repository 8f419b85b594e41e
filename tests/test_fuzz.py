"""Bad-input fuzz during real runs: every key the processes subscribe to receives random,
truncated, wrongly typed and extreme messages, 10 000 in all per run; no process dies, the run
still converges, and every rejection is counted, exactly, by whoever received it."""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter

import msgspec
import numpy as np
import pytest
import zenoh

from feswarm.kernel import wire
from tests.conftest import ROOT, client_session, finish

pytestmark = pytest.mark.multiprocess

N_MESSAGES = 10_000
RATE_PER_S = 2_500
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


def fuzz(endpoint: str, swarm_name: str, targets: list[tuple[str, type]], seed: int) -> Counter:
    """Wait for the run to start, then put N_MESSAGES rejected-by-construction messages on
    ``targets`` (key, the type its subscribers decode), round robin. Counts per key."""
    rng = np.random.default_rng(seed)
    batch: list[tuple[str, bytes]] = []
    while len(batch) < N_MESSAGES:  # made first, so that sending them takes a moment only
        key, cls = targets[len(batch) % len(targets)]
        payload = garbage(cls, rng)
        if is_rejected(cls, payload):  # valid by chance: not garbage (an EStop would land all)
            batch.append((key, payload))
    running, over = threading.Event(), threading.Event()

    quiet = wire.Rejects(logging.getLogger("fuzz"))

    def on_run(sample):  # our own garbage on the run key comes back too: decode strictly
        run = wire.decode(wire.RunState, sample.payload.to_bytes(), "run", quiet)
        if run is not None:
            (over if run.phase == "done" else running if run.phase == "running" else
             threading.Event()).set()

    block = zenoh.CongestionControl.BLOCK  # delivered, so the counts can be exact
    with client_session(endpoint) as session:
        sub = session.declare_subscriber(wire.key_run(swarm_name), on_run)
        assert running.wait(120)
        # Paced at RATE_PER_S: a burst much faster than that overflows the queue in front of
        # a Python callback in zenoh-python, which drops samples before any code of ours
        # sees them (24 of 2000 setpoints, blasted as fast as a put returns); those could not
        # be counted by anyone.
        t0 = time.monotonic()
        for n, (key, payload) in enumerate(batch):
            session.put(key, payload, congestion_control=block)
            if n % 100 == 99:
                ahead = t0 + (n + 1) / RATE_PER_S - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)  # rate control of the sender, not a wait for a state
        # Counts are exact only if all of it arrived before the processes' final statuses.
        assert not over.is_set(), "the run ended before the fuzzing did: lengthen it"
        sub.undeclare()
    return Counter(key for key, _ in batch)


def test_formation_survives_10000_fuzzed_messages_and_counts_each(swarm, tmp_path):
    out = tmp_path / "out"
    # Long enough that the fuzzing (4 s at RATE_PER_S) ends first on a quiet machine too:
    # lockstep flew 3600 ticks in 2.95 s wall there (24 December 2026).
    swarm.formation(out, "--duration", "60")
    f = "formation"
    targets = ([(wire.key_pose(f, v), wire.Pose) for v in ("m1", "m2", "f1", "f2", "f3")]
               + [(wire.key_setpoint(f, v), wire.Setpoint) for v in ("m1", "f1", "f3")]
               + [(wire.key_run(f), wire.RunState), (wire.key_estop(f), wire.EStop),
                  (wire.key_status(f, "agent", "f2"), wire.Status),
                  (wire.key_uav_status(f, "f2"), wire.UavStatus),
                  (wire.key_space_frame(f), wire.Poses)])
    sent = fuzz(swarm.endpoint, f, targets, seed=1)
    s = finish(swarm, out)
    assert sum(sent.values()) == N_MESSAGES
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
    print(f"{N_MESSAGES} fuzzed messages on {len(targets)} keys: {s.rejected_messages} "
          f"rejections counted; final error {s.formation.final_error_m * 1e3:.3f} mm")


def test_coverage_survives_10000_fuzzed_messages_and_counts_each(swarm, tmp_path):
    out = tmp_path / "out"
    short = str(ROOT / "tests" / "scenarios" / "cov_short.toml")
    swarm.experiment(out, "--dims", "2", "--duration", "20", scenario=short)
    c = "covshort"
    targets = [(wire.key_density(c), wire.Density),
               (wire.key_space(c, "1/1/2"), wire.Poses),
               (wire.key_space(c, "6/6/1"), wire.Poses),
               (wire.key_space_tick(c), wire.Poses),
               (wire.key_setpoint(c, "c3"), wire.Setpoint)]
    sent = fuzz(swarm.endpoint, c, targets, seed=2)
    s = finish(swarm, out)
    procs = s.processes
    assert procs["plant/plant"].rejected == sent[wire.key_setpoint(c, "c3")]
    for a in ("c1", "c2", "c3", "c4"):
        p = procs[f"agent/{a}"]
        # Every agent reads the density, its clock (the tick marker) and (four agents:
        # everyone is in range) the tiles.
        assert p.rejected >= sent[wire.key_density(c)] + sent[wire.key_space_tick(c)], (a, p)
    assert s.coverage.centroid_gap_m < 0.01
    assert s.samples == 4001
