"""The thesis' performance measure (Sec. 5.2), computed centrally for evaluation only.

Tracking error of follower i at sample k: ||y_i^k - h(u_bar_i^k, w^k)||, with h the optimal
formation (4.6) for the *measured* master positions w^k. Pure functions over arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from feswarm.kernel.scenario import Scenario
from feswarm.math.graph import laplacian_blocks
from feswarm.math.optimum import optimal_formation

SETTLE_TOL_M = 0.01  # "within 1 cm", the issue's and the thesis' notion of converged


def tracking_errors(sc: Scenario, y: NDArray) -> tuple[NDArray, NDArray]:
    """Errors (T, N) of the followers and the optimal formation (T, N, 3).

    ``y`` (T, V, 3) holds every vehicle's measured position, vehicles in scenario order.
    """
    index = {v: k for k, v in enumerate(sc.ids)}
    fol = [index[f] for f in sc.followers]
    mas = [index[m] for m in sc.masters]
    l_ii, l_mi = laplacian_blocks(sc.followers, sc.masters, sc.graph.edges)
    h = optimal_formation(l_ii, l_mi, y[:, mas])
    return np.linalg.norm(y[:, fol] - h, axis=-1), h


def settle_time(t: NDArray, err: NDArray, t_from: float, tol: float = SETTLE_TOL_M) -> float | None:
    """Time after ``t_from`` until ``err`` (T,) stays within ``tol`` for good; None if the
    last sample is still outside it."""
    after = t >= t_from - 1e-9
    if not np.any(after):
        return None
    ta, ea = t[after], err[after]
    bad = np.flatnonzero(ea > tol)
    if bad.size == 0:
        return 0.0
    if bad[-1] == ea.size - 1:
        return None
    return float(ta[bad[-1] + 1] - t_from)


def formation_summary(sc: Scenario, t: NDArray, y: NDArray) -> tuple[dict, NDArray]:
    """The numbers of the results contract, and the (T, N) error series they come from."""
    err, _ = tracking_errors(sc, y)
    worst = err.max(axis=1)
    t_max = sc.t_max_s
    settle = settle_time(t, worst, t_max)
    after_settle = t >= t_max + (settle if settle is not None else np.inf)
    per = {}
    moving = t <= t_max
    # Tracking a moving optimum, without the start-up transient from the initial positions:
    # the second half of the masters' motion.
    tracking = moving & (t >= t_max / 2)
    for n, f in enumerate(sc.followers):
        per[f] = {
            "final_error_m": float(err[-1, n]),
            "settle_time_s": settle_time(t, err[:, n], t_max),
            "peak_error_while_masters_move_m": float(err[moving, n].max()) if moving.any()
            else None,
            "peak_tracking_error_m": float(err[tracking, n].max()) if tracking.any() else None,
        }
    summary = {
        "final_error_m": float(worst[-1]),
        "max_error_after_settle_m": float(worst[after_settle].max()) if after_settle.any()
        else None,
        "settle_time_s": settle,
        "per_follower": per,
    }
    return summary, err
