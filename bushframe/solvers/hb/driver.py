"""Entry point of HB, :func:`solve_hb`: batches in parts, the refinement ladder per part, continuation, traces."""
from __future__ import annotations

import time

import numpy as np

from ...assembler import Assembly, Prepared
from ...errors import SolverInterrupted
from ..base import Reason, SteadyState
from ..diagnostics import apply_diagnoses
from .fourier import _resample
from .ladder import _Ladder
from .linalg import _blas_threads
from .machinery import _HB
from .newton import _put_signals
from .settings import HBSettings, HBStart
from .structure import _Rows, _Structure

#: default instants per period of the traces
_TRACE_POINTS = 256


def solve_hb(asm: Assembly, prep: Prepared, freq_hz, amp_pp_m, settings: HBSettings | None = None,
             progress=None, start: HBStart | None = None, refine: bool | None = None,
             fallback: bool | None = None) -> SteadyState:
    """Periodic steady state and dynamic stiffness of every row by harmonic balance.

    Parameters
    ----------
    asm : Assembly
        The assembled network (any network the assembler accepts).
    prep : Prepared
        Batch of ``B`` rows (:meth:`Assembly.prepare`).
    freq_hz : array_like (B,)
        Excitation frequency of each row [Hz].
    amp_pp_m : array_like (B,)
        Peak-to-peak excitation amplitude of each row [m];
        ``x(t) = (x_a/2) sin(2 pi f t)``.
    settings : HBSettings, optional
    progress : callable, optional
        Called as ``progress(done_rows, total_rows)`` after each refinement round.
    start : HBStart, optional
        Warm start, aligned with the rows (``len(start) == B``): a row with a
        state runs damped Newton from its ``Z``, ``Y`` at its ``(H, M)``
        (typically :attr:`SteadyState.state` of the same points at nearby
        parameters); rows without one start from the linear response.
    refine : bool, optional
        Warm-started rows continue the refinement ladder from their
        ``(H, M)`` until ``K`` settles to ``k_tol`` (True), or stop as soon as
        Newton converges there (False: converged iff Newton converges,
        ``K`` of that discretisation, ``k_change`` NaN). Cold rows always
        refine. Default ``settings.warm_refine``.
    fallback : bool, optional
        A warm-started row whose Newton iteration fails restarts from the
        linear response with the full refinement ladder (True), else it is
        reported as not converged. Default ``settings.warm_fallback``.

    Returns
    -------
    SteadyState
        ``K`` [N/m] (NaN where not converged), ``converged``, reason codes
        and messages, per-row ``diagnostics`` (see
        :class:`~bushframe.solvers.hb.HarmonicBalanceSolver`), element
        diagnostics from the converged instants, the final ``state``
        (:class:`HBStart`) of the converged rows and, on request, ``traces``.

    Raises
    ------
    SolverInterrupted
        On Ctrl-C (KeyboardInterrupt, also from ``progress``), carrying the
        partial :class:`SteadyState` (no traces) and the mask of the rows that
        had finished.
    ValueError
        A ``start`` whose length or array shapes do not fit the batch.
    """
    settings = settings or HBSettings()
    refine = settings.warm_refine if refine is None else refine
    fallback = settings.warm_fallback if fallback is None else fallback
    B = prep.B
    part = int(settings.batch_rows) if settings.batch_rows else B
    if part < 1:
        raise ValueError(f"HBSettings.batch_rows must be a positive integer or None, got {settings.batch_rows!r}")
    with _blas_threads(settings.blas_threads):
        if B <= part:
            return _solve(asm, prep, freq_hz, amp_pp_m, settings, progress, start, refine, fallback)
        freq = np.broadcast_to(np.asarray(freq_hz, dtype=float), (B,))
        amp = np.broadcast_to(np.asarray(amp_pp_m, dtype=float), (B,))
        if start is not None and len(start) != B:
            raise ValueError(f"start has {len(start)} rows, the batch {B}")
        t0 = time.perf_counter()
        parts: list[SteadyState] = []
        spans = [np.arange(a, min(B, a + part)) for a in range(0, B, part)]
        for k, idx in enumerate(spans):
            off = int(idx[0])
            prog = None if progress is None else (lambda d, t, off=off: progress(off + d, B))
            try:
                parts.append(_solve(asm, prep.take(idx), freq[idx], amp[idx], settings, prog,
                                    None if start is None else start.take(idx), refine, fallback))
            except SolverInterrupted as stop:  # the finished parts and the finished rows of this one
                done = np.zeros(B, dtype=bool)
                done[:off] = True
                done[idx] = stop.done
                rest = [_unsolved_like(stop.partial, len(j)) for j in spans[k + 1:]]
                res = _join_results(parts + [stop.partial] + rest, t0)
                raise SolverInterrupted(res, done) from None
        return _join_results(parts, t0)


