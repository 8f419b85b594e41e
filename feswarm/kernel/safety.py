"""The safety layer between the planners and the vehicles: one implementation for the
simulated plant and the Crazyflie bridge.

Every setpoint is, in order: clamped onto the flying region minus a margin; limited in its
change per tick (a speed limit on the commanded point); and subject to a *lease*: a vehicle
whose planner has sent nothing fresh for ``hold_after_s`` holds its last measured position,
and after ``land_after_s`` lands. An emergency stop lands every vehicle. Landing descends at
``land_speed_mps`` to the floor of the region, where the vehicle counts as landed.

Pure and vectorised over vehicles: ``guard`` returns the new state, the setpoints to fly and
the mode changes; the process shells log and publish those.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

FLY, HOLD, LAND, LANDED = 0, 1, 2, 3
MODE_NAMES = ("fly", "hold", "land", "landed")


class SafetyLimits(NamedTuple):
    margin_m: float = 0.1  # kept from every face of the flying region
    max_speed_mps: float = 2.0  # of the commanded point
    hold_after_s: float = 0.25  # setpoint lease: hold the measured position
    land_after_s: float = 2.0  # then land
    land_speed_mps: float = 0.3


class GuardState(NamedTuple):
    mode: NDArray  # (N,) int
    fresh_t: NDArray  # (N,) time of the last fresh setpoint [s]
    commanded: NDArray  # (N, 3) last setpoint flown [m]
    hold: NDArray  # (N, 3) where a holding vehicle stays [m]


def initial_guard(positions: NDArray, t: float) -> GuardState:
    """Every vehicle flying, its lease fresh at ``t``, commanded where it is."""
    p = np.array(positions, dtype=float)
    return GuardState(np.full(len(p), FLY), np.full(len(p), float(t)), p.copy(), p.copy())


def guard(state: GuardState, *, t: float, dt: float, wanted: NDArray, fresh: NDArray,
          measured: NDArray, lo: NDArray, hi: NDArray, limits: SafetyLimits,
          estop: bool = False) -> tuple[GuardState, NDArray, list[tuple[int, int, int]]]:
    """One tick of the safety layer.

    Parameters
    ----------
    t, dt : float           The tick's time and length [s] (simulation or wall clock).
    wanted : (N, 3)         The newest setpoint of each vehicle's planner [m].
    fresh : (N,) bool       Whether ``wanted`` arrived since the last tick.
    measured : (N, 3)       Measured positions [m].
    lo, hi : (3,)           The flying region; the safe box is it minus ``limits.margin_m``.
    estop : bool            Emergency stop: land everyone.

    Returns
    -------
    (state, setpoints (N, 3), changes [(vehicle, old mode, new mode)])
    """
    lo_s, hi_s = np.asarray(lo) + limits.margin_m, np.asarray(hi) - limits.margin_m
    # A measurement that is not a number never becomes a target: hold the commanded point.
    measured = np.where(np.isfinite(measured), measured, state.commanded)
    wanted = np.where(np.isfinite(wanted), wanted, state.commanded)
    mode = state.mode.copy()
    fresh_t = np.where(fresh & (mode <= HOLD), t, state.fresh_t)
    hold = state.hold.copy()
    old = state.mode
    age = t - fresh_t
    resumed = (mode == HOLD) & fresh
    mode[resumed] = FLY
    to_hold = (mode == FLY) & (age > limits.hold_after_s)
    hold[to_hold] = np.clip(measured[to_hold], lo_s, hi_s)
    mode[to_hold] = HOLD
    mode[(mode == HOLD) & (age > limits.land_after_s)] = LAND
    if estop:
        mode[mode < LAND] = LAND
    target = np.where((mode == FLY)[:, None], wanted, hold)
    landing = mode >= LAND
    target = np.clip(target, lo_s, hi_s)
    floor = float(np.asarray(lo)[2])  # landing goes down to the region's floor itself
    if landing.any():
        # Straight down from where the commanded point is, at the landing speed.
        down = state.commanded[landing].copy()
        down[:, 2] = np.maximum(floor, down[:, 2] - limits.land_speed_mps * dt)
        target[landing] = down
    step = target - state.commanded
    norm = np.linalg.norm(step, axis=1)
    max_step = limits.max_speed_mps * dt
    scale = np.where(norm > max_step, max_step / np.maximum(norm, 1e-12), 1.0)
    commanded = state.commanded + step * scale[:, None]
    mode[(mode == LAND) & (commanded[:, 2] <= floor + 1e-9)] = LANDED
    changes = [(int(i), int(old[i]), int(mode[i])) for i in np.flatnonzero(mode != old)]
    return GuardState(mode, fresh_t, commanded, hold), commanded, changes


def describe_change(old: int, new: int, limits: SafetyLimits, *, estop: bool) -> str:
    """Why a vehicle changed mode, for the log and the UAV's status key."""
    if new == LAND and estop:
        return "emergency stop: landing"
    return {(FLY, HOLD): f"no fresh setpoint for {limits.hold_after_s} s: holding the "
                         "measured position",
            (HOLD, LAND): f"no fresh setpoint for {limits.land_after_s} s: landing",
            (HOLD, FLY): "fresh setpoints again: flying",
            (LAND, LANDED): "landed"}.get((old, new), f"{MODE_NAMES[old]} -> {MODE_NAMES[new]}")
