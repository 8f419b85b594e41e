"""The scale benchmark's scenarios, as TOML text: formation chains and coverage swarms of N.

Formation (issue 11): 2 masters and n followers on the Hamiltonian path m1 - f01 - ... - fn -
m2, in the region [-6, 6]^2 x [0, 3], mu = 0.4, nu = 0.1, tau = 5 ms. The masters start at
(-5, 0, 1) and (5, 0, 1) and move to (-5, 1, 1.2) and (5, -1, 1.2) over 2 s. On a path graph
the optimum (4.6) puts the followers evenly spaced on the segment between the masters, so
"equal spacing" and "zero error" are one target.

The followers start on the final optimum (evenly spaced on x, on the masters' final
segment), not at y = 1, z = 0.8 as in the issue's cost table. The chain's slowest mode
decays at about 4/s * mu * lambda_min(L^II) (``chain_settle_ticks``), and lambda_min of the
path is 2 - 2 cos(pi / (n + 1)): from y = 1, z = 0.8 the 18-vehicle chain needs about 150 s
to come within 1 cm and the 34- and 66-vehicle chains more than 200 s. From the final
optimum only what the masters' motion stirs up has to settle: 6 s (5 vehicles) to 46 s
(66), which ``chain_duration_s`` finds by simulating that model.

Coverage (Sec. 4.2): agents on a jittered grid with 2 m between neighbours, in a square
region that grows with N (as bench/bench_coverage_traffic.py does), over a static demand: a
broad Gaussian over a uniform background, so that the swarm converges to one centroidal
Voronoi configuration and the centroid gap goes to zero.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from feswarm.math.trajectory import trajectory_point

TAU_S = 0.005
MU, NU = 0.4, 0.1
MASTERS = {"m1": ((-5.0, 0.0, 1.0), (-5.0, 1.0, 1.2)), "m2": ((5.0, 0.0, 1.0), (5.0, -1.0, 1.2))}
MASTERS_MOVE_S = 2.0
#: A follower within this of its optimum: neighbours' spacings then differ by at most twice
#: it, inside the 1 cm the benchmark asks for.
CHAIN_TARGET_M = 0.004
#: How fast a vehicle closes on its setpoint, 1/s (chain_settle_ticks). Measured: 10
#: vehicles, starting on the final optimum, reached 4 mm at 12 s, the error's tail decaying
#: at 0.22/s = VEHICLE_RATE * mu * lambda_min(L^II) with 4.5/s; the model's 4/s keeps a
#: margin.
VEHICLE_RATE = 4.0
CHAIN_MARGIN_S = 1.0


def _vec(v) -> str:
    return "[" + ", ".join(f"{float(x):.4f}" for x in v) + "]"


def follower_ids(n_followers: int) -> list[str]:
    width = max(2, len(str(n_followers)))
    return [f"f{i:0{width}d}" for i in range(1, n_followers + 1)]


def chain_optimum(n_followers: int) -> np.ndarray:
    """The optimum (4.6) once the masters have stopped (n, 3): on a path graph, the
    followers evenly spaced on the segment between the masters' final positions."""
    a, b = (np.array(MASTERS[m][1]) for m in ("m1", "m2"))
    return a + (b - a) * (np.arange(1, n_followers + 1) / (n_followers + 1))[:, None]


def chain_initial(n_followers: int) -> np.ndarray:
    """Followers' starts (n, 3): on the final optimum, evenly spaced on x between the
    masters; the masters' motion pulls them off it and they settle back."""
    return chain_optimum(n_followers)


@cache
def chain_settle_ticks(n_followers: int, target_m: float = CHAIN_TARGET_M,
                       max_ticks: int = 100_000) -> int:
    """First tick after the masters stop at which every follower of the modelled chain is
    within ``target_m`` of its optimum.

    The model: each tick a follower runs PPGD (Algorithm 1), z = Pi_ball(nu)(y - mu (L^II y
    + L^IM w(t)))_i, and its vehicle closes on the setpoint at a rate of VEHICLE_RATE
    (dy/dt = VEHICLE_RATE (z - y), the LQR-flown quadcopter seen from the planner). The
    slowest mode then decays at VEHICLE_RATE * mu * lambda_min(L^II), per second rather
    than per tick: a long chain settles in tens of seconds, not in a few hundred ticks."""
    y = chain_initial(n_followers)
    wp = {m: np.array([[0.0, *a], [MASTERS_MOVE_S, *b]]) for m, (a, b) in MASTERS.items()}
    opt = chain_optimum(n_followers)
    for k in range(max_ticks):
        t = k * TAU_S
        left = np.vstack([trajectory_point(wp["m1"], t), y[:-1]])
        right = np.vstack([y[1:], trajectory_point(wp["m2"], t)])
        step = -MU * (2.0 * y - left - right)  # -mu (L^II y + L^IM w)_i on the path graph
        norm = np.linalg.norm(step, axis=1, keepdims=True)
        z = y + step * np.minimum(1.0, NU / np.maximum(norm, 1e-12))
        y = y + TAU_S * VEHICLE_RATE * (z - y)
        if t >= MASTERS_MOVE_S and np.max(np.linalg.norm(y - opt, axis=1)) < target_m:
            return k
    raise ValueError(f"chain of {n_followers} followers: not within {target_m} m of the "
                     f"optimum after {max_ticks} ticks")


