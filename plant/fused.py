"""The fleet's sample (feswarm.plant.fleet.advance) as one compiled loop over vehicles.

The same mathematics as the numpy reference: the outer LQR (3.2a) on the heading-frame error
with its position part saturated (feswarm.control.lqr.lqr_command), the rate loop and per-motor
saturation of Sec. 2.2 / (A.1) (feswarm.plant.dynamics.cascade_rhs), the EoMs (2.1)-(2.2)
(quadcopter_rhs), and fixed-step RK4 with the command held. Why compiled: at the sizes a
plant flies (5 to 1000 vehicles) the numpy version's cost is ~150 small-array calls per RK4
step, not arithmetic; one loop per vehicle over 12 scalars is ~100x cheaper at N = 5.

numba compiles these functions once per machine and caches the machine code next to this
file (``cache=True``; a read-only install falls back to numba's per-user cache), so a run
after the first pays only the load. Results agree with the reference to round-off (the
order of a few floating-point sums differs), which tests/test_fused.py bounds.
"""

from __future__ import annotations

from functools import lru_cache

import numba
import numpy as np
from feswarm.plant.dynamics import _inertia, mixer
from numpy.typing import NDArray

from feswarm.control.params import QuadParams

# Layout of the constants vector ``c`` the kernels read (one array, not a dozen arguments:
# numba's dispatcher checks each argument's type on every call).
_MASS, _G, _J, _GYRO, _BW, _FMAX, _M, _MINV, _HOVER = 0, 1, 2, 5, 8, 9, 10, 26, 42
_NC = 43


@lru_cache(maxsize=8)
def constants(p: QuadParams) -> NDArray:
    """The physical constants of ``p`` packed for the kernels."""
    j, gyro = _inertia(p)
    m, minv = mixer(p)
    c = np.empty(_NC)
    c[_MASS], c[_G], c[_BW], c[_FMAX] = (p.mass_kg, p.gravity_mps2, p.rate_loop_bandwidth_rps,
                                         p.motor_thrust_max_n)
    c[_J:_J + 3], c[_GYRO:_GYRO + 3] = j, gyro
    c[_M:_M + 16], c[_MINV:_MINV + 16] = m.ravel(), minv.ravel()
    c[_HOVER] = p.hover_thrust_n
    c.setflags(write=False)
    return c


_jit = numba.njit(cache=True, nogil=True)
_inline = _jit


@_inline
def _saturate(c, w, out):
    """(A.1): wrench ``w`` (4,) -> rotor thrusts clipped to [0, f_max] -> produced wrench."""
    fmax = c[_FMAX]
    f0, f1, f2, f3 = [min(max(c[_MINV + 4 * r] * w[0] + c[_MINV + 4 * r + 1] * w[1]
                              + c[_MINV + 4 * r + 2] * w[2] + c[_MINV + 4 * r + 3] * w[3],
                              0.0), fmax) for r in range(4)]
    for r in range(4):
        out[r] = (c[_M + 4 * r] * f0 + c[_M + 4 * r + 1] * f1 + c[_M + 4 * r + 2] * f2
                  + c[_M + 4 * r + 3] * f3)


