"""The safety layer between the planners and the vehicles: one implementation for the
simulated plant and the Crazyflie bridge.

Every setpoint is, in order: clamped onto the flying region minus a margin; limited in its
change per tick (a speed limit on the commanded point); kept from coming closer than
``min_separation_m`` to another vehicle's commanded point; and subject to a *lease*: a vehicle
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
from scipy.spatial import cKDTree

from feswarm.kernel.scenario import Safety
from feswarm.kernel.wire import Cause, Mode

#: The guard keeps each vehicle's mode as a small int, the position of its ``Mode`` in this
#: tuple, so that it vectorises; the order matters (a code >= LAND is on its way down).
MODES = (Mode.FLY, Mode.HOLD, Mode.LAND, Mode.LANDED)
FLY, HOLD, LAND, LANDED = range(len(MODES))


Floats = NDArray[np.float64]
Ints = NDArray[np.int_]
Bools = NDArray[np.bool_]


class GuardState(NamedTuple):
    mode: Ints  # (N,) int
    fresh_t: Floats  # (N,) time of the last fresh setpoint [s]
    commanded: Floats  # (N, 3) last setpoint flown [m]
    hold: Floats  # (N, 3) where a holding vehicle stays [m]
    stopped: Bools  # (N,) bool: kept at its last commanded point by the separation rule


def initial_guard(positions: Floats, t: float) -> GuardState:
    """Every vehicle flying, its lease fresh at ``t``, commanded where it is."""
    p = np.array(positions, dtype=float)
    return GuardState(np.full(len(p), FLY), np.full(len(p), float(t)), p.copy(), p.copy(),
                      np.zeros(len(p), dtype=bool))


def guard(state: GuardState, *, t: float, dt: float, wanted: Floats, fresh: Bools,
          measured: Floats, lo: Floats, hi: Floats, limits: Safety,
          estop: bool = False, land: Bools | None = None
          ) -> tuple[GuardState, Floats, list[tuple[int, int, int]]]:
    """One tick of the safety layer.

    Parameters
    ----------
    t, dt : float           The tick's time and length [s] (simulation or wall clock).
    wanted : (N, 3)         The newest setpoint of each vehicle's planner [m].
    fresh : (N,) bool       Whether ``wanted`` arrived since the last tick.
    measured : (N, 3)       Measured positions [m].
    lo, hi : (3,)           The flying region; the safe box is it minus ``limits.margin_m``.
    estop : bool            Emergency stop: land everyone.
    land : (N,) bool        Land these (one vehicle's command, feswarm.host.commands).

    Returns
    -------
    (state, setpoints (N, 3), changes [(vehicle, old mode, new mode)])
    """
    lo_s, hi_s = np.asarray(lo) + limits.margin_m, np.asarray(hi) - limits.margin_m
    if (not estop and land is None and fresh.all() and not state.mode.any()
            and np.isfinite(wanted).all()):
        # Every vehicle flying on a fresh setpoint (FLY is 0), the tick of nearly every
        # run: no lease runs out and no mode changes, so what is left of the general case
        # below is the clamp and the speed limit, the same operations on the same values.
        commanded = _limited(state.commanded, np.clip(wanted, lo_s, hi_s), limits, dt)
        commanded, stopped = separated(state.commanded, commanded, limits.min_separation_m,
                                       np.ones(len(commanded), dtype=bool))
        return (GuardState(state.mode, np.full(len(fresh), float(t)), commanded, state.hold,
                           stopped), commanded, [])
    return _guard(state, t=t, dt=dt, wanted=wanted, fresh=fresh, measured=measured, lo=lo,
                  lo_s=lo_s, hi_s=hi_s, limits=limits, estop=estop, land=land)


def _guard(state: GuardState, *, t: float, dt: float, wanted: Floats, fresh: Bools,
           measured: Floats, lo: Floats, lo_s: Floats, hi_s: Floats, limits: Safety,
           estop: bool, land: Bools | None = None
           ) -> tuple[GuardState, Floats, list[tuple[int, int, int]]]:
    """``guard``'s general case: any modes, any freshness, an emergency stop."""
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
    elif land is not None:
        mode[(mode < LAND) & land] = LAND
    target = np.where((mode == FLY)[:, None], wanted, hold)
    landing = mode >= LAND
    target = np.clip(target, lo_s, hi_s)
    floor = float(np.asarray(lo)[2])  # landing goes down to the region's floor itself
    if landing.any():
        # Straight down from where the commanded point is, at the landing speed.
        down = state.commanded[landing].copy()
        down[:, 2] = np.maximum(floor, down[:, 2] - limits.land_speed_mps * dt)
        target[landing] = down
    commanded = _limited(state.commanded, target, limits, dt)
    # A vehicle on its way down is never stopped: an emergency stop must land it.
    commanded, stopped = separated(state.commanded, commanded, limits.min_separation_m,
                                   ~landing)
    mode[(mode == LAND) & (commanded[:, 2] <= floor + 1e-9)] = LANDED
    changes = [(int(i), int(old[i]), int(mode[i])) for i in np.flatnonzero(mode != old)]
    return GuardState(mode, fresh_t, commanded, hold, stopped), commanded, changes


def grounded(state: GuardState, rows: list[int]) -> GuardState:
    """``rows`` are down by other means than the guard's landing (their motors were cut):
    LANDED, commanded where they are, never flown again unless revived."""
    mode = state.mode.copy()
    mode[rows] = LANDED
    return state._replace(mode=mode)


def revived(state: GuardState, row: int, position: Floats, t: float) -> GuardState:
    """Row ``row`` flies again from ``position`` (a spare, up in its slot), its lease fresh
    at ``t``: the speed limit then leads it from where it is, as at the start."""
    mode, fresh_t = state.mode.copy(), state.fresh_t.copy()
    commanded, hold, stopped = state.commanded.copy(), state.hold.copy(), state.stopped.copy()
    mode[row], fresh_t[row], stopped[row] = FLY, t, False
    commanded[row] = hold[row] = position
    return GuardState(mode, fresh_t, commanded, hold, stopped)


def _limited(commanded: Floats, target: Floats, limits: Safety, dt: float) -> Floats:
    """The commanded points moved towards ``target`` by at most ``max_speed_mps * dt``."""
    step = target - commanded
    norm = np.linalg.norm(step, axis=1)
    max_step = limits.max_speed_mps * dt
    scale = np.where(norm > max_step, max_step / np.maximum(norm, 1e-12), 1.0)
    return commanded + step * scale[:, None]


def separated(before: Floats, after: Floats, d: float, movable: Bools
              ) -> tuple[Floats, Bools]:
    """The commanded points ``after`` (N, 3), with ``movable`` vehicles kept at ``before``
    wherever their moves brought a pair closer than ``d``; returns (points, which were kept).

    Not a rule of the thesis, whose planners keep vehicles apart only when they are right:
    the last line against a planner, or a message, that steers one vehicle onto another.
    Of a pair below ``d`` that came closer, the vehicle that closed on the other's new point
    is kept (a hijacked one flying at a hovering one: only the hijacked one), or both if
    neither did alone. A pair that was already closer than ``d`` (started so, or pushed by a
    landing vehicle, which is never kept) may still part. Keeping one vehicle can bring
    another pair below ``d``: repeated until none is left, at most once per vehicle. So for
    every pair of movable vehicles, the distance after is at least min(d, the one before).
    """
    n = len(after)
    kept = np.zeros(n, dtype=bool)
    if d <= 0 or n < 2:
        return after, kept
    out = after
    for _ in range(n):
        i, j = _pairs_within(out, d)
        if not len(i):
            break
        now = np.linalg.norm(out[i] - out[j], axis=1)
        closer = now < np.linalg.norm(before[i] - before[j], axis=1)
        free_i, free_j = movable[i] & ~kept[i], movable[j] & ~kept[j]
        by_i = free_i & closer & (now < np.linalg.norm(before[i] - out[j], axis=1))
        by_j = free_j & closer & (now < np.linalg.norm(before[j] - out[i], axis=1))
        both = closer & ~by_i & ~by_j
        back = np.union1d(i[by_i | (both & free_i)], j[by_j | (both & free_j)])
        if not len(back):
            break
        if out is after:
            out = after.copy()
        out[back] = before[back]
        kept[back] = True
    return out, kept


def _pairs_within(p: Floats, d: float) -> tuple[Ints, Ints]:
    """Index arrays (i, j), i < j, of the pairs of points of ``p`` (N, 3) closer than d (a
    k-d tree: as fast as all pairs in numpy at N = 5, and faster from N = 34 on, measured)."""
    pairs = cKDTree(p).query_pairs(d, output_type="ndarray")
    return pairs[:, 0], pairs[:, 1]


def change_cause(old: int, new: int, *, estop: bool, end: bool = False) -> Cause:
    """Why ``guard`` moved a vehicle from mode code ``old`` to ``new``; ``end``: the run is
    over (``guard`` was called with ``estop`` to land everyone)."""
    if new == LAND and estop:
        return Cause.ESTOP
    if new == LAND and end:
        return Cause.END_OF_RUN
    return {(FLY, HOLD): Cause.LEASE_HOLD, (HOLD, LAND): Cause.LEASE_LAND,
            (HOLD, FLY): Cause.RESUMED, (LAND, LANDED): Cause.TOUCHDOWN}.get((old, new),
                                                                            Cause.OTHER)


def describe(cause: Cause, limits: Safety) -> str:
    """The words for a cause, for the log and the UAV's status key."""
    return {Cause.ESTOP: "emergency stop: landing",
            Cause.ESTOP_KILL: "emergency stop: motors cut",
            Cause.LEASE_HOLD: f"no fresh setpoint for {limits.hold_after_s} s: holding the "
                              "measured position",
            Cause.LEASE_LAND: f"no fresh setpoint for {limits.land_after_s} s: landing",
            Cause.RESUMED: "fresh setpoints again: flying",
            Cause.TOUCHDOWN: "landed",
            Cause.END_OF_RUN: "end of the run: landing",
            Cause.INTERRUPTED: "interrupted: landing",
            Cause.OPERATOR_LAND: "operator: landing",
            Cause.SWAP_OUT: "operator: landing, a spare takes its slot"}.get(cause,
                                                                             cause.value)
