"""Small graph algorithms of the assembler: maximum bipartite matching and strongly connected components.

The algebraic systems of bushing networks have a few dozen equations at
most, so plain Python is fast enough and keeps scipy.sparse out of the
start-up of every command. Both functions are deterministic: the matching
is the one the augmenting-path search finds visiting rows and columns in
index order (for a structurally nonsingular system whose matched dependency
graph has no cycle, which is the case of every shipped model, the perfect
matching is unique, so any maximum matching algorithm gives it).
"""
from __future__ import annotations

import numpy as np

__all__ = ["maximum_matching", "strong_components"]


def maximum_matching(inc: np.ndarray) -> np.ndarray:
    """A maximum matching of the bipartite graph ``inc[row, col]``.

    Parameters
    ----------
    inc : bool ndarray (n_rows, n_cols)
        Structural incidence.

    Returns
    -------
    ndarray of int (n_rows,)
        Column matched to each row, -1 where a row stays unmatched.
    """
    inc = np.asarray(inc, dtype=bool)
    n_rows, n_cols = inc.shape
    cols_of = [np.flatnonzero(inc[r]).tolist() for r in range(n_rows)]
    row_of_col = [-1] * n_cols

    def augment(r: int, seen: list) -> bool:
        # iterative depth-first search for an augmenting path from row r
        stack = [(r, iter(cols_of[r]))]
        path = []
        while stack:
            row, it = stack[-1]
            for c in it:
                if seen[c]:
                    continue
                seen[c] = True
                if row_of_col[c] < 0:
                    path.append((row, c))
                    for pr, pc in path:
                        row_of_col[pc] = pr
                    return True
                path.append((row, c))
                stack.append((row_of_col[c], iter(cols_of[row_of_col[c]])))
                break
            else:
                stack.pop()
                if path:
                    path.pop()
        return False

    for r in range(n_rows):
        augment(r, [False] * n_cols)
    match = np.full(n_rows, -1, dtype=int)
    for c, r in enumerate(row_of_col):
        if r >= 0:
            match[r] = c
    return match


def strong_components(adj: np.ndarray) -> tuple[int, np.ndarray]:
    """Strongly connected components of the directed graph ``adj[a, b]`` (edge a -> b).

    Returns
    -------
    n : int
        Number of components.
    labels : ndarray of int (n_nodes,)
        Component of each node, numbered in the order Tarjan's algorithm closes them.
    """
    adj = np.asarray(adj, dtype=bool)
    n = adj.shape[0]
    succ = [np.flatnonzero(adj[a]).tolist() for a in range(n)]
    index = [-1] * n
    low = [0] * n
    on_stack = [False] * n
    stack: list = []
    labels = np.full(n, -1, dtype=int)
    counter = 0
    ncomp = 0
    for root in range(n):
        if index[root] >= 0:
            continue
        work = [(root, 0)]
        while work:
            v, i = work.pop()
            if i == 0:
                index[v] = low[v] = counter
                counter += 1
                stack.append(v)
                on_stack[v] = True
            recurse = False
            for j in range(i, len(succ[v])):
                w = succ[v][j]
                if index[w] < 0:
                    work.append((v, j + 1))
                    work.append((w, 0))
                    recurse = True
                    break
                if on_stack[w]:
                    low[v] = min(low[v], index[w])
            if recurse:
                continue
            if low[v] == index[v]:
                while True:
                    w = stack.pop()
                    on_stack[w] = False
                    labels[w] = ncomp
                    if w == v:
                        break
                ncomp += 1
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])
    return ncomp, labels
