"""The scale benchmark's scenarios, as TOML text: formation chains and coverage swarms of N.

Formation (issue 11): 2 masters and n followers on the Hamiltonian path m1 - f01 - ... - fn -
m2. The masters start at (-5, 0, 1) and (5, 0, 1) and move to (-5, 1, 1.2) and (5, -1, 1.2)
over 2 s; the followers start evenly spaced on x at y = 1, z = 0.8. With a path graph the
optimum (4.6) puts the followers evenly spaced on the segment between the masters, so
"equal spacing" and "zero error" are the same target. How long the chain takes to get there
is set by the slowest mode of PPGD (Algorithm 1): ``chain_duration_s`` iterates the ideal
map (plant y = u, Sec. 2) to find it, and adds a margin for the vehicles' lag.

Coverage (Sec. 4.2): agents on a jittered grid with 2 m between neighbours, in a square
region that grows with N (as bench/bench_coverage_traffic.py does), over a static demand: a
broad Gaussian over a uniform background, so that the swarm converges to one centroidal
Voronoi configuration and the centroid gap goes to zero.
"""

from __future__ import annotations

import math

import numpy as np

from feswarm.agents.trajectory import trajectory_point

TAU_S = 0.005
MU, NU = 0.4, 0.1
MASTERS = {"m1": ((-5.0, 0.0, 1.0), (-5.0, 1.0, 1.2)), "m2": ((5.0, 0.0, 1.0), (5.0, -1.0, 1.2))}
MASTERS_MOVE_S = 2.0
FOLLOWER_Y, FOLLOWER_Z = 1.0, 0.8
#: A follower within this of its optimum: neighbours' spacings then differ by at most twice
#: it, inside the 1 cm the benchmark asks for.
CHAIN_TARGET_M = 0.004
#: The vehicles lag their setpoints and fly the answer one tick late: the ideal map's settle
#: time, times this, plus a second.
CHAIN_LAG_FACTOR = 1.2


def _vec(v) -> str:
    return "[" + ", ".join(f"{float(x):.4f}" for x in v) + "]"


def follower_ids(n_followers: int) -> list[str]:
    width = max(2, len(str(n_followers)))
    return [f"f{i:0{width}d}" for i in range(1, n_followers + 1)]


def chain_initial(n_followers: int) -> np.ndarray:
    """Followers' starts (n, 3): evenly spaced on x between the masters, y = 1, z = 0.8."""
    x = -5.0 + 10.0 * np.arange(1, n_followers + 1) / (n_followers + 1)
    return np.column_stack([x, np.full_like(x, FOLLOWER_Y), np.full_like(x, FOLLOWER_Z)])


def chain_settle_ticks(n_followers: int, target_m: float = CHAIN_TARGET_M,
                       max_ticks: int = 200_000) -> int:
    """First tick from which every follower of the ideal chain stays within ``target_m`` of
    its optimum: PPGD's map z = y - mu (L^II y + L^IM w(t)) (Algorithm 1; the ball of radius
    nu and the region never bind here after the first steps) with the plant y = u."""
    y = chain_initial(n_followers)
    wp = {m: np.array([[0.0, *a], [MASTERS_MOVE_S, *b]]) for m, (a, b) in MASTERS.items()}
    end = np.array([MASTERS["m1"][1], MASTERS["m2"][1]])
    opt = end[0] + (end[1] - end[0]) * (np.arange(1, n_followers + 1) / (n_followers + 1))[:, None]
    for k in range(max_ticks):
        t = k * TAU_S
        m1 = trajectory_point(wp["m1"], t)
        m2 = trajectory_point(wp["m2"], t)
        left = np.vstack([m1, y[:-1]])
        right = np.vstack([y[1:], m2])
        grad = 2.0 * y - left - right  # (L^II y + L^IM w)_i on the path graph
        step = -MU * grad
        norm = np.linalg.norm(step, axis=1, keepdims=True)
        y = y + step * np.minimum(1.0, NU / np.maximum(norm, 1e-12))
        if t >= MASTERS_MOVE_S and np.max(np.linalg.norm(y - opt, axis=1)) < target_m:
            return k
    raise ValueError(f"chain of {n_followers} followers: not within {target_m} m of the "
                     f"optimum after {max_ticks} ticks")


