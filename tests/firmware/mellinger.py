"""What the Mellinger controller (stabilizer.controller = 2) does with attitude and rate
setpoints: it does not fly rates.

Facts, src/modules/src/controller/controller_mellinger.c@2026.08:

- With x in modeAbs it is a position controller (not modelled here: the stand-in flies
  position setpoints with its position stand-in whatever the controller, see position.py).
- With roll and pitch in modeAbs and z disabled ("manual mode"): the desired rotation is
  roll, -pitch (the legacy pitch sign), and the yaw setpoint (a yaw rate moves it from the
  estimate's yaw: yaw + rate dt).
- Any other combination, a rate setpoint among them (roll/pitch modeVelocity, what both the
  RPYT commander in RATE mode and the MANUAL setpoint with its rate flag send): "Unknown
  combination of modes": the desired z axis is vertical (target thrust (0, 0, m g + ...)),
  the desired heading the estimate's: the vehicle is levelled, whatever rates were asked.
  (Before 2026.08, x/y disabled gave a desired z axis from the setpoint's attitude angles,
  which a rate setpoint leaves at 0: level too.)
- Attitude error eR = vee(R_d^T R - R^T R_d) (no factor 1/2), its y negated ("Crazyflie
  coordinate system"); rate error ew = (roll rate, -pitch rate, yaw rate) of the setpoint in
  rad/s minus (gyro.x, -gyro.y, gyro.z): the setpoint's pitch rate is taken with the
  opposite sign from the PID controller's; D on the roll/pitch rate errors (kd_omega_rp).
- M = -kR eR + kw ew + ki_m i_m + kd_omega_rp d(ew)/dt; the outputs clamp to +-32000,
  control yaw = -M.z; the thrust is the setpoint's (z disabled); zero thrust zeroes the
  outputs and resets the integrals.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from tests.firmware.pid import (
    MODE_ABS,
    MODE_DISABLE,
    MODE_VELOCITY,
    SP_MODE_PITCH,
    SP_MODE_ROLL,
    SP_MODE_YAW,
    SP_MODE_Z,
    SP_PITCH,
    SP_RATE_PITCH,
    SP_RATE_ROLL,
    SP_RATE_YAW,
    SP_ROLL,
    SP_YAW,
)

# State: i_m x, y, z, previous roll rate, pitch rate, setpoint roll rate, pitch rate,
# initialized flag.
MEL_SIZE = 8


@numba.njit(cache=True)
def rotation_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (radians, pitch about +y: positive nose down)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    r = np.empty((3, 3))
    r[0, 0], r[0, 1], r[0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    r[1, 0], r[1, 1], r[1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    r[2, 0], r[2, 1], r[2, 2] = -sp, cp * sr, cp * cr
    return r


@numba.njit(cache=True)
def mellinger_attitude_step(sp: np.ndarray, rot: np.ndarray, yaw_rad: float,
                            gyro_dps: np.ndarray, gains: np.ndarray, state: np.ndarray,
                            thrust: float, dt: float, out: np.ndarray) -> None:
    """One 500 Hz step for a setpoint with x disabled: ``out`` = (thrust, roll, pitch, yaw).
    ``rot`` the estimate's rotation (body to world), ``yaw_rad`` its heading, ``gains`` the
    constants.MELLINGER_GAINS, ``state`` (MEL_SIZE,), ``thrust`` the command (the
    setpoint's with z disabled, else the position controller's)."""
    kr_xy, kw_xy, ki_m_xy, ir_m_xy, kr_z, kw_z, ki_m_z, ir_m_z, kd_om = (
        gains[0], gains[1], gains[2], gains[3], gains[4], gains[5], gains[6], gains[7],
        gains[8])
    yaw_d = 0.0
    if sp[SP_MODE_YAW] == MODE_VELOCITY:
        yaw_d = yaw_rad + math.radians(sp[SP_RATE_YAW]) * dt
    elif sp[SP_MODE_YAW] == MODE_ABS:
        yaw_d = math.radians(sp[SP_YAW])
    if (sp[SP_MODE_ROLL] == MODE_ABS and sp[SP_MODE_PITCH] == MODE_ABS
            and sp[SP_MODE_Z] == MODE_DISABLE):
        rd = rotation_zyx(math.radians(sp[SP_ROLL]), -math.radians(sp[SP_PITCH]), yaw_d)
    else:  # the unknown combination: level, at the present heading
        rd = rotation_zyx(0.0, 0.0, yaw_rad)
    e = rd.T @ rot - rot.T @ rd
    er_x, er_y, er_z = e[2, 1], -e[0, 2], e[1, 0]
    wx, wy, wz = math.radians(gyro_dps[0]), -math.radians(gyro_dps[1]), math.radians(gyro_dps[2])
    sx, sy = math.radians(sp[SP_RATE_ROLL]), math.radians(sp[SP_RATE_PITCH])
    ew_x, ew_y, ew_z = sx - wx, -sy - wy, math.radians(sp[SP_RATE_YAW]) - wz
    d_r = d_p = 0.0
    if state[7] != 0.0:
        d_r = ((sx - state[5]) - (wx - state[3])) / dt
        d_p = (-(sy - state[6]) - (wy - state[4])) / dt
    state[3], state[4], state[5], state[6], state[7] = wx, wy, sx, sy, 1.0
    state[0] = min(max(state[0] - er_x * dt, -ir_m_xy), ir_m_xy)
    state[1] = min(max(state[1] - er_y * dt, -ir_m_xy), ir_m_xy)
    state[2] = min(max(state[2] - er_z * dt, -ir_m_z), ir_m_z)
    mx = -kr_xy * er_x + kw_xy * ew_x + ki_m_xy * state[0] + kd_om * d_r
    my = -kr_xy * er_y + kw_xy * ew_y + ki_m_xy * state[1] + kd_om * d_p
    mz = -kr_z * er_z + kw_z * ew_z + ki_m_z * state[2]
    out[0] = thrust
    if thrust > 0.0:
        out[1] = min(max(mx, -32000.0), 32000.0)
        out[2] = min(max(my, -32000.0), 32000.0)
        out[3] = min(max(-mz, -32000.0), 32000.0)
    else:
        out[1] = out[2] = out[3] = 0.0
        state[0] = state[1] = state[2] = 0.0
