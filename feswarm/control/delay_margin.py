r"""The delay margin of one vehicle's closed loop in rates mode: the smallest pose-to-motor
latency at which the sampled, delayed loop about hover stops being asymptotically stable.

In rates mode the local controller (the LQR of Sec. 3.1.1 or the MPC of Sec. 3.1.2) runs
off-board every ``period_s`` from a pose that is already old, and the firmware's rate loop
and the motors fly its command. Lemmas 5 and 7 assume the inner loop infinitely fast and no
delay (Assumption 4); this module measures how far from that the loop may go. The model,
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

**The formation's loop** (``formation_delay_margin_s``). A follower's setpoint is not an
input from outside: its agent computes it from the poses (Algorithm 1, one step per pose in
realtime, on the pose of tick k for tick k + 1), so PPGD closes a second loop through the
vehicles' setpoint-to-position response. With the projections inactive (small motions:
inside the region, steps under nu) the followers' setpoints are
s^{k+1} = (I - mu L^II) y_I^k - mu L^MI y_M^k; L^II is symmetric, so in its eigenvectors the
loop is one scalar feedback per mode, of gain g = 1 - mu lambda_i(L^II), around each
vehicle's sampled, delayed loop (``formation_matrix``). A negative g is a negative feedback
through the vehicle's resonance: on the seed's path graph at mu = 0.5, g = -0.707 (f2
against f1 and f3) on the height, whose closed loop with the delay peaks near 2 Hz, leaves
stability at 28.7 ms with 30 ms of motor lag, where the vehicle alone keeps 42.9 ms.
``latency_limit_s`` holds the declared latency to half of both.
Pure functions over numpy arrays; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from feswarm.control.controllers import build_lqr, build_mpc
from feswarm.control.lqr import NVO, NXO, hover_linearization
from feswarm.control.params import CRAZYFLIE_2, QuadParams
from feswarm.kernel.scenario import Scenario, ScenarioError
from feswarm.math.graph import laplacian_blocks

ControllerKind = Literal["lqr", "mpc"]

#: The bridge's velocity filter (feswarm.bridge.rates.VELOCITY_TAU_S is this constant): the
#: certificate's loop is the one the bridge flies. 10 ms: with 15 ms the seed formation's
#: margin at 30 ms of motor lag was 38.5 ms, under twice the declared 20 ms; with 10 ms it is
#: 42.9 ms (``feswarm check formation --static``), at a little more velocity noise.
BRIDGE_VELOCITY_TAU_S = 0.010
#: A motor lag shorter than this [s] is taken as none: its pole, beyond 1e6 1/s, would only
#: make the matrix exponential stiff, and changes a held command's effect by T_m / T < 1e-3.
MIN_LAG_S = 1e-6
#: The scan's step [s]: at most this, and at most a tenth of the period.
SCAN_STEP_S = 1e-3
#: The bisection's resolution [s]: the margin is within this of the crossing the scan found.
RESOLUTION_S = 1e-5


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


def controller_law(sc: Scenario, controller: ControllerKind, *, period_s: float,
                   p: QuadParams = CRAZYFLIE_2) -> NDArray:
    """F (4, 9) of u = F dx for the scenario's weights: -K of the LQR (3.3), or the MPC's
    unconstrained first input at tau = ``period_s`` (module docstring). A ScenarioError
    names the fields when the controller cannot be built."""
    lqr = build_lqr(sc, p)
    if controller == "lqr":
        return -lqr.gain
    if controller != "mpc":
        raise ValueError(f"controller must be 'lqr' or 'mpc', not {controller!r}")
    mpc = build_mpc(sc, p, period_s, lqr, 1, None)
    return mpc.design.condensed.law[:NVO].copy()  # V = L x_0: v_0 = L[:4] x_0


@dataclass(frozen=True)
class Loop:
    """One vehicle's loop without its delay: plant (A, B) and sampled law, at ``period_s``."""

    a: NDArray
    b: NDArray
    law: SampledLaw
    period_s: float

    def matrix(self, latency_s: float) -> NDArray:
        return closed_loop_matrix(self.a, self.b, self.law, period_s=self.period_s,
                                  latency_s=latency_s)

    def spectral_radius(self, latency_s: float) -> float:
        return spectral_radius(self.matrix(latency_s))


