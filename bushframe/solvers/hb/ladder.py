"""The refinement ladder of HB: per-row bookkeeping of ``(H, M)`` until ``K`` settles (:class:`_Ladder`).

A row starts with a Newton solve at ``(H0, M0)`` from the linear response,
then moves up: its first refinement doubles ``H`` and ``M`` together (a
change of ``K`` below ``k_tol`` resolves both at once, which is the common
case: two levels per row), later ones refine ``M`` or ``H`` alone where
``K`` still moves (:func:`_next_refinement`). Each finer level starts from
the coarser solution embedded there, so Newton takes about two iterations
there. A refinement that would pass ``max_harmonics`` or ``max_samples``
goes to the limit itself (the last level of a row may be less than a
doubling). All bookkeeping is done on whole groups of rows with array
operations.
"""
from __future__ import annotations

import time

import numpy as np

from ..base import Reason, SteadyState
from .fourier import _pad, _resample
from .settings import HBSettings, HBStart

#: instants per harmonic from which the harmonic check is made even if M has not settled
_H_CHECK_RATIO = 16

#: the Newton tolerance of a first level, relative to k_tol (see :meth:`_Ladder.tolerance`)
COARSE_TOL_FRACTION = 0.01

#: refinements: none yet, instants, harmonics, both (the first one of a row), and done
NONE, REFINE_M, REFINE_H, REFINE_BOTH, DONE = 0, 1, 2, 3, -1


def _next_refinement(refined, mres, hres, H, M) -> np.ndarray:
    """Next refinement per row: ``REFINE_BOTH``, ``REFINE_M``, ``REFINE_H`` or ``DONE``.

    The first refinement of a row doubles ``H`` and ``M`` together: a change
    of ``K`` below ``k_tol`` resolves both at once. After a change above it,
    instants are doubled first (the quadrature error of sharp element laws
    dominates) and the harmonic check is made once ``M`` has settled or is
    large enough (``M >= 16 H``) for the harmonic change not to be masked by
    aliasing; the row is done when both have settled.
    """
    refined, mres, hres = (np.asarray(a, dtype=bool) for a in (refined, mres, hres))
    out = np.full(refined.shape, DONE)
    out[~hres] = REFINE_H
    out[~mres & (hres | (np.asarray(M) < _H_CHECK_RATIO * np.asarray(H)))] = REFINE_M
    out[~refined] = REFINE_BOTH
    return out


def _refined_level(kind, H, M, spm: int, Hmax: int, Mmax: int):
    """``(H2, M2)`` after refinement ``kind`` from ``(H, M)`` (harmonics keep ``M >= spm H``, ``M >= 2H + 2``).

    A doubling that would pass a limit (``Hmax``, ``Mmax``) goes to the limit instead when that is at least
    1.5 times the level (``max_harmonics = 128`` is a level, not only 80 after 5, 10, 20, 40): the change of
    ``K`` from there still estimates the error, as after a doubling. Otherwise the level returned lies
    beyond the limit (the row is unresolved).
    """
    kind, H, M = np.asarray(kind), np.asarray(H), np.asarray(M)
    H2 = np.where(kind == REFINE_M, H, 2 * H)
    H2 = np.where((H2 > Hmax) & (2 * Hmax >= 3 * H), Hmax, H2)
    M2 = np.where(kind == REFINE_H, M, 2 * M)
    need = np.maximum(spm * H2, 2 * H2 + 2)
    low = M2 < need
    while np.any(low):
        M2 = np.where(low, 2 * M2, M2)
        low = M2 < need
    M2 = np.where((M2 > Mmax) & (2 * Mmax >= 3 * M) & (Mmax >= need), Mmax, M2)
    return H2, M2


