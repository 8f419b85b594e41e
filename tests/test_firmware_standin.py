"""The firmware model of the hardware-in-the-loop stand-in (tests/firmware/,
tests/hil_crazyflie.py): its constants against the firmware's numbers, its loops' responses,
and the supervisor's timings, in simulated time (a World stepped by hand, no wall clock)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.firmware import constants as C
from tests.firmware import supervisor as sup
from tests.firmware.filters import lpf2p_coefficients
from tests.firmware.mixer import cap, command_for_thrust, compensate, legacy_mix, motor_thrust
from tests.firmware.pid import pid_update
from tests.hil_crazyflie import VehicleConfig, World, apply_setting

HOVER_N = 0.027 * 9.81  # the nominal vehicle's weight


def tmap(platform: str, release: str) -> np.ndarray:
    return C.firmware(platform, release).thrust_map.as_array()


# -- constants: the firmware's numbers ---------------------------------------------------------
@pytest.mark.parametrize("platform,release,kind,t_min,t_max", [
    ("cf21", "2026.08", C.MAP_CUBIC, 0.012817578393224994, 0.12),
    ("cf21", "2026.04", C.MAP_CUBIC, 0.012817578393224994, 0.12),
    ("cf21", "2025.12.1", C.MAP_CUBIC, 0.012817578393224994, 0.12),
    ("cf21", "2025.12", C.MAP_CUBIC, 0.02, 0.1125),
    ("cf21", "2025.09.1", C.MAP_CUBIC, 0.02, 0.1125),
    ("cf21", "2025.09", C.MAP_CUBIC, 0.02, 0.1125),
    ("cf21", "2025.02", C.MAP_GRAMS60, 0.0, 0.0),
    ("cf21kit", "2026.08", C.MAP_CUBIC, 0.01922636758983749, 0.18),
    ("cf21kit", "2025.09", C.MAP_CUBIC, 0.03, 0.1625),
    ("cf21bl", "2026.08", C.MAP_CUBIC, 0.02136263065537499, 0.2),
    ("cf21bl", "2025.12", C.MAP_CUBIC, 0.02136263065537499, 0.2),
    ("cf21bl", "2025.09", C.MAP_NONE, 0.0, 0.0),
    ("cf21bl", "2025.02", C.MAP_NONE, 0.0, 0.0),
])
def test_thrust_map_per_platform_and_release(platform, release, kind, t_min, t_max):
    m = C.firmware(platform, release).thrust_map
    assert (m.kind, m.thrust_min_n, m.thrust_max_n) == (kind, t_min, t_max)


def test_platform_facts():
    bl, cf = C.firmware("cf21bl", "2026.08"), C.firmware("cf21", "2026.08")
    assert bl.requires_arming and bl.idle_thrust == 7000 and not cf.requires_arming
    assert (bl.device_type_name, cf.device_type_name) == ("Crazyflie 2.1 Brushless",
                                                          "Crazyflie 2.1")
    assert C.firmware("cf21kit", "2026.08").device_type_name == "Crazyflie 2.1"
    assert bl.rate_roll.kp == 200 and cf.rate_roll.kp == 250 and cf.rate_roll.i_limit == 33.3
    assert [C.firmware("cf21", r).protocol_version for r in ("2025.02", "2025.09", "2026.04")] \
        == [9, 10, 12]
    assert not C.firmware("cf21", "2025.02").manual_setpoint
    assert C.firmware("cf21", "2025.09").manual_setpoint


def test_unknown_platform_or_release_names_the_field():
    with pytest.raises(ValueError, match="^firmware: '2027.01'"):
        C.firmware("cf21", "2027.01")
    with pytest.raises(ValueError, match="^platform: 'bolt'"):
        C.firmware("bolt", "2026.08")


# -- battery compensation ----------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(command=st.floats(7100, 60000), vbat=st.floats(3.6, 4.2))
def test_compensation_is_the_inverse_of_the_motor_where_the_map_is_the_motor(command, vbat):
    """cf21 at 2026.08: the firmware's cubic is the motor's, so a command asks exactly
    command / 65535 * 0.12 N per motor at any battery voltage that can drive it."""
    m = tmap("cf21", "2026.08")
    want = command / 65535 * 0.12
    pwm = compensate(m, command, vbat)
    if pwm <= 65535:
        got = motor_thrust(np.array(C.CUBIC_21_PLUS), pwm, vbat)
        assert got == pytest.approx(want, rel=1e-6)


def test_the_thrust_min_dead_zone():
    """Under THRUST_MIN the motor gets 0, not the idle: the bridge's old minimum (0.05 N
    total, 0.0125 N a motor) is below cf21's 0.0128 N at 2026.08."""
    m = tmap("cf21", "2026.08")
    c_min = 0.012817578393224994 / 0.12 * 65535
    assert compensate(m, c_min - 1, 4.0) == 0.0
    assert compensate(m, c_min + 1, 4.0) > 0.0
    assert compensate(m, 0.0125 / 0.12 * 65535, 4.0) == 0.0
    assert compensate(m, 30000, 1.9) == 0.0  # supply under 2 V


