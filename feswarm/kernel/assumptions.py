"""The game's assumptions for one scenario, as certificate checks (feswarm.kernel.certificate).

Formation (Sec. 4.1): the graph's structure (Assumption 6, Lemma 8), the step size against
Lemma 9's bound, the optimum (4.6) inside the region and its vehicles no closer than the
safety layer's separation along the masters' whole trajectories, and PPGD's contraction per
step. Coverage (Sec. 4.2): the region, the demand's mass inside
it, and Algorithm 2's first sensing radius. Pure functions of the scenario.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from feswarm.kernel.certificate import Check, Part
from feswarm.kernel.demand import component_at
from feswarm.kernel.scenario import Scenario
from feswarm.math.graph import components, laplacian_blocks, on_master_path
from feswarm.math.optimum import optimal_formation
from feswarm.math.trajectory import trajectory_point

#: Master trajectories are sampled this often for the optimum's check [s].
SAMPLE_S = 0.01
#: Below this share of the demand's mass inside the coverage space, the agents chase a
#: demand they cannot reach and pile up on the region's faces.
MIN_DEMAND_INSIDE = 0.5

Floats = NDArray[np.float64]


def lemma9_bound(sc: Scenario) -> float:
    """Lemma 9's step-size bound 2 / lambda_max(L^II) of a formation."""
    l_ii, _ = laplacian_blocks(sc.followers, sc.masters, list(sc.graph.edges))
    return 2.0 / float(np.linalg.eigvalsh(l_ii)[-1])


def game_checks(sc: Scenario) -> list[Check]:
    return formation_checks(sc) if sc.kind == "formation" else coverage_checks(sc)


def master_positions(sc: Scenario, times: Floats) -> Floats:
    """w(t) (T, M, 3): the masters where their trajectories put them (the initial position
    for a master without one, as its agent holds it)."""
    out = np.empty((len(times), len(sc.masters), 3))
    for m, ident in enumerate(sc.masters):
        v = sc.vehicle(ident)
        for k, t in enumerate(times):
            out[k, m] = (trajectory_point(np.array(v.trajectory), t, smooth=v.interp == "smooth")
                         if v.trajectory else np.array(v.initial))
    return out


def depth_in_box(p: Floats, lo: Floats, hi: Floats) -> Floats:
    """How far each point (..., 3) is inside the box [m]; negative outside."""
    depth: Floats = np.minimum(p - lo, hi - p).min(axis=-1)
    return depth


def deepest_exit(p: Floats, names: list[str], times: Floats, lo: Floats, hi: Floats,
                 what: str) -> Check:
    """(4.6)'s region check of positions ``p`` (T, K, 3) over ``times``: the least depth
    inside [lo, hi], and who and when."""
    depth = depth_in_box(p, lo, hi)
    k, n = np.unravel_index(int(np.argmin(depth)), depth.shape)
    return Check(part="formation", assumption="(4.6), U = FR", relation=">=", limit=0.0,
                 unit="m", what=what, value=float(depth[k, n]),
                 detail=f"closest: {names[n]} at t = {times[k]:.2f} s, "
                 f"{np.round(p[k, n], 3).tolist()}")


def closest_pair(p: Floats, names: list[str], times: Floats, limit: float) -> Check:
    """The safety layer's separation rule against the optimum: the least distance between
    two vehicles of ``p`` (T, K, 3) over ``times``, and who and when. Below
    ``min_separation_m`` the rule keeps stopping the vehicles short of the optimum, and the
    formation cannot converge however long it flies."""
    sq = np.einsum("tkd,tkd->tk", p, p)
    d2 = sq[:, :, None] + sq[:, None, :] - 2.0 * np.einsum("tkd,tjd->tkj", p, p)
    i, j = np.triu_indices(p.shape[1], 1)
    pair = np.maximum(d2[:, i, j], 0.0)  # round-off can make a zero slightly negative
    k, n = np.unravel_index(int(np.argmin(pair)), pair.shape)
    return Check(part="formation", assumption="(4.6), separation rule", relation=">=",
                 limit=limit, unit="m", value=float(np.sqrt(pair[k, n])),
                 what="the vehicles at the optimum no closer than the safety layer's "
                      "min_separation_m, along the masters' trajectories (closest pair)",
                 detail=f"closest: {names[i[n]]} and {names[j[n]]} at t = {times[k]:.2f} s")