class _Ladder:
    """Where every row of a batch stands on the refinement ladder, and what it has found so far.

    Attributes
    ----------
    Z, Y : list of ndarray
        Per row, the state to start the next Newton run from.
    lvH, lvM : int ndarray (B,)
        The level ``(H, M)`` of the next run.
    warm : bool ndarray (B,)
        Rows running from their given state (cleared when a row falls back
        to a cold solve).
    finished : bool ndarray (B,)
    final : dict
        Row -> ``(Z, Y)`` of the rows that converged.
    diagnosed : list
        ``(rows, signals)`` of the rows that converged, ``signals`` the
        element signals of their final instants (element -> name -> (n, M)).
    K_out, K_last, conv, Hused, Mused, resid, reason, ratio, kchange, iters, pmin
        The reported values (see :class:`~bushframe.solvers.base.SteadyState` and the diagnostics of
        :class:`~bushframe.solvers.hb.HarmonicBalanceSolver`); ``code`` the :class:`Reason` per row.
    refined, kind, mres, hres, dk_M, dk_H, fromH, fromM
        Ladder state: a refinement was made; the refinement that led to the
        current level; the last change of ``K`` under M / H below ``k_tol``;
        the last relative changes of ``K`` under each; the ``H`` (``M``) the last
        refinement of the harmonics (instants) came from.
    """

    def __init__(self, settings: HBSettings, B: int, first_level, last_level, Z0, Y0, start: HBStart | None,
                 refine: bool, fallback: bool):
        H0, M0 = first_level
        self.settings = settings
        self.B = B
        self.H0, self.M0 = H0, M0
        self.Hmax, self.Mmax = last_level
        self.Z0, self.Y0 = Z0, Y0
        self.refine, self.fallback = refine, fallback
        self.with_start = start is not None
        self.Z = list(Z0)
        self.Y = list(Y0)

        self.K_out = np.full(B, np.nan + 0j)
        self.K_last = np.full(B, np.nan + 0j)
        self.conv = np.zeros(B, dtype=bool)
        self.Hused = np.full(B, H0)
        self.Mused = np.full(B, M0)
        self.resid = np.full(B, np.nan)
        self.reason = np.array([""] * B, dtype=object)
        self.code = np.zeros(B, dtype=np.int16)
        self.ratio = np.full((B, 4), np.nan)
        self.kchange = np.full(B, np.nan)
        self.iters = np.zeros(B, dtype=int)
        self.pmin = np.full(B, np.nan)
        self.final: dict[int, tuple] = {}
        self.diagnosed: list = []

        self.lvH = np.full(B, H0)
        self.lvM = np.full(B, M0)
        self.refined = np.zeros(B, dtype=bool)
        self.kind = np.full(B, NONE)
        self.mres = np.zeros(B, dtype=bool)
        self.hres = np.zeros(B, dtype=bool)
        self.dk_M = np.full(B, np.nan)
        self.dk_H = np.full(B, np.nan)
        self.fromH = np.full(B, H0)
        self.fromM = np.full(B, M0)
        self.finished = np.zeros(B, dtype=bool)
        # warm-started rows: Newton from the given state at the given (H, M)
        self.warm = np.zeros(B, dtype=bool)
        if start is not None:
            for b in np.flatnonzero(start.has):
                self.warm[b] = True
                self.lvH[b], self.lvM[b] = int(start.harmonics[b]), int(start.samples[b])
                self.Z[b] = np.array(start.Z[b], dtype=float)
                self.Y[b] = np.array(start.Y[b], dtype=float)
        self.warm_given = self.warm.copy()

    # ---------------------------------------------------------------- levels
    def levels(self, pend: np.ndarray) -> list:
        """The distinct ``(H, M, warm)`` of the pending rows ``pend``, in order."""
        return sorted(set(zip(self.lvH[pend].tolist(), self.lvM[pend].tolist(), self.warm[pend].tolist())))

    def rows_at(self, pend: np.ndarray, H: int, M: int, warm: bool) -> np.ndarray:
        """The rows of ``pend`` that are now at level ``(H, M)`` with the given warm flag."""
        return pend[(self.lvH[pend] == H) & (self.lvM[pend] == M) & (self.warm[pend] == warm)]

    def tolerance(self, group: np.ndarray) -> float:
        """Newton tolerance of a solve of the rows ``group``: looser for cold rows at their first level.

        A solve that a refinement follows for certain only has to give ``K``
        well below ``k_tol`` (the next level's Newton iteration starts from it
        and converges to ``newton_tol``): ``min(sqrt(newton_tol), k_tol / 100)``.
        """
        st = self.settings
        if np.any(self.warm[group]) or np.any(self.refined[group]):
            return float(st.newton_tol)
        return max(float(st.newton_tol), min(float(np.sqrt(st.newton_tol)), COARSE_TOL_FRACTION * float(st.k_tol)))

    def states(self, group: np.ndarray):
        """The start states ``Z`` (n, n_s, 2H+1) and ``Y`` (n, M, m) of the rows ``group`` (one level)."""
        return np.stack([self.Z[b] for b in group]), np.stack([self.Y[b] for b in group])

    # ---------------------------------------------------------------- after a Newton run
    def after_solve(self, group, H: int, M: int, ok, residual, why, K, ratio, pmin, Z, Y, signals) -> None:
        """Outcome of a Newton solve at ``(H, M)`` of the rows ``group``: finish, fall back or move up."""
        self.Hused[group], self.Mused[group], self.resid[group] = H, M, residual
        bad = np.flatnonzero(~ok)
        if len(bad):
            rb = group[bad]
            back = self.warm[rb] & self.fallback
            self._restart_cold(rb[back])
            self._fail(rb[~back], why[bad][~back])
        good = np.flatnonzero(ok)
        if not len(good):
            return
        rows = group[good]
        self._store(rows, Z[good], Y[good])
        self.ratio[rows], self.pmin[rows] = ratio[good], pmin[good]
        stop = self.warm[rows] & (not self.refine)      # no ladder: K of the given discretisation
        if np.any(stop):
            self._finish(rows[stop], K[good][stop], good[stop], signals)
        go = ~stop
        if np.any(go):
            self._climb(rows[go], good[go], H, M, K[good][go], signals)

    # ---------------------------------------------------------------- helpers
    def _store(self, rows, Z, Y) -> None:
        for q, b in enumerate(rows):
            self.Z[b], self.Y[b] = Z[q], Y[q]

    def _changed(self, rows, dk) -> None:
        """Record the change ``dk`` of K under the refinement that led to the rows' level."""
        self.kchange[rows] = dk
        settled = dk < self.settings.k_tol
        kind = self.kind[rows]
        for sel, flags, last in ((kind == REFINE_M, (self.mres,), self.dk_M),
                                 (kind == REFINE_H, (self.hres,), self.dk_H),
                                 (kind == REFINE_BOTH, (self.mres, self.hres), None)):
            r = rows[sel]
            for f in flags:
                f[r] = settled[sel]
            if last is not None:
                last[r] = dk[sel]
            else:
                self.dk_M[r] = self.dk_H[r] = dk[sel]

    def _climb(self, rows, pos, H: int, M: int, K, signals) -> None:
        """After a converged solve: compare ``K`` with the last level's, then finish or move up."""
        cmp_ = self.refined[rows]
        if np.any(cmp_):
            r = rows[cmp_]
            dk = np.abs(K[cmp_] - self.K_last[r]) / np.maximum(np.abs(K[cmp_]), 1e-300)
            self._changed(r, dk)
        self.K_last[rows] = K
        self._advance(rows, pos, K, signals)

    def _advance(self, rows, pos, K, signals) -> None:
        """Finish the rows whose ``K`` has settled in both directions, move the others up."""
        nxt = _next_refinement(self.refined[rows], self.mres[rows], self.hres[rows], self.lvH[rows], self.lvM[rows])
        done = nxt == DONE
        if np.any(done):
            self._finish(rows[done], K[done], pos[done], signals)
        if np.any(~done):
            self._move(rows[~done], nxt[~done])

    def _move(self, rows, kind) -> None:
        """Rows to their next level, their solutions embedded there; beyond the limits: unresolved."""
        H, M = self.lvH[rows], self.lvM[rows]
        H2, M2 = _refined_level(kind, H, M, int(self.settings.samples_per_harmonic), self.Hmax, self.Mmax)
        over = (H2 > self.Hmax) | (M2 > self.Mmax)
        for q in np.flatnonzero(over):
            b = rows[q]
            self.reason[b] = self._unresolved(b, kind[q], H[q], M[q], H2[q])
            self.code[b] = Reason.NOT_RESOLVED
            self.finished[b] = True
        keep = ~over
        rows, kind, H, M, H2, M2 = rows[keep], kind[keep], H[keep], M[keep], H2[keep], M2[keep]
        if not len(rows):
            return
        self.kind[rows] = kind
        self.fromH[rows] = np.where(H2 != H, H, self.fromH[rows])       # the last change of H (of M) came from
        self.fromM[rows] = np.where(M2 != M, M, self.fromM[rows])
        self.lvH[rows], self.lvM[rows] = H2, M2
        self.refined[rows] = True
        for key in set(zip(H.tolist(), M.tolist(), H2.tolist(), M2.tolist())):
            sel = rows[(H == key[0]) & (M == key[1]) & (H2 == key[2]) & (M2 == key[3])]
            Z = _pad(np.stack([self.Z[b] for b in sel]), key[2])
            Y = _resample(np.stack([self.Y[b] for b in sel]), key[3])
            self._store(sel, Z, Y)

    def _finish(self, rows, K, pos, signals) -> None:
        """The rows converged with ``K``; their element signals are at positions ``pos`` of ``signals``."""
        self.K_out[rows], self.conv[rows], self.finished[rows] = K, True, True
        for b in rows:
            self.final[b] = (self.Z[b].copy(), self.Y[b].copy())
        if signals:
            self.diagnosed.append((np.asarray(rows), {i: {k: v[pos] for k, v in s.items()}
                                                     for i, s in signals.items()}))

    def _restart_cold(self, rows) -> None:
        """The warm start did not hold: solve the rows cold, with the full ladder."""
        if not len(rows):
            return
        self.warm[rows] = False
        self.lvH[rows], self.lvM[rows] = self.H0, self.M0
        self.refined[rows] = False
        self.mres[rows] = self.hres[rows] = False
        self.kind[rows] = NONE
        self.K_last[rows] = self.kchange[rows] = np.nan
        self.dk_M[rows] = self.dk_H[rows] = np.nan
        for b in rows:
            self.Z[b], self.Y[b] = self.Z0[b], self.Y0[b]

    def _fail(self, rows, why) -> None:
        """The rows are finished, not converged, for the reasons ``why`` of Newton."""
        for b, w in zip(rows, why):
            text = w or "Newton failed"
            self.code[b] = Reason.SINGULAR if "singular" in text else Reason.NOT_CONVERGED
            self.reason[b] = f"warm start: {text}" if self.warm[b] else text
            self.finished[b] = True

    def _unresolved(self, b: int, kind: int, H: int, M: int, H2: int) -> str:
        """Why row ``b`` stops unresolved: the refinement ``kind`` beyond ``(H, M)`` would exceed a limit."""
        Hmax = self.Hmax
        if kind == REFINE_M:
            what = f"instants: K changed by {self.dk_M[b]:.2g} (relative) between M = {self.fromM[b]} and {M}"
        elif kind == REFINE_BOTH:
            what = "harmonics and instants: no check possible"
        elif np.isfinite(self.dk_H[b]):
            what = f"harmonics: K changed by {self.dk_H[b]:.2g} (relative) between H = {self.fromH[b]} and {H}"
        else:
            what = "harmonics: no check possible"
        lim = f"max_harmonics = {Hmax}" if H2 > Hmax else f"max_samples = {self.Mmax}"
        return f"K not resolved to k_tol = {self.settings.k_tol:g} within {lim} ({what})"

    # ---------------------------------------------------------------- results
    def interrupt(self) -> np.ndarray:
        """Ctrl-C: mark the rows that had not finished (K NaN, not converged, reason); returns the finished mask."""
        done = self.finished.copy()
        self.K_out[~done] = np.nan
        self.conv[~done] = False
        self.reason[~done] = "interrupted before this point finished"
        self.code[~done] = Reason.INTERRUPTED
        return done

    def result(self, traces, state: HBStart, t_start: float) -> SteadyState:
        """The :class:`SteadyState` of the rows as they stand (``elapsed_s`` from ``t_start``)."""
        diagnostics = {"harmonics": self.Hused, "samples": self.Mused, "residual": self.resid,
                       "harmonic_ratio_2_5": self.ratio, "k_change": self.kchange,
                       "iterations": self.iters, "min_pressure_pa": self.pmin, "K_last": self.K_last}
        if self.with_start:
            diagnostics["warm_start"] = self.warm & self.warm_given & self.conv
        stats = {"elapsed_s": time.perf_counter() - t_start}
        return SteadyState("hb", self.K_out, self.conv, self.code, self.reason, diagnostics=diagnostics,
                           traces=traces, state=state, stats=stats, settings=self.settings)