@_inline
def _rhs(c, s, thrust_cmd, rate_ref, ideal, w, wr, out):
    """cascade_rhs for one vehicle's state ``s`` (12,) into ``out``; ``w``, ``wr`` scratch."""
    wx, wy, wz = s[9], s[10], s[11]
    if ideal:
        wr[0], wr[1], wr[2], wr[3] = thrust_cmd, 0.0, 0.0, 0.0
    else:
        # tau = J k (w_ref - w) + w x (J w), the gyroscopic term as gyro * w[NEXT] * w[PREV]
        bw = c[_BW]
        wr[0] = thrust_cmd
        wr[1] = c[_J] * bw * (rate_ref[0] - wx) - c[_GYRO] * wy * wz
        wr[2] = c[_J + 1] * bw * (rate_ref[1] - wy) - c[_GYRO + 1] * wz * wx
        wr[3] = c[_J + 2] * bw * (rate_ref[2] - wz) - c[_GYRO + 2] * wx * wy
    _saturate(c, wr, w)
    cr, cp, cy = np.cos(s[6]), np.cos(s[7]), np.cos(s[8])
    sr, sp, sy = np.sin(s[6]), np.sin(s[7]), np.sin(s[8])
    a = w[0] / c[_MASS]
    acr = a * cr
    out[0], out[1], out[2] = s[3], s[4], s[5]  # (2.1)
    out[3] = acr * sp * cy + a * sr * sy
    out[4] = acr * sp * sy - a * sr * cy
    out[5] = acr * cp - c[_G]
    wsr, wcr = wy * sr + wz * cr, wy * cr - wz * sr
    icp = 1.0 / cp
    out[6] = wx + wsr * (sp * icp)  # (2.2)
    out[7] = wcr
    out[8] = wsr * icp
    if ideal:  # Assumption 4: the rates are pinned to their reference, torque zero
        out[9], out[10], out[11] = 0.0, 0.0, 0.0
    else:
        out[9] = (c[_GYRO] * wy * wz + w[1]) / c[_J]
        out[10] = (c[_GYRO + 1] * wz * wx + w[2]) / c[_J + 1]
        out[11] = (c[_GYRO + 2] * wx * wy + w[3]) / c[_J + 2]


@_inline
def _integrate_one(c, x, thrust, rate_ref, dt, steps, ideal, k1, k2, k3, k4, tmp, w, wr):
    """``steps`` RK4 steps of one vehicle's state ``x`` (12,), in place."""
    for _ in range(steps):
        if ideal:
            x[9], x[10], x[11] = rate_ref[0], rate_ref[1], rate_ref[2]
        _rhs(c, x, thrust, rate_ref, ideal, w, wr, k1)
        for n in range(12):
            tmp[n] = x[n] + 0.5 * dt * k1[n]
        _rhs(c, tmp, thrust, rate_ref, ideal, w, wr, k2)
        for n in range(12):
            tmp[n] = x[n] + 0.5 * dt * k2[n]
        _rhs(c, tmp, thrust, rate_ref, ideal, w, wr, k3)
        for n in range(12):
            tmp[n] = x[n] + dt * k3[n]
        _rhs(c, tmp, thrust, rate_ref, ideal, w, wr, k4)
        for n in range(12):
            x[n] = x[n] + (dt / 6.0) * (k1[n] + 2.0 * k2[n] + 2.0 * k3[n] + k4[n])


@_inline
def _lqr_one(c, gain, max_error, x, sp_pos, sp_yaw, rate_ref, dx):
    """lqr_command for one vehicle: the total thrust, the body-rate reference into
    ``rate_ref`` (3,); ``dx`` (9,) scratch."""
    yaw = x[8]
    cy, sy = np.cos(yaw), np.sin(yaw)
    e0, e1, e2 = x[0] - sp_pos[0], x[1] - sp_pos[1], x[2] - sp_pos[2]
    dx[0] = cy * e0 + sy * e1  # R_z(yaw)^T (p - u)
    dx[1] = -sy * e0 + cy * e1
    dx[2] = e2
    dx[3] = cy * x[3] + sy * x[4]  # R_z(yaw)^T v
    dx[4] = -sy * x[3] + cy * x[4]
    dx[5] = x[5]
    dx[6], dx[7] = x[6], x[7]
    dx[8] = (yaw - sp_yaw + np.pi) % (2.0 * np.pi) - np.pi  # wrap_angle
    norm = np.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
    scale = max_error / max(norm, max_error)  # saturate_position_error
    dx[0], dx[1], dx[2] = dx[0] * scale, dx[1] * scale, dx[2] * scale
    for r in range(1, 4):  # (3.2a): delta v = -K delta x
        acc = 0.0
        for n in range(9):
            acc += gain[r, n] * dx[n]
        rate_ref[r - 1] = -acc
    acc = 0.0
    for n in range(9):
        acc += gain[0, n] * dx[n]
    return c[_HOVER] - acc


