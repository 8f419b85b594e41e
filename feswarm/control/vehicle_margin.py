r"""The delay margin of one vehicle's closed loop in rates mode: the smallest pose-to-motor
latency at which the sampled, delayed loop about hover (feswarm.control.sampled_loop, whose
docstring gives the model and its exact discretization) stops being asymptotically stable.
Pure functions over numpy arrays; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

from numpy.typing import NDArray

from feswarm.control.controllers import build_lqr, build_mpc
from feswarm.control.lqr import NVO
from feswarm.control.params import CRAZYFLIE_2, QuadParams
from feswarm.control.sampled_loop import (
    SampledLaw,
    closed_loop_matrix,
    spectral_radius,
    vehicle_model,
    velocity_filter_law,
)
from feswarm.kernel.scenario import Scenario

ControllerKind = Literal["lqr", "mpc"]

#: The bridge's velocity filter (feswarm.bridge.rates.VELOCITY_TAU_S is this constant): the
#: certificate's loop is the one the bridge flies. 10 ms: with 15 ms the seed formation's
#: margin at 30 ms of motor lag was 38.5 ms, under twice the declared 20 ms; with 10 ms it is
#: 42.9 ms (``feswarm check formation --static``), at a little more velocity noise.
BRIDGE_VELOCITY_TAU_S = 0.010
#: The scan's step [s]: at most this, and at most a tenth of the period.
SCAN_STEP_S = 1e-3
#: The bisection's resolution [s]: the margin is within this of the crossing the scan found.
RESOLUTION_S = 1e-5


def controller_law(sc: Scenario, controller: ControllerKind, *, period_s: float,
                   p: QuadParams = CRAZYFLIE_2) -> NDArray:
    """F (4, 9) of u = F dx for the scenario's weights: -K of the LQR (3.3), or the MPC's
    unconstrained first input at tau = ``period_s`` (feswarm.control.sampled_loop). A ScenarioError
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
    """The loop rates mode flies for the scenario's ``controller`` (feswarm.control.sampled_loop);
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
    """The spectral radius of the sampled, delayed closed loop (feswarm.control.sampled_loop):
    below 1 exactly where the loop about hover is asymptotically stable."""
    loop = rates_loop(sc, controller=controller, motor_lag_s=motor_lag_s, period_s=period_s,
                      p=p, velocity_tau_s=velocity_tau_s, ideal_inner=ideal_inner)
    return loop.spectral_radius(latency_s)


class SampledLoop(Protocol):
    """A loop whose stability at a latency is its spectral radius over one period: one
    vehicle's (``Loop``) or the formation's (feswarm.control.formation_margin)."""

    @property
    def period_s(self) -> float: ...

    def spectral_radius(self, latency_s: float) -> float: ...


def first_unstable_latency(loop: SampledLoop, *, max_s: float = 0.2) -> float:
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
