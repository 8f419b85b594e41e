"""One vehicle's commands while the rest fly on (issue 14, item 5): `feswarm land`, `feswarm
estop --uav [--kill]` and `feswarm swap ... --spare` against the bridge on fake Crazyflies
(the real cflib stack down to its packets), real agents and a monitor; their refusals; a
forged refusal on the open router, which the tool reports as a conflict while the vehicle
lands (issue 25); a lockstep plant that takes none."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from feswarm.kernel import wire
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.tools.command import CONFLICT
from tests.conftest import ROOT, client_session, read_summary
from tests.fake_crazyflie import FakeCrazyflie
from tests.test_bridge import decode_setpoints, fleet_of_fakes, start_on_fakes, udp_port
from tests.test_command_flood import forge_refusals

pytestmark = pytest.mark.multiprocess
#: A test that flies on the wall clock and asserts its rates runs alone (pyproject's
#: markers); the others here run beside the rest of the suite.
FLIES = pytest.mark.alone

SPARE_AT = (-1.5, -1.8, 0.0)  # on the ground in a corner, clear of the others' paths


def feswarm(swarm, *args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "feswarm", *args, "--connect",
                           swarm.endpoint], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def hl_kinds(fake) -> list[int]:
    """The high-level commander's commands (8/0): 7 take-off, 8 land."""
    return [p[0] for _, p in fake.recorded(8, 0)]


def start(swarm, tmp_path, sc, robots, duration: float, *bridge_args: str):
    start_on_fakes(swarm, tmp_path, sc, robots,
                   ["--scenario", "formation", "--clock", "realtime", "--duration",
                    str(duration)], bridge_args)


@FLIES
def test_a_spare_takes_a_vehicles_slot_in_flight_and_the_formation_converges(swarm,
                                                                              tmp_path):
    sc = load_scenario(resolve_scenario("formation"))
    fakes, robots = fleet_of_fakes(sc)
    spare = FakeCrazyflie(udp_port(), SPARE_AT).__enter__()
    try:
        # The run's wall time: the swap's landing (6.5 s), the spare's take-off (2.5 s) and
        # its flight into the slot, after a `feswarm swap` process has started (seconds on
        # a loaded machine), with room to converge.
        start(swarm, tmp_path, sc, [*robots, ("cf9", spare.port, SPARE_AT)], 30,
              "--spare", "cf9")
        swarm.wait_for_time("formation", "m1", 3.0)
        res = feswarm(swarm, "swap", "f2", "--spare", "cf9", "--scenario", "formation")
        assert res.returncode == 0, res.stderr + swarm.logs()
        assert "spare cf9 flies f2's slot" in res.stderr
        # A spare that is not there: refused, named; the same spare twice: no spare any more.
        res = feswarm(swarm, "swap", "f1", "--spare", "cf7", "--scenario", "formation",
                      "--wait", "0")
        assert res.returncode == 1 and "no spare `cf7` ready here (ready: none" in res.stderr, \
            res.stderr
        res = feswarm(swarm, "swap", "f1", "--spare", "cf9", "--scenario", "formation",
                      "--wait", "0")
        assert res.returncode == 1 and "no spare `cf9`" in res.stderr, res.stderr
        assert swarm.wait("bridge", 90) == 0, swarm.logs()
        assert swarm.wait("monitor", 60) == 0, swarm.logs()
    finally:
        for f in [*fakes.values(), spare]:
            f.__exit__(None, None, None)
    s = read_summary(tmp_path / "out")
    # The thesis' measure with the spare in f2's slot: the formation reached again.
    assert s.formation.final_error_m < 0.03, s.formation
    old = fakes["f2"]
    assert hl_kinds(old) == [7, 8]  # took off, landed for the swap
    t_old_land = old.recorded(8, 0)[1][0]
    assert all(t <= t_old_land for t, *_ in decode_setpoints(old))
    # The spare: on the ground until its take-off, which came once the old one was down,
    # then f2's setpoints, and landed at the end.
    assert hl_kinds(spare) == [7, 8]
    t_up = spare.recorded(8, 0)[0][0]
    assert t_up > t_old_land
    sps = decode_setpoints(spare)
    assert sps and sps[0][0] > t_up
    # It left its corner: the monitor's f2 is the spare (the final error above).
    assert abs(sps[-1][1] - SPARE_AT[0]) + abs(sps[-1][2] - SPARE_AT[1]) > 0.5
    for v in ("m1", "m2", "f1", "f3"):  # flew on throughout
        assert hl_kinds(fakes[v]) == [7, 8]
        assert decode_setpoints(fakes[v])[-1][0] > sps[0][0]
    causes = [(e.mode, e.cause) for e in s.safety_events if e.uav == "f2"]
    assert (wire.Mode.LAND, wire.Cause.SWAP_OUT) in causes
    assert (wire.Mode.FLY, wire.Cause.SWAP_IN) in causes
    bridge = s.processes["bridge/bridge"]
    assert bridge.host.swaps == 1 and bridge.host.commands_accepted == 1
    assert bridge.host.commands_refused == 2
    # Per vehicle: the slot's new vehicle, and the one swapped out under its own name.
    assert {"f2", "f2~f2"} <= set(bridge.vehicles)
    assert bridge.vehicles["f2"].setpoints > 0 and bridge.vehicles["f2~f2"].setpoints > 0


