"""crazyflie-firmware's constants per platform and release, as facts read at the release tags.

Platforms: ``cf21`` (Crazyflie 2.1 with the 2.1+ propellers, Kconfig's default
CRAZYFLIE_21_PLUS), ``cf21kit`` (2.1 with the thrust-upgrade kit, CRAZYFLIE_THRUST_UPGRADE_KIT),
``cf21bl`` (Crazyflie 2.1 Brushless, PLATFORM_CF21BL). Releases: 2024.10 .. 2026.08.

Facts (file@tag):

- Thrust map, src/platform/interface/platform_defaults_cf2.h and platform_defaults_cf21bl.h,
  src/drivers/src/motors.c motorsCompensateBatteryVoltage: the 16-bit command ``c`` asks
  ``c / 65535 * THRUST_MAX`` newtons of one motor; below THRUST_MIN the motor gets 0; else
  the motor voltage that the cubic fit VMOTOR2THRUST0..3 maps to that thrust, over the
  battery voltage, is the PWM ratio. Supply under 2 V: 0 (from 2025.09; 2025.02 returns the
  command).

  ======== ====================== ==================== ==========================
  platform 2025.09, .09.1, .12     2025.12.1 .. 2026.08 2025.02 and older
  ======== ====================== ==================== ==========================
  cf21     0.1125 N, min 0.02      0.12 N, min 0.012818 60 g model (below)
  cf21kit  0.1625 N, min 0.03,     0.18 N, min 0.019226 60 g model
           old kit cubic           new kit cubic
  cf21bl   none (brushless is not  0.2 N, min 0.021363  none
           compensated @2025.09)   (also @2025.12)
  ======== ====================== ==================== ==========================

  The 60 g model (motors.c@2025.02): grams = c / 65536 * 60 per motor, volts =
  -0.0006239 g^2 + 0.088 g, ratio = volts / V_bat; for brushed motors only.
- stabilizer.c batteryCompensation: the battery voltage low-passed with b = 0.01 per 1 kHz
  step (from 2025.09; 2025.02 uses it raw), then the compensation, then
  power_distribution_quadrotor.c powerDistributionCap: the uniform cap (every motor lowered
  by the excess of the highest over 65535) and the idle thrust as the floor
  (CONFIG_MOTORS_DEFAULT_IDLE_THRUST 7000 where MOTORS_REQUIRE_ARMING, src/modules/src/Kconfig;
  0 otherwise).
- Arming: Kconfig@2026.08, PLATFORM_CF21BL selects MOTORS_REQUIRE_ARMING
  (configs/cf21bl_defconfig); the cf2 platform auto-arms (supervisor.c AUTO_ARMING).
- Gains, platform_defaults_cf2.h / _cf21bl.h (identical at every tag 2025.02 .. 2026.08):
  rate roll/pitch kp 250 ki 500 kd 2.5 (cf21bl: 200 / 400 / 2.5), integration limit 33.3;
  rate yaw 120 / 16.7 / 0, limit 166.7; attitude roll/pitch 6 / 3 / 0, limit 20; attitude
  yaw 6 / 1 / 0.35, limit 360. platform_defaults.h: ATTITUDE_LPF_ENABLE and
  ATTITUDE_RATE_LPF_ENABLE false (no D-term filter), YAW_MAX_DELTA 0.
- Gyro: sensors_bmi088_bmp3xx.c lpf2pInit(1000 Hz, GYRO_LPF_CUTOFF_FREQ 80).
- controller_pid.c@2026.08 re-initializes its PIDs on any change of the setpoint's modes
  (setpointModeChanged); before 2026.08 it did not (it reset the roll/pitch attitude PIDs
  while those axes were in rate mode).
- CRTP_PROTOCOL_VERSION (src/modules/interface/crtp.h): 9 @2025.02, 10 @2025.09 .. 2025.12.1,
  12 @2026.04 and 2026.08; the supervisor port 9 (crtp_supervisor.c) exists from 2026.04,
  before it arming is platform port 13 channel 0 command 1 and the emergency stop the
  localization generic packet 3 (cflib supervisor.py falls back to these below version 12).
- The generic setpoint MANUAL (type 11, crtp_commander_generic.c) exists from 2025.09.
- The supervisor's Arming state (spin-up before ReadyToFly, supervisor_state_machine.c) exists
  at 2026.08 only; earlier releases go PreFlChecksPassed -> ReadyToFly on arming.
- Device type names (platformservice.c getDeviceTypeName, platform_cf2.c / platform_cf21bl.c):
  "Crazyflie 2.1" (the kit is a 2.1), "Crazyflie 2.1 Brushless".
- Mellinger defaults, controller_mellinger.c@2026.08 (unchanged in value since 2025.02): kR_xy
  70000, kw_xy 20000, ki_m_xy 0, i_range_m_xy 1, kR_z 60000, kw_z 12000, ki_m_z 500,
  i_range_m_z 1500, kd_omega_rp 200. @2026.08 a rate setpoint falls into its "unknown
  combination of modes" branch; before, x/y disabled with attitude angles 0 asks the same
  level attitude (see mellinger.py).

The physical motors the stand-in flies are the newest fits (2026.08) for the hardware: an
older release's map is then wrong against them, as it is on a real vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PLATFORMS = ("cf21", "cf21kit", "cf21bl")
RELEASES = ("2024.10", "2024.10.1", "2024.10.2", "2025.02", "2025.09", "2025.09.1", "2025.12",
            "2025.12.1", "2026.04", "2026.08")
LEGACY_RELEASES = ("2024.10", "2024.10.1", "2024.10.2", "2025.02")

# Map kinds (numba kernels switch on these).
MAP_NONE, MAP_CUBIC, MAP_GRAMS60 = 0, 1, 2

# VMOTOR2THRUST0..3 [N per motor against motor volts], platform_defaults_cf2.h / _cf21bl.h.
CUBIC_21_PLUS = (-0.02476537915958403, 0.06523793527519485, -0.026792504967750107,
                 0.006776789303971145)
CUBIC_KIT_OLD = (-0.03978221591250353, 0.10979738851226176, -0.05545304285403245,
                 0.016215002062640885)  # @2025.09 .. 2025.12
CUBIC_KIT_NEW = (0.006728127583707208, 0.01011557616217668, 0.010263198062061085,
                 0.0028358638322392503)  # @2025.12.1 ..
CUBIC_BL = (-0.014058926705279723, 0.04265273261724981, 0.0018327760144017432,
            0.0020576974784587178)  # platform_defaults_cf21bl.h @2025.12 ..
GRAMS60 = (-0.0006239, 0.088)  # motors.c@2025.02: volts = a g^2 + b g, 65536 <-> 60 g

MIN_THRUST_RPYT, MAX_THRUST_RPYT = 1000, 60000  # crtp_commander_rpyt.c
WDT_LEVEL_S, WDT_SHUTDOWN_S = 0.5, 2.0  # supervisor.c COMMANDER_WDT_TIMEOUT_STABILIZE/SHUTDOWN
IS_FLYING_HYSTERESIS_S = 2.0  # supervisor.c
PREFLIGHT_TIMEOUT_S, LANDING_TIMEOUT_S = 30.0, 3.0  # platform_defaults.h
ARMING_SPINUP_TIMEOUT_S = 2.0  # platform_defaults.h@2026.08
ESTOP_WATCHDOG_S = 1.0  # supervisor.c DEFAULT_EMERGENCY_STOP_WATCHDOG_TIMEOUT
SUPERVISOR_HZ, ATTITUDE_HZ, POSITION_HZ, MAIN_HZ = 25, 500, 100, 1000  # stabilizer_types.h
GYRO_LPF_HZ = 80.0  # sensors_bmi088_bmp3xx.c
BATTERY_LPF_B = 0.01  # stabilizer.c batteryCompensation, per 1 kHz step


@dataclass(frozen=True)
class ThrustMap:
    """The firmware's command-to-PWM map (what it believes a command means)."""

    kind: int  # MAP_NONE | MAP_CUBIC | MAP_GRAMS60
    thrust_min_n: float = 0.0
    thrust_max_n: float = 0.0
    cubic: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def as_array(self) -> np.ndarray:
        """(kind, THRUST_MIN, THRUST_MAX, c0, c1, c2, c3) for the kernels."""
        return np.array([self.kind, self.thrust_min_n, self.thrust_max_n, *self.cubic])


