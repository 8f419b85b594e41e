"""The firmware's PID object and the PID controller's attitude cascade (controller 1).

Facts, src/utils/src/pid.c@2026.08 (same behaviour at 2025.02 .. 2026.08):

- error = desired - measured (wrapped to [-180, 180] for the yaw angle); P = kp error;
- D on the measurement, not the error: deriv = -(measured - previous measured) / dt (the
  step wrapped for the yaw angle), unfiltered (the attitude PIDs' D filters are disabled:
  ATTITUDE_LPF_ENABLE, ATTITUDE_RATE_LPF_ENABLE false, platform_defaults.h);
- integ += error dt, clamped to +-iLimit (the limit on the integral, before ki); I = ki integ;
- no output limit (DEFAULT_PID_OUTPUT_LIMIT 0); reset: integ 0, previous measured = actual.

src/modules/src/controller/attitude_pid_controller.c: the attitude PIDs give rate setpoints
(deg/s) from Euler angles (deg); the rate PIDs, on (gyro.x, -gyro.y, gyro.z) in deg/s at
ATTITUDE_RATE 500 Hz (dt 2 ms), give the outputs, saturated to +-32767 (int16).

src/modules/src/controller/controller_pid.c: a yaw *rate* setpoint (modeVelocity) moves the
yaw angle setpoint, yaw_d += rate dt (wrapped), flown by the yaw attitude PID; roll and pitch
in modeVelocity override the attitude PIDs' outputs with the setpoint rates; with modeAbs the
attitude PIDs fly the setpoint angles. The output yaw is negated (control->yaw = -yaw).
A zero thrust zeroes the outputs and re-initializes every PID (attitudeDesired.yaw = the
estimate's yaw). @2026.08 a change of the setpoint's modes re-initializes too.

The conventions: firmware attitude (roll, pitch, yaw) in degrees with pitch positive nose up
(the project's pitch negated); gyro (x, y, z) in deg/s about the body axes (x forward, y left,
z up).
"""

from __future__ import annotations

import numba
import numpy as np

# Setpoint modes (stabilizer_types.h stab_mode_t).
MODE_DISABLE, MODE_ABS, MODE_VELOCITY = 0, 1, 2
INT16_MAX = 32767.0

# The setpoint vector the kernels read (one row per vehicle).
SP_MODE_ROLL, SP_MODE_PITCH, SP_MODE_YAW, SP_MODE_Z, SP_MODE_X = 0, 1, 2, 3, 4
SP_ROLL, SP_PITCH, SP_YAW = 5, 6, 7  # attitude [deg]
SP_RATE_ROLL, SP_RATE_PITCH, SP_RATE_YAW = 8, 9, 10  # [deg/s]
SP_THRUST = 11  # 16-bit command
SP_SIZE = 12

# The position controller's outputs the cascade takes when x or z is in modeAbs: thrust
# command, then the rate setpoints (deg/s, the PID's convention) the stand-in asks.
POS_THRUST, POS_RATE_ROLL, POS_RATE_PITCH, POS_RATE_YAW = 0, 1, 2, 3

# PID state rows: rate roll, pitch, yaw, attitude roll, pitch, yaw; columns integ, prev.
RATE_ROLL, RATE_PITCH, RATE_YAW, ATT_ROLL, ATT_PITCH, ATT_YAW = 0, 1, 2, 3, 4, 5


@numba.njit(cache=True)
def wrap180(a: float) -> float:
    while a > 180.0:
        a -= 360.0
    while a < -180.0:
        a += 360.0
    return a


@numba.njit(cache=True)
def pid_update(state: np.ndarray, gains: np.ndarray, desired: float, measured: float,
               dt: float, is_yaw_angle: bool) -> float:
    """One PID update; ``state`` (2,) = (integral, previous measurement), in place;
    ``gains`` (4,) = (kp, ki, kd, integral limit)."""
    error = desired - measured
    delta = -(measured - state[1])
    if is_yaw_angle:
        error = wrap180(error)
        delta = wrap180(delta)
    out = gains[0] * error + gains[2] * delta / dt
    integ = state[0] + error * dt
    if gains[3] != 0.0:
        integ = min(max(integ, -gains[3]), gains[3])
    state[0] = integ
    state[1] = measured
    return out + gains[1] * integ


