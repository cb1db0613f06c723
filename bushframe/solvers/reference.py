"""Plain RK4/GL reference solver: the paper's algorithm one row at a time.

This is the baseline that :func:`~bushframe.solvers.rk4gl.solve_rk4gl` is
benchmarked and cross-checked against. It computes the same numbers by the
most direct route:

* one row (frequency, amplitude, parameter set) at a time, no batching;
* the GL history sum of every fractional element by the direct ``O(n)``
  dot product at every step (:class:`~bushframe.gl.DirectHistory`, one row);
* the algebraic network equations by Newton's method on the full Jacobian
  (:meth:`Assembly.solve` and :meth:`Assembly.derivatives` with ``B = 1``);
* the same RK4 stage histories (eq. 25a-d), steady-state test and DFT.

It is slow on purpose and meant for tests and benchmarks, not sweeps.
"""
from __future__ import annotations

import numpy as np

from ..assembler import Assembly, Prepared
from ..gl import DirectHistory
from .base import COMMON_DIAGNOSTICS, Capability, Reason, Solver, SteadyState
from .rk4gl import RK4GLSettings, truncation_estimate
from .rk4gl.solver import RK4GLSolver

__all__ = ["solve_reference", "ReferenceSolver"]


def _push(hist, u, start, k: int, N: int) -> list:
    """Push ``u[n]`` (1, nf) into the row's engines; ``T(n+1)`` per element (plus the periodic past, if any)."""
    if start is None:
        return [hist[j].push(u[:, j]) for j in range(len(hist))]
    return [hist[j].push(u[:, j] - start.u[j, :, k]) + start.T[j, :, (k + 1) % N] for j in range(len(hist))]


def _solve_row(asm: Assembly, prep: Prepared, f: float, a_pp: float, st: RK4GLSettings, start=None) -> dict:
    """One row: march from rest (or from its periodic start, a one-row ``PeriodicStart``) until the
    steady-state test passes."""
    N = int(st.points_per_period)
    els = asm.network.elements
    fpos = [asm.layout.frac_position[i] for i in asm.layout.frac]
    alphas = [float(prep.eparams[i][type(els[i].element).fractional][0]) for i in asm.layout.frac]
    h = 1.0 / (f * N)
    w = 2 * np.pi * f
    half = a_pp / 2
    n_max = st.max_periods * N + 2
    hist = [DirectHistory(a, n_max, st.history) for a in alphas]
    cf = [h ** (-a) for a in alphas]
    z = asm.rest_state(prep)
    y = asm.rest_unknowns(prep)
    T = [np.zeros(1) for _ in alphas]
    if start is not None:
        z = np.array(start.z0.T, dtype=float)
        T = [np.array(start.T[j, :, 0], dtype=float) for j in range(len(alphas))]
    e1 = np.exp(-2j * np.pi * np.arange(N) / N)
    X1 = np.sin(2 * np.pi * np.arange(N) / N) @ e1
    prev = None
    out = {"K": np.nan + 0j, "converged": False, "periods": 0, "change": np.nan, "pmin": np.nan,
           "harm": np.full(4, np.nan), "reason": "", "trunc": 0.0, "steps": 0}
    for period in range(st.max_periods):
        FT = np.empty(N)
        pmin = np.inf
        bad = False
        nf = len(alphas)
        umax, umin, usum, dmax = np.full(nf, -np.inf), np.full(nf, np.inf), np.zeros(nf), np.zeros(nf)
        for k in range(N):
            ph = 2 * np.pi * k / N
            x1, v1 = np.array([half * np.sin(ph)]), np.array([half * w * np.cos(ph)])
            ph2 = ph + np.pi / N
            x2, v2 = np.array([half * np.sin(ph2)]), np.array([half * w * np.cos(ph2)])
            ph4 = 2 * np.pi * ((k + 1) % N) / N
            x4, v4 = np.array([half * np.sin(ph4)]), np.array([half * w * np.cos(ph4)])
            # stage 1: history T(n) ending at t_n; T(n+1) once u[n] is known
            u = asm.layout.element_displacements(z, x1)[:, fpos]
            T_new = _push(hist, u, start, k, N)
            d = {i: cf[j] * (u[:, j] + T[j]) for j, i in enumerate(asm.layout.frac)}
            umax, umin, usum = np.maximum(umax, u[0]), np.minimum(umin, u[0]), usum + u[0]
            dmax = np.maximum(dmax, np.abs([u[0, j] + T[j][0] for j in range(nf)]))
            y, ok, (F, Rm) = asm.solve(prep, z, x1, v1, d, y, forces=True)
            bad |= not ok[0]
            FT[k] = Rm[0, 1]
            P = asm.layout.pressures(y)
            if asm.layout.n_hyd_nodes > 1:
                pmin = min(pmin, P[0, 1:].min())
            k1 = asm.derivatives(prep, z, y, x1, v1, d)
            # stages 2 and 3: half-step history (T(n) + T(n+1)) / 2
            zs = z + 0.5 * h * k1
            u = asm.layout.element_displacements(zs, x2)[:, fpos]
            d = {i: cf[j] * (u[:, j] + 0.5 * (T[j] + T_new[j])) for j, i in enumerate(asm.layout.frac)}
            y2, ok, _ = asm.solve(prep, zs, x2, v2, d, y)
            bad |= not ok[0]
            k2 = asm.derivatives(prep, zs, y2, x2, v2, d)
            zs = z + 0.5 * h * k2
            u = asm.layout.element_displacements(zs, x2)[:, fpos]
            d = {i: cf[j] * (u[:, j] + 0.5 * (T[j] + T_new[j])) for j, i in enumerate(asm.layout.frac)}
            y3, ok, _ = asm.solve(prep, zs, x2, v2, d, y2)
            bad |= not ok[0]
            k3 = asm.derivatives(prep, zs, y3, x2, v2, d)
            # stage 4: history T(n+1) ending at t_n + h
            zs = z + h * k3
            u = asm.layout.element_displacements(zs, x4)[:, fpos]
            d = {i: cf[j] * (u[:, j] + T_new[j]) for j, i in enumerate(asm.layout.frac)}
            y4, ok, _ = asm.solve(prep, zs, x4, v4, d, y3)
            bad |= not ok[0]
            k4 = asm.derivatives(prep, zs, y4, x4, v4, d)
            z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            T = T_new
            y = y4
        out["steps"] += N
        bad |= not (np.all(np.isfinite(z)) and np.all(np.isfinite(FT)))
        ptp = FT.max() - FT.min()
        change = np.sqrt(np.mean((FT - prev) ** 2)) / (ptp if ptp > 0 else np.inf) if prev is not None else np.inf
        done = change < st.tolerance and not bad
        last = period == st.max_periods - 1
        if done or bad or last:
            out.update(periods=period + 1, change=change, converged=bool(done),
                       pmin=pmin if np.isfinite(pmin) else np.nan)
            out["K"] = (FT @ e1) / (half * X1) if done else np.nan + 0j
            spec = np.abs(np.fft.rfft(FT))
            if N >= 12:
                out["harm"] = spec[2:6] / max(spec[1], 1e-300)
            if bad:
                out["reason"] = "diverged: non-finite state or algebraic solve failed"
            elif not done:
                out["reason"] = f"no steady state within {st.max_periods} periods"
            if st.history is not None and alphas:
                out["trunc"] = float(np.max(truncation_estimate(np.array(alphas), st.history, out["steps"], N,
                                                                usum / N, 0.5 * (umax - umin), dmax)))
            return out
        prev = FT
    return out  # pragma: no cover - max_periods == 0


