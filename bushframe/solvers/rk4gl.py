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

from dataclasses import dataclass

import numpy as np

from ..assembler import Assembly, Prepared
from ..errors import SolverInterrupted
from ..gl import HistoryMemoryError, gl_weights, make_history

__all__ = ["RK4GLSettings", "TimeResult", "solve_rk4gl", "dft_first_harmonic", "history_tail_weight",
           "truncation_estimate"]


@dataclass
class RK4GLSettings:
    """Settings of the RK4/GL steady-state solver.

    Parameters
    ----------
    points_per_period : int
        ``N_h``, steps per excitation period (``h = 1/(f N_h)``). The default
        256 keeps RK4/GL within 0.1 % in ``|K|`` and 0.05 deg in loss angle of
        the transfer function of the linear models II and I at 1..50 Hz
        (tolerance 1e-3; the GL error falls as ``1/N_h``), see ``benchmarks/README.md``.
    max_periods : int
        Periods integrated at most before a row is reported as not converged.
    tolerance : float
        Steady-state test: RMS of the change of ``F_T`` between consecutive
        periods divided by its peak-to-peak value.
    history : int, optional
        GL history length ``N_j`` in steps; None keeps the whole history from rest.
    engine : str
        ``"fast"`` (block-FFT history sums), ``"direct"`` (O(n) sum per step) or
        ``"auto"`` (:func:`~bushframe.gl.make_history`: fast when 2048 lags or
        more can be used, which is the case for the full history).
    traces : bool
        Return the last period's time traces.
    algebraic : str
        ``"block"`` (default): the algebraic equations are solved in
        block-triangular order (:class:`~bushframe.assembler.Stepper`), one pass
        for blocks linear in their unknowns; ``"newton"``: batched Newton on the
        full Jacobian at every stage (:meth:`Assembly.solve`), the slower
        original path, kept for cross-checks and benchmarks. Both give the same
        result to the Newton tolerance.
    """

    points_per_period: int = 512
    max_periods: int = 400
    tolerance: float = 1e-3
    history: int | None = None
    engine: str = "auto"
    traces: bool = False
    algebraic: str = "block"


@dataclass
class TimeResult:
    """Per-row outcome of a steady-state solve (rows in batch order)."""

    K: np.ndarray  #: complex dynamic stiffness [N/m]; NaN where not converged
    converged: np.ndarray  #: bool
    periods: np.ndarray  #: periods integrated
    change: np.ndarray  #: last period-to-period RMS change / peak-to-peak F_T
    min_pressure: np.ndarray  #: minimum node pressure over the last period [Pa] (NaN if no node)
    reason: list  #: '' or why a row did not converge
    harmonics: np.ndarray | None = None  #: |F_k|/|F_1| for k = 2..5 of F_T over the last period
    traces: dict | None = None  #: name -> (B, N_h) arrays of the last period
    steps: int = 0  #: total steps taken by the batch
    #: estimate of the relative error of the GL derivatives caused by the history
    #: truncation ``N_j`` (0 with the full history), largest over the fractional
    #: elements; see :func:`truncation_estimate`
    truncation_error: np.ndarray | None = None
    row_steps: int = 0  #: sum over rows of the steps each row took
    engine: str = ""  #: GL history engine used (``FastHistory`` or ``DirectHistory``)


def dft_first_harmonic(sig: np.ndarray) -> np.ndarray:
    """First-harmonic DFT coefficient ``sum_n s[n] exp(-2 pi i n / N)`` over the last axis."""
    N = sig.shape[-1]
    e = np.exp(-2j * np.pi * np.arange(N) / N)
    return sig @ e


def history_tail_weight(alpha, n_j: int | None, n: int) -> np.ndarray:
    """``sum_{j = n_j + 1}^{n} |w_j|``: weight of the lags a truncated GL history drops.

    Parameters
    ----------
    alpha : array_like (B,)
        Orders [-].
    n_j : int or None
        History length (None: full history, the tail is 0).
    n : int
        Number of samples in the history.
    """
    a = np.atleast_1d(np.asarray(alpha, dtype=float))
    if n_j is None or n <= n_j:
        return np.zeros(a.shape)
    uniq, inv = np.unique(a, return_inverse=True)
    w = np.abs(gl_weights(uniq, n + 1))            # (U, n+1)
    tail = w[:, n_j + 1:].sum(axis=1)
    return tail[inv.reshape(a.shape)]


