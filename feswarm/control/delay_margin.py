r"""The delay margin of rates mode and the latency it accepts.

In rates mode the local controller (the LQR of Sec. 3.1.1 or the MPC of Sec. 3.1.2) runs
off-board every ``period_s`` from a pose that is already old, and the firmware's rate loop
and the motors fly its command. Lemmas 5 and 7 assume the inner loop infinitely fast and no
delay (Assumption 4); these modules measure how far from that the loop may go:

- feswarm.control.sampled_loop: the vehicle's linear model about hover, the controller as a
  sampled law, and the loop with a pose-to-motor delay, discretized exactly;
- feswarm.control.vehicle_margin: one vehicle's delay margin (``delay_margin_s``);
- feswarm.control.formation_margin: the formation's, PPGD closed through the vehicles
  (``formation_delay_margin_s``);
- here: the largest latency the pre-flight certificate accepts (``latency_limit_s``), half
  of both margins. Every name of the three modules is re-exported here.

Pure functions over numpy arrays; no I/O.
"""

from __future__ import annotations

from feswarm.control.formation_margin import (
    FORMATION_SAFETY,
    FormationLoop,
    formation_delay_margin_s,
    formation_loop,
    formation_matrix,
    ppgd_mode_gains,
)
from feswarm.control.params import CRAZYFLIE_2, QuadParams
from feswarm.control.sampled_loop import (
    MIN_LAG_S,
    SampledLaw,
    closed_loop_matrices,
    closed_loop_matrix,
    delayed_zoh,
    spectral_radius,
    vehicle_model,
    velocity_filter_law,
)
from feswarm.control.vehicle_margin import (
    BRIDGE_VELOCITY_TAU_S,
    RESOLUTION_S,
    SCAN_STEP_S,
    ControllerKind,
    Loop,
    closed_loop_spectral_radius,
    controller_law,
    delay_margin_s,
    first_unstable_latency,
    rates_loop,
)
from feswarm.kernel.scenario import Scenario

__all__ = [
    "BRIDGE_VELOCITY_TAU_S", "FORMATION_SAFETY", "MIN_LAG_S", "RESOLUTION_S", "SCAN_STEP_S",
    "ControllerKind", "FormationLoop", "Loop", "SampledLaw", "closed_loop_matrices",
    "closed_loop_matrix", "closed_loop_spectral_radius", "controller_law", "controllers_flown",
    "delay_margin_s", "delayed_zoh", "first_unstable_latency", "formation_delay_margin_s",
    "formation_loop", "formation_matrix", "latency_limit_s", "ppgd_mode_gains", "rates_loop",
    "spectral_radius", "vehicle_model", "velocity_filter_law",
]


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
