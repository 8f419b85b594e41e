"""The vehicles' 1 kHz loop, compiled: gyro filter, controller at 500 Hz, mixer, battery
compensation and cap, the physical motors with their lag and the battery, and the rigid
bodies integrated by RK4, then the ground and the on-board estimate's prediction.

Rigid body (a modelling choice, the usual quadrotor model): state p, v (world, z up),
q = (w, x, y, z) body to world, w body rates (x forward, y left, z up); m dv/dt = R e_z sum f
- m g e_z; J dw/dt = tau - w x J w; the motors at (+-d, +-d), d = arm / sqrt(2), M1 front right
(+d, -d), M2 back right, M3 back left, M4 front left (power_distribution_quadrotor.c's
layout): tau_x = d (-f1 - f2 + f3 + f4), tau_y = d (-f1 + f2 + f3 - f4), tau_z = kappa (-f1 + f2
- f3 + f4) (the sign that the firmware's yaw loop needs to be stable: its control yaw goes
+ on m1, m3); kappa the platform's THRUST2TORQUE. Motor lag: df/dt = (f_ss - f) / tau.

Timing (facts): the stabilizer loop runs at 1 kHz (RATE_MAIN_LOOP), the controller at
ATTITUDE_RATE 500 Hz, the motors are set every 1 kHz step (stabilizer.c controlMotors), the
gyro filtered at 1 kHz (sensors_bmi088_bmp3xx.c).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from tests.firmware.constants import BATTERY_LPF_B, GYRO_LPF_HZ, MAIN_HZ
from tests.firmware.filters import lpf2p_apply, lpf2p_coefficients
from tests.firmware.mellinger import mellinger_attitude_step
from tests.firmware.mixer import battery_voltage, cap, compensate, legacy_mix, motor_thrust
from tests.firmware.pid import MODE_DISABLE, SP_MODE_X, SP_MODE_Z, SP_THRUST, controller_pid_step

DT_S = 1.0 / MAIN_HZ
GRAVITY = 9.81
# Vehicle parameter columns.
P_MASS, P_JX, P_JY, P_JZ, P_ARM, P_KAPPA, P_TAU, P_VOPEN, P_ROHM, P_IDLE = range(10)
P_CONTROLLER, P_REINIT, P_BATLPF = 10, 11, 12
P_TMAP = 13  # 7 columns: ThrustMap.as_array()
P_PHYS = 20  # 4 columns: the physical cubic
P_SIZE = 24
NX = 13  # p, v, q, w
GYRO_COEF = lpf2p_coefficients(float(MAIN_HZ), GYRO_LPF_HZ)


@numba.njit(cache=True)
def rotation(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q[0], q[1], q[2], q[3]
    r = np.empty((3, 3))
    r[0, 0], r[0, 1], r[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r[1, 0], r[1, 1], r[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r[2, 0], r[2, 1], r[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return r


@numba.njit(cache=True)
def euler(q: np.ndarray) -> tuple:
    """(roll, pitch, yaw) [rad], ZYX, pitch positive nose down (the project's convention)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s = min(max(2 * (w * y - z * x), -1.0), 1.0)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, math.asin(s), yaw


@numba.njit(cache=True)
def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


@numba.njit(cache=True)
def rhs(x: np.ndarray, f: np.ndarray, f_ss: np.ndarray, par: np.ndarray,
        dx: np.ndarray, df: np.ndarray) -> None:
    """Time derivatives of the body state ``x`` (13,) and motor thrusts ``f`` (4,)."""
    m, jx, jy, jz = par[P_MASS], par[P_JX], par[P_JY], par[P_JZ]
    d, kappa, tau = par[P_ARM] * 0.7071067811865476, par[P_KAPPA], par[P_TAU]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    thrust = f[0] + f[1] + f[2] + f[3]
    # R e_z (the body z axis in the world)
    zx = 2 * (qx * qz + qw * qy)
    zy = 2 * (qy * qz - qw * qx)
    zz = 1 - 2 * (qx * qx + qy * qy)
    dx[0], dx[1], dx[2] = x[3], x[4], x[5]
    dx[3] = zx * thrust / m
    dx[4] = zy * thrust / m
    dx[5] = zz * thrust / m - GRAVITY
    dx[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    dx[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    dx[8] = 0.5 * (qw * wy + qz * wx - qx * wz)
    dx[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    tx = d * (-f[0] - f[1] + f[2] + f[3])
    ty = d * (-f[0] + f[1] + f[2] - f[3])
    tz = kappa * (-f[0] + f[1] - f[2] + f[3])
    dx[10] = (tx - (wy * jz * wz - wz * jy * wy)) / jx
    dx[11] = (ty - (wz * jx * wx - wx * jz * wz)) / jy
    dx[12] = (tz - (wx * jy * wy - wy * jx * wx)) / jz
    for i in range(4):
        df[i] = (f_ss[i] - f[i]) / tau if tau > 0.0 else 0.0


@numba.njit(cache=True)
def rk4(x: np.ndarray, f: np.ndarray, f_ss: np.ndarray, par: np.ndarray, dt: float) -> None:
    """One RK4 step of body and motors, in place (the motors' targets held over the step);
    without lag (tau 0) the motors give their targets at once."""
    if par[P_TAU] <= 0.0:
        for i in range(4):
            f[i] = f_ss[i]
    k1x, k2x, k3x, k4x = np.empty(NX), np.empty(NX), np.empty(NX), np.empty(NX)
    k1f, k2f, k3f, k4f = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    rhs(x, f, f_ss, par, k1x, k1f)
    rhs(x + 0.5 * dt * k1x, f + 0.5 * dt * k1f, f_ss, par, k2x, k2f)
    rhs(x + 0.5 * dt * k2x, f + 0.5 * dt * k2f, f_ss, par, k3x, k3f)
    rhs(x + dt * k3x, f + dt * k3f, f_ss, par, k4x, k4f)
    x += dt / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
    f += dt / 6.0 * (k1f + 2 * k2f + 2 * k3f + k4f)
    n = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
    for i in range(6, 10):
        x[i] /= n


@numba.njit(cache=True)
def advance(steps: int, k0: int, x: np.ndarray, f: np.ndarray, par: np.ndarray,
            gains: np.ndarray, mel_gains: np.ndarray, sp: np.ndarray, pos_out: np.ndarray,
            allowed: np.ndarray, pids: np.ndarray, desired: np.ndarray,
            prev_modes: np.ndarray, mel: np.ndarray, ctrl: np.ndarray, gyro_d: np.ndarray,
            gyro_f: np.ndarray, vbat_f: np.ndarray, vbat: np.ndarray, pwm: np.ndarray,
            est: np.ndarray, flying_ratio: np.ndarray, capped: np.ndarray,
            coef: np.ndarray) -> None:
    """``steps`` 1 kHz steps of every vehicle from step number ``k0`` (the controller on
    even steps), all arrays updated in place. ``flying_ratio`` (n,) gets the highest motor
    ratio seen (the supervisor's isFlying test); ``capped`` (n,) counts capped steps."""
    n = x.shape[0]
    dt = DT_S
    uncapped = np.empty(4)
    f_ss = np.empty(4)
    att = np.empty(3)
    for s in range(steps):
        k = k0 + s
        for i in range(n):
            xi, pi = x[i], par[i]
            for a in range(3):
                gyro_f[i, a] = lpf2p_apply(coef, gyro_d[i, a], math.degrees(xi[10 + a]))
            if pi[P_BATLPF] != 0.0:
                vbat_f[i] += BATTERY_LPF_B * (vbat[i] - vbat_f[i])
            else:
                vbat_f[i] = vbat[i]
            if k % 2 == 0:
                if allowed[i] != 0.0:
                    roll, pitch, yaw = euler(xi[6:10])
                    att[0], att[1], att[2] = (math.degrees(roll), -math.degrees(pitch),
                                              math.degrees(yaw))
                    spi = sp[i]
                    if pi[P_CONTROLLER] == 2.0 and spi[SP_MODE_X] == MODE_DISABLE:
                        thrust = (spi[SP_THRUST] if spi[SP_MODE_Z] == MODE_DISABLE
                                  else pos_out[i, 0])
                        mellinger_attitude_step(spi, rotation(xi[6:10]), yaw, gyro_f[i],
                                                mel_gains, mel[i], thrust, 2 * dt, ctrl[i])
                    else:
                        controller_pid_step(spi, pos_out[i], att, gyro_f[i], gains[i],
                                            pids[i], desired[i], prev_modes[i],
                                            pi[P_REINIT] != 0.0, 2 * dt, ctrl[i])
                else:
                    ctrl[i, 0] = ctrl[i, 1] = ctrl[i, 2] = ctrl[i, 3] = 0.0
            if allowed[i] != 0.0:
                legacy_mix(ctrl[i, 0], ctrl[i, 1], ctrl[i, 2], ctrl[i, 3], uncapped)
                for m in range(4):
                    uncapped[m] = compensate(pi[P_TMAP:P_TMAP + 7], uncapped[m], vbat_f[i])
                if cap(uncapped, pi[P_IDLE], pwm[i]):
                    capped[i] += 1
            else:
                for m in range(4):
                    pwm[i, m] = 0.0
            for m in range(4):
                flying_ratio[i] = max(flying_ratio[i], pwm[i, m])
                f_ss[m] = motor_thrust(pi[P_PHYS:P_PHYS + 4], pwm[i, m], vbat[i])
            v0 = xi[3:6].copy()
            rk4(xi, f[i], f_ss, pi, dt)
            if xi[2] <= 0.0:  # the ground: no sinking; resting, it sits level
                xi[2] = 0.0
                if xi[5] <= 0.0:
                    xi[3] = xi[4] = xi[5] = 0.0
                    _, _, yaw = euler(xi[6:10])
                    xi[6:10] = quat_from_euler(0.0, 0.0, yaw)
                    xi[10] = xi[11] = xi[12] = 0.0
            vbat[i] = battery_voltage(pi[P_VOPEN], pi[P_ROHM], f[i])
            # The estimate's prediction with the true acceleration (an unbiased IMU); the
            # motion capture corrects it (estimator.py).
            for a in range(3):
                acc = (xi[3 + a] - v0[a]) / dt
                est[i, a] += est[i, 3 + a] * dt + 0.5 * acc * dt * dt
                est[i, 3 + a] += acc * dt