def _unsolved_like(template: SteadyState, n: int) -> SteadyState:
    """``n`` rows not solved (interrupted before their part started), with the fields of ``template``."""
    diag = {}
    for k, v in template.diagnostics.items():
        v = np.asarray(v)
        fill = np.nan if v.dtype.kind in "fc" else False if v.dtype.kind == "b" else 0
        diag[k] = np.full((n,) + v.shape[1:], fill, dtype=v.dtype)
    return SteadyState("hb", np.full(n, np.nan + 0j), np.zeros(n, dtype=bool), np.full(n, int(Reason.INTERRUPTED)),
                       ["interrupted before this point finished"] * n, diagnostics=diag,
                       stats=dict(template.stats), settings=template.settings, state=HBStart.empty(n))


def _join_results(parts: list, t0: float) -> SteadyState:
    """The results of consecutive parts of a batch as one (rows in order)."""
    res = SteadyState.concatenate(parts)
    res.stats["elapsed_s"] = time.perf_counter() - t0
    if any(r.state is not None for r in parts):
        Z: list = []
        Y: list = []
        for r in parts:
            part_state = r.state if r.state is not None else HBStart.empty(len(r.K))
            Z += part_state.Z
            Y += part_state.Y
        res.state = HBStart(Z, Y)
    return res


def _check_start(start: HBStart, B: int, structure: _Structure) -> HBStart:
    """``start`` validated against a batch of B rows (shapes of Z and Y, M >= 2H + 1)."""
    if not isinstance(start, HBStart):
        raise ValueError(f"start must be an HBStart, got {type(start).__name__}")
    if len(start) != B:
        raise ValueError(f"start has {len(start)} rows, the batch {B}")
    for b in np.flatnonzero(start.has):
        H, M = int(start.harmonics[b]), int(start.samples[b])
        zs, ys = np.shape(start.Z[b]), np.shape(start.Y[b])
        if H < 1 or zs != (structure.n_s, 2 * H + 1) or ys != (M, structure.m) or M < 2 * H + 1:
            raise ValueError(f"start row {b}: Z {zs} and Y {ys} do not fit {structure.n_s} states, "
                             f"{structure.m} unknowns (Z (n_s, 2H+1), Y (M, m), M >= 2H+1)")
    return start


def _state_of(final: dict, B: int) -> HBStart:
    """The :class:`HBStart` of the converged rows in ``final`` (row -> (Z, Y)); None elsewhere."""
    Z: list = [None] * B
    Y: list = [None] * B
    for b, (Zb, Yb) in final.items():
        Z[b], Y[b] = Zb, Yb
    return HBStart(Z, Y)


def _solve(asm: Assembly, prep: Prepared, freq_hz, amp_pp_m, settings: HBSettings, progress,
           start: HBStart | None = None, refine: bool = True, fallback: bool = True) -> SteadyState:
    """:func:`solve_hb` with the settings resolved."""
    t_start = time.perf_counter()
    B = prep.B
    freq = np.broadcast_to(np.asarray(freq_hz, dtype=float), (B,)).copy()
    amp = np.broadcast_to(np.asarray(amp_pp_m, dtype=float), (B,)).copy()
    hb = _HB(asm, settings)
    structure = hb.structure
    hb.use_block_plan(prep)
    H0 = max(1, int(settings.harmonics))
    Hmax = max(H0, int(settings.max_harmonics))
    M0 = max(int(settings.samples_per_harmonic) * H0, 2 * H0 + 2)
    Mmax = max(M0, int(settings.max_samples))

    zrest = asm.rest_state(prep)
    yrest = asm.rest_unknowns(prep) if structure.m else np.zeros((B, 0))
    if start is not None:
        start = _check_start(start, B, structure)
    rows_all = _Rows(structure, prep, 2 * np.pi * freq, amp, zrest, yrest)
    Z0, Y0 = hb.linear_start(rows_all, H0, M0)   # also the variable scales of every row, warm or not
    rows_all.rscale = None
    ladder = _Ladder(settings, B, (H0, M0), (Hmax, Mmax), Z0, Y0, start, refine, fallback)
    try:
        while not np.all(ladder.finished):
            pend = np.flatnonzero(~ladder.finished)
            for H, M, warm in ladder.levels(pend):
                # taken here, not when the levels are listed: rows an earlier level moved to (H, M) join now
                group = ladder.rows_at(pend, H, M, warm)
                if len(group):
                    _solve_level(hb, ladder, rows_all.take(group), group, H, M, warm, freq)
            if progress is not None:
                progress(int(np.count_nonzero(ladder.finished)), B)
    except KeyboardInterrupt:
        # Ctrl-C: hand back the rows that had finished (their K, converged and reason are final)
        done = ladder.interrupt()
        kept = {b: v for b, v in ladder.final.items() if done[b]}
        res = ladder.result(None, _state_of(kept, B), t_start)
        _element_diagnostics(hb, rows_all, ladder, res)
        raise SolverInterrupted(res, done) from None
    traces = _traces(hb, rows_all, ladder.final, freq, settings) if settings.traces else None
    res = ladder.result(traces, _state_of(ladder.final, B), t_start)
    _element_diagnostics(hb, rows_all, ladder, res)
    return res