def formation_checks(sc: Scenario) -> list[Check]:
    f: Part = "formation"
    followers, masters, edges = sc.followers, sc.masters, list(sc.graph.edges)
    out: list[Check] = []
    g_i = components(followers, edges)
    out.append(Check(part=f, assumption="Assumption 6 (i)", relation="<=", limit=1,
                     what="the followers' graph G_I is connected (its components)",
                     value=len(g_i), detail="" if len(g_i) == 1 else
                     "components: " + "; ".join(", ".join(c) for c in g_i)))
    g = components(sc.ids, edges)
    out.append(Check(part=f, assumption="Assumption 6 (i)", relation="<=", limit=1,
                     what="the graph G is connected (its components)", value=len(g),
                     detail="" if len(g) == 1 else
                     "components: " + "; ".join(", ".join(c) for c in g)))
    off = [i for i in followers if not on_master_path(i, masters, edges)]
    out.append(Check(part=f, assumption="Assumption 6 (ii)", relation="<=", limit=0,
                     what="followers on no path between two masters", value=len(off),
                     detail=", ".join(off)))
    l_ii, l_mi = laplacian_blocks(followers, masters, edges)
    eig = np.linalg.eigvalsh(l_ii)
    out.append(Check(part=f, assumption="Lemma 8", relation=">", limit=0.0,
                     what="L^II is invertible: its smallest eigenvalue", value=float(eig[0]),
                     detail="" if eig[0] > 1e-9 else
                     "a group of followers has no path to any master: (4.6) has no unique "
                     "solution"))
    if eig[0] <= 1e-9:
        return out
    lam_max, mu = float(eig[-1]), sc.planner.mu
    out.append(Check(part=f, assumption="Lemma 9", relation="<", limit=2.0 / lam_max,
                     what="the step size mu below 2 / lambda_max(L^II)", value=mu,
                     detail=f"lambda_max(L^II) = {lam_max:.4g}, lambda_min = {eig[0]:.4g}"))
    rho = float(np.max(np.abs(1.0 - mu * eig)))
    steps = math.log(1e-3) / math.log(rho) if 0 < rho < 1 else math.inf
    out.append(Check(part=f, assumption="Lemma 9", relation="info", unit="",
                     what="contraction factor per step, max |1 - mu lambda_i(L^II)|",
                     value=rho, detail=f"the error shrinks 1000-fold in {steps:.0f} steps "
                     f"= {steps * sc.planner.tau_s:.3g} s at tau = {sc.planner.tau_s} s, "
                     "away from the step bound nu" if math.isfinite(steps) else
                     "no contraction: PPGD does not converge"))
    safe_lo = np.array(sc.region.lo) + sc.safety.margin_m
    safe_hi = np.array(sc.region.hi) - sc.safety.margin_m
    times = np.arange(0.0, sc.t_max_s + SAMPLE_S, SAMPLE_S)
    w = master_positions(sc, times)
    out.append(deepest_exit(w, masters, times, safe_lo, safe_hi,
                            "the masters inside the region minus the safety margin, along "
                            "their trajectories (depth)"))
    z = optimal_formation(l_ii, l_mi, w)
    out.append(deepest_exit(z, followers, times, safe_lo, safe_hi,
                            "the optimum inside the region minus the safety margin, along "
                            "the masters' trajectories (depth)"))
    if sc.safety.min_separation_m > 0 and len(sc.ids) > 1:
        out.append(closest_pair(np.concatenate([w, z], axis=1), [*masters, *followers], times,
                                sc.safety.min_separation_m))
    return out


def demand_inside(sc: Scenario, t: float, *, samples: int = 20000) -> float:
    """The share of the demand's mass at time ``t`` inside the coverage space: the
    Gaussians' by a fixed-seed Monte Carlo estimate (error ~ 0.004), the uniform
    background's wholly."""
    d = sc.coverage.dims
    lo, hi = np.array(sc.region.lo)[:d], np.array(sc.region.hi)[:d]
    rng = np.random.default_rng(0)
    total = inside = sc.density.uniform * float(np.prod(hi - lo))
    for comp in sc.density.components:
        mean, cov = component_at(comp.keyframes, t)
        pts = rng.multivariate_normal(mean[:d], cov[:d, :d], size=samples)
        share = float(np.mean(np.all((pts >= lo) & (pts <= hi), axis=1)))
        total += comp.weight
        inside += comp.weight * share
    return inside / total


def coverage_checks(sc: Scenario) -> list[Check]:
    c: Part = "coverage"
    d = sc.coverage.dims
    lo = np.array(sc.region.lo)[:d] + sc.safety.margin_m
    hi = np.array(sc.region.hi)[:d] - sc.safety.margin_m
    out = [Check(part=c, assumption="Sec. 4.2, U = FR", relation=">", limit=0.0, unit="m",
                 what=f"the coverage space ({d}D region minus the margin): its smallest side",
                 value=float(np.min(hi - lo)))]
    times = sorted({0.0, sc.duration_s, *(k.t for comp in sc.density.components
                                          for k in comp.keyframes if k.t <= sc.duration_s)})
    shares = [demand_inside(sc, t) for t in times]
    k = int(np.argmin(shares))
    out.append(Check(part=c, assumption="Sec. 4.2, rho on FR", relation=">=",
                     limit=MIN_DEMAND_INSIDE, what="the demand's mass inside the coverage "
                     "space (share, at its least)", value=shares[k],
                     detail=f"at t = {times[k]:g} s; measured at {len(times)} keyframe times"))
    diameter = float(np.linalg.norm(np.array(sc.region.hi)[:d] - np.array(sc.region.lo)[:d]))
    out.append(Check(part=c, assumption="Algorithm 2", relation="<=", limit=diameter, unit="m",
                     what="the first sensing radius r0 within the space's diameter",
                     value=sc.coverage.r0_m, detail="beyond it every agent senses every "
                     "other from the start: the radius never adjusts"))
    pts = np.array([v.initial[:d] for v in sc.vehicles])
    if len(pts) > 1:
        gaps = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        np.fill_diagonal(gaps, np.inf)
        out.append(Check(part=c, assumption="Algorithm 2", relation="info", unit="m",
                         what="the initial nearest-neighbour distance, largest over agents "
                         "(a first ball smaller than half of it senses no neighbour)",
                         value=float(gaps.min(axis=1).max()),
                         detail=f"r0 = {sc.coverage.r0_m} m"))
    return out
