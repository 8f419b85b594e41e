"""One swarm flown by two bridge processes (issue 23, item 4): the seed formation's five
vehicles on FakeCrazyflie stand-ins (cflib's UDP link), three flown by ``bridge-a`` and two
by ``bridge-b``, each with its own crazyflies.yaml, with one router, one monitor and the
agents, in realtime. The rule they follow is feswarm.host.claims': each host claims its
vehicles, a vehicle is flown by one host, the hosts start one clock together, and the run
ends when every host is done."""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest

from feswarm.host.claims import CLAIM_REFUSED, CLOCK_SLACK_S, Claims, run_start
from feswarm.kernel import wire
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.monitor.recorder import assemble
from tests.conftest import ROOT, client_session, read_summary
from tests.test_bridge import decode_setpoints, fleet_of_fakes, write_yaml

#: Which bridge flies which vehicle of the seed formation (m1 - f1 - f2 - f3 - m2): each
#: master on a bridge of its own, and every follower a neighbour on the other bridge.
SPLIT = {"bridge-a": ["m1", "f1", "f3"], "bridge-b": ["m2", "f2"]}
HOST_OF = {v: b for b, vs in SPLIT.items() for v in vs}


def status(sender: str, seq: int = 0, state: str = "starting", **kw) -> wire.Status:
    return wire.Status(sender=sender, seq=seq, t=0.0, role="bridge", state=state, **kw)


# -- the rule, in process ---------------------------------------------------------------------


def test_a_vehicle_is_bound_to_its_first_claimer_and_a_second_claim_is_counted():
    import logging

    rejects = wire.Rejects(logging.getLogger("test"))
    claims = Claims(["m1", "m2", "f1"], rejects)
    claims.own("bridge-a", ["m1", "f1"])
    key = wire.key_status("formation", "bridge", "bridge-b")
    claims.take(key, status("bridge-b", flies=["m2", "f1"]))
    claims.take(key, status("bridge-b", 1, flies=["m2", "f1"]))  # said again: counted once
    assert claims.host_of("f1") == "bridge-a" and claims.host_of("m2") == "bridge-b"
    assert claims.vehicles_of("bridge-b") == {"m2"}
    assert claims.refused_by("bridge-a") == {"f1": "bridge-b"}
    assert rejects.by_kind == {CLAIM_REFUSED: 1}
    assert claims.hosts() == {"bridge-a", "bridge-b"}


def test_the_run_clock_starts_when_every_host_is_up_the_same_on_each():
    up = status("bridge-b", up_wall=1000.4)
    waiting = status("bridge-b")
    assert run_start(1000.0, {}) == 1000.0  # alone: at once
    assert run_start(1000.0, {"bridge-b": waiting}) is None
    assert run_start(1000.0, {"bridge-b": None}) is None  # its status not heard yet
    start = run_start(1000.0, {"bridge-b": up})
    assert start == 1000.4 + CLOCK_SLACK_S
    # bridge-b computes the same instant from bridge-a's status.
    assert run_start(1000.4, {"bridge-a": status("bridge-a", up_wall=1000.0)}) == start
    # A host that finds its peer running takes that one's clock; a peer done is not waited.
    running = status("bridge-b", up_wall=1000.4, start_wall=start)
    assert run_start(1003.0, {"bridge-b": running}) == start
    assert run_start(1003.0, {"bridge-b": status("bridge-b", state="done")}) == 1003.0


def test_the_measure_pairs_two_hosts_frames_by_the_run_clock():
    """Each host numbers its own ticks: bridge-b's tick k is bridge-a's k + 7, 3 ms apart,
    and it missed one; the complete rows are bridge-a's ticks with bridge-b's sample
    nearest in time."""
    sc = load_scenario(resolve_scenario("formation"))
    samples = []
    for k in range(20):
        t = 0.01 * k
        for v in SPLIT["bridge-a"]:
            samples.append((k, v, t, (t, 0.0, 1.0)))
        if k != 11:
            for v in SPLIT["bridge-b"]:
                samples.append((k + 7, v, t + 0.003, (t + 0.003, 1.0, 1.0)))
    ticks, t, y = assemble(sc, samples, HOST_OF.get)
    assert list(ticks) == [k for k in range(20) if k != 11]
    m2 = sc.ids.index("m2")
    assert np.allclose(y[:, m2, 0] - t, 0.003)
    # One host: by tick, as ever.
    ticks1, _, _ = assemble(sc, [s for s in samples if s[1] in SPLIT["bridge-a"]] + [
        (k, v, 0.01 * k, (0.0, 0.0, 0.0)) for k in range(20) for v in SPLIT["bridge-b"]])
    assert list(ticks1) == list(range(20))


# -- two bridge processes ---------------------------------------------------------------------


class StartWalls:
    """The run clock's zero each bridge says in its status (wire.Status.start_wall)."""

    def __init__(self, session) -> None:
        self.seen: dict[str, set[float]] = {}
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(wire.key_status("formation", "bridge"),
                                              self.on_status)

    def on_status(self, sample) -> None:
        st = wire.decode(wire.Status, sample.payload.to_bytes(), str(sample.key_expr),
                         wire.Rejects(__import__("logging").getLogger("test")))
        if st is not None and st.start_wall is not None:
            with self.lock:
                self.seen.setdefault(st.sender, set()).add(st.start_wall)