def _solve_level(hb: _HB, ladder: _Ladder, rows: _Rows, group: np.ndarray, H: int, M: int, warm: bool,
                 freq) -> None:
    """Newton at ``(H, M)`` for the batch rows ``group`` (their :class:`_Rows`: ``rows``), recorded on the ladder.

    Cold rows at their first level that fail while others converge are
    retried by continuation in frequency (``settings.continuation``).
    """
    settings = hb.settings
    Z, Y = ladder.states(group)
    signals: dict = {}
    Z, Y, ok, its, res, why, FT, pm = hb.newton(rows, Z, Y, H, settings.max_iterations, signals=signals,
                                                tol=ladder.tolerance(group))
    ladder.iters[group] += its
    first = ~ladder.refined[group]
    if settings.continuation and not warm and np.all(first) and np.any(ok) and not np.all(ok):
        Z, Y, ok, its2, res, why, FT, pm = _continuation(hb, rows, Z, Y, ok, res, why, FT, pm, H, freq[group],
                                                         signals)
        ladder.iters[group] += its2
    K, rt = _stiffness(np.where(ok[:, None], FT, 0.0), rows.amp)
    ladder.after_solve(group, H, M, ok, res, why, K, rt, pm, Z, Y, signals)


def _group_keys(rows: _Rows) -> np.ndarray:
    """Integer label per row: rows with equal amplitude and parameters share it."""
    cols = [rows.amp]
    for ep in rows.prep.eparams:
        cols += [np.asarray(v, dtype=float) for v in ep.values()]
    _, lab = np.unique(np.stack(cols, axis=1), axis=0, return_inverse=True)
    return lab.reshape(-1)


def _continuation(hb: _HB, rows: _Rows, Z, Y, ok, res, why, FT, pm, H, freq, signals: dict | None = None):
    """Retry failed rows from converged rows of the same group, nearest in frequency first.

    A failed row starts from its converged neighbour's solution at the
    neighbour's frequency and marches to its own in 1, 2, 4 or 8 steps.
    """
    lab = _group_keys(rows)
    its = np.zeros(rows.R, dtype=int)
    maxit = hb.settings.max_iterations
    while not np.all(ok):
        fail = np.flatnonzero(~ok)
        src = np.full(rows.R, -1)
        for q in fail:
            cand = np.flatnonzero(ok & (lab == lab[q]))
            if len(cand):
                src[q] = cand[np.argmin(np.abs(freq[cand] - freq[q]))]
        tried = fail[src[fail] >= 0]
        if not len(tried):
            break
        om_t = rows.omega[tried]
        om_s = rows.omega[src[tried]]
        done = np.zeros(len(tried), dtype=bool)
        for nsub in (1, 2, 4, 8):
            rem = np.flatnonzero(~done)
            if not len(rem):
                break
            s2 = rows.take(tried[rem])
            Zc, Yc = Z[src[tried[rem]]].copy(), Y[src[tried[rem]]].copy()
            okc = np.ones(len(rem), dtype=bool)
            sig: dict = {}
            for j in range(1, nsub + 1):
                s2.omega = om_s[rem] + (om_t[rem] - om_s[rem]) * (j / nsub)
                s2.rscale = None
                sig = {}
                Zc, Yc, okj, itj, rj, wj, FTj, pj = hb.newton(s2, Zc, Yc, H, maxit, signals=sig)
                its[tried[rem]] += itj
                okc &= okj
            for n_, q in enumerate(rem):
                if okc[n_]:
                    t = tried[q]
                    done[q] = True
                    Z[t], Y[t], res[t], FT[t], pm[t], why[t] = Zc[n_], Yc[n_], rj[n_], FTj[n_], pj[n_], ""
                    if signals is not None:
                        _put_signals(signals, {i: {k: v[n_:n_ + 1] for k, v in d.items()} for i, d in sig.items()},
                                     [t], slice(None), rows.R)
        ok[tried[done]] = True
        if not np.any(done):
            break
    return Z, Y, ok, its, res, why, FT, pm


