"""Power distribution, battery compensation and the cap (what the firmware does), then the
physical motors and battery (what the stand-in's vehicle does).

Facts (see constants.py for the per-release numbers):

- src/modules/src/power_distribution_quadrotor.c powerDistributionLegacy: r = roll / 2 and
  p = pitch / 2 as int16; m1 = T - r + p + yaw, m2 = T - r - p - yaw, m3 = T + r - p + yaw,
  m4 = T + r + p - yaw (int32, uncapped). Motors: M1 front right, M2 back right, M3 back
  left, M4 front left (x forward, y left).
- src/modules/src/stabilizer.c controlMotors: distribution, then batteryCompensation (each
  motor through motors.c motorsCompensateBatteryVoltage at the low-passed battery voltage),
  then powerDistributionCap: every motor lowered by (highest - 65535) when the highest is
  above 65535, and floored at the idle thrust.
- The compensation (motors.c): command c asks c / 65535 * THRUST_MAX newtons; under
  THRUST_MIN the motor gets 0; else the motor volts whose cubic fit gives that thrust, as a
  ratio of the supply (65535 * v / V). The 60 g model of 2025.02: g = c / 65536 * 60,
  v = -0.0006239 g^2 + 0.088 g. The inverse of the cubic is found here by bisection (the fits
  are increasing on [0, 6] V), not by the firmware's closed form; both give the root.

The physical side (modelling choices, said so):

- a motor's steady thrust is the platform's newest cubic fit at the motor voltage
  V_bat * pwm / 65535 (the fit's own definition), never negative; it follows that with a
  first-order lag (time constant ``motor_tau_s``);
- the battery is an open-circuit voltage behind an internal resistance; the current of a
  motor grows with its thrust to the power 3/2 (momentum theory: power ~ T^1.5), scaled so
  that a 27 g Crazyflie 2.1 at hover draws about 2.1 A in all (its ~7 min on 250 mAh).
"""

from __future__ import annotations

import numba
import numpy as np

from tests.firmware.constants import MAP_CUBIC, MAP_GRAMS60

UINT16_MAX = 65535.0
HOVER_MOTOR_N = 0.027 * 9.81 / 4  # the current model's reference point
HOVER_MOTOR_A = 2.1 / 4  # amperes per motor at that thrust


@numba.njit(cache=True)
def cubic(c: np.ndarray, v: float) -> float:
    return c[0] + v * (c[1] + v * (c[2] + v * c[3]))


@numba.njit(cache=True)
def cubic_inverse(c: np.ndarray, thrust: float) -> float:
    """The volts in [0, 6] whose cubic fit gives ``thrust`` (bisection, 40 halvings)."""
    lo, hi = 0.0, 6.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if cubic(c, mid) < thrust:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@numba.njit(cache=True)
def legacy_mix(thrust: float, roll: float, pitch: float, yaw: float, out: np.ndarray) -> None:
    """powerDistributionLegacy: four uncapped motor commands (int32 arithmetic)."""
    t = float(int(thrust))
    r = float(int(roll / 2.0))
    p = float(int(pitch / 2.0))
    y = float(int(yaw))
    out[0] = t - r + p + y
    out[1] = t - r - p - y
    out[2] = t + r - p + y
    out[3] = t + r + p - y


@numba.njit(cache=True)
def compensate(tmap: np.ndarray, command: float, supply_v: float) -> float:
    """motorsCompensateBatteryVoltage: a motor's command to its (uncapped) PWM ratio.
    ``tmap`` = ThrustMap.as_array() (kind, THRUST_MIN, THRUST_MAX, c0..c3)."""
    kind = int(tmap[0])
    if kind == MAP_CUBIC:
        if supply_v < 2.0:
            return 0.0
        thrust = command / UINT16_MAX * tmap[2]
        if thrust < tmap[1]:
            return 0.0
        return UINT16_MAX * cubic_inverse(tmap[3:7], thrust) / supply_v
    if kind == MAP_GRAMS60:
        if supply_v < 2.0:
            return command
        g = command / 65536.0 * 60.0
        return UINT16_MAX * (-0.0006239 * g * g + 0.088 * g) / supply_v
    return command


@numba.njit(cache=True)
def cap(uncapped: np.ndarray, idle: float, out: np.ndarray) -> bool:
    """powerDistributionCap: uniform reduction under 65535, floor at idle; True if capped."""
    highest = 0.0
    for i in range(4):
        v = float(int(uncapped[i]))
        if v > highest:
            highest = v
    reduction = highest - UINT16_MAX if highest > UINT16_MAX else 0.0
    for i in range(4):
        v = float(int(uncapped[i])) - reduction
        out[i] = idle if v < idle else v
    return reduction > 0.0


@numba.njit(cache=True)
def motor_thrust(phys: np.ndarray, pwm: float, vbat: float) -> float:
    """A physical motor's steady thrust [N] at ``pwm`` (0..65535) on ``vbat`` volts."""
    v = vbat * min(max(pwm, 0.0), UINT16_MAX) / UINT16_MAX
    if v <= 0.0:
        return 0.0
    return max(0.0, cubic(phys, v))


@numba.njit(cache=True)
def battery_voltage(v_open: float, r_ohm: float, thrusts: np.ndarray) -> float:
    """The loaded battery voltage for the motors' present thrusts [N]."""
    amps = 0.0
    for i in range(4):
        amps += HOVER_MOTOR_A * (max(thrusts[i], 0.0) / HOVER_MOTOR_N) ** 1.5
    return v_open - r_ohm * amps


def command_for_thrust(tmap: np.ndarray, phys: np.ndarray, thrust_n: float,
                       vbat: float) -> float:
    """The 16-bit command that makes one physical motor give ``thrust_n`` at ``vbat``
    through this firmware's compensation (for tests and calibration checks): bisection on
    the command."""
    lo, hi = 0.0, UINT16_MAX
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        pwm = min(compensate(tmap, mid, vbat), UINT16_MAX)
        if motor_thrust(phys, pwm, vbat) < thrust_n:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