def test_hover_command_per_platform_and_release():
    """The command that hovers a 27 g vehicle on the real motors, per firmware: what the
    bridge must send (the issue's 'thrust map' finding, in numbers)."""
    per_motor = HOVER_N / 4

    def hover(platform, release, vbat=3.9):
        fw = C.firmware(platform, release)
        return command_for_thrust(fw.thrust_map.as_array(), np.array(fw.motor_cubic),
                                  per_motor, vbat)

    new = hover("cf21", "2026.08")
    assert new == pytest.approx(per_motor / 0.12 * 65535, rel=1e-4)
    assert hover("cf21", "2025.09") == pytest.approx(per_motor / 0.1125 * 65535, rel=1e-4)
    assert hover("cf21kit", "2026.08") == pytest.approx(per_motor / 0.18 * 65535, rel=1e-4)
    assert hover("cf21bl", "2026.08") == pytest.approx(per_motor / 0.2 * 65535, rel=1e-4)
    legacy = hover("cf21", "2025.02")
    # The 60 g model on 2.1+ propellers wants about 5 % more at 3.9 V (37950 against 36163).
    assert legacy / new == pytest.approx(1.049, abs=0.005)
    # Brushless before 2025.12: uncompensated, the command depends on the battery.
    assert hover("cf21bl", "2025.09", 4.1) < hover("cf21bl", "2025.09", 3.7)


# -- mixer and cap -----------------------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(thrust=st.floats(0, 65535), roll=st.floats(-32767, 32767),
       pitch=st.floats(-32767, 32767), yaw=st.floats(-32767, 32767),
       idle=st.sampled_from([0.0, 7000.0]))
def test_cap_never_exceeds_65535_and_keeps_the_differences(thrust, roll, pitch, yaw, idle):
    raw, out = np.zeros(4), np.zeros(4)
    legacy_mix(thrust, roll, pitch, yaw, raw)
    capped = cap(raw, idle, out)
    assert np.all(out <= 65535) and np.all(out >= idle)
    if capped and np.all(out > idle):
        # The uniform reduction: attitude authority kept, thrust given up.
        assert np.allclose(np.diff(out), np.diff(np.trunc(raw)))
        assert out.max() == 65535


def test_legacy_mixer_signs():
    """Positive roll raises the left motors (M3, M4), positive pitch the front ones (M1,
    M4), positive yaw M1 and M3 (power_distribution_quadrotor.c)."""
    out = np.zeros(4)
    legacy_mix(30000, 2000, 0, 0, out)
    assert list(out) == [29000, 29000, 31000, 31000]
    legacy_mix(30000, 0, 2000, 0, out)
    assert list(out) == [31000, 29000, 29000, 31000]
    legacy_mix(30000, 0, 0, 1000, out)
    assert list(out) == [31000, 29000, 31000, 29000]


