"""Skeleton graph and ST-GCN's spatial-configuration partition at kernel scale D.

Part of `graphmoglow.nets`; used by `sgcn` and `stgcn`.  For a node i the neighbour set
holds every node within D hops.  It is split into 1 + 2D subsets: subset 0 is the node
itself; for each hop d = 1..D, subset 2d-1 holds the d-hop neighbours *closer* to the
graph centre than i and subset 2d those *farther* from it.  Distances to the centre are hop
counts over the whole graph (not truncated at D, which is mmskeleton issue 367's bug that
makes far joints "infinitely" distant and puts their neighbours in the wrong subset).
Only the node itself forms subset 0: a d-hop neighbour at the same distance from the centre
as i (possible for d >= 2, e.g. the two hip joints seen from each other) joins the *closer*
subset of hop d, as ST-GCN does when it merges its "root" and "close" matrices for d >= 1.  Each subset is row-normalised by its size (the 1 / D_{v_i}(v_j) of Eq. 9).
Nothing here assumes 21 joints: the graph is the skeleton's parent list.
"""

from __future__ import annotations

from collections import deque
from typing import Sequence

import numpy as np

from ..skeleton import Skeleton


def hop_distances(parents: Sequence[int]) -> np.ndarray:
    """All-pairs hop counts (M, M) of the tree given by `parents` (BFS from every node)."""
    m = len(parents)
    nbrs: list[list[int]] = [[] for _ in range(m)]
    for j, p in enumerate(parents):
        if p >= 0:
            nbrs[j].append(p)
            nbrs[p].append(j)
    dist = np.full((m, m), -1, dtype=np.int64)
    for s in range(m):
        dist[s, s] = 0
        queue = deque([s])
        while queue:
            u = queue.popleft()
            for v in nbrs[u]:
                if dist[s, v] < 0:
                    dist[s, v] = dist[s, u] + 1
                    queue.append(v)
    return dist


def partition_subsets(skeleton: Skeleton, scale: int) -> np.ndarray:
    """Boolean membership (1 + 2D, M, M): [k, i, j] = node j is in subset k of node i."""
    if scale < 1:
        raise ValueError(f"kernel scale D must be >= 1, got {scale}")
    dist = hop_distances(skeleton.parents)
    to_centre = dist[skeleton.centre]
    m = skeleton.n_joints
    member = np.zeros((1 + 2 * scale, m, m), dtype=bool)
    for i in range(m):
        for j in range(m):
            d = dist[i, j]
            if d > scale:
                continue
            if d == 0:
                member[0, i, j] = True
            elif to_centre[j] <= to_centre[i]:
                member[2 * d - 1, i, j] = True
            else:
                member[2 * d, i, j] = True
    return member


def partition_adjacency(skeleton: Skeleton, scale: int) -> np.ndarray:
    """Row-normalised adjacency tensor (1 + 2D, M, M), float32; empty subsets give zero rows."""
    member = partition_subsets(skeleton, scale).astype(np.float32)
    size = member.sum(axis=2, keepdims=True)
    return np.divide(member, size, out=np.zeros_like(member), where=size > 0)


def kernel_scales(n_steps: int) -> list[int]:
    """Kernel scale D per flow step: the paper's 10 / 4 / 2 split of K = 16 steps into
    D = 1, 2, 3, in the same proportions for other K (rounded; at least one step at D = 1)."""
    b1 = max(1, round(n_steps * 10 / 16))
    b2 = max(b1, round(n_steps * 14 / 16))
    return [1 if k < b1 else 2 if k < b2 else 3 for k in range(n_steps)]