def rates_loop(sc: Scenario, *, controller: ControllerKind, motor_lag_s: float,
               period_s: float, p: QuadParams = CRAZYFLIE_2,
               velocity_tau_s: float | None = None,
               ideal_inner: bool = False) -> Loop:
    """The loop rates mode flies for the scenario's ``controller`` (module docstring);
    ``velocity_tau_s`` None: the measured velocity instead of the bridge's estimate."""
    f = controller_law(sc, controller, period_s=period_s, p=p)
    a, b = vehicle_model(p, motor_lag_s=motor_lag_s, ideal_inner=ideal_inner)
    law = (SampledLaw.static(f) if velocity_tau_s is None
           else velocity_filter_law(f, period_s=period_s, tau_s=velocity_tau_s))
    return Loop(a, b, law, period_s)


def closed_loop_spectral_radius(sc: Scenario, *, controller: ControllerKind,
                                motor_lag_s: float, latency_s: float, period_s: float,
                                p: QuadParams = CRAZYFLIE_2,
                                velocity_tau_s: float | None = None,
                                ideal_inner: bool = False) -> float:
    """The spectral radius of the sampled, delayed closed loop (module docstring): below 1
    exactly where the loop about hover is asymptotically stable."""
    loop = rates_loop(sc, controller=controller, motor_lag_s=motor_lag_s, period_s=period_s,
                      p=p, velocity_tau_s=velocity_tau_s, ideal_inner=ideal_inner)
    return loop.spectral_radius(latency_s)


def first_unstable_latency(loop: Loop | FormationLoop, *, max_s: float = 0.2) -> float:
    """The smallest latency in [0, ``max_s``] at which the spectral radius reaches 1: 0 if the
    loop is not stable without delay, inf if it stays below 1 up to ``max_s``.

    A scan in steps of min(``SCAN_STEP_S``, T / 10) finds the first step whose radius is
    >= 1, and bisection between it and the step before narrows the crossing to
    ``RESOLUTION_S``; the value returned is the stable end of that interval, so it is never
    above the crossing by more than round-off. An unstable window narrower than the scan's
    step could be stepped over; the radius is continuous in the latency (at a whole number
    of periods Gamma_0 -> 0 and Gamma_1 takes over), and the loops here leave stability
    once, through a pair of poles that drift out as the delay grows.
    """
    if loop.spectral_radius(0.0) >= 1.0:
        return 0.0
    step = min(SCAN_STEP_S, loop.period_s / 10.0)
    n = int(math.ceil(max_s / step))
    lo = 0.0
    for i in range(1, n + 1):
        hi = min(i * step, max_s)
        if loop.spectral_radius(hi) >= 1.0:
            break
        lo = hi
    else:
        return math.inf
    while hi - lo > RESOLUTION_S:
        mid = 0.5 * (lo + hi)
        if loop.spectral_radius(mid) >= 1.0:
            hi = mid
        else:
            lo = mid
    return lo


def delay_margin_s(sc: Scenario, *, controller: ControllerKind, motor_lag_s: float,
                   period_s: float, max_s: float = 0.2, p: QuadParams = CRAZYFLIE_2,
                   velocity_tau_s: float | None = None,
                   ideal_inner: bool = False) -> float:
    """The delay margin [s]: the smallest pose-to-motor latency at which the loop's spectral
    radius reaches 1, to ``RESOLUTION_S`` (``first_unstable_latency``); inf when the loop is
    stable up to ``max_s``, 0 when it is not stable even without delay."""
    loop = rates_loop(sc, controller=controller, motor_lag_s=motor_lag_s, period_s=period_s,
                      p=p, velocity_tau_s=velocity_tau_s, ideal_inner=ideal_inner)
    return first_unstable_latency(loop, max_s=max_s)


def controllers_flown(sc: Scenario) -> list[ControllerKind]:
    """The local controllers the scenario's vehicles fly, in a fixed order."""
    kinds = {sc.controller_of(v) for v in sc.vehicles}
    return [k for k in ("lqr", "mpc") if k in kinds]  # type: ignore[misc]


