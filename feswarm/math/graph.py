"""The interaction graph G(I ∪ M, E) of the formation game (Sec. 4.1.1) as Laplacian blocks."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray


def laplacian(n: int, edges: list[tuple[int, int]]) -> NDArray[Any]:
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
                     edges: list[tuple[str, str]]) -> tuple[NDArray[Any], NDArray[Any]]:
    """(L^II, L^MI) of (4.5)-(4.6): the follower rows of L, split into follower and master
    columns, followers and masters in the order given. Shapes (N, N) and (N, M)."""
    order = followers + masters
    index = {v: k for k, v in enumerate(order)}
    lap = laplacian(len(order), [(index[a], index[b]) for a, b in edges])
    n = len(followers)
    return lap[:n, :n], lap[:n, n:]


def components(nodes: list[str], edges: list[tuple[str, str]]) -> list[list[str]]:
    """Connected components of the undirected graph on ``nodes`` (edges between other nodes
    are left out), each in the order of ``nodes``."""
    parent = {v: v for v in nodes}

    def root(v: str) -> str:
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    for a, b in edges:
        if a in parent and b in parent:
            parent[root(a)] = root(b)
    groups: dict[str, list[str]] = {}
    for v in nodes:
        groups.setdefault(root(v), []).append(v)
    return list(groups.values())


#: A vertex of on_master_path's split graph: (id, "in"), (id, "out") or ("sink",).
Node = tuple[str, ...]


def on_master_path(follower: str, masters: list[str], edges: list[tuple[str, str]]) -> bool:
    """Assumption 6 (ii) for one follower: some simple path between two masters runs
    through it. By Menger's theorem that holds iff two paths leave the follower, disjoint
    but for it, and end at two different masters: a unit-capacity flow of 2 from the
    follower to a sink joined to every master, each vertex split so it carries one path."""
    if follower in masters:
        raise ValueError(f"{follower} is a master")
    adj: dict[str, set[str]] = {}
    for a, b in edges:
        adj.setdefault(a, set()).add(b)
        adj.setdefault(b, set()).add(a)
    master_set = set(masters)
    # Residual capacities on the split graph: node v is (v, "in") -> (v, "out").
    cap: dict[Node, dict[Node, int]] = {}

    def arc(u: Node, v: Node, c: int) -> None:
        cap.setdefault(u, {})[v] = cap.get(u, {}).get(v, 0) + c
        cap.setdefault(v, {}).setdefault(u, 0)

    source: Node = (follower, "out")
    sink: Node = ("sink",)
    for v in adj:
        if v != follower:
            arc((v, "in"), (v, "out"), 1)
        for w in adj[v]:
            if w != follower:
                arc((v, "out"), (w, "in"), 1)
        if v in master_set:
            arc((v, "out"), sink, 1)
    flow = 0
    while flow < 2:
        prev: dict[Node, Node | None] = {source: None}
        queue = [source]
        for node in queue:  # breadth-first search for an augmenting path
            for nxt, c in cap.get(node, {}).items():
                if c > 0 and nxt not in prev:
                    prev[nxt] = node
                    queue.append(nxt)
        if sink not in prev:
            break
        head = sink
        while (tail := prev[head]) is not None:
            cap[tail][head] -= 1
            cap[head][tail] += 1
            head = tail
        flow += 1
    return flow >= 2