# -- PID and filter ----------------------------------------------------------------------------
def test_pid_integral_limit_and_derivative_on_measurement():
    gains = np.array([250.0, 500.0, 2.5, 33.3])
    state = np.zeros(2)
    # A setpoint step: no derivative kick (D acts on the measurement only).
    assert pid_update(state, gains, 100.0, 0.0, 0.002, False) == pytest.approx(
        250 * 100 + 500 * 0.2)
    for _ in range(10000):
        pid_update(state, gains, 100.0, 0.0, 0.002, False)
    assert state[0] == 33.3  # the limit holds the integral, before ki
    out = pid_update(state, gains, 0.0, 1.0, 0.002, False)  # the measurement moves by 1
    assert out == pytest.approx(-250 - 2.5 * 1 / 0.002 + 500 * (33.3 - 0.002))


def test_yaw_angle_error_wraps():
    gains = np.array([6.0, 0.0, 0.0, 360.0])
    assert pid_update(np.zeros(2), gains, 179.0, -179.0, 0.002, True) == pytest.approx(-12.0)


def test_gyro_filter_is_80_hz_butterworth():
    b0, b1, b2, a1, a2 = lpf2p_coefficients(1000.0, 80.0)

    def gain(hz):
        z = np.exp(-1j * 2 * math.pi * hz / 1000.0)
        return abs((b0 + b1 * z + b2 * z * z) / (1 + a1 * z + a2 * z * z))

    assert gain(0.0) == pytest.approx(1.0)
    assert gain(80.0) == pytest.approx(1 / math.sqrt(2), rel=1e-6)
    assert gain(300.0) < 0.1
    with pytest.raises(ValueError, match="cutoff_hz"):
        lpf2p_coefficients(1000.0, 600.0)


# -- the vehicle in simulated time -------------------------------------------------------------
def world(**overrides) -> tuple[World, object]:
    cfg = VehicleConfig(0, (0.0, 0.0, 0.0), mocap_noise_m=0.0)
    for k, v in overrides.items():
        setattr(cfg, k, v)
    w = World()
    v = w.add(cfg)
    w._allocate()
    w.warm_up()
    if not v.fw.requires_arming:
        until(w, lambda: v.sv.can_fly, 1.0)  # the boot: auto-armed within a few ticks
    return w, v


def run(w: World, seconds: float) -> None:
    for _ in range(int(round(seconds / 0.002))):
        w.step()


def until(w: World, cond, limit_s: float) -> float:
    """Step until ``cond()``; the simulated time it took."""
    t0 = w.t
    while not cond():
        assert w.t - t0 < limit_s, "condition not met in simulated time"
        w.step()
    return w.t - t0


def takeoff(w, v, height=0.5, duration=2.0, settle=4.0):
    v.apply(w.t, 8, 0, struct.pack("<BBff?f", 7, 0, height, 0.0, False, duration))
    run(w, duration + settle)


def manual(w, v, roll=0.0, pitch=0.0, yaw_rate=0.0, thrust=0, rate=True):
    v.apply(w.t, 7, 0, struct.pack("<BfffHB", 11, roll, pitch, yaw_rate, int(thrust), rate))


def stream_manual(w, v, seconds, **kw):
    for _ in range(int(round(seconds / 0.01))):
        manual(w, v, **kw)
        run(w, 0.01)


def test_hover_in_position_mode_and_the_logged_hover_command():
    w, v = world()
    takeoff(w, v)
    assert v.sv.state == sup.FLYING
    assert abs(w.x[0, 2] - 0.5) < 0.005
    # The controller's command at hover is the one the real motors need for 27 g.
    fw = v.fw
    want = command_for_thrust(fw.thrust_map.as_array(), np.array(fw.motor_cubic), HOVER_N / 4,
                              float(w.vbat_f[0]))
    run(w, 2.0)
    assert w.logged(v)[7] == pytest.approx(want, rel=0.01)  # controller.cmd_thrust