def _traces(hb: _HB, rows_all: _Rows, final: dict, freq, settings: HBSettings) -> dict:
    """Periodic traces of every converged row at N instants (NaN rows elsewhere).

    A row whose solution has a multiple of N instants gives its own
    converged values at every (M/N)-th instant; other rows solve the
    algebraic equations at the N instants for their converged states.
    """
    asm, structure = hb.asm, hb.structure
    els = structure.els
    B = rows_all.R
    N = int(settings.trace_points or _TRACE_POINTS)
    names = (["t", "x", "F_T"] + [f"force[{els[i].name}]" for i in asm.layout.mech + asm.layout.tr]
             + [f"p[{n}]" for n in asm.layout.hyd_free] + list(asm.layout.state_names))
    tr = {n: np.full((B, N), np.nan) for n in names}
    groups: dict = {}
    for b, (Zb, Yb) in final.items():
        groups.setdefault((Zb.shape[-1], Yb.shape[0]), []).append(b)
    for (N1, M), bs in groups.items():
        bs = np.array(sorted(bs))
        H = (N1 - 1) // 2
        rows = rows_all.take(bs)
        Z = np.stack([final[b][0] for b in bs])
        Y = np.stack([final[b][1] for b in bs])
        if M % N == 0:
            Yn = Y[:, ::M // N]
        else:
            Yn = hb.algebraic(rows, Z, _resample(Y, N), H)
        ev = hb.evaluate(rows, Z, Yn, H, jac=False, full=True)
        n = len(bs)
        F = ev["F"].reshape(n, N, -1)
        Pn = ev["P"].reshape(n, N, -1)
        zt = ev["z"].reshape(n, N, -1)
        xs, _ = hb.excitation(rows, N)
        tr["t"][bs] = np.arange(N)[None, :] / (freq[bs][:, None] * N)
        tr["x"][bs] = xs
        tr["F_T"][bs] = ev["FT"]
        for k, i in enumerate(asm.layout.mech):
            tr[f"force[{els[i].name}]"][bs] = F[:, :, k]
        for t, i in enumerate(asm.layout.tr):
            tr[f"force[{els[i].name}]"][bs] = rows.prep.areas[:, t, None] * (Pn[:, :, asm.layout.tr_ha[t]]
                                                                             - Pn[:, :, asm.layout.tr_hb[t]])
        for k, nm in enumerate(asm.layout.hyd_free):
            tr[f"p[{nm}]"][bs] = Pn[:, :, 1 + k]
        for k, nm in enumerate(asm.layout.state_names):
            tr[nm][bs] = zt[:, :, k]
    tr["excitation_contribution"] = {els[i].name: s for i, s in asm.layout.excitation_signs().items()}
    return tr


def _element_diagnostics(hb: _HB, rows_all: _Rows, ladder: _Ladder, res: SteadyState) -> None:
    """:meth:`Element.diagnose` of the converged rows, from the signals of their last Newton evaluation."""
    if not hb.diagnosed:
        return
    eparams = rows_all.prep.eparams
    for rows, signals in ladder.diagnosed:
        keep = rows[res.converged[rows]] if len(rows) else rows
        if not len(keep):
            continue
        pos = np.flatnonzero(res.converged[rows])
        sig = {i: {k: v[pos] for k, v in d.items()} for i, d in signals.items()}
        apply_diagnoses(res, hb.asm.network, [{k: v[keep] for k, v in ep.items()} for ep in eparams], keep, sig)


def _stiffness(FT: np.ndarray, amp: np.ndarray):
    """``K = F1/X1`` [N/m] and ``|F_k|/|F_1|``, k = 2..5, of samples FT (R, M)."""
    spec = np.fft.rfft(FT, axis=1)
    M = FT.shape[1]
    F1 = spec[:, 1]                       # sum_n F[n] exp(-2 pi i n / M)
    X1 = -0.25j * amp * M                 # the same DFT of x = (amp/2) sin(2 pi n / M)
    ratio = np.full((FT.shape[0], 4), np.nan)
    nk = min(6, spec.shape[1])
    if nk > 2:
        ratio[:, :nk - 2] = np.abs(spec[:, 2:nk]) / np.maximum(np.abs(F1)[:, None], 1e-300)
    return F1 / X1, ratio