@dataclass(frozen=True)
class PidGains:
    kp: float
    ki: float
    kd: float
    i_limit: float


@dataclass(frozen=True)
class Firmware:
    """Everything about one platform at one release that the stand-in needs."""

    platform: str
    release: str
    device_type_name: str
    protocol_version: int
    requires_arming: bool
    idle_thrust: int
    thrust_map: ThrustMap
    battery_lpf: bool  # the compensation's voltage low-pass (from 2025.09)
    manual_setpoint: bool  # generic setpoint type MANUAL (from 2025.09)
    supervisor_port: bool  # CRTP port 9 (from 2026.04)
    arming_state: bool  # the supervisor's spin-up state (2026.08)
    reinit_on_mode_change: bool  # controller_pid.c setpointModeChanged (2026.08)
    rate_roll: PidGains
    rate_pitch: PidGains
    rate_yaw: PidGains
    att_roll: PidGains
    att_pitch: PidGains
    att_yaw: PidGains
    cf_mass_kg: float  # CF_MASS: the firmware's belief (Mellinger, 'massThrust')
    # -- the physical vehicle the stand-in flies (newest fits for the hardware) --
    motor_cubic: tuple[float, float, float, float]
    thrust_to_torque_m: float
    arm_m: float

    def gains_array(self) -> np.ndarray:
        """(6, 4) kp, ki, kd, i_limit: rate roll, pitch, yaw, attitude roll, pitch, yaw."""
        return np.array([[g.kp, g.ki, g.kd, g.i_limit] for g in (
            self.rate_roll, self.rate_pitch, self.rate_yaw, self.att_roll, self.att_pitch,
            self.att_yaw)])


