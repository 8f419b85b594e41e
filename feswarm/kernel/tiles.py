"""Spatial tiles: how "detect the agents within r_i" (Algorithm 2) becomes a set of Zenoh key
expressions.

The flying region is cut into cubes of edge ``tile`` numbered from the region's ``lo``
corner; a pose is published a second time under the key of the tile its vehicle is in
(``space/<ix>/<iy>/<iz>/<uav>``). An agent subscribes to the tiles that meet its sensing
ball, so it receives the poses of the vehicles near it and none of the others: its inbound
traffic grows with its Voronoi neighbours, not with N. In 2D coverage (cells in a horizontal
plane) the ball is a disc and a tile is a whole column (``<ix>/<iy>/*``). Pure functions.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Tile = tuple[int, int, int | None]  # (ix, iy, iz); iz None: the whole column (2D)
Floats = NDArray[np.float64]


def _count(a: float, b: float, tile: float) -> int:
    return max(1, math.ceil((b - a) / tile - 1e-9))


def grid_shape(lo: Floats, hi: Floats, tile: float) -> tuple[int, int, int]:
    """Number of tiles along x, y, z (the last ones may stick out of the region)."""
    a, b = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if a.shape != (3,) or b.shape != (3,):
        raise ValueError(f"region corners must be 3-vectors, found {a.shape} and {b.shape}")
    return (_count(a[0], b[0], tile), _count(a[1], b[1], tile), _count(a[2], b[2], tile))


def tiles_of(positions: ArrayLike, lo: Floats, hi: Floats, tile: float) -> NDArray[np.int_]:
    """The tiles (..., 3) holding ``positions`` (..., 3); a position outside the region goes
    to the nearest tile, so every vehicle is always under exactly one key."""
    n = np.array(grid_shape(lo, hi, tile))
    idx = np.floor((np.asarray(positions, dtype=np.float64) - lo) / tile).astype(np.int_)
    out: NDArray[np.int_] = np.clip(idx, 0, n - 1)
    return out


def tile_of(pos: ArrayLike, lo: Floats, hi: Floats, tile: float) -> tuple[int, int, int]:
    """The tile holding one position ``pos`` (3,)."""
    ix, iy, iz = (int(i) for i in tiles_of(pos, lo, hi, tile))
    return (ix, iy, iz)


def tile_chunks(t: Tile) -> str:
    """The key-expression chunks ``ix/iy/iz`` of a tile (``*`` for a whole column)."""
    return f"{t[0]}/{t[1]}/{'*' if t[2] is None else t[2]}"


def tiles_meeting_ball(centre: Floats, r: float, lo: Floats, hi: Floats, tile: float,
                       dims: int) -> set[Tile]:
    """Every tile that meets the ball of radius ``r`` around ``centre`` (3,) — the disc in
    x, y when ``dims`` is 2 — clipped to the region's grid.

    A tile meets the ball iff the point of the tile nearest the centre is within r.
    """
    c = np.asarray(centre, dtype=float)[:dims]
    n = grid_shape(lo, hi, tile)[:dims]
    lo_d = np.asarray(lo, dtype=float)[:dims]
    first = np.clip(np.floor((c - r - lo_d) / tile).astype(int), 0, np.array(n) - 1)
    last = np.clip(np.floor((c + r - lo_d) / tile).astype(int), 0, np.array(n) - 1)
    axes = [np.arange(a, b + 1) for a, b in zip(first, last)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dims)
    t_lo = lo_d + grid * tile
    nearest = np.clip(c, t_lo, t_lo + tile)
    inside = np.linalg.norm(nearest - c, axis=1) <= r
    if dims == 2:
        return {(int(i), int(j), None) for i, j in grid[inside]}
    return {(int(i), int(j), int(k)) for i, j, k in grid[inside]}

