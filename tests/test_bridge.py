"""The bridge against the real cflib stack down to CRTP packets: fake Crazyflies on cflib's
UDP link (tests/fake_crazyflie.py) record every packet, and the tests decode them."""

from __future__ import annotations

import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from feswarm.kernel import wire
from feswarm.kernel.results import TIME, formation_columns
from feswarm.kernel.scenario import ScenarioError, load_scenario, resolve_scenario
from tests.conftest import ROOT, read_summary
from tests.fake_crazyflie import FakeCrazyflie

pytestmark = pytest.mark.multiprocess
#: A test that flies on the wall clock and asserts its rates runs alone (pyproject's
#: markers); the others here run beside the rest of the suite.
FLIES = pytest.mark.alone


def udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_yaml(path, robots):
    lines = ["robots:"]
    for name, port, start in robots:
        lines += [f"  {name}:", "    enabled: true", f"    uri: udp://127.0.0.1:{port}",
                  f"    initial_position: [{start[0]}, {start[1]}, {start[2]}]",
                  "    type: cf21"]
    lines += ["robot_types:", "  cf21:", "    motion_capture: {enabled: false}"]
    path.write_text("\n".join(lines) + "\n")


def decode_setpoints(fake):
    """Position setpoints 7/0 '<Bffff': (t, x, y, z, yaw_deg)."""
    return [(t, *struct.unpack("<Bffff", p[:17])[1:]) for t, p in fake.recorded(7, 0)
            if p[:1] == b"\x07"]


def fleet_of_fakes(sc):
    """A started fake Crazyflie per vehicle, on the ground below its initial position."""
    fakes, robots = {}, []
    for v in sc.vehicles:
        port = udp_port()
        start = (v.initial[0], v.initial[1], 0.0)
        fakes[v.id] = FakeCrazyflie(port, start).__enter__()
        robots.append((v.id, port, start))
    return fakes, robots


def start_on_fakes(swarm, tmp_path, sc, robots, common: list[str],
                   bridge: tuple[str, ...] | list[str] = (), *,
                   radio_shim: list[str] | None = None) -> Path:
    """Router, monitor, (density driver,) one agent per vehicle and the bridge (with the
    flags ``bridge``) on ``robots`` (their crazyflies.yaml written here, unless ``cf.yaml``
    is there already); the monitor's results folder. ``radio_shim``: the bridge runs under
    tests/radio_shim.py with these arguments (its stand-in Crazyradios)."""
    if not (tmp_path / "cf.yaml").exists():
        write_yaml(tmp_path / "cf.yaml", robots)
    out = tmp_path / "out"
    swarm.router()
    swarm.spawn("monitor", "monitor", *common, "--out", str(out))
    if sc.kind == "coverage":
        swarm.spawn("density", "density", *common)
    for v in sc.ids:
        swarm.spawn(f"agent-{v}", "agent", *common, "--id", v)
    args = ["bridge", *common, "--crazyflies", str(tmp_path / "cf.yaml"), *bridge]
    if radio_shim is None:
        swarm.spawn("bridge", *args)
    else:
        swarm.spawn("bridge", *radio_shim, "--", *args, module="tests.radio_shim")
    return out


def fly_on_fakes(swarm, tmp_path, sc, robots, common: list[str]) -> dict:
    """The run of ``start_on_fakes`` to its end; its summary."""
    out = start_on_fakes(swarm, tmp_path, sc, robots, common)
    assert swarm.wait("monitor", 180) == 0, swarm.logs()
    assert swarm.wait("bridge", 60) == 0, swarm.logs()
    return read_summary(out)