@FLIES
def test_land_one_and_cut_one_the_rest_fly_on(swarm, tmp_path):
    sc = load_scenario(resolve_scenario("formation"))
    fakes, robots = fleet_of_fakes(sc)
    try:
        start(swarm, tmp_path, sc, robots, 14)
        swarm.wait_for_time("formation", "m1", 3.0)
        # A forged refusal in the bridge's name, on the open router: neither answer is
        # believed (exit CONFLICT, not "refused"), and the bridge lands m2 all the same.
        with client_session(swarm.endpoint) as forger:
            forged = forge_refusals(forger, "m2", host="bridge")
            res = feswarm(swarm, "land", "m2", "--scenario", "formation")
            forged.undeclare()
        assert res.returncode == CONFLICT, res.stderr + swarm.logs()
        assert ("CONFLICT: 2 different answers, none believed" in res.stderr
                and "`bridge` says taken" in res.stderr and "`bridge` says refused: it is "
                "landing or down already" in res.stderr), res.stderr
        res = feswarm(swarm, "land", "m2", "--scenario", "formation")
        assert res.returncode == 1 and "landing or down already" in res.stderr, res.stderr
        res = feswarm(swarm, "estop", "--uav", "f3", "--kill", "--scenario", "formation")
        assert res.returncode == 0, res.stderr + swarm.logs()
        res = feswarm(swarm, "swap", "f1", "--spare", "cf9", "--scenario", "formation")
        assert res.returncode == 1 and "ready: none" in res.stderr, res.stderr
        res = feswarm(swarm, "land", "zz", "--scenario", "formation")
        assert res.returncode == 2 and "no vehicle `zz`" in res.stderr, res.stderr
        assert swarm.wait("bridge", 90) == 0, swarm.logs()
        assert swarm.wait("monitor", 60) == 0, swarm.logs()
    finally:
        for f in fakes.values():
            f.__exit__(None, None, None)
    s = read_summary(tmp_path / "out")
    t_land = fakes["m2"].recorded(8, 0)[1][0]
    assert hl_kinds(fakes["m2"]) == [7, 8]
    assert all(t <= t_land for t, *_ in decode_setpoints(fakes["m2"]))
    stops = [t for t, p in fakes["f3"].recorded(7, 0) if p == b"\x00"]
    assert stops and hl_kinds(fakes["f3"]) == [7]  # motors cut, never "landed"
    for v in ("m1", "f1", "f2"):  # flew on to the end
        assert hl_kinds(fakes[v]) == [7, 8]
        assert decode_setpoints(fakes[v])[-1][0] > max(t_land, stops[0]) + 3.0
    events = {(e.uav, e.mode, e.cause) for e in s.safety_events}
    assert ("m2", wire.Mode.LAND, wire.Cause.OPERATOR_LAND) in events
    assert ("f3", wire.Mode.LANDED, wire.Cause.ESTOP_KILL) in events
    assert not any(e.uav in ("m1", "f1", "f2") and e.cause != wire.Cause.END_OF_RUN
                   and e.mode != wire.Mode.LANDED for e in s.safety_events)


def test_a_lockstep_run_takes_no_command(swarm, tmp_path):
    swarm.router()
    common = ["--scenario", "formation", "--duration", "600"]
    swarm.spawn("plant", "plant", *common, "--no-wait-monitor")
    with client_session(swarm.endpoint) as session:
        deadline = time.monotonic() + 60
        while not [r for r in session.liveliness().get(wire.key_alive("formation", "plant"),
                                                       timeout=1.0) if r.ok is not None]:
            assert time.monotonic() < deadline, swarm.logs()
    res = feswarm(swarm, "land", "f1", "--scenario", "formation")
    assert res.returncode == 1 and "a lockstep run takes no per-vehicle commands" in \
        res.stderr, res.stderr
