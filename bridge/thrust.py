"""The Crazyflie's thrust command: collective thrust in newtons to the firmware's 16-bit value
and back, and the most a battery at a given voltage can give, for one firmware's thrust map
(feswarm.bridge.platforms: which map a vehicle's platform, propellers and release use).

Read in bitcraze/crazyflie-firmware (2025.09 .. 2026.08):

- ``src/modules/src/crtp_commander_generic.c`` (manualDecoder): the MANUAL setpoint rates mode
  sends carries the thrust as a raw uint16, handed to the controller as it is; the PID
  controller passes a rate setpoint's thrust on to the mixer.
- ``src/modules/src/power_distribution_quadrotor.c`` (``powerDistributionLegacy``): each
  motor gets that thrust plus or minus the attitude loop's outputs, capped uniformly.
- ``src/modules/src/stabilizer.c`` (``batteryCompensation``) and ``src/drivers/src/motors.c``
  (``motorsCompensateBatteryVoltage``): each motor's 16-bit value is read as a thrust,
  ``value / 65535 * THRUST_MAX`` newtons, nothing below THRUST_MIN (the motor stops), turned
  into the PWM duty that gives that thrust at the measured battery voltage (the inverse of
  the cubic fit of thrust against motor voltage): the thrust does not fall as the battery
  drains, while the battery can drive the motor voltage the thrust needs; a motor gives at
  most the cubic at V_bat, ``max_thrust_n``'s ceiling then.

Hence the calibration ``command = T / (4 * THRUST_MAX) * 65535`` for a collective thrust T
(hover of a 27 g vehicle on a 2.1 with 2.1+ propellers, firmware 2026.08: 0.265 N, command
36 163). The bridge caps the command at ``MAX_COMMAND`` (60000, the legacy commander's cap),
which leaves the mixer room for the attitude loop's differential.
"""

from __future__ import annotations

from feswarm.bridge.platforms import ThrustMap

MAX_COMMAND = 60000
FULL_SCALE = 65535
MOTORS = 4


def thrust_command(thrust_n: float, m: ThrustMap) -> int:
    """The 16-bit command of a collective thrust [N] (the caller's limits keep it above the
    compensation's floor, ``platforms.min_command_thrust_n``)."""
    cmd = int(round(thrust_n / (MOTORS * m.thrust_max_n) * FULL_SCALE))
    return min(max(cmd, 0), MAX_COMMAND)


def thrust_of_command(cmd: float, m: ThrustMap) -> float:
    """The collective thrust [N] the compensated firmware gives for ``cmd`` (all four motors
    at it), zero where a motor's share is below THRUST_MIN."""
    per_motor = min(max(cmd, 0.0), FULL_SCALE) / FULL_SCALE * m.thrust_max_n
    return 0.0 if per_motor < m.thrust_min_n else MOTORS * per_motor


def motor_thrust_at(volts: float, m: ThrustMap) -> float:
    """One motor's thrust [N] at full duty from a battery at ``volts`` (the cubic fit)."""
    return sum(c * volts ** i for i, c in enumerate(m.vmotor2thrust))


def max_thrust_n(vbat: float | None, m: ThrustMap) -> float:
    """The most collective thrust [N] the bridge may command: its cap, or less where the
    battery cannot drive it (``vbat`` None: not known yet, the cap)."""
    cap = thrust_of_command(MAX_COMMAND, m)
    if vbat is None:
        return cap
    return min(cap, MOTORS * motor_thrust_at(vbat, m))