@FLIES
def test_formation_end_to_end_on_fake_crazyflies(swarm, tmp_path):
    sc = load_scenario(resolve_scenario("formation"))
    fakes, robots = fleet_of_fakes(sc)
    robots.append(("spare", udp_port(), (0, 0, 0)))  # not in the scenario: an error
    try:
        write_yaml(tmp_path / "bad.yaml", robots)
        res = subprocess.run([sys.executable, "-m", "feswarm", "bridge", "--scenario",
                              "formation", "--crazyflies", str(tmp_path / "bad.yaml")],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and "robots.spare" in res.stderr
        s = fly_on_fakes(swarm, tmp_path, sc, robots[:-1],
                         ["--scenario", "formation", "--clock", "realtime", "--duration", "16"])
    finally:
        for f in fakes.values():
            f.__exit__(None, None, None)
    assert s.formation.final_error_m < 0.03, s
    assert s.processes["bridge/bridge"].host.flying == 5
    for v in sc.vehicles:
        fake = fakes[v.id]
        hl = [(t, p) for t, p in fake.recorded(8, 0)]
        kinds = [p[0] for _, p in hl]
        assert kinds == [7, 8], kinds  # TAKEOFF_2, then LAND_2
        _, _, height, _, _, duration = struct.unpack("<BBff?f", hl[0][1][:15])
        assert height == pytest.approx(v.initial[2]) and duration == pytest.approx(2.0)
        sps = decode_setpoints(fake)
        t_sp = np.array([s_[0] for s_ in sps])
        # Streamed steadily at 50 Hz, far inside the firmware's 500 ms watchdog.
        gaps = np.diff(t_sp)
        assert np.median(gaps) == pytest.approx(0.02, abs=0.004)
        assert gaps.max() < 0.25
        # Every setpoint inside the region minus the margin; yaw in degrees.
        xyz = np.array([s_[1:4] for s_ in sps])
        lo, hi = np.array(sc.region.lo) + 0.1, np.array(sc.region.hi) - 0.1
        assert np.all(xyz >= lo - 1e-6) and np.all(xyz <= hi + 1e-6)
        assert np.allclose([s_[4] for s_ in sps], np.degrees(v.yaw), atol=1e-3)
        # The notify-stop comes after the last setpoint and before the land command.
        notify = fake.recorded(7, 1)
        assert len(notify) == 1
        assert t_sp[-1] <= notify[0][0] <= hl[1][0]
        assert hl[0][0] < t_sp[0]  # take-off before streaming



@FLIES
def test_bridge_gone_mid_run_the_monitor_writes_and_the_agents_end(swarm, tmp_path):
    """The bridge process dies in flight (SIGKILL): the monitor writes what it recorded, and
    the agents, without a plant or bridge, end by themselves."""
    sc = load_scenario(resolve_scenario("formation"))
    fakes, robots = fleet_of_fakes(sc)
    try:
        out = start_on_fakes(swarm, tmp_path, sc, robots,
                             ["--scenario", "formation", "--clock", "realtime", "--duration",
                              "60"])
        swarm.wait_for_time("formation", "m1", 3.0)
        t_kill = time.monotonic()
        swarm.procs["bridge"].kill()
        assert swarm.wait("monitor", 30) == 1, swarm.logs()
        t_monitor = time.monotonic() - t_kill
        for v in sc.ids:
            assert swarm.wait(f"agent-{v}", 30) == 0, swarm.logs()
        t_agents = time.monotonic() - t_kill
    finally:
        for f in fakes.values():
            f.__exit__(None, None, None)
    swarm.procs["bridge"].wait(10)
    del swarm.procs["bridge"]  # its exit code is -9 by design
    print(f"bridge killed: the monitor wrote after {t_monitor:.1f} s, the agents ended after "
          f"{t_agents:.1f} s")
    s = read_summary(out)
    assert s.interrupted  # the bridge vanished before the end
    # What was recorded reaches the time the test saw before the kill (3 s), counted in the
    # poses' own time, up to the last complete sample (measured 2.98 s beside two CPU hogs);
    # how many samples fit in it depends on the load (247 and 253 of 100 Hz there).
    cols = formation_columns(sc.ids, sc.followers).read(out / "timeseries.csv", [TIME.name])
    print(f"recorded {s.samples} samples up to t = {cols[TIME.name].max():.2f} s")
    assert cols[TIME.name].max() >= 2.5 and s.samples < 60 * 100
    # Wall-clock timers, which load can only make late, never early: the monitor gives the
    # bridge's last messages PLANT_LOSS_GRACE_S = 3 s, the agents wait PLANT_GONE_S = 10 s.
    # How late they come depends on the CPU (measured beside two CPU hogs: 17.3 s for both,
    # the monitor's plots included), so the upper bound is only the waits' 30 s above.
    assert t_monitor >= 3.0 and t_agents >= 10.0


@FLIES
def test_emergency_stop_with_kill_cuts_the_motors(swarm, tmp_path):
    sc = load_scenario(resolve_scenario("formation"))
    fakes, robots = fleet_of_fakes(sc)
    try:
        write_yaml(tmp_path / "cf.yaml", robots)
        swarm.router()
        common = ["--scenario", "formation", "--clock", "realtime", "--duration", "30"]
        swarm.spawn("monitor", "monitor", *common, "--out", str(tmp_path / "out"))
        for v in sc.ids:
            swarm.spawn(f"agent-{v}", "agent", *common, "--id", v)
        swarm.spawn("bridge", "bridge", *common, "--crazyflies", str(tmp_path / "cf.yaml"))
        # Streaming has begun once a position setpoint reached the first fake.
        deadline = time.monotonic() + 60
        while not decode_setpoints(fakes["m1"]):
            assert time.monotonic() < deadline, swarm.logs()
            time.sleep(0.05)  # polling the fake's packet log, with a deadline
        res = subprocess.run([sys.executable, "-m", "feswarm", "estop", "--scenario",
                              "formation", "--kill", "--connect", swarm.endpoint], cwd=ROOT,
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        assert swarm.wait("bridge", 60) == 0, swarm.logs()
        assert swarm.wait("monitor", 60) == 0, swarm.logs()
    finally:
        for f in fakes.values():
            f.__exit__(None, None, None)
    events = read_summary(tmp_path / "out").safety_events
    for v in sc.ids:
        stops = [t for t, p in fakes[v].recorded(7, 0) if p == b"\x00"]  # stop setpoint
        assert stops, v
        assert [p[0] for _, p in fakes[v].recorded(8, 0)] == [7]  # took off, never "landed"
        assert any(e.uav == v and e.cause == wire.Cause.ESTOP_KILL for e in events)


@FLIES
def test_first_flight_with_one_crazyflie(swarm, tmp_path):
    """README checklist step 7: one master flies alone; the monitor records, not evaluates."""
    port = udp_port()
    with FakeCrazyflie(port, (-1.5, -1.0, 0.0)) as fake:
        write_yaml(tmp_path / "cf.yaml", [("m1", port, (-1.5, -1.0, 0.0))])
        swarm.router()
        common = ["--scenario", "formation", "--clock", "realtime", "--duration", "3"]
        swarm.spawn("monitor", "monitor", *common, "--out", str(tmp_path / "out"))
        swarm.spawn("agent-m1", "agent", *common, "--id", "m1")
        swarm.spawn("bridge", "bridge", *common, "--crazyflies", str(tmp_path / "cf.yaml"))
        assert swarm.wait("bridge", 90) == 0, swarm.logs()
        assert swarm.wait("monitor", 60) == 0, swarm.logs()
        kinds = [p[0] for _, p in fake.recorded(8, 0)]
    s = read_summary(tmp_path / "out")
    assert s.evaluated is False and s.missing_vehicles == ["f1", "f2", "f3", "m2"]
    assert [p.id for p in s.final_positions] == ["m1"]
    assert kinds == [7, 8]  # took off and landed


def test_unreachable_and_low_battery_crazyflies_are_left_out(swarm, tmp_path):
    """One robot answers nothing, one has a flat battery: both reported, neither flies (and,
    with no agents up, nobody takes off at all)."""
    p_ok, p_dead, p_flat = udp_port(), udp_port(), udp_port()
    write_yaml(tmp_path / "cf.yaml", [("f1", p_ok, (0, 0, 0)), ("f2", p_dead, (0, 0, 0)),
                                      ("f3", p_flat, (0, 0, 0))])
    scenario = tmp_path / "quick.toml"
    scenario.write_text(resolve_scenario("formation").read_text()
                        + "\n[timing]\nstartup_timeout_s = 1.0\n")
    swarm.router()
    with FakeCrazyflie(p_ok, (0, 0, 0)) as ok, FakeCrazyflie(p_flat, (1, 0, 0), vbat=3.1) as flat:
        res = subprocess.run(
            [sys.executable, "-m", "feswarm", "bridge", "--scenario", str(scenario),
             "--crazyflies", str(tmp_path / "cf.yaml"), "--connect-timeout", "2",
             "--connect", swarm.endpoint], cwd=ROOT, capture_output=True, text=True,
            timeout=90)
        flat_hl = flat.recorded(8, 0)
        ok_sp = ok.recorded(7, 0)
    assert res.returncode == 3, res.stderr  # start-up timeout: no agents
    assert "f2 left out" in res.stderr and "udp://127.0.0.1" in res.stderr
    assert "f3: refused (no take-off: battery low: 3.10 V" in res.stderr
    assert not flat_hl  # never told to take off
    assert not ok_sp


def test_crazyflies_yaml_errors_name_the_field(tmp_path):
    from feswarm.bridge.crazyflies import load_crazyflies

    sc = load_scenario(resolve_scenario("formation"))
    (tmp_path / "a.yaml").write_text("robots:\n  f1:\n    uri: 'bluetooth://x'\n")
    with pytest.raises(ScenarioError, match=r"robots\.f1`?\.uri"):
        load_crazyflies(tmp_path / "a.yaml", sc)
    (tmp_path / "b.yaml").write_text("robots:\n  f1:\n    uri: radio://0/80/2M/E7E7E7E701\n"
                                     "    initial_position: [1, 2]\n")
    with pytest.raises(ScenarioError, match="initial_position"):
        load_crazyflies(tmp_path / "b.yaml", sc)
    (tmp_path / "c.yaml").write_text("robots:\n  f1:\n    enabled: false\n    uri: x\n"
                                     "  f2:\n    uri: radio://0/80/2M/E7E7E7E702\n")
    assert [r.id for r in load_crazyflies(tmp_path / "c.yaml", sc)] == ["f2"]
    (tmp_path / "d.yaml").write_text("- just\n- a list\n")
    with pytest.raises(ScenarioError, match="top level"):
        load_crazyflies(tmp_path / "d.yaml", sc)
    (tmp_path / "e.yaml").write_text("robots:\n  f1:\n    uri: radio://0/80/2M/E7\n"
                                     "  f2:\n    uri: radio://0/80/2M/E7\n")
    with pytest.raises(ScenarioError, match=r"robots\.f2`?\.uri.*also robot `f1`"):
        load_crazyflies(tmp_path / "e.yaml", sc)


@FLIES
def test_coverage_through_the_bridge_senses_neighbours_by_tile(swarm, tmp_path):
    """The bridge publishes the tile keys too: coverage agents find each other through
    them (realtime, the fakes' poses), and the swarm spreads to a centroidal configuration."""
    scenario = str(ROOT / "tests" / "scenarios" / "cov_short.toml")
    sc = load_scenario(scenario)
    fakes, robots = fleet_of_fakes(sc)
    try:
        s = fly_on_fakes(swarm, tmp_path, sc, robots,
                         ["--scenario", scenario, "--dims", "2", "--clock", "realtime",
                          "--duration", "14"])
    finally:
        for f in fakes.values():
            f.__exit__(None, None, None)
    assert s.processes["bridge/bridge"].host.flying == 4
    for a in sc.ids:
        p = s.processes[f"agent/{a}"]
        # Realtime: a step plans only on poses at most 0.1 s older than its own, and under
        # load one (the last, in a CI run) may miss a neighbour; they found each other.
        assert p.agent.sensed_most == 3 and p.agent.inbound_poses > 0, (a, p)
    assert s.coverage.centroid_gap_m < 0.03, s.coverage.per_agent