def chain_duration_s(n_vehicles: int) -> float:
    """Simulated seconds for the chain of ``n_vehicles`` to reach equal spacing within 1 cm:
    the model's settle time plus a second, rounded up to half a second."""
    settle = chain_settle_ticks(n_vehicles - 2) * TAU_S
    return math.ceil((settle + CHAIN_MARGIN_S) * 2.0) / 2.0


def chain_min_separation_m(n_vehicles: int) -> float:
    """The separation rule of a chain scenario [m]: a third of its spacing, at most the
    default 0.3 m (see ``formation_chain``)."""
    spacing = 10.0 / (n_vehicles - 1)
    return round(min(0.3, spacing / 3), 6)


def formation_chain(n_vehicles: int, duration_s: float, name: str) -> str:
    """The chain scenario of issue 11 with ``n_vehicles`` (2 masters, n - 2 followers)."""
    if n_vehicles < 3:
        raise ValueError(f"formation chain: {n_vehicles} vehicles; at least 3 (2 masters)")
    fids = follower_ids(n_vehicles - 2)
    lines = [f'name = "{name}"', 'kind = "formation"', f"duration_s = {duration_s}",
             'clock = "lockstep"', "",
             "[region]", "lo = [-6.0, -6.0, 0.0]", "hi = [6.0, 6.0, 3.0]", "",
             "[planner]", f"mu = {MU}", f"nu = {NU}", f"tau_s = {TAU_S}", "",
             "[timing]", "startup_timeout_s = 900.0", "",
             # The spacing along the chain is 10 m / (N - 1): 0.16 m at N = 66, below a
             # Crazyflie's 0.3 m. The rule still runs (its cost is part of what is
             # measured), at a distance the chain keeps.
             "[safety]", f"min_separation_m = {chain_min_separation_m(n_vehicles)}", ""]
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


def demand_components(half: float, components: int) -> list[str]:
    """The demand's Gaussians as scenario lines: one centred with mass 1, or ``components``
    of mass 1 / K each, means and spreads drawn (the same for the same K and region) over
    the region's middle 80 %, a third to a tenth of its half-side wide."""
    if components == 1:
        return ["[[density.components]]", "weight = 1.0",
                f"keyframes = [{{ t = 0.0, mean = [0.0, 0.0, 1.0], std = [{half * 0.6:.3f}, "
                f"{half * 0.5:.3f}, 0.6] }}]", ""]
    rng = np.random.default_rng(1000 + components)
    lines: list[str] = []
    for _ in range(components):
        mx, my = rng.uniform(-0.8 * half, 0.8 * half, 2)
        sx, sy = rng.uniform(half / 10, half / 3, 2)
        lines += ["[[density.components]]", f"weight = {1.0 / components!r}",
                  f"keyframes = [{{ t = 0.0, mean = [{mx:.3f}, {my:.3f}, 1.0], std = "
                  f"[{sx:.3f}, {sy:.3f}, 0.6] }}]", ""]
    return lines


def coverage_swarm(n_agents: int, dims: int, duration_s: float, name: str,
                   components: int = 1) -> str:
    """N agents covering a static Gaussian-plus-uniform demand (``components`` Gaussians:
    ``demand_components``) in a region of 2 m per agent along x and y (z in [0, 2] m)."""
    half, pts = coverage_layout(n_agents, dims)
    uniform = 0.01 if dims == 2 else 0.005  # per m^2 / m^3; the Gaussians have mass 1
    lines = [f'name = "{name}"', 'kind = "coverage"', f"duration_s = {duration_s}",
             'clock = "lockstep"', "",
             "[region]", f"lo = [{-half}, {-half}, 0.0]", f"hi = [{half}, {half}, 2.0]", "",
             "[planner]", f"nu = {NU}", f"tau_s = {TAU_S}", "",
             "[coverage]", f"dims = {dims}", "altitude_m = 1.0",
             f"tile_m = {0.5 if dims == 2 else 1.0}", "r0_m = 1.0",
             f"eval_period_s = {max(0.1, duration_s / 50):.2f}", "",
             "[timing]", "startup_timeout_s = 900.0", "",
             "[density]", f"uniform = {uniform}", "", *demand_components(half, components)]
    for k, p in enumerate(pts, 1):
        lines += ["[[vehicles]]", f'id = "u{k:02d}"', f"initial = {_vec(p)}", ""]
    return "\n".join(lines) + "\n"
