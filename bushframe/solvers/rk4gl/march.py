"""Fixed-step RK4 with Grünwald-Letnikov fractional derivatives (paper section 5.2).

All rows of a sweep (frequencies x amplitudes x parameter sets) march
together in step-index space: with the same number of steps per period
``N_h`` they share period boundaries, and the GL weights are the same in step
units (``h^-alpha`` differs per row). Rows leave the batch when they reach the
steady state, so late-converging rows do not make the others pay.

Per step ``n`` (eq. 22 and 25): stage 1 uses the history ending at ``t_n``,
stages 2 and 3 the half-step history (averages of neighbours), stage 4 the
history ending at ``t_n + h``; each stage's own state value is the ``j = 0``
term. The steady state is reached when the RMS change of ``F_T`` between two
consecutive periods is below ``tolerance`` times its peak-to-peak value; ``K``
is then the ratio of the first-harmonic DFT coefficients of ``F_T`` and ``x``
over that last period.

Implementation (what makes it fast, without changing what it computes):

* the algebraic equations of every stage are solved by
  :class:`~bushframe.assembler.Stepper` in block-triangular order: blocks that
  are linear in their own unknowns (all blocks of the shipped models) take one
  pass with a precomputed inverse instead of Newton iterations on the full
  Jacobian, and same-class elements are evaluated in one call;
* arrays are kept in the row-last layout ``(n, B)`` so that per-row vectors
  are contiguous;
* the GL history sums come from :func:`~bushframe.gl.make_history`
  (``FastHistory``, block FFT, for long histories); fractional elements whose
  orders are equal share one engine.

:mod:`bushframe.solvers.reference` holds the plain one-row-at-a-time version
of the same algorithm used to cross-check this one.
"""
from __future__ import annotations

import numpy as np

from ...errors import SolverInterrupted
from ..base import Reason, SteadyState
from ..diagnostics import apply_diagnoses, diagnosed_elements
from .history import Histories, truncation_estimate
from .settings import RK4GLSettings
from .start import SOURCE_REST, PeriodicStart, periodic_start

__all__ = ["solve_rk4gl", "dft_first_harmonic"]


def dft_first_harmonic(sig: np.ndarray) -> np.ndarray:
    """First-harmonic DFT coefficient ``sum_n s[n] exp(-2 pi i n / N)`` over the last axis."""
    N = sig.shape[-1]
    e = np.exp(-2j * np.pi * np.arange(N) / N)
    return sig @ e


def solve_rk4gl(asm, prep, freq_hz: np.ndarray, amp_pp_m: np.ndarray,
                settings: RK4GLSettings | None = None, progress=None, start: PeriodicStart | None = None) -> SteadyState:
    """Periodic steady state and dynamic stiffness of every row by RK4/GL.

    Parameters
    ----------
    asm : Assembly
    prep : Prepared
        Batch of ``B`` rows.
    freq_hz, amp_pp_m : ndarray (B,)
        Excitation frequency [Hz] and peak-to-peak amplitude [m] of each row.
    settings : RK4GLSettings
    progress : callable, optional
        Called as ``progress(done_rows, total_rows)`` after each period.
    start : PeriodicStart, optional
        The periodic start to march from (:func:`~bushframe.solvers.rk4gl.start.periodic_start`);
        by default it is built when ``settings.start`` is ``"periodic"`` (from rest otherwise).

    Returns
    -------
    SteadyState
        Diagnostics ``periods`` (periods integrated), ``change`` (last
        period-to-period RMS change / peak-to-peak ``F_T``),
        ``min_pressure_pa``, ``harmonic_ratio_2_5``,
        ``history_truncation_error`` (0 with the full history) and ``start``
        (where the initial state came from: 0 rest, 1 linear response, 2
        harmonic balance); stats ``steps``, ``row_steps`` and
        ``history_engine``; element diagnostics from the last period.

    Raises
    ------
    SolverInterrupted
        On Ctrl-C (KeyboardInterrupt, also from ``progress``), carrying the
        partial :class:`SteadyState` and the mask of the rows that had finished.
    """
    settings = settings or RK4GLSettings()
    if settings.start not in ("periodic", "rest"):
        raise ValueError(f"RK4GLSettings.start must be 'periodic' or 'rest', got {settings.start!r}")
    if start is None and settings.start == "periodic":
        try:
            start = periodic_start(asm, prep, freq_hz, amp_pp_m, int(settings.points_per_period), settings.history)
        except KeyboardInterrupt:
            # Ctrl-C while the estimate was solved: no row of the march has finished (the rows harmonic
            # balance had finished are not RK4/GL results, so its SolverInterrupted must not escape)
            raise KeyboardInterrupt from None
    march = _March(asm, prep, freq_hz, amp_pp_m, settings, start)
    try:
        for period in range(march.settings.max_periods):
            if not march.period(period):
                break
            if progress is not None:
                progress(march.B - len(march.idx), march.B)
    except KeyboardInterrupt:
        # Ctrl-C: hand back the rows that had finished, blank the others
        res = march.result()
        res.fail(~march.finished, Reason.INTERRUPTED, "interrupted before this point finished")
        raise SolverInterrupted(res, march.finished.copy()) from None
    return march.result()


