"""The bridge flying simulated Crazyflies through the real cflib stack (hardware in the loop):
the vehicles are the project's nonlinear model with its on-board rate loop, in a process of
their own (tests/hil_crazyflie.py), decoding the CRTP packets as the firmware does. Both of
the bridge's modes, measured by the same monitor as a simulated run."""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from feswarm.bridge.platforms import CF21, Platform, thrust_map_for
from feswarm.bridge.thrust import thrust_command

from feswarm.kernel import wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from tests.conftest import ROOT, read_summary
from tests.test_bridge import start_on_fakes, udp_port

pytestmark = pytest.mark.multiprocess
#: A test that flies on the wall clock and asserts its rates runs alone (pyproject's
#: markers); the others here run beside the rest of the suite.
FLIES = pytest.mark.alone

PORT_COMMANDER, PORT_PARAM, PORT_GENERIC, PORT_HL = 3, 2, 7, 8
MANUAL = 11  # crtp_commander_generic.c: the generic MANUAL setpoint
CONTROLLER_PARAM = 1  # the stand-in's parameter TOC: stabilizer.controller is id 1
CF21_2026 = thrust_map_for(Platform(CF21, "2026.08", 12), "2.1+")
#: Rates mode as these tests fly it. ``--force``: at the declared 20 ms of latency the seed
#: formation's (and fstill's, the same graph and mu) loop through PPGD keeps a 28.7 ms delay
#: margin, and rates mode's certificate asks for twice the latency: it refuses (shown by
#: test_rates_mode_refuses_the_seed_formation_at_20_ms_without_force); the flights here
#: that measure no formation's precision (hand-backs, landings, links, platforms) are what
#: happens when it is flown anyway, at 20 ms. The one that does flies within its certificate
#: (test_formation_in_rates_mode_on_simulated_crazyflies).
RATES = ["--mode", "rates", "--force"]


def start_hil(swarm, sc, record: Path, stand_in: list[str] = (),
              trace: Path | None = None) -> list[tuple[str, int, tuple]]:
    """One process of simulated Crazyflies, one per vehicle on the ground below its initial
    position (``stand_in``: its options, ``--set`` with a vehicle's id in place of its port);
    the robots for crazyflies.yaml, once every socket is up."""
    robots, args = [], []
    for v in sc.vehicles:
        port, start = udp_port(), (v.initial[0], v.initial[1], 0.0)
        robots.append((v.id, port, start))
        args += ["--vehicle", str(port), *(str(c) for c in start)]
    port_of = {ident: str(port) for ident, port, _ in robots}
    extra = [port_of.get(a, a) for a in stand_in]
    if trace is not None:
        extra += ["--trace", str(trace)]
    swarm.spawn("hil", *args, *extra, "--record", str(record), connect=False,
                module="tests.hil_crazyflie")
    log = swarm.workdir / "hil.log"
    deadline = time.monotonic() + 60
    while "ready" not in log.read_text():
        assert swarm.procs["hil"].poll() is None and time.monotonic() < deadline, swarm.logs()
        time.sleep(0.05)  # polling the stand-in's log for its ready line, with a deadline
    return robots


def stop_hil(swarm, record: Path) -> tuple[dict[int, list], dict]:
    """End the stand-in; its packets by vehicle port, (t, crtp port, channel, payload), and
    its final word (simulated time, states)."""
    swarm.procs["hil"].send_signal(signal.SIGTERM)
    assert swarm.wait("hil", 30) == 0, swarm.logs()
    packets: dict[int, list] = {}
    final = {}
    for line in record.read_text().splitlines():
        row = json.loads(line)
        if isinstance(row, dict):
            final = row
            continue
        vport, t, port, ch, payload = row
        packets.setdefault(vport, []).append((t, port, ch, bytes.fromhex(payload)))
    return packets, final