def latency_limit_s(sc: Scenario, period_s: float, *, p: QuadParams = CRAZYFLIE_2,
                    velocity_tau_s: float | None = BRIDGE_VELOCITY_TAU_S,
                    planner_delay_ticks: int = 1) -> float:
    """The largest pose-to-motor latency rates mode accepts [s], with the scenario's declared
    ``rates.motor_lag_s`` (``velocity_tau_s`` as for ``delay_margin_s``): half the smallest
    delay margin of the controllers the scenario flies and, for a formation, also at most
    ``FORMATION_SAFETY`` (one half) of the formation's margin (``formation_delay_margin_s``:
    PPGD closed through the vehicles at the pose rate, ``planner_delay_ticks``).

    Why one half for the formation too. The model is not what needs the factor: flown on the
    firmware stand-in (bench/bench_formation_latency.py) the seed's onset is within the 2 ms
    grid of the prediction at 20, 30 and 50 ms of motor lag (34-36 / 35.5, 28-30 / 28.7,
    18-20 / 17.6 ms). What it covers is what a linear margin at a declared lag and a
    declared latency cannot see: the motor lag itself (a brushed Crazyflie's is 30-50 ms;
    the seed's formation margin falls from 28.7 to 17.6 ms over that range, so a factor
    under about 0.6 is what keeps 30 ms declared stable at 50 ms flown), the latency's jitter
    above the median the bridge holds in flight (``feswarm.bridge.fleet``: the median of 20
    sends), and the damping: near its margin the mode rings (with 0.5 mm motion-capture
    noise the critical mode holds several mm just under it). It is the rule the single
    vehicle's margin already has (issue 23: refused when the margin is under twice the
    latency), and one rule for both loops keeps the limit one number a lab can reason about.
    """
    limit = 0.5 * min(delay_margin_s(sc, controller=k, motor_lag_s=sc.rates.motor_lag_s,
                                     period_s=period_s, p=p, velocity_tau_s=velocity_tau_s)
                      for k in controllers_flown(sc))
    if sc.kind == "formation" and sc.planner.algorithm == "ppgd":
        limit = min(limit, FORMATION_SAFETY * min(
            formation_delay_margin_s(sc, controller=k, motor_lag_s=sc.rates.motor_lag_s,
                                     period_s=period_s, planner_delay_ticks=planner_delay_ticks,
                                     velocity_tau_s=velocity_tau_s, p=p)
            for k in controllers_flown(sc)))
    return limit


# -- the formation's loop: Algorithm 1 closed through the vehicles -------------------------

#: The formation margin's safety factor: the declared latency may be at most this share of
#: it, as of the single vehicle's margin (``latency_limit_s``). See ``latency_limit_s``.
FORMATION_SAFETY = 0.5


def ppgd_mode_gains(sc: Scenario) -> NDArray:
    r"""The gains of PPGD's linear iteration per mode, sorted: the eigenvalues of
    I - mu L^II (Algorithm 1 with the gradient (4.5) and no active projection: the followers'
    setpoints are z^{k+1} = (I - mu L^II) y_I^k - mu L^MI y_M^k; the masters' positions are an
    input of that loop, not part of it). L^II is symmetric (feswarm.math.graph.laplacian_blocks,
    as Lemma 9's check in feswarm.kernel.assumptions builds it), so the gains are real and the
    loop decouples into one scalar loop per eigenvector."""
    l_ii, _ = laplacian_blocks(sc.followers, sc.masters, [tuple(e) for e in sc.graph.edges])
    return np.sort(1.0 - sc.planner.mu * np.linalg.eigvalsh(l_ii))


def formation_matrix(loop: Loop, latency_s: float, gain: float, *,
                     planner_delay_ticks: int = 1, axes: tuple[int, ...] = (0, 1, 2)
                     ) -> NDArray:
    r"""The transition matrix over one pose period of one vehicle's sampled, delayed loop
    (``Loop``) in feedback with one mode of the planner: the setpoint of tick k is
    ``gain`` times the vehicle's measured position of tick k - ``planner_delay_ticks`` on
    ``axes`` (the others held at the hover point), the planner stepping once per pose.

    State (z_k, r_k): z_k the loop's (``closed_loop_matrices``), and r_k = (o_{k-1}, ..,
    o_{k-D}) the planner's answers on their way, o_j = g P_A y_j, D = ``planner_delay_ticks``;
    s_k = P_A^T o_{k-D} drives the law through Ds:

    .. math:: z_{k+1} = M z_k + W D_s P_A^T o_{k-D}, \quad o_k = g P_A C z_k.

    D = 0 is an answer within the tick (s_k = g P_A^T P_A y_k). The measured position is the
    one the vehicle's own law reads (the first three states: the loop's delay sits on its
    input, so the measurement is the pose the bridge forwards to the agent as it flies it).
    """
    if planner_delay_ticks < 0:
        raise ValueError(f"planner_delay_ticks: {planner_delay_ticks} is not >= 0")
    if not axes or any(a not in (0, 1, 2) for a in axes):
        raise ValueError(f"axes: {axes} is not a non-empty subset of (0, 1, 2)")
    m, w = closed_loop_matrices(loop.a, loop.b, loop.law, period_s=loop.period_s,
                                latency_s=latency_s)
    nz, na, dp = m.shape[0], len(axes), planner_delay_ticks
    pa = np.zeros((na, 3))
    pa[np.arange(na), list(axes)] = 1.0
    feed = w @ loop.law.ds @ pa.T                # (nz, na): o -> z_{k+1}
    measure = gain * pa                          # (na, nz): z_k -> o_k, on p = z[0:3]
    if dp == 0:
        out = m.copy()
        out[:, 0:3] += feed @ measure
        return out
    out = np.zeros((nz + dp * na, nz + dp * na))
    out[:nz, :nz] = m
    out[:nz, nz + (dp - 1) * na:] = feed         # o_{k-D}, the register's last slot
    out[nz:nz + na, 0:3] = measure               # o_k into the first slot
    for j in range(1, dp):
        out[nz + j * na:nz + (j + 1) * na, nz + (j - 1) * na:nz + j * na] = np.eye(na)
    return out