@_jit
def kernel(c, gain, max_error, x, sp_pos, sp_yaw, thrust, rates, lqr, dt, steps, ideal):
    """The fleet's states (a new (N, 12) array) after ``steps`` RK4 steps of ``dt`` with
    each vehicle's command held: the LQR's at the measurement instant (``lqr``, from the
    setpoints ``sp_pos`` (N, 3), ``sp_yaw`` (N,)), else the given ``thrust`` (N,) and
    ``rates`` (N, 3). One entry point: one cache entry to load at start-up."""
    out = x.copy()
    k1, k2, k3, k4, tmp = (np.empty(12), np.empty(12), np.empty(12), np.empty(12),
                           np.empty(12))
    w, wr, rate_ref, dx = np.empty(4), np.empty(4), np.empty(3), np.empty(9)
    for i in range(out.shape[0]):
        if lqr:
            f = _lqr_one(c, gain, max_error, out[i], sp_pos[i], sp_yaw[i], rate_ref, dx)
        else:
            f = thrust[i]
            rate_ref[0], rate_ref[1], rate_ref[2] = rates[i, 0], rates[i, 1], rates[i, 2]
        _integrate_one(c, out[i], f, rate_ref, dt, steps, ideal, k1, k2, k3, k4, tmp, w, wr)
    return out



def _f64(a) -> NDArray:
    return np.ascontiguousarray(a, dtype=np.float64)


_NO_GAIN = np.zeros((4, 9))


def integrate(c: NDArray, x: NDArray, thrust: NDArray, rates: NDArray, dt: float, steps: int,
              ideal: bool) -> NDArray:
    """``steps`` RK4 steps of ``dt`` of the fleet ``x`` (N, 12) under held commands
    ``thrust`` (N,), ``rates`` (N, 3) (feswarm.plant.dynamics.rk4_step, repeated)."""
    n = len(x)
    return kernel(c, _NO_GAIN, 0.0, _f64(x), np.empty((n, 3)), np.empty(n), _f64(thrust),
                  _f64(rates), False, float(dt), int(steps), bool(ideal))


def lqr_advance(c: NDArray, gain: NDArray, max_error: float, x: NDArray, sp_pos: NDArray,
                sp_yaw: NDArray, dt: float, steps: int, ideal: bool) -> NDArray:
    """The LQR's command (feswarm.control.lqr.lqr_command) per vehicle, then ``steps`` RK4
    steps with it held."""
    n = len(x)
    return kernel(c, _f64(gain), float(max_error), _f64(x), _f64(sp_pos), _f64(sp_yaw),
                  np.empty(n), np.empty((n, 3)), True, float(dt), int(steps), bool(ideal))


def advance_fused(x: NDArray, sp_pos: NDArray, sp_yaw: NDArray, *, duration: float, steps: int,
                  controller, p: QuadParams, ideal_inner: bool) -> NDArray:
    """feswarm.plant.fleet.advance, compiled: the LQR's command inside the loop when the
    LQR flies every vehicle, else the controller's command (the MPC's) and the compiled
    integration. Pure: returns the new states."""
    from feswarm.control.lqr import LqrController  # not at the top

    dt = duration / steps
    if type(controller) is LqrController:
        return lqr_advance(constants(p), controller.gain, controller.max_error_m, x, sp_pos,
                           sp_yaw, dt, steps, ideal_inner)
    thrust, rates = controller.command(x, sp_pos, sp_yaw)
    return integrate(constants(p), x, thrust, rates, dt, steps, ideal_inner)


def warm_up(p: QuadParams) -> None:
    """Load (or, on a machine's first run, compile) the kernel, on a one-vehicle fleet."""
    x = np.zeros((1, 12))
    x[0, 2] = 1.0
    integrate(constants(p), x, np.full(1, p.hover_thrust_n), np.zeros((1, 3)), 1e-3, 1, False)