#: Mellinger's attitude gains (controller_mellinger.c@2026.08): kR_xy, kw_xy, ki_m_xy,
#: i_range_m_xy, kR_z, kw_z, ki_m_z, i_range_m_z, kd_omega_rp.
MELLINGER_GAINS = (70000.0, 20000.0, 0.0, 1.0, 60000.0, 12000.0, 500.0, 1500.0, 200.0)


def _release_index(release: str) -> int:
    return RELEASES.index(release)


def at_least(release: str, other: str) -> bool:
    return _release_index(release) >= _release_index(other)


def _thrust_map(platform: str, release: str) -> ThrustMap:
    if release in LEGACY_RELEASES:
        if platform == "cf21bl":
            return ThrustMap(MAP_NONE)  # brushless: not compensated (motors.c@2025.02)
        return ThrustMap(MAP_GRAMS60)
    new = at_least(release, "2025.12.1")
    if platform == "cf21":
        return (ThrustMap(MAP_CUBIC, 0.012817578393224994, 0.12, CUBIC_21_PLUS) if new
                else ThrustMap(MAP_CUBIC, 0.02, 0.1125, CUBIC_21_PLUS))
    if platform == "cf21kit":
        return (ThrustMap(MAP_CUBIC, 0.01922636758983749, 0.18, CUBIC_KIT_NEW) if new
                else ThrustMap(MAP_CUBIC, 0.03, 0.1625, CUBIC_KIT_OLD))
    if at_least(release, "2025.12"):  # cf21bl: compensated from 2025.12 (motors.c@2025.12)
        return ThrustMap(MAP_CUBIC, 0.02136263065537499, 0.2, CUBIC_BL)
    return ThrustMap(MAP_NONE)


def firmware(platform: str, release: str) -> Firmware:
    """The firmware of ``platform`` at ``release``; ValueError naming the bad field."""
    if platform not in PLATFORMS:
        raise ValueError(f"platform: {platform!r} is not one of {', '.join(PLATFORMS)}")
    if release not in RELEASES:
        raise ValueError(f"firmware: {release!r} is not a known release "
                         f"({', '.join(RELEASES)})")
    bl = platform == "cf21bl"
    rate_rp = PidGains(200.0, 400.0, 2.5, 33.3) if bl else PidGains(250.0, 500.0, 2.5, 33.3)
    if release in LEGACY_RELEASES:
        protocol = 9
    elif at_least(release, "2026.04"):
        protocol = 12
    else:
        protocol = 10
    return Firmware(
        platform=platform, release=release,
        device_type_name="Crazyflie 2.1 Brushless" if bl else "Crazyflie 2.1",
        protocol_version=protocol, requires_arming=bl, idle_thrust=7000 if bl else 0,
        thrust_map=_thrust_map(platform, release),
        battery_lpf=release not in LEGACY_RELEASES,
        manual_setpoint=release not in LEGACY_RELEASES,
        supervisor_port=at_least(release, "2026.04"),
        arming_state=at_least(release, "2026.08"),
        reinit_on_mode_change=at_least(release, "2026.08"),
        rate_roll=rate_rp, rate_pitch=rate_rp, rate_yaw=PidGains(120.0, 16.7, 0.0, 166.7),
        att_roll=PidGains(6.0, 3.0, 0.0, 20.0), att_pitch=PidGains(6.0, 3.0, 0.0, 20.0),
        att_yaw=PidGains(6.0, 1.0, 0.35, 360.0),
        cf_mass_kg=0.0393 if bl else (0.0325 if platform == "cf21kit" else 0.029),
        motor_cubic=CUBIC_BL if bl else (CUBIC_KIT_NEW if platform == "cf21kit"
                                         else CUBIC_21_PLUS),
        thrust_to_torque_m=(0.00569278844371417 if bl else
                            0.0051648627905205285 if platform == "cf21kit"
                            else 0.0069928948992470565),
        arm_m=0.050 if bl else 0.046,
    )