def fly_hil(swarm, tmp_path, scenario: str, common: list[str], bridge: list[str],
            stand_in: list[str] = (), trace: Path | None = None):
    """Router, monitor, (density driver,) agents, the stand-in vehicles and the bridge, to
    the run's end: (summary, packets by vehicle id, the stand-in's final word)."""
    sc = load_scenario(resolve_scenario(scenario) if "/" not in scenario else scenario)
    record = tmp_path / "hil.jsonl"
    robots = start_hil(swarm, sc, record, stand_in, trace)
    out = start_on_fakes(swarm, tmp_path, sc, robots, common, bridge)
    assert swarm.wait("monitor", 180) == 0, swarm.logs()
    assert swarm.wait("bridge", 60) == 0, swarm.logs()
    packets, final = stop_hil(swarm, record)
    by_id = {ident: packets.get(port, []) for ident, port, _ in robots}
    return sc, read_summary(out), by_id, final


def of(packets, port: int, channel: int | None = None):
    return [(t, p) for t, pt, ch, p in packets if pt == port and (channel is None
                                                                   or ch == channel)]


@FLIES
def test_formation_in_position_mode_on_simulated_crazyflies(swarm, tmp_path):
    """The firmware's position controller (stood in for by the LQR with an integrator on the
    height, as the firmware's PID has one) flies the position setpoints: the formation
    converges within 3 cm. Flown 20 s: the integrator settles slowly after the masters stop
    at 12.5 s (measured 4.2 cm at 14 s, 1.2 mm at 20 s)."""
    sc, s, packets, final = fly_hil(
        swarm, tmp_path, "formation",
        ["--scenario", "formation", "--clock", "realtime", "--duration", "20"], [])
    print(f"position mode: final error {s.formation.final_error_m * 100:.2f} cm; "
          f"simulated {final['t']:.1f} s, {final['slipped_s']:.3f} s dropped")
    assert s.formation.final_error_m < 0.03, s.formation
    for v in sc.ids:
        # No thrust-and-rates setpoint: only cflib's zeros as it closes the link.
        assert [p for _, p in of(packets[v], PORT_COMMANDER)] == [bytes(14)]
        assert [p[0] for _, p in of(packets[v], PORT_HL, 0)] == [7, 8]
    assert {fp.controller for fp in s.final_positions} == {"crazyflie-firmware-pid"}


def decode_rates(packets):
    """Generic MANUAL setpoints 7/0 '<BfffHB' type 11 with the rate flag: (t, roll, pitch,
    yaw rate, thrust)."""
    out = []
    for t, p in of(packets, PORT_GENERIC, 0):
        if p[:1] == bytes([MANUAL]):
            _, roll, pitch, yawrate, thrust, rate = struct.unpack("<BfffHB", p[:16])
            assert rate == 1
            out.append((t, roll, pitch, yawrate, thrust))
    return out


def controller_writes(packets):
    """Writes of stabilizer.controller (the stand-in's parameter 1) 2/2 '<HB': (t, value)."""
    out = []
    for t, p in of(packets, PORT_PARAM, 2):
        ident, value = struct.unpack("<HB", p[:3])
        if ident == CONTROLLER_PARAM:
            out.append((t, value))
    return out


#: The stand-in's latencies [ms]: motion capture to the estimate, a command's arrival to its
#: effect, the estimate to its log packet. The bridge's own (a pose's arrival to its command
#: leaving cflib, measured per vehicle) comes on top: about 6 ms median here, 20 ms in all.
LAB_LATENCY_MS = {"pose": 8, "command": 3, "log": 3}


def hil_lab(motor_lag_ms=30, pose_ms=LAB_LATENCY_MS["pose"],
            command_ms=LAB_LATENCY_MS["command"], log_ms=LAB_LATENCY_MS["log"]) -> list[str]:
    """The stand-in's lab: motor lag and latencies (pose = motion capture to estimate)."""
    return ["--motor-lag-ms", str(motor_lag_ms), "--pose-latency-ms", str(pose_ms),
            "--command-latency-ms", str(command_ms), "--log-latency-ms", str(log_ms)]