def start_two_bridges(swarm, tmp_path, duration: float) -> tuple[dict, object]:
    """Router, monitor, the five agents and the two bridges on their stand-ins: (the fakes
    by vehicle id, the monitor's results folder)."""
    sc = load_scenario(resolve_scenario("formation"))
    fakes, robots = fleet_of_fakes(sc)
    common = ["--scenario", "formation", "--clock", "realtime", "--duration", str(duration)]
    out = tmp_path / "out"
    if "router" not in swarm.procs:
        swarm.router()
    swarm.spawn("monitor", "monitor", *common, "--out", str(out))
    for v in sc.ids:
        swarm.spawn(f"agent-{v}", "agent", *common, "--id", v)
    for bridge, ids in SPLIT.items():
        write_yaml(tmp_path / f"{bridge}.yaml", [r for r in robots if r[0] in ids])
        swarm.spawn(bridge, "bridge", *common, "--id", bridge, "--crazyflies",
                    str(tmp_path / f"{bridge}.yaml"))
    return fakes, out


def close(fakes) -> None:
    for f in fakes.values():
        f.__exit__(None, None, None)


def feswarm(swarm, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "feswarm", *args, "--scenario", "formation",
                           "--connect", swarm.endpoint], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)


def hl_kinds(fake) -> list[int]:
    return [p[0] for _, p in fake.recorded(8, 0)]


@pytest.mark.multiprocess
@pytest.mark.alone  # flies on the wall clock (pyproject's markers)
def test_two_bridges_fly_the_formation_on_one_clock_and_one_record(swarm, tmp_path):
    sc = load_scenario(resolve_scenario("formation"))
    swarm.router()
    with client_session(swarm.endpoint) as session:
        walls = StartWalls(session)
        fakes, out = start_two_bridges(swarm, tmp_path, 16)
        try:
            assert swarm.wait("monitor", 120) == 0, swarm.logs()
            for bridge in SPLIT:
                assert swarm.wait(bridge, 60) == 0, swarm.logs()
        finally:
            close(fakes)
        walls.sub.undeclare()
    s = read_summary(out)
    print(f"two bridges: final error {s.formation.final_error_m * 100:.2f} cm, "
          f"{s.samples} samples; run clock zero {walls.seen}")
    # One clock: both bridges started it at the one instant they agreed on.
    assert set(walls.seen) == set(SPLIT) and len(set().union(*walls.seen.values())) == 1
    assert s.evaluated and s.formation.final_error_m < 0.03, s.formation
    assert s.samples > 14 * 100 * 0.8  # ~100 Hz paired over the run, under load
    assert sorted(p.id for p in s.final_positions) == sorted(sc.ids)
    for bridge, ids in SPLIT.items():
        p = s.processes[f"bridge/{bridge}"]
        assert p.state == "done" and p.host.flying == len(ids), p
        assert sorted(p.vehicles) == sorted(ids), p.vehicles
        # No host took another's setpoints, claim or frame for its own.
        assert p.rejected == 0, p
    assert s.rejected_messages == 0, s.processes
    for e in s.safety_events:
        assert e.by == HOST_OF[e.uav], e
    for v, fake in fakes.items():
        assert hl_kinds(fake) == [7, 8], v  # took off, landed
        assert decode_setpoints(fake), v


@pytest.mark.multiprocess
@pytest.mark.alone  # flies on the wall clock (pyproject's markers)
def test_one_estop_stops_both_bridges_and_a_land_is_answered_by_its_bridge_only(
        swarm, tmp_path):
    sc = load_scenario(resolve_scenario("formation"))
    fakes, out = start_two_bridges(swarm, tmp_path, 60)
    try:
        swarm.wait_for_time("formation", "m1", 2.0)
        res = feswarm(swarm, "land", "f2")
        assert res.returncode == 0, res.stderr + swarm.logs()
        assert "f2: land taken by bridge-b" in res.stderr, res.stderr
        res = feswarm(swarm, "estop")
        assert res.returncode == 0, res.stderr + swarm.logs()
        assert "(bridge-a: f1, f3, m1; bridge-b: m2)" in res.stderr, res.stderr
        for name in ("monitor", *SPLIT):
            assert swarm.wait(name, 60) == 0, swarm.logs()
    finally:
        close(fakes)
    s = read_summary(out)
    a, b = s.processes["bridge/bridge-a"].host, s.processes["bridge/bridge-b"].host
    assert (b.commands_accepted, b.commands_refused) == (1, 0)
    assert (a.commands_accepted, a.commands_refused) == (0, 0)  # not its vehicle: silent
    events = {(e.uav, e.cause, e.by) for e in s.safety_events if e.mode == wire.Mode.LAND}
    assert ("f2", wire.Cause.OPERATOR_LAND, "bridge-b") in events
    for v in sc.ids:
        if v != "f2":  # landing already when the stop came
            assert (v, wire.Cause.ESTOP, HOST_OF[v]) in events, (v, events)
        assert hl_kinds(fakes[v]) == [7, 8], v  # every vehicle of both bridges landed
    # Stopped long before the scenario's 60 s: every pose recorded was before the stop.
    assert max(p.pos[2] for p in s.final_positions) > 0.2 and s.interrupted is False