class _Excitation:
    """``x = (x_a/2) sin(w t)`` and its velocity at the three stage instants of every step."""

    def __init__(self, N: int):
        phase = 2 * np.pi * np.arange(N) / N
        self.s0, self.c0 = np.sin(phase), np.cos(phase)
        self.sh, self.ch = np.sin(phase + np.pi / N), np.cos(phase + np.pi / N)
        self.s1, self.c1 = np.roll(self.s0, -1), np.roll(self.c0, -1)
        self.X1 = dft_first_harmonic(self.s0)  # per unit (a/2)


class _March:
    """The batch marching together: its state (row-last layout) and the per-row outcome."""

    def __init__(self, asm, prep, freq_hz, amp_pp_m, settings: RK4GLSettings, start: PeriodicStart | None = None):
        self.asm, self.settings = asm, settings
        lay, els = asm.layout, asm.network.elements
        self.N = N = int(settings.points_per_period)
        self.B = B = prep.B
        freq = np.asarray(freq_hz, dtype=float) * np.ones(B)
        self.amp = np.asarray(amp_pp_m, dtype=float) * np.ones(B)
        nfrac = len(lay.frac)
        fpos = np.array([lay.frac_position[i] for i in lay.frac], dtype=int)
        self.fsel = slice(int(fpos[0]), int(fpos[-1]) + 1) if nfrac and np.all(np.diff(fpos) == 1) else fpos
        alphas = np.array([np.asarray(prep.eparams[i][type(els[i].element).fractional], dtype=float)
                           * np.ones(B) for i in lay.frac]).reshape(nfrac, B)
        self.alphas = alphas
        self.out_K = np.full(B, np.nan + 0j)
        self.out_conv = np.zeros(B, dtype=bool)
        self.out_periods = np.zeros(B, dtype=int)
        self.out_change = np.full(B, np.nan)
        self.out_pmin = np.full(B, np.nan)
        self.out_harm = np.full((B, 4), np.nan)
        self.out_trunc = np.zeros(B)
        self.reason = [""] * B
        self.code = np.zeros(B, dtype=np.int16)
        self.traces = None
        self.finished = np.zeros(B, dtype=bool)  # rows whose outcome is complete (for an interrupt)
        if settings.algebraic not in ("block", "newton"):
            raise ValueError(f"RK4GLSettings.algebraic must be 'block' or 'newton', got {settings.algebraic!r}")
        self.stp = asm.stepper(prep, newton=settings.algebraic == "newton")
        self.idx = np.arange(B)
        self.h = 1.0 / (freq * N)
        self.omega = 2 * np.pi * freq
        self.z, self.y = self.stp.rest()
        self.hist = Histories(alphas, settings.max_periods * N + 2, settings.history, settings.engine)
        self.cfac = self.h[None, :] ** (-alphas)                       # (nf, B)
        self.T_cur = np.zeros((nfrac, B))
        self.T_new = np.zeros((nfrac, B))
        # periodic start: the engines sum the deviation from the estimate, T_p adds its periodic past
        self.start = start
        self.out_start = np.full(B, SOURCE_REST) if start is None else np.asarray(start.source).copy()
        if start is not None:
            self.z = np.array(start.z0, dtype=float)
            self.T_cur = np.array(start.T[:, :, 0], dtype=float)
        self.truncated = settings.history is not None
        self.exc = _Excitation(N)
        self.prev_FT = None
        self.steps = 0
        self.row_steps = 0
        self.diagnosed = diagnosed_elements(asm.network)
        self.element_diagnostics: dict = {}
        self.warnings = [[] for _ in range(B)]
        self.freq = freq

    # ------------------------------------------------------------------ one period
    def _record_buffers(self, Ba: int):
        """Per-step records of the period: traces and/or the signals of diagnosed elements."""
        lay = self.asm.layout
        if not (self.settings.traces or self.diagnosed):
            return None
        N = self.N
        rec = {"x": np.empty((N, Ba)), "xdot": np.empty((N, Ba)), "F_mech": np.empty((N, len(lay.mech), Ba)),
               "P": np.empty((N, lay.n_hyd_nodes - 1, Ba)), "z": np.empty((N, lay.n_states, Ba)),
               "y": np.empty((N, lay.m, Ba)), "F_tr": np.empty((N, len(lay.tr), Ba))}
        return rec

    def period(self, period: int) -> bool:
        """March one period; return whether rows remain."""
        st, N = self.settings, self.N
        Ba = len(self.idx)
        FT = np.empty((N, Ba))
        pmin = np.full(Ba, np.inf)
        rec = self._record_buffers(Ba)
        stats = self._truncation_buffers(Ba) if self.truncated else None
        good = np.ones(Ba, dtype=bool)
        # rows that blow up turn non-finite: they are flagged at the end of the period and leave
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for k in range(N):
                good &= self._step(k, FT, pmin, rec, stats)
        self.steps += N
        self.row_steps += N * Ba
        FT = FT.T                                   # (Ba, N)
        bad = ~good | ~np.all(np.isfinite(self.z), axis=0) | ~np.all(np.isfinite(FT), axis=1)
        ptp = FT.max(axis=1) - FT.min(axis=1)
        if self.prev_FT is not None:
            change = np.sqrt(np.mean((FT - self.prev_FT) ** 2, axis=1)) / np.where(ptp > 0, ptp, np.inf)
        else:
            change = np.full(Ba, np.inf)
        done = (change < st.tolerance) & ~bad
        leave = done | bad | (period == st.max_periods - 1)
        if np.any(leave):
            self._leave(period, leave, done, bad, FT, change, pmin, rec, stats)
            keep = ~leave
            if not np.any(keep):
                return False
            FT = FT[keep]
            self._compact(keep)
        self.prev_FT = FT
        return True

    def _truncation_buffers(self, Ba: int) -> dict:
        nfrac = len(self.asm.layout.frac)
        return {"umax": np.full((nfrac, Ba), -np.inf), "umin": np.full((nfrac, Ba), np.inf),
                "usum": np.zeros((nfrac, Ba)), "dmax": np.zeros((nfrac, Ba))}

    def _step(self, k: int, FT, pmin, rec, stats) -> np.ndarray:
        """One RK4 step (eq. 22, 25a-d); returns the rows whose algebraic solves succeeded."""
        e, stp, hist, lay = self.exc, self.stp, self.hist, self.asm.layout
        half = self.amp / 2
        halfw = half * self.omega
        h = self.h
        z, y, cfac, fsel = self.z, self.y, self.cfac, self.fsel
        T_cur, T_new = self.T_cur, self.T_new
        x1, v1 = half * e.s0[k], halfw * e.c0[k]
        x2, v2 = half * e.sh[k], halfw * e.ch[k]
        x4, v4 = half * e.s1[k], halfw * e.c1[k]
        # stage 1: history ending at t_n
        u = stp.displacements(z, x1)
        uf = u[fsel]
        if self.start is None:
            hist.push(uf, T_new)
        else:
            hist.push(uf - self.start.u[:, :, k], T_new)
            T_new += self.start.T[:, :, (k + 1) % self.N]
        d = uf + T_cur
        if stats is not None:
            np.maximum(stats["umax"], uf, out=stats["umax"])
            np.minimum(stats["umin"], uf, out=stats["umin"])
            stats["usum"] += uf
            np.maximum(stats["dmax"], np.abs(d), out=stats["dmax"])
        d *= cfac
        y, ok, k1, (FTk, P, F) = stp.stage(z, x1, v1, u, d, y, "all" if rec is not None else True)
        good = ok.copy()
        FT[k] = FTk
        if lay.n_hyd_nodes > 1:
            np.minimum(pmin, P.min(axis=0), out=pmin)
        if rec is not None:
            self._record(rec, k, x1, v1, F, P, z, y)
        # stages 2 and 3: half-step history
        Th = 0.5 * (T_cur + T_new)
        zs = z + (0.5 * h) * k1
        u = stp.displacements(zs, x2)
        d = cfac * (u[fsel] + Th)
        y2, ok, k2, _ = stp.stage(zs, x2, v2, u, d, y)
        good &= ok
        zs = z + (0.5 * h) * k2
        u = stp.displacements(zs, x2)
        d = cfac * (u[fsel] + Th)
        y3, ok, k3, _ = stp.stage(zs, x2, v2, u, d, y2)
        good &= ok
        # stage 4: history ending at t_n + h
        zs = z + h * k3
        u = stp.displacements(zs, x4)
        d = cfac * (u[fsel] + T_new)
        y4, ok, k4, _ = stp.stage(zs, x4, v4, u, d, y3)
        good &= ok
        self.z = z + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        self.T_cur, self.T_new = T_new, T_cur
        self.y = y4
        return good

    def _record(self, rec, k, x1, v1, F, P, z, y) -> None:
        lay = self.asm.layout
        rec["x"][k] = x1
        rec["xdot"][k] = v1
        rec["F_mech"][k] = F
        rec["P"][k] = P
        rec["z"][k] = z
        rec["y"][k] = y
        if self.settings.traces:
            Pf = np.vstack([np.zeros((1, len(self.idx))), P])
            rec["F_tr"][k] = self.stp.prep.areas.T * (Pf[lay.tr_ha] - Pf[lay.tr_hb])

    # ------------------------------------------------------------------ rows leaving
    def _leave(self, period, leave, done, bad, FT, change, pmin, rec, stats) -> None:
        """Record the outcome of the rows that reached the steady state, diverged or ran out of periods."""
        st = self.settings
        rows = self.idx[leave]
        half = self.amp / 2
        F1 = dft_first_harmonic(FT[leave])
        K = F1 / (half[leave] * self.exc.X1)
        ok_rows = done[leave]
        self.out_K[rows] = np.where(ok_rows, K, np.nan)
        self.out_conv[rows] = ok_rows
        self.out_periods[rows] = period + 1
        self.out_change[rows] = change[leave]
        self.out_pmin[rows] = np.where(np.isfinite(pmin[leave]), pmin[leave], np.nan)
        spec = np.abs(np.fft.rfft(FT[leave], axis=1))
        self.out_harm[rows] = spec[:, 2:6] / np.maximum(spec[:, 1:2], 1e-300) if self.N >= 12 else np.nan
        if stats is not None and len(self.asm.layout.frac):
            # a periodic past is as long as any history: the estimate for the longest one the run allows
            n_hist = self.steps if self.start is None else max(self.steps, st.max_periods * self.N)
            est = [truncation_estimate(self.alphas[j, rows], st.history, n_hist, self.N,
                                       stats["usum"][j, leave] / self.N,
                                       0.5 * (stats["umax"][j, leave] - stats["umin"][j, leave]),
                                       stats["dmax"][j, leave])
                   for j in range(len(self.asm.layout.frac))]
            self.out_trunc[rows] = np.max(est, axis=0)
        for r, b_, d_ in zip(rows, bad[leave], done[leave]):
            if b_:
                self.reason[r] = "diverged: non-finite state or algebraic solve failed"
                self.code[r] = Reason.DIVERGED
            elif not d_:
                self.reason[r] = f"no steady state within {st.max_periods} periods"
                self.code[r] = Reason.NOT_CONVERGED
        if rec is not None and st.traces:
            self._store_traces(period, leave, rows, FT, rec)
        if rec is not None and self.diagnosed:
            self._diagnose(leave & done, rec)
        self.finished[rows] = True

    def _store_traces(self, period, leave, rows, FT, rec) -> None:
        lay, els, N, B = self.asm.layout, self.asm.network.elements, self.N, self.B
        if self.traces is None:
            names = (["t", "x", "F_T"] + [f"force[{els[i].name}]" for i in lay.mech + lay.tr]
                     + [f"p[{nm}]" for nm in lay.hyd_free] + list(lay.state_names))
            self.traces = {nm: np.full((B, N), np.nan) for nm in names}
        tr = self.traces
        tr["t"][rows] = (period * N + np.arange(N))[None, :] * self.h[leave][:, None]
        tr["x"][rows] = rec["x"][:, leave].T
        tr["F_T"][rows] = FT[leave]
        for k, i in enumerate(lay.mech):
            tr[f"force[{els[i].name}]"][rows] = rec["F_mech"][:, k, leave].T
        for k, i in enumerate(lay.tr):
            tr[f"force[{els[i].name}]"][rows] = rec["F_tr"][:, k, leave].T
        for k, nm in enumerate(lay.hyd_free):
            tr[f"p[{nm}]"][rows] = rec["P"][:, k, leave].T
        for k, nm in enumerate(lay.state_names):
            tr[nm][rows] = rec["z"][:, k, leave].T

    def _diagnose(self, sel: np.ndarray, rec) -> None:
        """Element diagnostics of the converged rows ``sel`` (mask of the active batch) from the last period."""
        if not np.any(sel):
            return
        lay = self.asm.layout
        rows = self.idx[sel]
        z = np.moveaxis(rec["z"][:, :, sel], 0, -1)              # (n_states, R, N)
        y = np.moveaxis(rec["y"][:, :, sel], 0, -1)
        F = np.moveaxis(rec["F_mech"][:, :, sel], 0, -1)
        x, xdot = rec["x"][:, sel].T, rec["xdot"][:, sel].T       # (R, N)
        signals = {i: lay.signals(i, z, y, x, xdot, F) for i in self.diagnosed}
        eparams = [{k: np.asarray(v)[sel] for k, v in ep.items()} for ep in self.stp.prep.eparams]
        holder = _Diagnosed(self.B, self.element_diagnostics, self.warnings)
        apply_diagnoses(holder, self.asm.network, eparams, rows, signals)

    def _compact(self, keep: np.ndarray) -> None:
        """Drop the rows that left from the active batch."""
        kidx = np.flatnonzero(keep)
        self.idx = self.idx[keep]
        self.z, self.y = self.z[:, keep], self.y[:, keep]
        self.h, self.omega, self.amp = self.h[keep], self.omega[keep], self.amp[keep]
        self.stp = self.stp.take(kidx)
        self.cfac = self.cfac[:, keep]
        self.T_cur, self.T_new = self.T_cur[:, keep], self.T_new[:, keep]
        if self.start is not None:
            self.start = self.start.take(keep)
        self.hist.keep(keep)

    # ------------------------------------------------------------------ result
    def result(self) -> SteadyState:
        lay, els = self.asm.layout, self.asm.network.elements
        if self.settings.traces and self.traces is not None:
            self.traces["excitation_contribution"] = {els[i].name: s for i, s in lay.excitation_signs().items()}
        diag = {"periods": self.out_periods, "change": self.out_change, "min_pressure_pa": self.out_pmin,
                "harmonic_ratio_2_5": self.out_harm, "history_truncation_error": self.out_trunc,
                "start": self.out_start}
        warnings = np.empty(self.B, dtype=object)
        warnings[:] = [list(w) for w in self.warnings]
        stats = {"steps": int(self.steps), "row_steps": int(self.row_steps), "history_engine": self.hist.kind}
        return SteadyState("rk4gl", self.out_K, self.out_conv, self.code, self.reason, diagnostics=diag,
                           warnings=warnings, element_diagnostics=self.element_diagnostics, traces=self.traces,
                           stats=stats, settings=self.settings)


class _Diagnosed:
    """The part of a result :func:`~bushframe.solvers.diagnostics.apply_diagnoses` fills, while marching."""

    def __init__(self, B, element_diagnostics, warnings):
        self.B, self.element_diagnostics, self.warnings = B, element_diagnostics, warnings

    def __len__(self) -> int:
        return self.B
