"""The interaction graph G(I ∪ M, E) of the formation game (Sec. 4.1.1) as Laplacian blocks."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from feswarm.scenario import Scenario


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


def laplacian_blocks(sc: "Scenario") -> tuple[NDArray, NDArray]:
    """(L^II, L^MI) of (4.5)-(4.6): the follower rows of L, split into follower and master
    columns, followers and masters in scenario order. Shapes (N, N) and (N, M)."""
    order = sc.followers + sc.masters
    index = {v: k for k, v in enumerate(order)}
    lap = laplacian(len(order), [(index[a], index[b]) for a, b in sc.graph.edges])
    n = len(sc.followers)
    return lap[:n, :n], lap[:n, n:]
