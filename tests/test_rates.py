"""Rates mode's pure parts: the thrust calibration against the firmware's numbers, the
limits, the velocity estimate, the wire's signs (tests/hil_crazyflie.py decodes as the
firmware does; the multiprocess flights are in tests/test_bridge_hil.py)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from feswarm.bridge.platforms import (
    CF21,
    CF21BL,
    THRUST_MAPS,
    Platform,
    known_releases,
    min_command_thrust_n,
    thrust_map_for,
)
from feswarm.bridge.rates import (
    HEIGHT_I_MAX,
    TILT_TAU_S,
    Limits,
    RatesPilot,
    filtered_velocity,
    limited,
    manual_rate_setpoint,
)
from feswarm.bridge.thrust import (
    MAX_COMMAND,
    max_thrust_n,
    motor_thrust_at,
    thrust_command,
    thrust_of_command,
)
from hypothesis import given
from hypothesis import strategies as st

from feswarm.kernel.scenario import load_scenario, resolve_scenario

CF21_2026 = thrust_map_for(Platform(CF21, "2026.08", 12), "2.1+")


def test_thrust_calibration_is_the_firmware_map():
    m = CF21_2026
    # Hover of the 27 g vehicle: 4 motors at 0.0662 N of THRUST_MAX 0.12 N each.
    assert thrust_command(0.027 * 9.81, m) == round(0.027 * 9.81 / 0.48 * 65535) == 36163
    for cmd in (7000, 20000, 36163, 60000):
        assert thrust_command(thrust_of_command(cmd, m), m) == cmd
    assert thrust_command(10.0, m) == MAX_COMMAND == 60000  # the bridge's cap
    # Below THRUST_MIN per motor the compensation stops the motor (motors.c).
    assert thrust_of_command(round(0.0128 / 0.12 * 65535) - 1, m) == 0.0
    # The compensation's reach: a full battery drives more than THRUST_MAX, an empty one
    # not (the cubic fit of platform_defaults_cf2.h).
    assert motor_thrust_at(4.2, m) > 0.12 > motor_thrust_at(3.0, m)
    assert max_thrust_n(4.1, m) == pytest.approx(thrust_of_command(60000, m))
    assert max_thrust_n(2.9, m) == pytest.approx(4 * motor_thrust_at(2.9, m))
    assert max_thrust_n(2.9, m) < max_thrust_n(4.1, m)
    assert max_thrust_n(None, m) == max_thrust_n(4.2, m)


def test_each_platform_and_release_has_its_own_map():
    """The firmware's constants per platform, propellers and release (platform_defaults_*.h
    at each tag), and refusals that name what was found."""
    def per_motor_max(device, release, props="2.1+"):
        return thrust_map_for(Platform(device, release, 12), props).thrust_max_n

    assert per_motor_max(CF21, "2025.09") == per_motor_max(CF21, "2025.12") == 0.1125
    assert per_motor_max(CF21, "2025.12.1") == per_motor_max(CF21, "2026.08") == 0.12
    assert per_motor_max(CF21, "2026.04", "thrust-upgrade-kit") == 0.18
    assert per_motor_max(CF21, "2025.09.1", "thrust-upgrade-kit") == 0.1625
    bl = thrust_map_for(Platform(CF21BL, "2026.08", 12), "2.1+")
    assert bl.thrust_max_n == 0.2 and bl.thrust_min_n == pytest.approx(0.02136, abs=1e-5)
    # The Brushless read with the 2.1's map: 1.67x the intended thrust.
    assert thrust_of_command(thrust_command(0.3, CF21_2026), bl) / 0.3 == pytest.approx(
        0.2 / 0.12, rel=1e-3)
    for firmware, words in (("2025.02", "60 g model"), ("2026.08 +12", "12 commits after"),
                            ("v-dev", "not a release tag")):
        why = thrust_map_for(Platform(CF21, firmware, 12), "2.1+")
        assert isinstance(why, str) and words in why, why
    why = thrust_map_for(Platform("Crazyflie 2.0", "2026.08", 12), "2.1+")
    assert "'Crazyflie 2.0'" in why and "supported: Crazyflie 2.1" in why
    assert isinstance(thrust_map_for(Platform(CF21BL, "2025.09", 12), "2.1+"), str)
    # A build of one's own, flown as the release it carries.
    assert thrust_map_for(Platform(CF21, "2026.08 +12", 12), "2.1+", "2026.08") == CF21_2026
    assert "2026.08" in known_releases() and "2025.02" in known_releases()


@given(st.sampled_from(THRUST_MAPS), st.floats(0.0, 1.0))
def test_the_floor_keeps_every_motor_out_of_the_dead_zone(m, share):
    """At the least thrust rates mode commands, each motor has the floor's margin: a
    differential of up to one floor per motor still leaves it spinning."""
    floor = min_command_thrust_n(m)
    per_motor = thrust_of_command(thrust_command(floor, m), m) / 4
    assert per_motor - share * m.thrust_min_n >= m.thrust_min_n - 1e-4


def test_limits_cut_thrust_rates_and_tilt():
    lim = Limits(0.05, np.array([4.0, 4.0, 2.0]), math.radians(25))
    thrust = np.array([0.01, 0.3, 0.9])
    rates = np.array([[0.0, 0.0, 0.0], [10.0, -10.0, 5.0], [1.0, 0.0, 0.0]])
    rpy = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [math.radians(24), 0.0, 0.0]])
    t, w, hit = limited(thrust, rates, rpy, lim, np.full(3, 0.44))
    np.testing.assert_allclose(t, [0.05, 0.3, 0.44])
    np.testing.assert_allclose(w[1], [4.0, -4.0, 2.0])
    # 1 deg from the tilt limit: the roll rate may close it in TILT_TAU_S, no faster.
    assert w[2, 0] == pytest.approx(math.radians(1) / TILT_TAU_S)
    assert hit.tolist() == [True, True, True]
    _, w, hit = limited(np.array([0.3]), np.array([[0.1, 0.2, 0.3]]), np.zeros((1, 3)), lim,
                        np.array([0.44]))
    assert not hit.any() and w.tolist() == [[0.1, 0.2, 0.3]]


def test_velocity_is_a_filtered_finite_difference():
    v = filtered_velocity(None, None, 0.01, np.zeros(3))
    assert v is None
    p_prev, v = np.zeros(3), None
    for k in range(1, 200):  # 1 m/s along x, sampled at 100 Hz
        p = np.array([0.01 * k, 0.0, 0.0])
        v = filtered_velocity(v, p_prev, 0.01, p)
        p_prev = p
    np.testing.assert_allclose(v, [1.0, 0.0, 0.0], atol=1e-9)
    # A duplicate (dt 0) changes nothing; a gap restarts on the new difference.
    assert filtered_velocity(v, p_prev, 0.0, p_prev + 1.0) is v
    np.testing.assert_allclose(filtered_velocity(v, p_prev, 0.5, p_prev + 1.0), [2.0] * 3)


def pilot_for(sc, ids):
    pilot = RatesPilot(sc, ids, 0.01)
    pilot.maps.update({i: CF21_2026 for i in ids})
    return pilot


def test_wire_signs_and_the_pilot_at_hover():
    payload = manual_rate_setpoint(0.265, np.array([0.1, 0.2, 0.3]), CF21_2026)
    kind, roll, pitch, yawrate, cmd, rate = struct.unpack("<BfffHB", payload)
    # The generic MANUAL setpoint, rate flag set: the PID's rate loop tracks -gyro.y to the
    # pitch (as cflib's send_setpoint_manual negates it), gyro.z to the yaw rate.
    assert (kind, rate) == (11, 1)
    assert (roll, pitch, yawrate) == pytest.approx((math.degrees(0.1), -math.degrees(0.2),
                                                    math.degrees(0.3)), rel=1e-6)
    assert cmd == thrust_command(0.265, CF21_2026)
    sc = load_scenario(resolve_scenario("formation"))
    pilot = pilot_for(sc, ["f2", "m1"])
    start = np.array([sc.vehicle(i).initial for i in ("f2", "m1")])
    thrust, rates = pilot.command(start, np.zeros((2, 3)), np.zeros((2, 3)), start,
                                  np.zeros(2), [4.1, None])
    np.testing.assert_allclose(thrust, 0.027 * 9.81)
    np.testing.assert_allclose(rates, 0.0, atol=1e-12)
    # 10 cm behind the setpoint along x: pitch forward (w_y > 0), more thrust not needed.
    thrust, rates = pilot.command(start - [0.1, 0, 0], np.zeros((2, 3)), np.zeros((2, 3)),
                                  start, np.zeros(2), [4.1, 4.1])
    assert np.all(rates[:, 1] > 0) and np.allclose(rates[:, 0], 0.0, atol=1e-9)


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
def test_the_pilot_flies_the_measured_hover_and_integrates_the_height():
    sc = load_scenario(resolve_scenario("formation"))
    pilot = pilot_for(sc, ["f1"])
    p = np.array([sc.vehicle("f1").initial])
    heavy = 1.2 * 0.027 * 9.81
    assert pilot.set_hover("f1", heavy) is None
    assert "outside" in pilot.set_hover("f1", 3 * heavy)  # a misread is not taken
    thrust, _ = pilot.command(p, np.zeros((1, 3)), np.zeros((1, 3)), p, np.zeros(1), [4.0])
    assert thrust[0] == pytest.approx(heavy)
    # 2 mm low for 2 s: the integral adds thrust, bounded; not while inactive; not far from
    # the setpoint (a lag behind a moving setpoint is not stored as thrust).
    far = p - [0, 0, 0.005]
    pilot.command(far, np.zeros((1, 3)), np.zeros((1, 3)), p, np.zeros(1), [4.0])
    assert pilot.height_i.get("f1", 0.0) == 0.0
    low = p - [0, 0, 0.002]
    for _ in range(200):
        pilot.command(low, np.zeros((1, 3)), np.zeros((1, 3)), p, np.zeros(1), [4.0])
    assert pilot.height_i["f1"] > 0
    before = pilot.height_i["f1"]
    pilot.command(low, np.zeros((1, 3)), np.zeros((1, 3)), p, np.zeros(1), [4.0],
                  np.array([False]))
    assert pilot.height_i["f1"] == before
    for _ in range(100000):
        pilot.command(low, np.zeros((1, 3)), np.zeros((1, 3)), p, np.zeros(1), [4.0])
    assert pilot.height_i["f1"] == pytest.approx(HEIGHT_I_MAX * 0.027 * 9.81)
