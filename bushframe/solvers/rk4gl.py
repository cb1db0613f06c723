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
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..assembler import Assembly, Prepared
from ..gl import make_history

__all__ = ["RK4GLSettings", "TimeResult", "solve_rk4gl", "dft_first_harmonic"]


@dataclass
class RK4GLSettings:
    """Settings of the RK4/GL steady-state solver.

    Parameters
    ----------
    points_per_period : int
        ``N_h``, steps per excitation period (``h = 1/(f N_h)``).
    max_periods : int
        Periods integrated at most before a row is reported as not converged.
    tolerance : float
        Steady-state test: RMS of the change of ``F_T`` between consecutive
        periods divided by its peak-to-peak value.
    history : int, optional
        GL history length ``N_j`` in steps; None keeps the whole history from rest.
    engine : str
        ``"fast"`` (block-FFT history sums), ``"direct"`` (O(n) sum per step) or ``"auto"``.
    traces : bool
        Return the last period's time traces.
    """

    points_per_period: int = 512
    max_periods: int = 400
    tolerance: float = 1e-3
    history: int | None = None
    engine: str = "auto"
    traces: bool = False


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


def dft_first_harmonic(sig: np.ndarray) -> np.ndarray:
    """First-harmonic DFT coefficient ``sum_n s[n] exp(-2 pi i n / N)`` over the last axis."""
    N = sig.shape[-1]
    e = np.exp(-2j * np.pi * np.arange(N) / N)
    return sig @ e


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
    """
    st = settings or RK4GLSettings()
    N = int(st.points_per_period)
    B = prep.B
    freq = np.asarray(freq_hz, dtype=float)
    amp = np.asarray(amp_pp_m, dtype=float)
    els = asm.network.elements
    fpos = [asm.frac_pos[i] for i in asm.frac]
    alphas = [prep.eparams[i][type(els[i].element).fractional] for i in asm.frac]

    out_K = np.full(B, np.nan + 0j)
    out_conv = np.zeros(B, dtype=bool)
    out_periods = np.zeros(B, dtype=int)
    out_change = np.full(B, np.nan)
    out_pmin = np.full(B, np.nan)
    out_harm = np.full((B, 4), np.nan)
    reason = [""] * B
    traces = None

    # --- active batch state
    idx = np.arange(B)
    h = 1.0 / (freq * N)
    omega = 2 * np.pi * freq
    z = asm.rest_state(prep)
    y = asm.rest_unknowns(prep)
    n_max = st.max_periods * N + 2
    engines = [make_history(a, n_max, st.history, kind=st.engine) for a in alphas]
    cfac = [h ** (-a) for a in alphas]
    T_cur = [np.zeros(B) for _ in alphas]
    P_ = prep

    phase = 2 * np.pi * np.arange(N) / N
    s0, c0 = np.sin(phase), np.cos(phase)
    sh, ch = np.sin(phase + np.pi / N), np.cos(phase + np.pi / N)
    s1, c1 = np.roll(s0, -1), np.roll(c0, -1)
    X1 = dft_first_harmonic(s0)  # per unit (a/2)

    prev_FT = None
    steps = 0
    nfrac = len(alphas)

    def disp(zs, xs):
        return asm.element_displacements(zs, xs)[:, fpos] if nfrac else None

    for period in range(st.max_periods):
        Ba = len(idx)
        FT = np.empty((Ba, N))
        pmin = np.full(Ba, np.inf)
        rec = {} if st.traces else None
        if st.traces:
            rec = {"x": np.empty((Ba, N)), "F_T": FT, "F_mech": np.empty((Ba, N, len(asm.mech))),
                   "P": np.empty((Ba, N, asm.nh_all)), "z": np.empty((Ba, N, asm.n_states)),
                   "F_tr": np.empty((Ba, N, len(asm.tr)))}
        bad = np.zeros(Ba, dtype=bool)
        half = amp / 2
        hh = h[:, None]
        for k in range(N):
            x1, v1 = half * s0[k], half * omega * c0[k]
            x2, v2 = half * sh[k], half * omega * ch[k]
            x4, v4 = half * s1[k], half * omega * c1[k]
            # stage 1
            u1 = disp(z, x1)
            d = {}
            T_new = []
            for j, i in enumerate(asm.frac):
                T_new.append(engines[j].push(u1[:, j]))
                d[i] = cfac[j] * (u1[:, j] + T_cur[j])
            y, ok, (F, Rm) = asm.solve(P_, z, x1, v1, d, y, forces=True)
            bad |= ~ok
            FT[:, k] = Rm[:, 1]
            P = asm.pressures(y)
            if asm.nh_all > 1:
                np.minimum(pmin, P[:, 1:].min(axis=1), out=pmin)
            if rec is not None:
                rec["x"][:, k] = x1
                rec["F_mech"][:, k] = F
                rec["P"][:, k] = P
                rec["z"][:, k] = z
                rec["F_tr"][:, k] = P_.areas * (P[:, asm.tr_ha] - P[:, asm.tr_hb])
            k1 = asm.derivatives(P_, z, y, x1, v1, d)
            # stages 2 and 3 (half-step history)
            zs = z + 0.5 * hh * k1
            u = disp(zs, x2)
            d = {i: cfac[j] * (u[:, j] + 0.5 * (T_cur[j] + T_new[j])) for j, i in enumerate(asm.frac)}
            y2, ok, _ = asm.solve(P_, zs, x2, v2, d, y)
            bad |= ~ok
            k2 = asm.derivatives(P_, zs, y2, x2, v2, d)
            zs = z + 0.5 * hh * k2
            u = disp(zs, x2)
            d = {i: cfac[j] * (u[:, j] + 0.5 * (T_cur[j] + T_new[j])) for j, i in enumerate(asm.frac)}
            y3, ok, _ = asm.solve(P_, zs, x2, v2, d, y2)
            bad |= ~ok
            k3 = asm.derivatives(P_, zs, y3, x2, v2, d)
            # stage 4 (history ending at t_n + h)
            zs = z + hh * k3
            u = disp(zs, x4)
            d = {i: cfac[j] * (u[:, j] + T_new[j]) for j, i in enumerate(asm.frac)}
            y4, ok, _ = asm.solve(P_, zs, x4, v4, d, y3)
            bad |= ~ok
            k4 = asm.derivatives(P_, zs, y4, x4, v4, d)
            z = z + hh / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            T_cur = T_new
            y = y4
        steps += N
        bad |= ~np.all(np.isfinite(z), axis=1) | ~np.all(np.isfinite(FT), axis=1)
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
                traces["x"][rows] = rec["x"][leave]
                traces["F_T"][rows] = FT[leave]
                for k, i in enumerate(asm.mech):
                    traces[f"force[{els[i].name}]"][rows] = rec["F_mech"][leave][:, :, k]
                for k, i in enumerate(asm.tr):
                    traces[f"force[{els[i].name}]"][rows] = rec["F_tr"][leave][:, :, k]
                for k, nm in enumerate(asm.hyd_free):
                    traces[f"p[{nm}]"][rows] = rec["P"][leave][:, :, 1 + k]
                for k, nm in enumerate(asm.state_names):
                    traces[nm][rows] = rec["z"][leave][:, :, k]
            keep = ~leave
            if not np.any(keep):
                break
            idx = idx[keep]
            z, y, h, omega, amp = z[keep], y[keep], h[keep], omega[keep], amp[keep]
            FT = FT[keep]
            P_ = P_.take(np.flatnonzero(keep))
            cfac = [c[keep] for c in cfac]
            T_cur = [t[keep] for t in T_cur]
            for e in engines:
                e.keep(keep)
        prev_FT = FT
        if progress is not None:
            progress(B - len(idx), B)
    if st.traces and traces is not None:
        traces["excitation_contribution"] = {els[i].name: float(s) for i, s in _excitation_signs(asm).items()}
    return TimeResult(out_K, out_conv, out_periods, out_change, out_pmin, reason, out_harm, traces, steps)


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
