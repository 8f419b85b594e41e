r"""The sampled, delayed loop of one vehicle in rates mode, discretized exactly: the model
the delay margin (feswarm.control.delay_margin) is computed on.

In rates mode the local controller (the LQR of Sec. 3.1.1 or the MPC of Sec. 3.1.2) runs
off-board every ``period_s`` from a pose that is already old, and the firmware's rate loop
and the motors fly its command. Lemmas 5 and 7 assume the inner loop infinitely fast and no
delay (Assumption 4); the delay margin measures how far from that the loop may go. The model,
linear about hover at yaw 0 (the laws are designed there and applied in the heading frame,
feswarm.control.lqr.heading_error, so every heading has the same loop):

- **Outer dynamics**: the hover linearization (2.5a), ``feswarm.control.lqr.hover_linearization``:
  x = (p, v, rpy), with body rates w driving the Euler angles (at hover rpy' = w).
- **Rate loop**: first order of bandwidth ``QuadParams.rate_loop_bandwidth_rps`` = k, as the
  simulated plant has it (feswarm.plant.dynamics.rate_loop_torque: tau = J k (w_ref - w)
  plus the gyroscopic term, which vanishes at hover), so that without motor lag
  w' = k (w_ref - w), the linearization of (2.2)/(2.4) under that law.
- **Motors**: a first-order lag of time constant ``motor_lag_s`` = T_m on the wrench the
  rotors produce: on the collective thrust, f' = (f_cmd - f) / T_m, and on the rate loop's
  torques, tau' = (J k (w_ref - w) - tau) / T_m. The lag sits on the rate loop's *output*,
  inside its feedback, because that is where it is physically: the firmware's rate PID
  reads the gyro and commands motors, and the motors lag it; a lag on the rate reference
  instead would leave the inner loop's own damping untouched (k = 50 1/s with T_m = 30 ms
  gives an inner loop of natural frequency sqrt(k / T_m) = 41 rad/s and damping
  1 / (2 sqrt(k T_m)) = 0.41, which a lag outside it never shows).
- **Controller**: u = F y sampled every ``period_s`` = T from y = (p, v, rpy), held (ZOH),
  with u = (delta f, w_ref). F = -K for the LQR (3.3), the gain the scenario builds
  (feswarm.control.controllers.build_controllers). For the MPC, F is its unconstrained law,
  what (3.6) does while no constraint is active: the first block row of the condensed
  problem's solution V = L x_0 (feswarm.control.mpc_condensed.condense), which is the
  discrete LQR gain K_J with the DARE's terminal cost, designed at tau = ``period_s`` as the
  bridge builds it. Saturations, the MPC's active constraints and the LQR's error
  saturation are outside a linear analysis: the margin is that of small motions about hover.
- **Velocity**: None (default) is the full-state law the thesis assumes, the velocity
  measured with the pose. ``velocity_tau_s`` is the bridge's estimate instead: it measures
  no velocity, and takes the finite difference of successive positions low-passed to first
  order (feswarm.bridge.rates.filtered_velocity), v_k = v_{k-1} + a ((p_k - p_{k-1}) / T -
  v_{k-1}), a = 1 - exp(-T / tau), which gives the controller six states of its own. It
  costs the height loop most (which the rate loop does not reach): with 30 ms of motor lag at
  100 Hz the seed's LQR keeps 40.8 ms of margin on measured velocity and 38.5 ms behind the
  bridge's 15 ms filter; with 50 ms of lag the filter *adds* margin (22.8 -> 29.1 ms: the
  horizontal loop limits there, and the filter takes out velocity gain at its crossing).
- **Delay**: a pure delay L = ``latency_s`` from the pose to the motors' command, one for
  the whole measurement (position, velocity and attitude alike: a delay anywhere in a loop
  of LTI parts gives the same loop).

The sampled-data loop with a delay that is not a whole number of periods is discretized
*exactly*, with no Pade approximation: with L = d T + delta, 0 <= delta < T, the command
u_j acts on [jT + L, (j + 1)T + L), so over [kT, (k + 1)T) the plant sees u_{k-d-1} for
delta seconds and then u_{k-d}, and

.. math:: x_{k+1} = \Phi x_k + \Gamma_1 u_{k-d-1} + \Gamma_0 u_{k-d}, \quad
          \Phi = e^{AT}, \ \Gamma_0 = \int_0^{T-\delta} e^{As} ds\, B, \
          \Gamma_1 = e^{A(T-\delta)} \int_0^{\delta} e^{As} ds\, B,

the split-interval form of the modified z-transform (Astrom and Wittenmark, Computer-
Controlled Systems, 3rd ed., Sec. 2.3, "Systems with time delay"). The past commands
u_{k-1} .. u_{k-d-1} join the state, and the loop's spectral radius decides its stability.

Pure functions over numpy arrays; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from feswarm.control.lqr import NVO, NXO, hover_linearization
from feswarm.control.params import QuadParams

#: A motor lag shorter than this [s] is taken as none: its pole, beyond 1e6 1/s, would only
#: make the matrix exponential stiff, and changes a held command's effect by T_m / T < 1e-3.
MIN_LAG_S = 1e-6




@dataclass(frozen=True)
class SampledLaw:
    """A discrete controller u_k = Cc xi_k + Dc y_k + Ds s_k, xi_{k+1} = Ac xi_k + Bc y_k, on
    the measurement y = (p, v, rpy) (9,) and the position setpoint s (3,) (its deviation from
    the hover point: the law acts on p - s, never on the setpoint's own velocity, as
    ``heading_error`` has it); xi may be empty (a static gain, Dc = F, Ds = -F_p)."""

    ac: NDArray  # (nc, nc)
    bc: NDArray  # (nc, 9)
    cc: NDArray  # (4, nc)
    dc: NDArray  # (4, 9)
    ds: NDArray  # (4, 3)

    @classmethod
    def static(cls, f: NDArray) -> SampledLaw:
        f = np.asarray(f, dtype=float)
        return cls(np.zeros((0, 0)), np.zeros((0, NXO)), np.zeros((NVO, 0)), f,
                   -f[:, 0:3].copy())


def vehicle_model(p: QuadParams, *, motor_lag_s: float, ideal_inner: bool = False
                  ) -> tuple[NDArray, NDArray]:
    """(A, B) of one vehicle about hover (module docstring), input u = (delta f [N], w_ref
    [rad/s]); the first nine states are (p, v, rpy), what the controller measures.

    States: (p, v, rpy, w) with the rate loop; then, with ``motor_lag_s`` > 0, the produced
    thrust deviation delta f and the angular accelerations tau / J the rotors give. With
    ``ideal_inner`` (Assumption 4) the rates are w_ref and the lag acts on the thrust only.
    A lag under ``MIN_LAG_S`` is none.
    """
    if motor_lag_s < 0.0 or not math.isfinite(motor_lag_s):
        raise ValueError(f"motor_lag_s: {motor_lag_s} is not a finite time >= 0")
    a9, b9 = hover_linearization(p)  # (2.5a): x' = A x + B (delta f, w)
    lag = motor_lag_s >= MIN_LAG_S
    if ideal_inner:
        if not lag:
            return a9, b9
        a = np.zeros((NXO + 1, NXO + 1))
        b = np.zeros((NXO + 1, NVO))
        a[:NXO, :NXO] = a9
        a[:NXO, NXO] = b9[:, 0]                  # v_z' = delta f / m, f the produced thrust
        b[:NXO, 1:] = b9[:, 1:]                  # rpy' = w_ref
        a[NXO, NXO] = -1.0 / motor_lag_s         # f' = (f_cmd - f) / T_m
        b[NXO, 0] = 1.0 / motor_lag_s
        return a, b
    k = p.rate_loop_bandwidth_rps
    iw = slice(NXO, NXO + 3)                     # w
    n = NXO + 3 + (4 if lag else 0)
    a = np.zeros((n, n))
    b = np.zeros((n, NVO))
    a[:NXO, :NXO] = a9
    a[6:9, iw] = np.eye(3)                       # (2.2) at hover: rpy' = w
    if not lag:
        b[:NXO, 0] = b9[:, 0]                    # v_z' = f_cmd / m
        a[iw, iw] = -k * np.eye(3)               # w' = k (w_ref - w): rate_loop_torque / J
        b[iw, 1:] = k * np.eye(3)
        return a, b
    jf, js = NXO + 3, slice(NXO + 4, NXO + 7)    # produced delta f; tau / J
    a[:NXO, jf] = b9[:, 0]                       # v_z' = delta f / m
    a[jf, jf] = -1.0 / motor_lag_s               # f' = (f_cmd - f) / T_m
    b[jf, 0] = 1.0 / motor_lag_s
    a[iw, js] = np.eye(3)                        # w' = tau / J
    a[js, iw] = -k / motor_lag_s * np.eye(3)     # (tau/J)' = (k (w_ref - w) - tau/J) / T_m
    a[js, js] = -1.0 / motor_lag_s * np.eye(3)
    b[js, 1:] = k / motor_lag_s * np.eye(3)
    return a, b


def delayed_zoh(a: NDArray, b: NDArray, *, period_s: float, latency_s: float
                ) -> tuple[NDArray, NDArray, NDArray, int]:
    """(Phi, Gamma_0, Gamma_1, d) of the exact sampled plant under a held input delayed by
    ``latency_s`` = d T + delta (module docstring): x_{k+1} = Phi x_k + Gamma_1 u_{k-d-1}
    + Gamma_0 u_{k-d}."""
    if not period_s > 0.0 or not math.isfinite(period_s):
        raise ValueError(f"period_s: {period_s} is not a positive time")
    if latency_s < 0.0 or not math.isfinite(latency_s):
        raise ValueError(f"latency_s: {latency_s} is not a finite time >= 0")
    d = int(math.floor(latency_s / period_s))
    delta = latency_s - d * period_s
    if delta >= period_s * (1.0 - 1e-12):        # round-off at a whole number of periods
        d, delta = d + 1, 0.0
    delta = max(delta, 0.0)
    n, m = b.shape

    def held(t: float) -> tuple[NDArray, NDArray]:  # (e^{At}, int_0^t e^{As} ds B)
        blk = np.zeros((n + m, n + m))
        blk[:n, :n], blk[:n, n:] = a, b
        e = scipy.linalg.expm(blk * t)
        return e[:n, :n], e[:n, n:]

    phi, _ = held(period_s)
    e_rest, gamma0 = held(period_s - delta)
    _, g_delta = held(delta)
    return phi, gamma0, e_rest @ g_delta, d


def closed_loop_matrix(a: NDArray, b: NDArray, law: SampledLaw, *, period_s: float,
                       latency_s: float) -> NDArray:
    """The transition matrix of the sampled, delayed closed loop over one period, on
    z_k = (x_k, xi_k, u_{k-1}, .., u_{k-d-1}): plant, controller, past commands."""
    return closed_loop_matrices(a, b, law, period_s=period_s, latency_s=latency_s)[0]


def closed_loop_matrices(a: NDArray, b: NDArray, law: SampledLaw, *, period_s: float,
                         latency_s: float) -> tuple[NDArray, NDArray]:
    """(M, W) of the sampled, delayed closed loop with a command added to the law's:
    z_{k+1} = M z_k + W w_k when u_k = (the law's command) + w_k, on z_k as for
    ``closed_loop_matrix``. The setpoint's input is W Ds (``SampledLaw.ds``)."""
    phi, g0, g1, d = delayed_zoh(a, b, period_s=period_s, latency_s=latency_s)
    n, m, nc = a.shape[0], b.shape[1], law.ac.shape[0]
    slots = d + 1
    nz = n + nc + slots * m
    c = np.zeros((NXO, n))
    c[:, :NXO] = np.eye(NXO)                     # (2.5b)-like: y = (p, v, rpy)
    u_now = np.zeros((m, nz))                    # u_k as a row map of z_k
    u_now[:, :n] = law.dc @ c
    u_now[:, n:n + nc] = law.cc

    def slot(j: int) -> slice:                   # u_{k-j}, j = 1 .. d + 1
        start = n + nc + (j - 1) * m
        return slice(start, start + m)

    out = np.zeros((nz, nz))
    out[:n, :n] = phi
    if d == 0:
        out[:n] += g0 @ u_now                    # u_k acts after delta within this period
    else:
        out[:n, slot(d)] += g0
    out[:n, slot(d + 1)] += g1                   # u_{k-d-1} for the first delta seconds
    out[n:n + nc, :n] = law.bc @ c
    out[n:n + nc, n:n + nc] = law.ac
    out[slot(1)] = u_now
    for j in range(2, slots + 1):
        out[slot(j), slot(j - 1)] = np.eye(m)
    w = np.zeros((nz, m))                        # u_k's added part goes where u_k goes
    if d == 0:
        w[:n] = g0
    w[slot(1)] = np.eye(m)
    return out, w


def spectral_radius(m: NDArray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(m)))) if m.size else 0.0