def test_rates_mode_refuses_the_seed_formation_at_20_ms_without_force():
    """The certificate's verdict, before any radio: the formation's loop (PPGD through the
    vehicles) has 28.7 ms of delay margin at 30 ms of motor lag, and 20 ms declared is more
    than half of it."""
    res = subprocess.run([sys.executable, "-m", "feswarm", "bridge", "--scenario", "formation",
                          "--mode", "rates", "--dry-run", "--connect", "tcp/127.0.0.1:9"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    out = res.stdout + res.stderr
    assert res.returncode == ExitStatus.CERTIFICATE, out
    assert "FAIL  Lemma 9, delay margin" in out and "--force" in out


#: The stand-in lab the rates-mode formation flies in within its certificate (flab.toml
#: declares 14 ms in all): 6 ms in the vehicle, the bridge's own on top.
IN_MARGIN_LAB_MS = {"pose": 2, "command": 2, "log": 2}


@FLIES
def test_formation_in_rates_mode_on_simulated_crazyflies(swarm, tmp_path):
    """The thesis' chain on the firmware's stand-in with a 30 ms motor lag, flown in rates
    mode within its certificate (no ``--force``): 6 ms of latency in the vehicle (pose,
    command, log) besides the bridge's own, 14 ms declared against the followers' loop's
    28.7 ms margin (tests/scenarios/flab.toml). The LQR off-board at 100 Hz, MANUAL rate
    setpoints to the PID's rate loop, the controller switched to the PID over Crazyswarm2's
    all-level Mellinger and put back. The formation converges within 1 cm; the packets show
    the rate setpoints at the pose rate, within the limits. (At the seed's 20 ms, forced,
    the loop sits at its margin and its error followed the machine's speed, 2 to 41 mm:
    bench/bench_formation_latency.py flies that case where nothing depends on the
    machine.)"""
    scenario = str(ROOT / "tests" / "scenarios" / "flab.toml")
    sc, s, packets, final = fly_hil(
        swarm, tmp_path, scenario,
        ["--scenario", scenario, "--clock", "realtime", "--duration", "16"],
        ["--mode", "rates", "--pose-hz", "100"],
        hil_lab(**{f"{k}_ms": v for k, v in IN_MARGIN_LAB_MS.items()}))
    host = s.processes["bridge/bridge"].host
    links = s.processes["bridge/bridge"].vehicles
    print(f"rates mode: final error {s.formation.final_error_m * 1000:.2f} mm; "
          f"{host.rates_sent} rate setpoints, {host.rates_limited} limited, "
          f"{host.rates_handbacks} handed back ({host.rates_latency_handbacks} for the "
          f"latency); simulated {final['t']:.1f} s, "
          f"{final['slipped_s']:.3f} s dropped")
    vehicle_ms = sum(IN_MARGIN_LAB_MS.values())
    for v, link in links.items():
        print(f"{v}: command latency p50 {link.command_latency_p50_ms:.1f} ms, p95 "
              f"{link.command_latency_p95_ms:.1f} ms (total with the vehicle's {vehicle_ms} ms: "
              f"{vehicle_ms + link.command_latency_p50_ms:.1f} ms median), attitude age p95 "
              f"{link.attitude_age_p95_ms:.1f} ms, hover {link.hover_thrust_n:.4f} N")
    assert s.formation.final_error_m < 0.01, s.formation
    assert {fp.controller for fp in s.final_positions} == {"lqr+crazyflie-rate-loop"}
    m = CF21_2026
    cmd_lo, cmd_hi = thrust_command(2 * 4 * m.thrust_min_n, m), 60000
    for v in sc.ids:
        rates = decode_rates(packets[v])
        hl = of(packets[v], PORT_HL, 0)
        assert [p[0] for _, p in hl] == [7, 8]  # take-off, land
        flown = [r for r in rates if hl[0][0] < r[0] < hl[1][0]]
        assert len(rates) == len(flown)
        t = np.array([r[0] for r in flown])
        gaps = np.diff(t)
        print(f"{v}: {len(flown)} rate setpoints over {t[-1] - t[0]:.1f} s, median gap "
              f"{np.median(gaps) * 1e3:.1f} ms, p99 {np.percentile(gaps, 99) * 1e3:.1f} ms")
        assert np.median(gaps) == pytest.approx(0.01, abs=0.002)  # the pose rate, 100 Hz
        # Never long without a setpoint: a hand-back (a busy machine's late pose or latency)
        # streams the firmware's position hold in place of the rates.
        held = [p[0] for p in decode_positions(packets[v]) if t[0] < p[0] < t[-1]]
        assert np.diff(np.sort(np.concatenate([t, held]))).max() < 0.25
        w = np.array([r[1:4] for r in flown])  # deg/s on the wire: roll, -pitch, yaw
        assert np.all(np.abs(w) <= np.degrees(np.repeat([sc.plant.mpc.rate_max_rps],
                                                        len(w), 0)) + 1e-3)
        thrust = np.array([r[4] for r in flown])
        assert np.all((thrust >= cmd_lo) & (thrust <= cmd_hi))
        # Hover: the command of m g on this map, within 2 % (the height integral's share).
        assert np.median(thrust[-100:]) == pytest.approx(thrust_command(0.027 * 9.81, m),
                                                         rel=0.02)
        # The PID set before the take-off, the controller it had put back after the landing.
        writes = controller_writes(packets[v])
        assert [w_[1] for w_ in writes] == [1, 0], writes
        assert writes[0][0] < hl[0][0] and writes[1][0] > hl[1][0]
        notify = of(packets[v], PORT_GENERIC, 1)
        assert t[-1] <= notify[-1][0] <= hl[1][0]  # the notify-stop, then the land command
    # Every vehicle down at the end (the high-level commander landed it).
    assert all(x[2] < 0.01 for x in final["states"].values())


def decode_positions(packets):
    """Position setpoints 7/0 '<Bffff': (t, x, y, z, yaw_deg)."""
    return [(t, *struct.unpack("<Bffff", p[:17])[1:]) for t, p in of(packets, PORT_GENERIC, 0)
            if p[:1] == b"\x07"]


@FLIES
def test_rates_mode_hands_a_late_planner_back_to_the_firmware_then_lands_it(swarm, tmp_path):
    """An agent stopped in flight (SIGSTOP: no socket closes): after the setpoint lease's
    hold_after_s its vehicle leaves rates mode for the firmware's position hold at the held
    point; after land_after_s the high-level commander lands it. The others fly on in rates
    mode."""
    sc = load_scenario(resolve_scenario("formation"))
    record = tmp_path / "hil.jsonl"
    robots = start_hil(swarm, sc, record)
    common = ["--scenario", "formation", "--clock", "realtime", "--duration", "7"]
    start_on_fakes(swarm, tmp_path, sc, robots, common, RATES)
    swarm.wait_for_time("formation", "m1", 2.0)
    swarm.procs["agent-f1"].send_signal(signal.SIGSTOP)
    t_stop = time.monotonic()  # CLOCK_MONOTONIC: the stand-in's packet times' clock
    try:
        assert swarm.wait("bridge", 90) == 0, swarm.logs()
        assert swarm.wait("monitor", 60) == 0, swarm.logs()
    finally:
        swarm.procs["agent-f1"].send_signal(signal.SIGCONT)
    packets, final = stop_hil(swarm, record)
    by_id = {ident: packets.get(port, []) for ident, port, _ in robots}
    f1 = by_id["f1"]
    rates = [r for r in decode_rates(f1) if r[4]]  # the flight's (not the zeros)
    # (A pose late under load hands back for a tick or two too: those before the stop.)
    held = [r for r in decode_positions(f1) if r[0] > t_stop]
    hl = of(f1, PORT_HL, 0)
    lease = sc.safety
    t_rates_end, t_hold = rates[-1][0], held[0][0]
    print(f"f1 stopped at +0: last rate setpoint +{(t_rates_end - t_stop) * 1e3:.0f} ms, "
          f"first position hold +{(t_hold - t_stop) * 1e3:.0f} ms, {len(held)} holds, "
          f"land +{(hl[1][0] - t_stop) * 1e3:.0f} ms")
    # The hand-back follows the lease (the agent's last setpoint may precede the stop by a
    # planner period, 0.1 s), at its held point, to the landing. Wall-clock timers, which
    # load can only make late: the upper bounds are loose (measured: 256-261 ms, 2.0 s).
    assert t_rates_end < t_hold <= t_rates_end + 0.2
    assert lease.hold_after_s - 0.15 <= t_hold - t_stop <= lease.hold_after_s + 1.0
    # The held point: the safety layer's (where the vehicle was measured as the lease ran
    # out, the commanded point moving onto it at the speed limit within a tick or two).
    points = np.array([r[1:4] for r in held])
    assert np.abs(points - points[-1]).max() < 0.02
    assert np.mean(np.all(points == points[-1], axis=1)) > 0.9
    assert [p[0] for _, p in hl] == [7, 8] and held[-1][0] <= hl[1][0]
    assert lease.land_after_s - 0.15 <= hl[1][0] - t_stop <= lease.land_after_s + 1.5
    assert not [r for r in rates if r[0] > t_hold]  # no rates after the hand-back
    # The others flew rates to the end of the run: handed back only for the odd pose made
    # late by a loaded machine, or, where the machine stalled the bridge long enough for
    # its command latency's median to pass the limit, by that guard (said in its log; seen
    # once in a quiet CI run: m1 at 15 ms against 14 ms). Not by f1's stop.
    bridge_log = (swarm.workdir / "bridge.log").read_text()
    for v in ("m1", "m2", "f2", "f3"):
        flown = [r for r in decode_rates(by_id[v]) if r[4]]
        if f"{v}: command latency" not in bridge_log:
            assert len(decode_positions(by_id[v])) < 0.05 * len(flown), v
            assert flown[-1][0] > hl[1][0], v
        else:
            assert flown, v


@FLIES
def test_coverage_in_rates_mode_on_simulated_crazyflies(swarm, tmp_path):
    """Coverage through cflib with the off-board LQR: the swarm reaches a centroidal
    configuration within 1 cm."""
    scenario = str(ROOT / "tests" / "scenarios" / "cov_short.toml")
    sc, s, packets, final = fly_hil(
        swarm, tmp_path, scenario,
        ["--scenario", scenario, "--dims", "2", "--clock", "realtime", "--duration", "14"],
        RATES)
    host = s.processes["bridge/bridge"].host
    print(f"coverage, rates mode: centroid gap {s.coverage.centroid_gap_m * 1000:.2f} mm; "
          f"{host.rates_sent} rate setpoints, {host.rates_limited} limited, "
          f"{host.rates_handbacks} handed back; {final['slipped_s']:.3f} s dropped")
    # At the pose rate (100 Hz) but for the ticks a loaded machine makes late (counted as
    # overruns: the wall clock skips them).
    assert host.flying == 4 and host.rates_sent > 4 * 14 * 50
    assert s.coverage.centroid_gap_m < 0.01, s.coverage.per_agent


@FLIES
def test_emergency_stop_in_rates_mode_lands_every_vehicle(swarm, tmp_path):
    """The e-stop as in position mode: the rate setpoints stop, each vehicle is handed back
    to the high-level commander (notify-stop) and lands; its controller is put back."""
    sc = load_scenario(resolve_scenario("formation"))
    record = tmp_path / "hil.jsonl"
    robots = start_hil(swarm, sc, record)
    common = ["--scenario", "formation", "--clock", "realtime", "--duration", "30"]
    start_on_fakes(swarm, tmp_path, sc, robots, common, RATES)
    swarm.wait_for_time("formation", "m1", 1.0)
    swarm.spawn("estop", "estop", "--scenario", "formation")
    t_stop = time.monotonic()
    assert swarm.wait("estop", 60) == 0, swarm.logs()
    assert swarm.wait("bridge", 60) == 0, swarm.logs()
    assert swarm.wait("monitor", 60) == 0, swarm.logs()
    packets, final = stop_hil(swarm, record)
    events = read_summary(tmp_path / "out").safety_events
    for ident, port, _ in robots:
        p = packets[port]
        flown = [r for r in decode_rates(p) if r[4]]
        hl = of(p, PORT_HL, 0)
        assert [q[0] for _, q in hl] == [7, 8], ident
        assert flown[-1][0] < hl[1][0] and t_stop < hl[1][0] < t_stop + 5.0, ident
        assert of(p, PORT_GENERIC, 1)[-1][0] <= hl[1][0]  # notify-stop, then land
        assert [w[1] for w in controller_writes(p)] == [1, 0]  # the PID, then put back
        assert any(e.uav == ident and e.cause == wire.Cause.ESTOP for e in events)
    assert all(x[2] < 0.01 for x in final["states"].values())  # all down


def write_lab_yaml(path: Path, robots, robot_params: dict[str, str] | None = None) -> None:
    """crazyflies.yaml for the stand-ins, with Crazyswarm2's sample's all-level Mellinger
    (``all.firmware_params.stabilizer.controller: 2``) and per-robot ``firmware_params``
    (``robot_params``: id -> YAML flow mapping)."""
    lines = ["robots:"]
    for name, port, start in robots:
        lines += [f"  {name}:", "    enabled: true", f"    uri: udp://127.0.0.1:{port}",
                  f"    initial_position: [{start[0]}, {start[1]}, {start[2]}]",
                  "    type: cf21"]
        if robot_params and name in robot_params:
            lines.append(f"    firmware_params: {robot_params[name]}")
    lines += ["robot_types:", "  cf21:", "    motion_capture: {enabled: false}",
              "all:", "  firmware_params:", "    stabilizer: {controller: 2}"]
    path.write_text("\n".join(lines) + "\n")


def read_trace(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The stand-in's true positions: times, and positions by vehicle port."""
    t, by = [], {}
    for line in path.read_text().splitlines():
        row = json.loads(line)
        t.append(row["t"])
        for port, p in row["p"].items():
            by.setdefault(port, []).append(p)
    return np.array(t), {k: np.array(v) for k, v in by.items()}


@FLIES
def test_platforms_in_rates_mode_arming_thrust_maps_and_refusals(swarm, tmp_path):
    """One lab, several vehicles, each as its firmware is (fstill: masters still, followers
    near their optimum; 30 ms motor lag):

    - m1 is 20 % heavier than the nominal 27 g: the hover thrust measured after take-off is
      20 % above nominal, and it hovers within 5 mm of its setpoint;
    - f1 and f3 are Crazyflie 2.1 Brushless: each is armed before take-off (the supervisor's
      arming request) and flies with its own thrust map (0.2 N per motor), disarmed after;
    - m2 runs firmware 2025.02 (the 60 g model, no MANUAL setpoint): refused before take-off,
      named; f2's robot entry insists on Mellinger: refused, naming the field. Neither takes
      off; the others fly on. The all-level Mellinger of Crazyswarm2's sample is switched to
      the PID on the others."""
    sc = load_scenario(ROOT / "tests" / "scenarios" / "fstill.toml")
    record, trace = tmp_path / "hil.jsonl", tmp_path / "trace.jsonl"
    heavy = 1.2 * 0.027
    robots = start_hil(swarm, sc, record,
                       [*hil_lab(), "--set", "m1", f"mass_kg={heavy}",
                        "--set", "f1", "platform=cf21bl", "--set", "f3", "platform=cf21bl",
                        "--set", "m2", "firmware=2025.02"], trace)
    write_lab_yaml(tmp_path / "cf.yaml", robots,
                   {"f2": "{stabilizer: {controller: 2}}"})
    common = ["--scenario", str(ROOT / "tests" / "scenarios" / "fstill.toml"), "--clock",
              "realtime", "--duration", "8"]
    out = start_on_fakes(swarm, tmp_path, sc, robots, common, RATES)
    assert swarm.wait("monitor", 180) == 0, swarm.logs()
    assert swarm.wait("bridge", 60) == 0, swarm.logs()
    packets, final = stop_hil(swarm, record)
    s = read_summary(out)
    port = {ident: str(p) for ident, p, _ in robots}
    refused = {e.uav: e.reason for e in s.safety_events if e.mode == wire.Mode.REFUSED}
    print("refused:", refused)
    assert set(refused) == {"m2", "f2"}, refused
    assert "2025.02" in refused["m2"] and "60 g model" in refused["m2"]
    assert "robots.f2.firmware_params: stabilizer.controller = 2 (Mellinger)" in refused["f2"]
    by_port = {ident: packets.get(int(port[ident]), []) for ident in sc.ids}
    for ident in ("m2", "f2"):
        assert not of(by_port[ident], PORT_HL, 0) and not decode_rates(by_port[ident])
    links = s.processes["bridge/bridge"].vehicles
    # The heavy vehicle: its hover thrust measured, and its hover within 5 mm.
    assert links["m1"].hover_thrust_n == pytest.approx(heavy * 9.81, rel=0.03)
    t, p = read_trace(trace)
    zs = p[port["m1"]][:, 2]
    # 2 s of hover before the landing began (the high-level commander's smooth descent
    # reaches 0.95 m from 1 m about a second after it starts).
    t_high = t[np.nonzero(zs > 0.95)[0][-1]]
    window = (t > t_high - 3.5) & (t < t_high - 1.5)
    z = zs[window]
    print(f"m1 (+20 %): hover {links['m1'].hover_thrust_n:.4f} N, z over its last 2 s up "
          f"{z.mean():.4f} m mean, {np.abs(z - 1.0).max() * 1e3:.1f} mm at most off")
    assert window.sum() > 50 and np.abs(z - sc.vehicle("m1").initial[2]).max() < 0.005
    # The Brushless: armed before the take-off, disarmed after, on its own map.
    bl = thrust_map_for(Platform("Crazyflie 2.1 Brushless", "2026.08", 12), "2.1+")
    for ident in ("f1", "f3"):
        rep = final["vehicles"][port[ident]]
        assert rep["counts"].get("arm_requests", 0) >= 2, rep["counts"]  # arm, disarm
        assert not rep["armed"]
        thrust = np.array([r[4] for r in decode_rates(by_port[ident])])
        assert np.median(thrust[-100:]) == pytest.approx(thrust_command(0.027 * 9.81, bl),
                                                         rel=0.03)
    # The PID on the flown vehicles (over all.firmware_params' Mellinger), put back after.
    for ident in ("m1", "f1", "f3"):
        assert [w[1] for w in controller_writes(by_port[ident])] == [1, 0]
    assert all(x[2] < 0.01 for x in final["states"].values())  # all down (or never up)


def fly_over_the_radio(swarm, tmp_path, sc, common: list[str], bridge: list[str],
                       dongles: int, stand_in: list[str] = ()):
    """The stand-in vehicles on the air (tests/fake_crazyflie.Air), the bridge through cflib's
    real radio driver over ``dongles`` stand-in Crazyradios at the USB boundary
    (tests/radio_shim.py, tests/crazyradio_usb.py): vehicle k on dongle k % dongles, the
    dongle's vehicles on one channel (80 + 10 x dongle) at addresses E7E7E7E7<k>. (summary,
    packets by id, the stand-in's final word, robots)."""
    record = tmp_path / "hil.jsonl"
    air = udp_port()
    settings, uris = [], {}
    for k, v in enumerate(sc.vehicles):
        d = k % dongles
        channel, address = 80 + 10 * d, f"E7E7E7E7{k + 1:02X}"
        settings += ["--set", v.id, f"radio_channel={channel}",
                     "--set", v.id, f"radio_address={address}"]
        uris[v.id] = f"radio://{d}/{channel}/2M/{address}"
    robots = start_hil(swarm, sc, record, [*stand_in, *settings, "--air", str(air)])
    lines = ["robots:"]
    for name, _, start in robots:
        lines += [f"  {name}:", f"    uri: {uris[name]}",
                  f"    initial_position: [{start[0]}, {start[1]}, {start[2]}]"]
    (tmp_path / "cf.yaml").write_text("\n".join(lines) + "\n")
    out = start_on_fakes(swarm, tmp_path, sc, robots, common,
                         [*bridge, "--cache-dir", str(tmp_path / "cache")],
                         radio_shim=["--air", f"127.0.0.1:{air}", "--dongles", str(dongles)])
    assert swarm.wait("monitor", 240) == 0, swarm.logs()
    assert swarm.wait("bridge", 60) == 0, swarm.logs()
    packets, final = stop_hil(swarm, record)
    by_id = {ident: packets.get(port, []) for ident, port, _ in robots}
    return read_summary(out), by_id, final, robots


RADIO_HZ = 50  # setpoints and poses per vehicle over the shared dongles: see below


@FLIES
def test_formation_over_cflibs_radio_driver(swarm, tmp_path):
    """The formation over the radio instead of UDP: cflib's real radio driver and three
    stand-in Crazyradios at the USB boundary (2 + 2 + 1 vehicles, a channel each), each
    dongle's commands sent by its own sender, position setpoints and poses at ``RADIO_HZ``.
    Every vehicle's setpoints and poses keep close to that rate, cflib measures each link's
    quality, every vehicle takes off and lands, the formation converges within the position
    mode's bound. Position mode: the vehicle's own loop has no radio in it. Rates mode over
    the same radios is not a test: with two vehicles per dongle each waits for the other's
    turn, and the followers' loop then sits at its delay margin (measured by hand, 24 December
    2026: 1.3, 16.5 and 68 mm in three runs; 705 mm in one run on a loaded CI machine).

    Why 50 Hz, not 100: at 100 Hz this test's processes take about 1.5 of the machine's 2
    cores (the bridge with cflib and the stand-in dongles 57 %, the stand-in vehicles 33 %),
    and the stand-in dongles' transfers stretch with any other load. A shared dongle's links
    then get fewer transfers than their 110 downlink packets a second (poses and pings'
    echoes), the vehicles' 200-packet transmit queue fills, and the poses arrive 1.8 s old
    (CI, 24 December 2026: 95 mm; two copies at once: 0.89 and 0.94 m). At 50 Hz two copies
    at once converge to 1.1 and 1.4 mm with pings under 0.22 s."""
    sc = load_scenario(resolve_scenario("formation"))
    s, packets, final, robots = fly_over_the_radio(
        swarm, tmp_path, sc,
        ["--scenario", "formation", "--clock", "realtime", "--duration", "20"],
        ["--pose-hz", str(RADIO_HZ), "--setpoint-hz", str(RADIO_HZ)], 3, hil_lab())
    host = s.processes["bridge/bridge"].host
    links = s.processes["bridge/bridge"].vehicles
    print(f"over the radio: final error {s.formation.final_error_m * 1000:.2f} mm; "
          f"{host.overruns} overruns")
    for v, link in links.items():
        print(f"{v}: setpoints {link.setpoint_hz:.1f} Hz, poses {link.pose_hz:.1f} Hz, "
              f"superseded {link.superseded}, link quality {link.link_quality}, ping p95 "
              f"{link.latency_ms} ms")
        assert link.setpoint_hz > 0.8 * RADIO_HZ and link.pose_hz > 0.8 * RADIO_HZ, link
        assert link.link_quality is not None  # a radio link: cflib's quality is measured
    assert s.formation.final_error_m < 0.03, s.formation
    for v in sc.ids:
        assert [p[0] for _, p in of(packets[v], PORT_HL, 0)] == [7, 8]  # take-off, land
    assert all(x[2] < 0.01 for x in final["states"].values())


@FLIES
def test_a_link_cut_in_rates_mode_levels_out_then_locks_the_others_fly_on(swarm, tmp_path):
    """m1's link stops in flight (the stand-in neither hears nor answers from its simulated
    9 s on): its firmware's supervisor levels it out after 500 ms without a setpoint (keeping
    the last thrust) and locks it after 2 s, as crazyflie-firmware's does; the bridge reports
    it lost; the other vehicles fly on in rates mode to the end and land."""
    scenario = str(ROOT / "tests" / "scenarios" / "fstill.toml")
    sc_, s, packets, final = fly_hil(
        swarm, tmp_path, scenario,
        ["--scenario", scenario, "--clock", "realtime", "--duration", "10"],
        RATES, [*hil_lab(), "--set", "m1", "cut_at_s=9"])
    rep = next(r for r in final["vehicles"].values() if r["counts"].get("link_cut"))
    states = [(t, st) for t, st in rep["transitions"]]
    flying = next(t for t, st in states if st == "Flying")
    level = next(t for t, st in states if st == "WarningLevelOut")
    locked = next(t for t, st in states if st == "Locked")
    print(f"m1: flying at {flying:.2f} s, link cut at 9 s, level-out at {level:.2f} s, "
          f"locked at {locked:.2f} s (simulated)")
    assert flying < 9.0 and 9.45 <= level <= 9.6 and 10.9 <= locked <= 11.1
    assert rep["locked"]
    lost = [e for e in s.safety_events if e.uav == "m1" and e.mode == wire.Mode.LOST]
    assert lost, s.safety_events
    for v in ("m2", "f1", "f2", "f3"):
        flown = decode_rates(packets[v])
        hl = of(packets[v], PORT_HL, 0)
        assert [p[0] for _, p in hl] == [7, 8], v
        assert flown[-1][0] <= hl[1][0] and len(flown) > 100 * 5, v  # rates to the end
    assert not [e for e in s.safety_events if e.uav != "m1" and e.mode == wire.Mode.LOST]