def test_a_heavier_vehicle_hovers_at_its_setpoint_on_the_height_integrator():
    w, v = world(mass_kg=0.0324)
    takeoff(w, v, settle=8.0)
    assert abs(w.x[0, 2] - 0.5) < 0.005
    fw = v.fw
    want = command_for_thrust(fw.thrust_map.as_array(), np.array(fw.motor_cubic),
                              0.0324 * 9.81 / 4, float(w.vbat_f[0]))
    assert w.ctrl[0, 0] == pytest.approx(want, rel=0.02)


def test_rate_step_response_and_yaw_rate_integration():
    """MANUAL rate setpoints (rate flag): the rate PID tracks a roll-rate step within tens of
    ms (motor lag 30 ms); a yaw rate moves the yaw setpoint, flown by the yaw angle PID."""
    w, v = world()
    takeoff(w, v)
    hover = w.ctrl[0, 0]
    manual(w, v, roll=90.0, thrust=hover)
    t = until(w, lambda: math.degrees(w.x[0, 10]) > 0.9 * 90.0, 0.5)
    assert 0.02 < t < 0.15
    stream_manual(w, v, 0.1, thrust=hover)  # level again (rates 0: the angle stays)
    yaw0 = math.degrees(w.hist_log[(w.chunk - 1) % 512, 0, 5])
    stream_manual(w, v, 2.0, yaw_rate=30.0, thrust=hover)
    stream_manual(w, v, 1.0, thrust=hover)
    yaw1 = math.degrees(math.atan2(math.sin(math.radians(w.logged(v)[5])),
                                   math.cos(math.radians(w.logged(v)[5]))))
    assert (yaw1 - yaw0 - 60.0 + 180) % 360 - 180 == pytest.approx(0.0, abs=3.0)


def test_watchdog_levels_out_keeping_the_thrust_then_locks():
    """supervisor.c: 500 ms without a setpoint, level out with the last thrust (here above
    hover: it climbs); 2 s, motors off and Locked; a later setpoint is not flown."""
    w, v = world()
    takeoff(w, v)
    hover = w.ctrl[0, 0]
    stream_manual(w, v, 0.5, roll=20.0, thrust=hover * 1.05)  # tilt, a little over hover
    t_last = v.cmd.timestamp
    z0 = w.x[0, 2]
    until(w, lambda: v.sv.state == sup.LEVEL_OUT, 1.0)
    assert 0.5 < w.t - t_last <= 0.5 + 0.04 + 0.002  # within a 25 Hz supervisor tick
    assert w.ctrl[0, 0] == pytest.approx(hover * 1.05, abs=1)  # the last thrust kept
    run(w, 0.5)
    roll, pitch, _ = (math.degrees(a) for a in __import__(
        "tests.firmware.body", fromlist=["euler"]).euler(w.x[0, 6:10]))
    assert abs(roll) < 2 and abs(pitch) < 2  # levelled
    assert w.x[0, 2] > z0 + 0.05  # climbing
    until(w, lambda: v.sv.state == sup.LOCKED, 2.0)
    assert 2.0 < w.t - t_last <= 2.0 + 0.08 + 0.002  # free fall, then Locked a tick later
    assert w.info(v) & 0x40  # is locked
    stream_manual(w, v, 0.5, thrust=hover)
    assert np.all(w.pwm[0] == 0) and v.sv.state == sup.LOCKED
    run(w, 3.0)
    assert w.x[0, 2] == 0.0  # down, and stays down


def test_notify_stop_without_a_high_level_command_turns_the_motors_off():
    w, v = world()
    takeoff(w, v)
    stream_manual(w, v, 0.3, thrust=w.ctrl[0, 0])
    v.apply(w.t, 7, 1, struct.pack("<BI", 0, 0))  # notify-stop
    run(w, 0.05)
    assert w.ctrl[0, 0] == 0 and np.all(w.pwm[0] == 0)
    assert v.sv.state == sup.FLYING  # not the watchdog: the planner's null setpoint
    run(w, 1.0)
    assert w.x[0, 2] == 0.0  # fell