def velocity_filter_law(f: NDArray, *, period_s: float, tau_s: float) -> SampledLaw:
    """The static law ``f`` (4, 9) behind the bridge's velocity estimate: y's velocity
    replaced by the low-passed finite difference of the positions (module docstring).
    xi_k = (p_{k-1}, v_hat_{k-1})."""
    alpha = 1.0 - math.exp(-period_s / tau_s)
    fp, fv, fa = f[:, 0:3], f[:, 3:6], f[:, 6:9]
    # v_hat_k = (1 - alpha) v_hat_{k-1} + (alpha / T) (p_k - p_{k-1}); (3,) each
    vp = alpha / period_s * np.eye(3)            # d v_hat_k / d p_k = - d / d p_{k-1}
    vv = (1.0 - alpha) * np.eye(3)               # d v_hat_k / d v_hat_{k-1}
    ac = np.zeros((6, 6))
    bc = np.zeros((6, NXO))
    bc[0:3, 0:3] = np.eye(3)                     # p_k kept as the next p_{k-1}
    ac[3:6, 0:3], ac[3:6, 3:6] = -vp, vv         # the next v_hat_{k-1} is v_hat_k
    bc[3:6, 0:3] = vp
    cc = np.hstack([-fv @ vp, fv @ vv])          # u_k = F_p (p - s) + F_v v_hat_k + F_a rpy
    dc = np.zeros((NVO, NXO))
    dc[:, 0:3] = fp + fv @ vp
    dc[:, 6:9] = fa
    return SampledLaw(ac, bc, cc, dc, -fp.copy())  # the filter sees p, not p - s

