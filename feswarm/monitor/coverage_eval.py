"""The thesis' measure for coverage (Sec. 5.4), computed centrally for evaluation only.

The ground truth h(u_bar^k) is ten centralized Lloyd updates of the current outputs y^k
(every agent moved to the centroid of its full-knowledge Voronoi cell, ten times); the
tracking error of agent i is ||y_i^k - h_i(u_bar^k)||. Also the coverage cost H(y^k) (4.7)
and the centroid gap (distance from each agent to the centroid of its true cell). Pure
functions over arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from feswarm.kernel.demand import density_at
from feswarm.kernel.scenario import Scenario
from feswarm.math.density import GaussianMixture, cell_moments
from feswarm.math.voronoi import voronoi_cell
from feswarm.monitor.evaluation import settle_time

#: Closer than this to a vehicle's point, another vehicle is taken to be at it.
COINCIDENT_M = 1e-6


def cells(y: NDArray, lo: NDArray, hi: NDArray) -> list[NDArray]:
    """Every agent's Voronoi cell (vertices) inside [lo, hi], with full knowledge. A vehicle
    measured outside the region has the cell of its nearest point of the region, as its
    agent computes it (feswarm.agents.coverage.adjustable_radius_cell): a generator outside
    the box has no cell of its own, and the evaluation crashed on one. Vehicles at one
    point (a lie, or a collision) share that point's cell: the partition is undefined
    there, and the evaluation must not die of a row that the run survived."""
    inside = np.clip(y, lo, hi)
    out = []
    for i in range(len(y)):
        others = np.delete(y, i, axis=0)
        apart = np.linalg.norm(others - inside[i], axis=1) > COINCIDENT_M
        out.append(voronoi_cell(inside[i], others[apart], lo, hi))
    return out


def centroids_and_cost(y: NDArray, rho: GaussianMixture, lo: NDArray,
                       hi: NDArray) -> tuple[NDArray, float]:
    r"""Centroids C_{V_i} (N, d) of the Voronoi cells of ``y`` and the cost (4.7)

    .. math:: H(y) = \sum_i \int_{V_i} \|y_i - q\|^2 \rho(q) dq
                   = \sum_i (\mathrm{tr} M^{(2)}_i - 2 y_i \cdot M^{(1)}_i + \|y_i\|^2 M^{(0)}_i).

    A cell without demand keeps its generator as centroid (it does not move under Lloyd).
    """
    out = np.empty_like(y)
    cost = 0.0
    for i, cell in enumerate(cells(y, lo, hi)):
        m = cell_moments(cell, rho)
        out[i] = m.centroid if m.mass > 0 else y[i]
        cost += float(np.trace(m.second) - 2 * y[i] @ m.first + y[i] @ y[i] * m.mass)
    return out, cost


def lloyd_truth(y: NDArray, rho: GaussianMixture, lo: NDArray, hi: NDArray,
                updates: int) -> NDArray:
    """h(u_bar^k): ``updates`` centralized Lloyd updates starting from ``y`` (Sec. 5.4)."""
    z = np.array(y, dtype=float)
    for _ in range(updates):
        z, _ = centroids_and_cost(z, rho, lo, hi)
    return z


def coverage_space(sc: Scenario) -> tuple[NDArray, NDArray]:
    d = sc.coverage.dims
    return np.array(sc.region.lo)[:d], np.array(sc.region.hi)[:d]


def eval_indices(t: NDArray, period: float) -> NDArray:
    """Samples to evaluate: one per ``period`` seconds of the run, and always the last."""
    if len(t) == 0:
        return np.zeros(0, dtype=int)
    slot = np.floor(t / period + 1e-9).astype(int)
    first = np.flatnonzero(np.diff(slot, prepend=-1) != 0)
    return np.union1d(first, [len(t) - 1])


def coverage_series(sc: Scenario, t: NDArray, y: NDArray,
                    alive: NDArray | None = None) -> dict[str, NDArray]:
    """At the evaluated samples: errors (S, N), truth (S, N, d), cost (S,), gap (S, N).

    ``alive`` (T, N) says whose agent was alive at each sample: a vehicle whose agent is
    gone no longer covers (the plant holds and lands it), so the truth, the cost and the
    gap are those of the survivors' partition, and the lost one's entries are NaN.
    """
    lo, hi = coverage_space(sc)
    d = sc.coverage.dims
    n_v = y.shape[1]
    alive = np.ones((len(t), n_v), dtype=bool) if alive is None else alive
    idx = eval_indices(t, sc.coverage.eval_period_s)
    err = np.full((len(idx), n_v), np.nan)
    truth = np.full((len(idx), n_v, d), np.nan)
    cost = np.empty(len(idx))
    gap = np.full((len(idx), n_v), np.nan)
    for n, k in enumerate(idx):
        rho = density_at(sc.density, float(t[k]), d)
        on = np.flatnonzero(alive[k])
        yk = y[k][on, :d]
        c, cost[n] = centroids_and_cost(yk, rho, lo, hi)
        gap[n, on] = np.linalg.norm(yk - c, axis=1)
        truth[n, on] = lloyd_truth(c, rho, lo, hi, sc.coverage.truth_lloyd_updates - 1)
        err[n, on] = np.linalg.norm(yk - truth[n, on], axis=1)
    return {"index": idx, "t": t[idx], "error": err, "truth": truth, "cost": cost,
            "gap": gap, "alive": alive[idx]}


def _lost_at(t: NDArray, alive: NDArray) -> float | None:
    """When an agent alive at the start was first seen gone, if ever."""
    gone = np.flatnonzero(~alive)
    return float(t[gone[0]]) if gone.size else None


def coverage_summary(sc: Scenario, series: dict[str, NDArray]) -> dict:
    """The numbers of the results contract, from ``coverage_series``; the final numbers are
    over the agents alive at the end."""
    t, err = series["t"], series["error"]
    worst = np.nanmax(err, axis=1)
    t_max = sc.t_max_s
    settle = settle_time(t, worst, t_max)
    after = t >= t_max + (settle if settle is not None else np.inf)
    rho_end = density_at(sc.density, float(t[-1]), sc.coverage.dims)
    per = {}
    for n, v in enumerate(sc.vehicles):
        on = series["alive"][:, n]
        per[v.id] = {
            "final_error_m": float(err[-1, n]) if on[-1] else None,
            "settle_time_s": settle_time(t[on], err[on, n], t_max) if on[-1] else None,
            "final_centroid_gap_m": float(series["gap"][-1, n]) if on[-1] else None,
            "lost_at_s": _lost_at(t, on)}
    return {
        "final_error_m": float(worst[-1]),
        "max_error_after_settle_m": float(worst[after].max()) if after.any() else None,
        "settle_time_s": settle,
        "final_cost": float(series["cost"][-1]),
        "centroid_gap_m": float(np.nanmax(series["gap"][-1])),
        "dims": sc.coverage.dims,
        "agents_alive_at_end": [v.id for n, v in enumerate(sc.vehicles)
                                if series["alive"][-1, n]],
        "final_density": {"weights": rho_end.weights.tolist(),
                          "means": rho_end.means.tolist(), "covs": rho_end.covs.tolist(),
                          "uniform": float(rho_end.uniform)},
        "per_agent": per,
    }
