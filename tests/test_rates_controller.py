"""Why rates mode sets the PID: the same rate setpoints flown by the firmware's stand-in under
``stabilizer.controller`` 1 (the PID) and 2 (Mellinger, Crazyswarm2's sample file), through
cflib. In process: the stand-in's world (tests/hil_crazyflie.py) in threads, one cflib link
per vehicle, and the bridge's rates-mode law (feswarm.bridge.rates.RatesPilot) at 100 Hz on
each vehicle's logged estimate, as the fleet flies it but without switching the controller:
the unswitched case the bridge refuses or switches (tests/test_bridge_hil.py)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from feswarm.bridge.link import CrazyflieLink
from feswarm.bridge.platforms import CF21, Platform, thrust_map_for
from feswarm.bridge.rates import RatesPilot, manual_rate_setpoint
from feswarm.bridge.vehicle import Track

from feswarm.kernel.clock import WallTicker
from feswarm.kernel.scenario import load_scenario
from tests.conftest import ROOT
from tests.hil_crazyflie import VehicleConfig, World
from tests.test_bridge import udp_port

pytestmark = pytest.mark.multiprocess  # a stand-in world and cflib links: seconds of flight

STEP_M = np.array([0.2, 0.0, 0.0])  # the setpoint's step once in rates mode


def wait_until(condition, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)  # polling cflib's log callbacks, bounded by the deadline
    return True


def test_rate_setpoints_fly_as_rates_under_the_pid_and_not_under_mellinger(tmp_path):
    import cflib.crtp

    cflib.crtp.init_drivers()
    sc = load_scenario(ROOT / "tests" / "scenarios" / "fstill.toml")
    ids = ["m1", "m2"]
    controller = {"m1": 1, "m2": 2}  # the PID, Mellinger
    world = World()
    cfgs = {}
    for i in ids:
        x, y, _ = sc.vehicle(i).initial
        cfgs[i] = VehicleConfig(udp_port(), (x, y, 0.0), controller=controller[i],
                                mocap_noise_m=0.0)
        world.add(cfgs[i])
    m = {i: Track() for i in ids}  # each vehicle's measurement, as the fleet keeps it
    links: dict[str, CrazyflieLink] = {}
    with world:
        try:
            for i in ids:
                links[i] = CrazyflieLink(i, f"udp://127.0.0.1:{cfgs[i].port}",
                                         str(tmp_path / "cache"))
                links[i].open(10)
                t = m[i]
                links[i].start_state_log(10, t.on_pose, t.on_attitude, t.on_vbat,
                                         t.on_cmd_thrust)
            height = {i: float(sc.vehicle(i).initial[2]) for i in ids}
            for i in ids:  # as the fleet does: a take-off before it can fly is refused
                assert links[i].can_fly(2.0)
                links[i].takeoff(height[i], 2.0)
            assert wait_until(lambda: all(abs((m[i].pos or (0, 0, 0))[2] - height[i]) < 0.02
                                          for i in ids), 15), [m[i].pos for i in ids]
            assert wait_until(lambda: all(len(m[i].cmd_thrust) >= 5 for i in ids), 5)
            pilot = RatesPilot(sc, ids, 0.01)
            pilot.maps.update({i: thrust_map_for(Platform(CF21, "2026.08", 12), "2.1+")
                               for i in ids})
            sp = np.array([sc.vehicle(i).initial for i in ids]) + STEP_M
            yaw = np.zeros(len(ids))
            ticker = WallTicker(0.01)
            for _ in range(400):  # 4 s of rates mode
                pos = np.array([m[i].pos for i in ids])
                vel = np.array([m[i].vel if m[i].vel is not None else np.zeros(3) for i in ids])
                rpy = np.array([[*(m[i].roll_pitch or (0.0, 0.0)), m[i].yaw] for i in ids])
                thrust, rates = pilot.command(pos, vel, rpy, sp, yaw, [m[i].vbat for i in ids])
                for j, i in enumerate(ids):
                    links[i].send_rates(manual_rate_setpoint(float(thrust[j]), rates[j],
                                                             pilot.maps[i]))
                ticker.wait()
            error = {i: float(np.linalg.norm(np.array(m[i].pos) - sp[j]))
                     for j, i in enumerate(ids)}
            print(f"4 s after a {STEP_M[0]:.1f} m step: error under the PID "
                  f"{error['m1'] * 1e3:.1f} mm, under Mellinger {error['m2'] * 1e3:.1f} mm")
            # The PID flies the law: at the new setpoint. Mellinger levels the vehicle against
            # the commanded rates: the law's tilt never comes, the step is not flown.
            assert error["m1"] < 0.01
            assert error["m2"] > 0.1
        finally:
            for link in links.values():
                link.hand_back_and_land(1.5)
            for link in links.values():
                link.close()