def solve_reference(asm: Assembly, prep: Prepared, freq_hz, amp_pp_m,
                    settings: RK4GLSettings | None = None, progress=None) -> SteadyState:
    """Steady state and dynamic stiffness of every row, one row at a time.

    Same arguments and result as :func:`~bushframe.solvers.rk4gl.solve_rk4gl`
    (``traces`` are not recorded; ``settings.engine`` is ignored: the history
    is always the direct sum). With ``settings.start = "periodic"`` every row
    starts from the same periodic start as there
    (:func:`~bushframe.solvers.rk4gl.start.periodic_start`).
    """
    from .rk4gl.start import periodic_start  # noqa: PLC0415

    st = settings or RK4GLSettings()
    B = prep.B
    freq = np.asarray(freq_hz, dtype=float) * np.ones(B)
    amp = np.asarray(amp_pp_m, dtype=float) * np.ones(B)
    try:
        start = (periodic_start(asm, prep, freq, amp, int(st.points_per_period), st.history)
                 if st.start == "periodic" else None)
    except KeyboardInterrupt:       # no row of the march has finished (harmonic balance's rows are not ours)
        raise KeyboardInterrupt from None
    res = []
    for b in range(B):
        one = None if start is None else start.take(np.arange(B) == b)
        res.append(_solve_row(asm, prep.take(np.array([b])), float(freq[b]), float(amp[b]), st, one))
        if progress is not None:
            progress(b + 1, B)
    steps = [r["steps"] for r in res]
    conv = np.array([r["converged"] for r in res], dtype=bool)
    code = np.array([Reason.OK if r["converged"] else (Reason.DIVERGED if r["reason"].startswith("diverged")
                                                       else Reason.NOT_CONVERGED) for r in res])
    diag = {"periods": np.array([r["periods"] for r in res], dtype=int),
            "change": np.array([r["change"] for r in res], dtype=float),
            "min_pressure_pa": np.array([r["pmin"] for r in res], dtype=float),
            "harmonic_ratio_2_5": np.array([r["harm"] for r in res]).reshape(B, 4),
            "history_truncation_error": np.array([r["trunc"] for r in res], dtype=float)}
    stats = {"steps": max(steps, default=0), "row_steps": int(sum(steps)),
             "history_engine": "DirectHistory" if asm.layout.frac else ""}
    return SteadyState("reference", np.array([r["K"] for r in res], dtype=complex), conv, code,
                       [r["reason"] for r in res], diagnostics=diag, stats=stats, settings=st)


class ReferenceSolver(Solver):
    """The paper's RK4/GL algorithm one row at a time (the baseline of the fast solvers).

    Slow on purpose (about 4 s per row of IV-1 at N_h = 512): for checks and
    benchmarks. Takes the same :class:`~bushframe.solvers.rk4gl.RK4GLSettings`
    and model-file keys as ``rk4gl``.
    """

    name = "reference"
    summary = "the paper's RK4/GL algorithm one row at a time, direct GL sums (slow; for checks)"
    Settings = RK4GLSettings
    capabilities = frozenset({Capability.NONLINEAR, Capability.HARMONICS})
    diagnostics = COMMON_DIAGNOSTICS
    settings_from_model = classmethod(RK4GLSolver.settings_from_model.__func__)
    memory_per_row = RK4GLSolver.memory_per_row

    def solve(self, asm, prep, freq_hz, amp_pp_m, *, progress=None, start=None, sensitivities=None) -> SteadyState:
        with np.errstate(all="ignore"):
            return solve_reference(asm, prep, freq_hz, amp_pp_m, self.settings, progress=progress)
