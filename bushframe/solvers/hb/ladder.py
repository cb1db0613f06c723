"""The refinement ladder of HB: per-row bookkeeping of ``(H, M)`` until ``K`` settles (:class:`_Ladder`)."""
from __future__ import annotations

import time

import numpy as np

from .fourier import _pad, _resample
from ..base import Reason, SteadyState
from .settings import HBSettings, HBStart

#: instants per harmonic from which the harmonic check is made even if M has not settled
_H_CHECK_RATIO = 16


def _next_level(mres: bool, hres: bool, H: int, M: int) -> str:
    """Next refinement: ``"M"`` (double the instants), ``"H"`` (double H) or ``"done"``.

    ``mres``/``hres``: whether the last refinement of M / of H changed ``K``
    by less than ``k_tol``. Instants are doubled first (the quadrature error
    of sharp element laws dominates); the harmonic check is made once M has
    settled or is large enough (``M >= 32 H``) for the harmonic change not to
    be masked by aliasing; the row is done when both have settled.
    """
    if not mres and (hres or M < _H_CHECK_RATIO * H):
        return "M"
    if not hres:
        return "H"
    return "done"


class _Ladder:
    """Where every row of a batch stands on the refinement ladder, and what it has found so far.

    Rows start at ``(H0, M0)`` from the linear start ``Z0``, ``Y0`` (warm
    rows at the ``(H, M)`` of their :class:`HBStart`). After each Newton run
    at a level, :meth:`record` either finishes the row (converged, failed or
    not resolved within ``max_harmonics``/``max_samples``) or moves it to the
    next level (:func:`_next_level`) with its solution embedded there.

    Attributes
    ----------
    Z, Y : list of ndarray
        Per row, the state to start the next Newton run from (the solution
        of the last level, refined to the next one).
    lvH, lvM : int ndarray (B,)
        The level ``(H, M)`` of the next Newton run.
    warm : bool ndarray (B,)
        Rows running from their given state (cleared when a row falls back
        to a cold solve).
    finished : bool ndarray (B,)
    final : dict
        Row -> ``(Z, Y)`` of the rows that converged.
    K_out, K_last, conv, Hused, Mused, resid, reason, ratio, kchange, iters, pmin
        The reported values (see :class:`~bushframe.solvers.base.SteadyState` and the diagnostics of
        :class:`~bushframe.solvers.hb.HarmonicBalanceSolver`); ``code`` the :class:`Reason` per row.
    first, mres, hres, kind, dk_of
        Ladder state: no ``K`` to compare with yet; the last change of ``K``
        under M / H below ``k_tol``; which of ``"M"``/``"H"`` was refined
        last; the last relative change of ``K`` under each.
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

        self.lvH = np.full(B, H0)
        self.lvM = np.full(B, M0)
        self.first = np.ones(B, dtype=bool)
        self.mres = np.zeros(B, dtype=bool)
        self.hres = np.zeros(B, dtype=bool)
        self.kind = np.array([""] * B, dtype=object)
        self.dk_of = {"H": np.full(B, np.nan), "M": np.full(B, np.nan)}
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

    # ---------------------------------------------------------------- after a Newton run
    def record(self, b: int, H: int, M: int, ok, residual, why: str, K, ratio, pmin, Z, Y) -> None:
        """Outcome of row ``b``'s Newton run at ``(H, M)``: finish it, fall back to cold, or move it up."""
        self.Hused[b], self.Mused[b], self.resid[b] = H, M, residual
        if not ok:
            if self.warm[b] and self.fallback:
                self._restart_cold(b)
                return
            self._fail(b, why)
            return
        self.Z[b], self.Y[b] = Z, Y
        self.ratio[b], self.pmin[b] = ratio, pmin
        if self.warm[b] and not self.refine:
            # no ladder: K of the given discretisation
            self.K_last[b] = self.K_out[b] = K
            self.conv[b] = self.finished[b] = True
            self.final[b] = (Z.copy(), Y.copy())
            return
        self._climb(b, H, M, K, Z, Y)

    def _restart_cold(self, b: int) -> None:
        """The warm start did not hold: solve row ``b`` cold, with the full ladder."""
        self.warm[b] = False
        self.lvH[b], self.lvM[b], self.Z[b], self.Y[b] = self.H0, self.M0, self.Z0[b], self.Y0[b]
        self.first[b], self.mres[b], self.hres[b], self.kind[b] = True, False, False, ""
        self.K_last[b], self.kchange[b] = np.nan, np.nan
        self.dk_of["H"][b] = self.dk_of["M"][b] = np.nan

    def _fail(self, b: int, why: str) -> None:
        """Row ``b`` is finished, not converged, for the reason ``why`` of Newton."""
        self.reason[b] = why or "Newton failed"
        self.code[b] = Reason.SINGULAR if "singular" in self.reason[b] else Reason.NOT_CONVERGED
        if self.warm[b]:
            self.reason[b] = f"warm start: {self.reason[b]}"
        self.finished[b] = True

    def _climb(self, b: int, H: int, M: int, K, Z, Y) -> None:
        """Compare ``K`` with the last level's; finish row ``b`` or move it to the next level."""
        k_tol = self.settings.k_tol
        dk = np.abs(K - self.K_last[b]) / max(abs(K), 1e-300)
        self.K_last[b] = K
        if not self.first[b]:
            self.kchange[b] = dk
            if self.kind[b] == "M":
                self.mres[b] = dk < k_tol
                self.dk_of["M"][b] = dk
            else:
                self.hres[b] = dk < k_tol
                self.dk_of["H"][b] = dk
        self.first[b] = False
        nxt = _next_level(self.mres[b], self.hres[b], H, M)
        if nxt == "done":
            self.K_out[b], self.conv[b], self.finished[b] = K, True, True
            self.final[b] = (Z.copy(), Y.copy())
            return
        H2, M2 = self._refined(nxt, H, M)
        if H2 > self.Hmax or M2 > self.Mmax:
            self.reason[b] = self._unresolved(b, nxt, H, M, H2)
            self.code[b] = Reason.NOT_RESOLVED
            self.finished[b] = True
            return
        self.kind[b] = nxt
        self.lvH[b], self.lvM[b] = H2, M2
        self.Z[b] = _pad(Z, H2)
        self.Y[b] = _resample(Y[None], M2)[0]

    def _refined(self, nxt: str, H: int, M: int):
        """The level after ``(H, M)`` when refining ``nxt`` (``"H"``: keep ``M >= samples_per_harmonic * H``)."""
        if nxt == "H":
            H2, M2 = 2 * H, M
            while M2 < max(int(self.settings.samples_per_harmonic) * H2, 2 * H2 + 2):
                M2 *= 2
        else:
            H2, M2 = H, 2 * M
        return H2, M2

    def _unresolved(self, b: int, nxt: str, H: int, M: int, H2: int) -> str:
        """Why row ``b`` stops unresolved: the refinement ``nxt`` beyond ``(H, M)`` would exceed a limit."""
        dk_of, Hmax, Mmax = self.dk_of, self.Hmax, self.Mmax
        if nxt == "H":
            what = (f"harmonics: K changed by {dk_of['H'][b]:.2g} (relative) between H = {H // 2} and "
                    f"{H}" if np.isfinite(dk_of["H"][b]) else "harmonics: no check possible")
        else:
            what = f"instants: K changed by {dk_of['M'][b]:.2g} (relative) between M = {M // 2} and {M}"
        lim = f"max_harmonics = {Hmax}" if H2 > Hmax else f"max_samples = {Mmax}"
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