def test_brushless_needs_arming_then_flies_with_its_own_map():
    w, v = world(platform="cf21bl")
    run(w, 0.5)
    assert v.sv.state == sup.PASSED and not v.sv.armed
    v.apply(w.t, 8, 0, struct.pack("<BBff?f", 7, 0, 0.5, 0.0, False, 2.0))
    run(w, 1.0)
    assert v.counts.get("hl_refused") == 1 and w.x[0, 2] == 0.0
    v.sv, ok = sup.request_arming(v.sv, True)
    assert ok
    run(w, 0.2)
    assert v.sv.state == sup.READY and np.all(w.pwm[0] == 7000)  # idling
    takeoff(w, v)
    assert abs(w.x[0, 2] - 0.5) < 0.005
    assert w.ctrl[0, 0] == pytest.approx(HOVER_N / 4 / 0.2 * 65535, rel=0.02)


def test_an_armed_vehicle_that_does_not_fly_disarms_after_30_s():
    w, v = world(platform="cf21bl")
    run(w, 0.2)
    v.sv, _ = sup.request_arming(v.sv, True)
    until(w, lambda: v.sv.state == sup.READY, 1.0)
    t_armed = w.t
    until(w, lambda: not v.sv.armed, 31.0)
    assert 30.0 < w.t - t_armed <= 30.0 + 0.08


def test_mellinger_levels_a_rate_setpoint():
    """Under stabilizer.controller 2 a rate setpoint is levelled (controller_mellinger.c):
    30 deg/s of roll asked for 1 s. The PID rolls 30 degrees; Mellinger holds the small tilt
    at which its attitude term (kR_xy 70000) balances the rate term (kw_xy 20000 times the
    asked rate): about 4 degrees, not growing."""
    euler = __import__("tests.firmware.body", fromlist=["euler"]).euler
    rolls = {}
    for controller in (1, 2):
        w, v = world(controller=controller)
        takeoff(w, v)
        hover = w.ctrl[0, 0]
        stream_manual(w, v, 0.5, roll=30.0, thrust=hover)
        half = math.degrees(euler(w.x[0, 6:10])[0])
        stream_manual(w, v, 0.5, roll=30.0, thrust=hover)
        rolls[controller] = (half, math.degrees(euler(w.x[0, 6:10])[0]))
    assert rolls[1][0] == pytest.approx(15.0, abs=3.0)
    assert rolls[1][1] == pytest.approx(30.0, abs=3.0)
    assert 2.0 < rolls[2][1] < 6.0 and abs(rolls[2][1] - rolls[2][0]) < 1.0


def test_rpyt_thrust_lock_and_min_thrust():
    w, v = world()
    run(w, 0.2)
    v.apply(w.t, 3, 0, struct.pack("<fffH", 0.0, 0.0, 0.0, 30000))
    run(w, 0.1)
    assert w.ctrl[0, 0] == 0  # locked from boot
    v.apply(w.t, 3, 0, struct.pack("<fffH", 0.0, 0.0, 0.0, 0))
    v.apply(w.t, 3, 0, struct.pack("<fffH", 0.0, 0.0, 0.0, 999))
    run(w, 0.1)
    assert w.ctrl[0, 0] == 0  # under MIN_THRUST
    v.apply(w.t, 3, 0, struct.pack("<fffH", 0.0, 0.0, 0.0, 65000))
    run(w, 0.1)
    assert w.ctrl[0, 0] == 60000  # capped at MAX_THRUST


def test_settings_name_the_bad_field():
    cfg = VehicleConfig(1, (0.0, 0.0, 0.0))
    apply_setting(cfg, "mass_kg=0.0324")
    apply_setting(cfg, "controller=2")
    assert cfg.mass_kg == 0.0324 and cfg.controller == 2
    with pytest.raises(ValueError, match="unknown key 'mass'"):
        apply_setting(cfg, "mass=1")
    with pytest.raises(ValueError, match="--set mass_kg: 'heavy' is not a float"):
        apply_setting(cfg, "mass_kg=heavy")
    apply_setting(cfg, "firmware=2027.01")
    with pytest.raises(ValueError, match="^firmware: '2027.01'"):
        cfg.check()