def truncation_estimate(alpha, n_j: int | None, n: int, N: int, u_mean, u_amp, d_peak) -> np.ndarray:
    """Relative error of a GL derivative from dropping the lags beyond ``n_j``.

    Over the last period the deviation ``u`` is split into its mean ``u_mean``
    and a periodic part of amplitude ``u_amp``. The dropped lags contribute
    ``sum_{n_j < j <= n} w_j u[m - j]``: the mean exactly ``u_mean`` times the
    tail weight (:func:`history_tail_weight`), the periodic part at most
    ``|w_{n_j+1}| u_amp / sin(pi / N)`` (summation by parts: the weights decrease
    monotonically in magnitude, the partial sums of one period's samples are
    bounded by ``1/sin(pi/N)``). The estimate is their sum over the peak of
    ``|D^alpha u| h^alpha`` in the period. It is an estimate of the error of the
    fractional derivative, not of ``K`` (the fractional force is one part of
    ``F_T``, so the relative error of ``K`` is usually smaller); the slow
    transient still present when the steady-state test passes is not included.

    Parameters
    ----------
    alpha : array_like (R,)
    n_j : int or None
    n : int
        Samples in the history.
    N : int
        Steps per period.
    u_mean, u_amp, d_peak : array_like (R,)
        Mean and half peak-to-peak of ``u`` and peak of ``|u + T|`` over the last period.
    """
    a = np.atleast_1d(np.asarray(alpha, dtype=float))
    if n_j is None or n <= n_j:
        return np.zeros(a.shape)
    tail = history_tail_weight(a, n_j, n)
    uniq, inv = np.unique(a, return_inverse=True)
    w_next = np.abs(gl_weights(uniq, n_j + 2)[:, n_j + 1])[inv.reshape(a.shape)]
    err = tail * np.abs(u_mean) + w_next * np.asarray(u_amp) / np.sin(np.pi / N)
    d = np.asarray(d_peak, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(d > 0, err / d, 0.0)


class _Histories:
    """GL history engines of the fractional elements; elements whose orders are
    equal in every row share one engine (rows stacked element-major)."""

    def __init__(self, alphas: np.ndarray, n_max: int, n_j, kind: str):
        self.nf, self.B = alphas.shape
        groups: list[list[int]] = []
        for j in range(self.nf):
            for g in groups:
                if np.array_equal(alphas[g[0]], alphas[j]):
                    g.append(j)
                    break
            else:
                groups.append([j])
        self.groups, self.engines = [], []
        for g in groups:
            try:
                self.engines.append(make_history(alphas[g].reshape(-1), n_max, n_j, kind=kind))
                self.groups.append(np.array(g))
            except HistoryMemoryError:
                if len(g) == 1:
                    raise
                for j in g:  # stacked rows over the memory ceiling: one engine per element
                    self.engines.append(make_history(alphas[j], n_max, n_j, kind=kind))
                    self.groups.append(np.array([j]))
        self.single = [int(g[0]) if len(g) == 1 else None for g in self.groups]
        self.kind = type(self.engines[0]).__name__ if self.engines else ""

    def push(self, u: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Push ``u`` (nf, B) and write ``T(n+1)`` into ``out`` (nf, B)."""
        B = self.B
        for g, s, e in zip(self.groups, self.single, self.engines):
            if s is not None:
                out[s] = e.push(u[s])
            else:
                out[g] = e.push(u[g].reshape(-1)).reshape(len(g), B)
        return out

    def keep(self, mask: np.ndarray) -> None:
        self.B = int(mask.sum())
        for g, e in zip(self.groups, self.engines):
            e.keep(np.tile(mask, len(g)))


def solve_rk4gl(asm: Assembly, prep: Prepared, freq_hz: np.ndarray, amp_pp_m: np.ndarray,
                settings: RK4GLSettings | None = None, progress=None) -> TimeResult:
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

    Returns
    -------
    TimeResult

    Raises
    ------
    SolverInterrupted
        On Ctrl-C (KeyboardInterrupt, also from ``progress``), carrying the
        partial :class:`TimeResult` and the mask of the rows that had finished.
    """
    st = settings or RK4GLSettings()
    N = int(st.points_per_period)
    B = prep.B
    freq = np.asarray(freq_hz, dtype=float) * np.ones(B)
    amp = np.asarray(amp_pp_m, dtype=float) * np.ones(B)
    els = asm.network.elements
    nfrac = len(asm.frac)
    fpos = np.array([asm.frac_pos[i] for i in asm.frac], dtype=int)
    fsel = slice(int(fpos[0]), int(fpos[-1]) + 1) if nfrac and np.all(np.diff(fpos) == 1) else fpos
    alphas = np.array([np.asarray(prep.eparams[i][type(els[i].element).fractional], dtype=float)
                       * np.ones(B) for i in asm.frac]).reshape(nfrac, B)

    out_K = np.full(B, np.nan + 0j)
    out_conv = np.zeros(B, dtype=bool)
    out_periods = np.zeros(B, dtype=int)
    out_change = np.full(B, np.nan)
    out_pmin = np.full(B, np.nan)
    out_harm = np.full((B, 4), np.nan)
    out_trunc = np.zeros(B)
    reason = [""] * B
    traces = None

    # --- active batch state, row-last layout
    if st.algebraic not in ("block", "newton"):
        raise ValueError(f"RK4GLSettings.algebraic must be 'block' or 'newton', got {st.algebraic!r}")
    stp = asm.stepper(prep, newton=st.algebraic == "newton")
    idx = np.arange(B)
    h = 1.0 / (freq * N)
    omega = 2 * np.pi * freq
    z, y = stp.rest()
    n_max = st.max_periods * N + 2
    hist = _Histories(alphas, n_max, st.history, st.engine)
    cfac = h[None, :] ** (-alphas)                       # (nf, B)
    T_cur = np.zeros((nfrac, B))
    T_new = np.zeros((nfrac, B))
    truncated = st.history is not None

    phase = 2 * np.pi * np.arange(N) / N
    s0, c0 = np.sin(phase), np.cos(phase)
    sh, ch = np.sin(phase + np.pi / N), np.cos(phase + np.pi / N)
    s1, c1 = np.roll(s0, -1), np.roll(c0, -1)
    X1 = dft_first_harmonic(s0)  # per unit (a/2)

    prev_FT = None
    steps = 0
    row_steps = 0
    nh = asm.nh_all
    stage = stp.stage
    disp = stp.displacements
    rec_forces = "all" if st.traces else True

    finished = np.zeros(B, dtype=bool)  # rows whose outcome is complete (for an interrupt)

    def result() -> TimeResult:
        if st.traces and traces is not None:
            traces["excitation_contribution"] = {els[i].name: float(s) for i, s in _excitation_signs(asm).items()}
        return TimeResult(out_K, out_conv, out_periods, out_change, out_pmin, reason, out_harm, traces, steps,
                          out_trunc, row_steps, hist.kind)

    try:
        for period in range(st.max_periods):
            Ba = len(idx)
            FT = np.empty((N, Ba))
            pmin = np.full(Ba, np.inf)
            rec = None
            if st.traces:
                rec = {"x": np.empty((N, Ba)), "F_mech": np.empty((N, len(asm.mech), Ba)),
                       "P": np.empty((N, nh - 1, Ba)), "z": np.empty((N, asm.n_states, Ba)),
                       "F_tr": np.empty((N, len(asm.tr), Ba))}
            if truncated:
                umax = np.full((nfrac, Ba), -np.inf)
                umin = np.full((nfrac, Ba), np.inf)
                usum = np.zeros((nfrac, Ba))
                dmax = np.zeros((nfrac, Ba))
            good = np.ones(Ba, dtype=bool)
            half = amp / 2
            halfw = half * omega
            hh = h
            h2 = 0.5 * h
            h6 = h / 6.0
            # rows that blow up turn non-finite: they are flagged at the end of the period and leave
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                for k in range(N):
                    x1, v1 = half * s0[k], halfw * c0[k]
                    x2, v2 = half * sh[k], halfw * ch[k]
                    x4, v4 = half * s1[k], halfw * c1[k]
                    # stage 1: history ending at t_n
                    u = disp(z, x1)
                    uf = u[fsel]
                    hist.push(uf, T_new)
                    d = uf + T_cur
                    if truncated:
                        np.maximum(umax, uf, out=umax)
                        np.minimum(umin, uf, out=umin)
                        usum += uf
                        np.maximum(dmax, np.abs(d), out=dmax)
                    d *= cfac
                    y, ok, k1, (FTk, P, F) = stage(z, x1, v1, u, d, y, rec_forces)
                    good &= ok
                    FT[k] = FTk
                    if nh > 1:
                        np.minimum(pmin, P.min(axis=0), out=pmin)
                    if rec is not None:
                        rec["x"][k] = x1
                        rec["F_mech"][k] = F
                        rec["P"][k] = P
                        rec["z"][k] = z
                        Pf = np.vstack([np.zeros((1, len(idx))), P])
                        rec["F_tr"][k] = stp.prep.areas.T * (Pf[asm.tr_ha] - Pf[asm.tr_hb])
                    # stages 2 and 3: half-step history
                    Th = 0.5 * (T_cur + T_new)
                    zs = z + h2 * k1
                    u = disp(zs, x2)
                    d = cfac * (u[fsel] + Th)
                    y2, ok, k2, _ = stage(zs, x2, v2, u, d, y)
                    good &= ok
                    zs = z + h2 * k2
                    u = disp(zs, x2)
                    d = cfac * (u[fsel] + Th)
                    y3, ok, k3, _ = stage(zs, x2, v2, u, d, y2)
                    good &= ok
                    # stage 4: history ending at t_n + h
                    zs = z + hh * k3
                    u = disp(zs, x4)
                    d = cfac * (u[fsel] + T_new)
                    y4, ok, k4, _ = stage(zs, x4, v4, u, d, y3)
                    good &= ok
                    z = z + h6 * (k1 + 2 * k2 + 2 * k3 + k4)
                    T_cur, T_new = T_new, T_cur
                    y = y4
            steps += N
            row_steps += N * Ba
            FT = FT.T                                   # (Ba, N)
            bad = ~good | ~np.all(np.isfinite(z), axis=0) | ~np.all(np.isfinite(FT), axis=1)
            ptp = FT.max(axis=1) - FT.min(axis=1)
            if prev_FT is not None:
                change = np.sqrt(np.mean((FT - prev_FT) ** 2, axis=1)) / np.where(ptp > 0, ptp, np.inf)
            else:
                change = np.full(Ba, np.inf)
            done = (change < st.tolerance) & ~bad
            last = period == st.max_periods - 1
            leave = done | bad | last
            if np.any(leave):
                rows = idx[leave]
                F1 = dft_first_harmonic(FT[leave])
                K = F1 / (half[leave] * X1)
                ok_rows = done[leave]
                out_K[rows] = np.where(ok_rows, K, np.nan)
                out_conv[rows] = ok_rows
                out_periods[rows] = period + 1
                out_change[rows] = change[leave]
                out_pmin[rows] = np.where(np.isfinite(pmin[leave]), pmin[leave], np.nan)
                spec = np.abs(np.fft.rfft(FT[leave], axis=1))
                out_harm[rows] = spec[:, 2:6] / np.maximum(spec[:, 1:2], 1e-300) if N >= 12 else np.nan
                if truncated and nfrac:
                    est = [truncation_estimate(alphas[j, rows], st.history, steps, N, usum[j, leave] / N,
                                               0.5 * (umax[j, leave] - umin[j, leave]), dmax[j, leave])
                           for j in range(nfrac)]
                    out_trunc[rows] = np.max(est, axis=0)
                for r, b_, d_ in zip(rows, bad[leave], done[leave]):
                    if b_:
                        reason[r] = "diverged: non-finite state or algebraic solve failed"
                    elif not d_:
                        reason[r] = f"no steady state within {st.max_periods} periods"
                if st.traces:
                    if traces is None:
                        traces = {"t": np.full((B, N), np.nan), "x": np.full((B, N), np.nan),
                                  "F_T": np.full((B, N), np.nan)}
                        for nm in [els[i].name for i in asm.mech] + [els[i].name for i in asm.tr]:
                            traces[f"force[{nm}]"] = np.full((B, N), np.nan)
                        for nm in asm.hyd_free:
                            traces[f"p[{nm}]"] = np.full((B, N), np.nan)
                        for nm in asm.state_names:
                            traces[nm] = np.full((B, N), np.nan)
                    traces["t"][rows] = (period * N + np.arange(N))[None, :] * h[leave][:, None]
                    traces["x"][rows] = rec["x"][:, leave].T
                    traces["F_T"][rows] = FT[leave]
                    for k, i in enumerate(asm.mech):
                        traces[f"force[{els[i].name}]"][rows] = rec["F_mech"][:, k, leave].T
                    for k, i in enumerate(asm.tr):
                        traces[f"force[{els[i].name}]"][rows] = rec["F_tr"][:, k, leave].T
                    for k, nm in enumerate(asm.hyd_free):
                        traces[f"p[{nm}]"][rows] = rec["P"][:, k, leave].T
                    for k, nm in enumerate(asm.state_names):
                        traces[nm][rows] = rec["z"][:, k, leave].T
                finished[rows] = True
                keep = ~leave
                if not np.any(keep):
                    break
                kidx = np.flatnonzero(keep)
                idx = idx[keep]
                z, y = z[:, keep], y[:, keep]
                h, omega, amp = h[keep], omega[keep], amp[keep]
                FT = FT[keep]
                stp = stp.take(kidx)
                stage, disp = stp.stage, stp.displacements
                cfac = cfac[:, keep]
                T_cur, T_new = T_cur[:, keep], T_new[:, keep]
                hist.keep(keep)
            prev_FT = FT
            if progress is not None:
                progress(B - len(idx), B)
    except KeyboardInterrupt:
        # Ctrl-C: hand back the rows that had finished, blank the others
        out_K[~finished] = np.nan
        out_conv[~finished] = False
        for r in np.flatnonzero(~finished):
            reason[r] = "interrupted before this point finished"
        raise SolverInterrupted(result(), finished) from None
    return result()


def _excitation_signs(asm: Assembly) -> dict[int, float]:
    """Element index -> sign with which its force enters F_T (elements at the excitation node)."""
    out = {}
    for k, i in enumerate(asm.mech):
        if asm.Dm[k, 1]:
            out[i] = asm.Dm[k, 1]
    for t, i in enumerate(asm.tr):
        if asm.Dtm[t, 1]:
            out[i] = asm.Dtm[t, 1]
    return out
