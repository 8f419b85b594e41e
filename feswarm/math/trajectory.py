"""Master trajectories: the exogenous disturbance w(t) of the formation game (Sec. 5.3)."""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray


def trajectory_point(waypoints: NDArray[Any], t: float, *, smooth: bool = True) -> NDArray[Any]:
    """Position at time ``t`` along (t, x, y, z) keyframes ``waypoints`` (K, 4).

    Before the first keyframe the first position holds, after the last the last one does
    (the master has stopped). ``smooth`` blends each segment with 3s^2 - 2s^3 so the velocity
    is zero at every keyframe; otherwise the interpolation is linear.
    """
    wp = np.asarray(waypoints, dtype=float)
    times = wp[:, 0]
    if t <= times[0]:
        return wp[0, 1:].copy()
    if t >= times[-1]:
        return wp[-1, 1:].copy()
    k = int(np.searchsorted(times, t, side="right")) - 1
    s = (t - times[k]) / (times[k + 1] - times[k])
    if smooth:
        s = s * s * (3.0 - 2.0 * s)
    return cast(NDArray[Any], (1.0 - s) * wp[k, 1:] + s * wp[k + 1, 1:])


def trajectory_point_floats(waypoints: Sequence[Sequence[float]], t: float, *,
                            smooth: bool = True) -> tuple[float, ...]:
    """``trajectory_point`` on plain floats, ``waypoints`` as (t, x, y, z) rows: what a
    master's agent runs every step (the numpy version is the reference; they agree exactly,
    elementwise the same operations)."""
    if t <= waypoints[0][0]:
        return tuple(waypoints[0][1:])
    if t >= waypoints[-1][0]:
        return tuple(waypoints[-1][1:])
    k = bisect.bisect_right([w[0] for w in waypoints], t) - 1
    a, b = waypoints[k], waypoints[k + 1]
    s = (t - a[0]) / (b[0] - a[0])
    if smooth:
        s = s * s * (3.0 - 2.0 * s)
    return tuple((1.0 - s) * a[j] + s * b[j] for j in range(1, len(a)))