@dataclass(frozen=True)
class FormationLoop:
    """The vehicles' loop (``Loop``, the same for every follower: the law is flown in each
    one's heading frame, and the vehicle is symmetric in x and y, so a heading rotates the
    horizontal loop into itself) closed through every mode ``gains`` of the planner."""

    loop: Loop
    gains: tuple[float, ...]
    planner_delay_ticks: int = 1
    axes: tuple[int, ...] = (0, 1, 2)

    @property
    def period_s(self) -> float:
        return self.loop.period_s

    def mode_radii(self, latency_s: float) -> list[float]:
        return [spectral_radius(formation_matrix(
            self.loop, latency_s, g, planner_delay_ticks=self.planner_delay_ticks,
            axes=self.axes)) for g in self.gains]

    def spectral_radius(self, latency_s: float) -> float:
        """The worst mode's spectral radius."""
        return max(self.mode_radii(latency_s))


def formation_loop(sc: Scenario, *, controller: ControllerKind, motor_lag_s: float,
                   period_s: float, planner_delay_ticks: int = 1,
                   velocity_tau_s: float | None = BRIDGE_VELOCITY_TAU_S,
                   axes: tuple[int, ...] = (0, 1, 2), p: QuadParams = CRAZYFLIE_2
                   ) -> FormationLoop:
    """The formation scenario's followers in rates mode with PPGD closed through them
    (``formation_matrix``), per mode of ``ppgd_mode_gains``. A ScenarioError for a scenario
    that is not a PPGD formation."""
    if sc.kind != "formation":
        raise ScenarioError(f"`kind`: {sc.kind!r}: the formation's loop is PPGD's "
                            "(Algorithm 1), of a formation")
    loop = rates_loop(sc, controller=controller, motor_lag_s=motor_lag_s, period_s=period_s,
                      p=p, velocity_tau_s=velocity_tau_s)
    gains = tuple(float(g) for g in ppgd_mode_gains(sc))
    # Modes of equal gain have equal loops: each once.
    unique = tuple(sorted({round(g, 12) for g in gains}))
    return FormationLoop(loop, unique, planner_delay_ticks, tuple(axes))


def formation_delay_margin_s(sc: Scenario, *, controller: ControllerKind, motor_lag_s: float,
                             period_s: float, planner_delay_ticks: int = 1,
                             velocity_tau_s: float | None = BRIDGE_VELOCITY_TAU_S,
                             axes: tuple[int, ...] = (0, 1, 2), max_s: float = 0.2,
                             p: QuadParams = CRAZYFLIE_2) -> float:
    """The formation's delay margin [s]: the smallest pose-to-motor latency at which the
    worst mode of the followers' loop through PPGD (``formation_loop``) has spectral radius
    1, to ``RESOLUTION_S`` (``first_unstable_latency``). A mode of gain 0 (the seed has
    one) is the single vehicle's loop; in general a mode may also be more stable than the
    vehicle alone, so ``latency_limit_s`` takes both margins."""
    return first_unstable_latency(
        formation_loop(sc, controller=controller, motor_lag_s=motor_lag_s, period_s=period_s,
                       planner_delay_ticks=planner_delay_ticks, velocity_tau_s=velocity_tau_s,
                       axes=axes, p=p), max_s=max_s)
