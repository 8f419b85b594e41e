"""The checks of a decoded scenario beyond its types: the geometry, the vehicles, the
faults, and what a formation or a coverage scenario needs. Each raises ScenarioError
naming the field in msgspec's notation (``vehicles[2].initial``)."""

from __future__ import annotations

import numpy as np

from feswarm.faults.spec import Fail, check_fault
from feswarm.kernel.config import ScenarioError
from feswarm.kernel.region import Box
from feswarm.kernel.scenario_schema import Scenario
from feswarm.math.graph import laplacian_blocks


def check_scenario(sc: Scenario, where: str, *, assumptions: bool = True) -> None:
    """Every field and the geometry; ``assumptions`` False leaves out the two checks that
    the pre-flight certificate (``feswarm check``, feswarm.kernel.assumptions) reports as
    assumptions of the theory instead: the masters' keyframes inside the region minus the
    margin, and L^II invertible."""
    def fail(field: str, why: str) -> None:
        raise ScenarioError(f"{where}: `{field}`: {why}")

    safe = _check_limits(sc, fail)
    _check_vehicles(sc, safe, fail, assumptions=assumptions)
    for i, f in enumerate(sc.faults):
        check_fault(sc, f, f"faults[{i}]", fail)
    if sc.kind == "coverage":
        _check_coverage(sc, fail)
    else:
        _check_formation(sc, fail, assumptions=assumptions)


def _check_limits(sc: Scenario, fail: Fail) -> Box:
    """The region, the safety layer's times and the planner's step bound; the region
    minus the safety margin, where every vehicle starts."""
    try:
        box = sc.box
        safe = box.shrunk(sc.safety.margin_m)
    except ValueError as e:
        fail("region", str(e))
        raise  # fail raises; this tells a reader and the type checker so
    lim = sc.safety
    if lim.land_after_s <= lim.hold_after_s:
        fail("safety.land_after_s", f"{lim.land_after_s} s is not after hold_after_s "
             f"({lim.hold_after_s} s): a vehicle must hold before it lands")
    if sc.planner.nu > float(np.min(box.hi - box.lo)):
        fail("planner.nu", f"{sc.planner.nu} m is larger than the region's smallest side "
             f"({float(np.min(box.hi - box.lo))} m)")
    return safe


def _check_vehicles(sc: Scenario, safe: Box, fail: Fail, *, assumptions: bool) -> None:
    """Unique ids, starts inside ``safe`` and apart, masters' keyframes in time order (and
    inside ``safe``: an assumption)."""
    seen: set[str] = set()
    for i, v in enumerate(sc.vehicles):
        if v.id in seen:
            fail(f"vehicles[{i}].id", f"duplicate id `{v.id}`")
        seen.add(v.id)
        if not safe.contains(np.array(v.initial)):
            fail(f"vehicles[{i}].initial", f"{list(v.initial)} is outside the region minus "
                 f"the safety margin, {safe}")
        if v.role == "follower" and v.trajectory:
            fail(f"vehicles[{i}].trajectory", "only masters follow a trajectory")
        times = [w[0] for w in v.trajectory]
        if any(b <= a for a, b in zip(times, times[1:])):
            fail(f"vehicles[{i}].trajectory", "waypoint times must increase strictly")
        for j, w in enumerate(v.trajectory if assumptions else []):
            if not safe.contains(np.array(w[1:])):
                fail(f"vehicles[{i}].trajectory[{j}]",
                     f"{list(w[1:])} is outside the region minus the safety margin, {safe}")
    min_sep = sc.safety.min_separation_m
    initial = np.array([v.initial for v in sc.vehicles], dtype=float)
    for i in range(len(initial)):
        for j in range(i):
            gap = float(np.linalg.norm(initial[i] - initial[j]))
            if gap < min_sep:
                fail(f"vehicles[{i}].initial", f"{gap:.3f} m from vehicles[{j}]: closer than "
                     f"safety.min_separation_m ({min_sep} m)")


def _check_formation(sc: Scenario, fail: Fail, *, assumptions: bool) -> None:
    """Sec. 4.1.1: two masters or more, a follower, a graph over the vehicles; L^II
    invertible (an assumption)."""
    if len(sc.masters) < 2:
        fail("vehicles", "formation needs at least two masters (Sec. 4.1.1: M >= 2)")
    if not sc.followers:
        fail("vehicles", "formation needs at least one follower")
    ids = set(sc.ids)
    for k, (a, b) in enumerate(sc.graph.edges):
        for end in (a, b):
            if end not in ids:
                fail(f"graph.edges[{k}]", f"unknown vehicle `{end}`")
        if a == b:
            fail(f"graph.edges[{k}]", f"self-loop on `{a}`")
    if not assumptions:
        return
    # L^II must be invertible (Lemma 8): every group of followers connected to some master.
    l_ii, _ = laplacian_blocks(sc.followers, sc.masters, sc.graph.edges)
    if np.linalg.matrix_rank(l_ii) < len(sc.followers):
        fail("graph.edges", "some follower has no path to a master: L^II is singular, "
             "the optimal formation (4.6) is not unique")


def _check_coverage(sc: Scenario, fail: Fail) -> None:
    """Sec. 4.2: followers only, no graph, a demand, starts with distinct Voronoi cells."""
    if sc.masters:
        fail(f"vehicles[{sc.ids.index(sc.masters[0])}].role",
             "coverage has no masters: every vehicle is a follower")
    if sc.graph.edges:
        fail("graph.edges", "coverage finds its neighbours by sensing, not from a graph")
    if not sc.density.components and sc.density.uniform == 0.0:
        fail("density", "no demand: give components, a uniform background, or both")
    for c, comp in enumerate(sc.density.components):
        if not comp.keyframes:
            fail(f"density.components[{c}].keyframes", "at least one keyframe")
        times = [k.t for k in comp.keyframes]
        if any(b <= a for a, b in zip(times, times[1:])):
            fail(f"density.components[{c}].keyframes", "keyframe times must increase strictly")
    lo, hi = sc.region.lo, sc.region.hi
    if sc.coverage.dims == 2 and not lo[2] <= sc.coverage.altitude_m <= hi[2]:
        fail("coverage.altitude_m", f"{sc.coverage.altitude_m} is outside the region's "
             f"z range [{lo[2]}, {hi[2]}]")
    d = sc.coverage.dims
    pts = np.array([v.initial[:d] for v in sc.vehicles])
    for i in range(len(pts)):
        for j in range(i):
            if np.linalg.norm(pts[i] - pts[j]) < 1e-3:
                fail(f"vehicles[{i}].initial", f"within 1 mm of vehicles[{j}] in the "
                     f"{d}D coverage space: their Voronoi cells are undefined")