def chain_duration_s(n_vehicles: int) -> float:
    """Simulated seconds for the chain of ``n_vehicles`` to reach equal spacing within 1 cm,
    rounded up to half a second."""
    settle = chain_settle_ticks(n_vehicles - 2) * TAU_S
    return math.ceil((settle * CHAIN_LAG_FACTOR + 1.0) * 2.0) / 2.0


def formation_chain(n_vehicles: int, duration_s: float, name: str) -> str:
    """The chain scenario of issue 11 with ``n_vehicles`` (2 masters, n - 2 followers)."""
    if n_vehicles < 3:
        raise ValueError(f"formation chain: {n_vehicles} vehicles; at least 3 (2 masters)")
    fids = follower_ids(n_vehicles - 2)
    lines = [f'name = "{name}"', 'kind = "formation"', f"duration_s = {duration_s}",
             'clock = "lockstep"', "",
             "[region]", "lo = [-6.0, -6.0, 0.0]", "hi = [6.0, 6.0, 3.0]", "",
             "[planner]", f"mu = {MU}", f"nu = {NU}", f"tau_s = {TAU_S}", "",
             "[timing]", "startup_timeout_s = 900.0", ""]
    for m, (a, b) in MASTERS.items():
        lines += ["[[vehicles]]", f'id = "{m}"', 'role = "master"', f"initial = {_vec(a)}",
                  f"trajectory = [[0.0, {_vec(a)[1:-1]}], [{MASTERS_MOVE_S}, {_vec(b)[1:-1]}]]",
                  ""]
    for f, p in zip(fids, chain_initial(len(fids))):
        lines += ["[[vehicles]]", f'id = "{f}"', 'role = "follower"', f"initial = {_vec(p)}", ""]
    chain = ["m1", *fids, "m2"]
    edges = ", ".join(f'["{a}", "{b}"]' for a, b in zip(chain, chain[1:]))
    lines += ["[graph]", f"edges = [{edges}]"]
    return "\n".join(lines) + "\n"


def chain_order(n_vehicles: int) -> list[str]:
    return ["m1", *follower_ids(n_vehicles - 2), "m2"]


def coverage_layout(n_agents: int, dims: int) -> tuple[float, np.ndarray]:
    """Half the region's side [m] and the agents' starts (n, 3): a grid of 2 m cells
    (columns of the 2D grid alternate between two heights in 3D), jittered by up to 0.3 m,
    the same jitter for the same N."""
    side = math.ceil(math.sqrt(n_agents))
    half = float(side)
    rng = np.random.default_rng(n_agents)
    pts = []
    for k in range(n_agents):
        i, j = divmod(k, side)
        x = -half + 1.0 + 2.0 * i + rng.uniform(-0.3, 0.3)
        y = -half + 1.0 + 2.0 * j + rng.uniform(-0.3, 0.3)
        z = 1.0 if dims == 2 else (0.7 if (i + j) % 2 else 1.3)
        pts.append((x, y, z))
    return half, np.array(pts)


def coverage_swarm(n_agents: int, dims: int, duration_s: float, name: str) -> str:
    """N agents covering a static Gaussian-plus-uniform demand in a region of 2 m per agent
    along x and y (z in [0, 2] m)."""
    half, pts = coverage_layout(n_agents, dims)
    uniform = 0.01 if dims == 2 else 0.005  # per m^2 / m^3; the Gaussian has mass 1
    lines = [f'name = "{name}"', 'kind = "coverage"', f"duration_s = {duration_s}",
             'clock = "lockstep"', "",
             "[region]", f"lo = [{-half}, {-half}, 0.0]", f"hi = [{half}, {half}, 2.0]", "",
             "[planner]", f"nu = {NU}", f"tau_s = {TAU_S}", "",
             "[coverage]", f"dims = {dims}", "altitude_m = 1.0",
             f"tile_m = {0.5 if dims == 2 else 1.0}", "r0_m = 1.0",
             f"eval_period_s = {max(0.1, duration_s / 50):.2f}", "",
             "[timing]", "startup_timeout_s = 900.0", "",
             "[density]", f"uniform = {uniform}", "", "[[density.components]]",
             "weight = 1.0",
             f"keyframes = [{{ t = 0.0, mean = [0.0, 0.0, 1.0], std = [{half * 0.6:.3f}, "
             f"{half * 0.5:.3f}, 0.6] }}]", ""]
    for k, p in enumerate(pts, 1):
        lines += ["[[vehicles]]", f'id = "u{k:02d}"', f"initial = {_vec(p)}", ""]
    return "\n".join(lines) + "\n"
