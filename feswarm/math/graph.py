"""The interaction graph G(I ∪ M, E) of the formation game (Sec. 4.1.1) as Laplacian blocks."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def laplacian(n: int, edges: list[tuple[int, int]]) -> NDArray:
    """Binary Laplacian L = D - A of an undirected graph on ``n`` nodes."""
    lap = np.zeros((n, n))
    for a, b in edges:
        if a == b:
            raise ValueError(f"self-loop on node {a}")
        if lap[a, b] == 0:
            lap[a, b] = lap[b, a] = -1.0
            lap[a, a] += 1.0
            lap[b, b] += 1.0
    return lap


def laplacian_blocks(followers: list[str], masters: list[str],
                     edges: list[tuple[str, str]]) -> tuple[NDArray, NDArray]:
    """(L^II, L^MI) of (4.5)-(4.6): the follower rows of L, split into follower and master
    columns, followers and masters in the order given. Shapes (N, N) and (N, M)."""
    order = followers + masters
    index = {v: k for k, v in enumerate(order)}
    lap = laplacian(len(order), [(index[a], index[b]) for a, b in edges])
    n = len(followers)
    return lap[:n, :n], lap[:n, n:]
