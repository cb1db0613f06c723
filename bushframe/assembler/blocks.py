"""Block-triangular solve order of the algebraic equations (used by the time stepper and HB).

Equations are matched to unknowns (maximum bipartite matching of the
structural incidence), the matched dependency graph is split into strongly
connected components (the blocks), and the blocks are grouped into levels
that can be solved one after the other.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from .graph import maximum_matching, strong_components

__all__ = ["BlockPlan"]


@dataclass
class _Term:
    """An element term of the residual that depends on the unknowns.

    ``kind`` is ``"mech"`` (force of a velocity-dependent mechanical element
    at position ``pos`` of ``Assembly.mech``) or ``"res"`` (pressure drop of
    resistance ``pos``). ``vsrc`` are the node columns of the velocity
    ``v = V[a] - V[b]`` (mech) and ``deps`` the unknown columns it reads;
    ``rows`` the equation rows it enters with their signs.
    """

    kind: str
    pos: int
    elem: int
    deps: tuple
    rows: tuple  #: ((row, sign), ...)
    linear: bool
    level: int = -1  #: level after which all its unknowns are known


@dataclass
class _Level:
    rows: np.ndarray  #: equations solved at this level
    cols: np.ndarray  #: their matched unknowns (same order)
    blocks: list  #: (rows, cols) of each strongly connected component
    self_terms: list  #: terms reading this level's unknowns and entering its rows
    diagonal: bool  #: every block is 1 x 1 and has no self term


@dataclass
class BlockPlan:
    """Block-triangular solve order of the algebraic equations (see :meth:`Assembly.block_plan`).

    Attributes
    ----------
    match : ndarray of int (m,)
        Unknown column matched to each equation row.
    levels : list
        Levels in solve order, each with its equation rows, unknown columns and blocks.
    terms : list
        Element terms that read unknowns (velocity-dependent mechanical forces, resistances).
    """

    match: np.ndarray
    levels: list
    terms: list

    @property
    def n_blocks(self) -> int:
        return sum(len(lv.blocks) for lv in self.levels)

    @property
    def nonlinear_blocks(self) -> int:
        """Blocks whose own unknowns enter a nonlinear element term (these iterate)."""
        return sum(1 for lv in self.levels if any(not t.linear for t in lv.self_terms))

    def describe(self, asm) -> list[str]:
        """One line per level: ``equation -> unknown`` pairs and the solve kind."""
        out = []
        for n, lv in enumerate(self.levels):
            kind = "direct" if not lv.self_terms else (
                "newton" if any(not t.linear for t in lv.self_terms) else "linear step")
            pairs = ", ".join(asm.layout.unknown_names[c] for c in lv.cols)
            out.append(f"level {n}: {pairs} ({kind})")
        return out

    @staticmethod
    def build(asm, vdep) -> "BlockPlan | None":
        lay = asm.layout
        m = lay.m
        els = asm.network.elements
        if m == 0:  # no algebraic unknowns: velocity-dependent forces read the excitation only
            terms = [_Term("mech", k, lay.mech[k], (), (), bool(type(els[lay.mech[k]].element).linear))
                     for k in vdep]
            return BlockPlan(np.zeros(0, dtype=int), [], terms)
        inc = asm.incidence_pattern(vdep)
        match = maximum_matching(inc)
        if np.any(match < 0):
            return None
        # row r depends on row r2 when r reads the unknown matched to r2
        adj = inc[:, match].copy()
        np.fill_diagonal(adj, False)
        ncomp, labels = strong_components(adj)
        deps = [set() for _ in range(ncomp)]
        for r, r2 in zip(*np.nonzero(adj)):
            if labels[r] != labels[r2]:
                deps[labels[r]].add(labels[r2])
        clev = [-1] * ncomp

        def lev(c, stack=()):
            if clev[c] < 0:
                clev[c] = 1 + max((lev(d) for d in deps[c]), default=-1)
            return clev[c]

        for c in range(ncomp):
            lev(c)
        row_level = np.array([clev[labels[r]] for r in range(m)])
        col_level = np.empty(m, dtype=int)
        col_level[match] = row_level
        # element terms reading the unknowns
        terms = []
        for k in vdep:
            i = lay.mech[k]
            a, b = int(lay.mech_a[k]), int(lay.mech_b[k])
            d_ = tuple(c - 2 for c in (a, b) if c >= 2)
            rows = tuple((c - 2, float(lay.mech_incidence[k, c])) for c in (a, b) if c >= 2)
            terms.append(_Term("mech", k, i, d_, rows, bool(type(els[i].element).linear)))
        for k, i in enumerate(lay.res):
            terms.append(_Term("res", k, i, (int(lay.y_res_flow[k]),), ((lay.law_row(k), -1.0),),
                               bool(type(els[i].element).linear)))
        levels = []
        nlev = int(row_level.max()) + 1
        for L in range(nlev):
            rows = np.flatnonzero(row_level == L)
            cols = match[rows]
            comps = sorted(set(labels[rows]))
            blocks = [(np.flatnonzero(labels == c), match[np.flatnonzero(labels == c)]) for c in comps]
            levels.append(_Level(rows, cols, blocks, [], True))
        for t in terms:
            t.level = max((int(col_level[c]) for c in t.deps), default=-1)
            for r, _ in t.rows:
                if row_level[r] < t.level:  # cannot happen: the incidence holds the term's unknowns
                    return None
                if row_level[r] == t.level and t not in levels[t.level].self_terms:
                    levels[t.level].self_terms.append(t)
        for lv in levels:
            lv.diagonal = not lv.self_terms and all(len(br) == 1 for br, _ in lv.blocks)
        return BlockPlan(match, levels, terms)