@numba.njit(cache=True)
def pid_reset(state: np.ndarray, actual: float) -> None:
    state[0] = 0.0
    state[1] = actual


@numba.njit(cache=True)
def saturate_int16(v: float) -> float:
    """attitude_pid_controller.c saturateSignedInt16 (truncation toward zero)."""
    if v > INT16_MAX:
        return INT16_MAX
    if v < -INT16_MAX:
        return -INT16_MAX
    return float(int(v))


@numba.njit(cache=True)
def reinitialize(pids: np.ndarray, desired: np.ndarray, att: np.ndarray) -> None:
    """controller_pid.c controllerPidReinitialize: attitude PIDs at the estimate, rate PIDs
    at 0, the roll/pitch attitude setpoints at the estimate."""
    for a in range(3):
        pid_reset(pids[ATT_ROLL + a], att[a])
        pid_reset(pids[RATE_ROLL + a], 0.0)
    desired[0] = att[0]
    desired[1] = att[1]


@numba.njit(cache=True)
def controller_pid_step(sp: np.ndarray, pos_out: np.ndarray, att: np.ndarray,
                        gyro: np.ndarray, gains: np.ndarray, pids: np.ndarray,
                        desired: np.ndarray, prev_modes: np.ndarray,
                        reinit_on_mode_change: bool, dt: float, out: np.ndarray) -> None:
    """One 500 Hz step of controller_pid.c: ``out`` = (thrust, roll, pitch, yaw) of
    control_t (legacy mode). ``desired`` (3,) is attitudeDesired (deg), kept across calls;
    ``pids`` (6, 2); ``prev_modes`` (5,) the last step's modes."""
    changed = False
    for i in range(5):
        if sp[i] != prev_modes[i]:
            changed = True
        prev_modes[i] = sp[i]
    if reinit_on_mode_change and changed:
        reinitialize(pids, desired, att)
    if sp[SP_MODE_YAW] == MODE_VELOCITY:
        desired[2] = wrap180(desired[2] + sp[SP_RATE_YAW] * dt)
    elif sp[SP_MODE_YAW] == MODE_ABS:
        desired[2] = sp[SP_YAW]
    desired[2] = wrap180(desired[2])
    thrust = sp[SP_THRUST] if sp[SP_MODE_Z] == MODE_DISABLE else pos_out[POS_THRUST]
    if sp[SP_MODE_X] == MODE_DISABLE:
        desired[0] = sp[SP_ROLL]
        desired[1] = sp[SP_PITCH]
    rr = pid_update(pids[ATT_ROLL], gains[ATT_ROLL], desired[0], att[0], dt, False)
    rp = pid_update(pids[ATT_PITCH], gains[ATT_PITCH], desired[1], att[1], dt, False)
    ry = pid_update(pids[ATT_YAW], gains[ATT_YAW], desired[2], att[2], dt, True)
    if sp[SP_MODE_ROLL] == MODE_VELOCITY:
        rr = sp[SP_RATE_ROLL]
        if not reinit_on_mode_change:  # before 2026.08: keep the unused angle PID fresh
            pid_reset(pids[ATT_ROLL], att[0])
    if sp[SP_MODE_PITCH] == MODE_VELOCITY:
        rp = sp[SP_RATE_PITCH]
        if not reinit_on_mode_change:
            pid_reset(pids[ATT_PITCH], att[1])
    if sp[SP_MODE_X] != MODE_DISABLE:
        # The position stand-in's body-rate references (the firmware's position PID would
        # set attitudeDesired instead; see position.py).
        rr, rp, ry = pos_out[POS_RATE_ROLL], pos_out[POS_RATE_PITCH], pos_out[POS_RATE_YAW]
    o_r = saturate_int16(pid_update(pids[RATE_ROLL], gains[RATE_ROLL], rr, gyro[0], dt, False))
    o_p = saturate_int16(pid_update(pids[RATE_PITCH], gains[RATE_PITCH], rp, -gyro[1], dt,
                                    False))
    o_y = saturate_int16(pid_update(pids[RATE_YAW], gains[RATE_YAW], ry, gyro[2], dt, False))
    out[0], out[1], out[2], out[3] = thrust, o_r, o_p, -o_y
    if thrust == 0.0:
        out[1], out[2], out[3] = 0.0, 0.0, 0.0
        reinitialize(pids, desired, att)
        desired[2] = att[2]
