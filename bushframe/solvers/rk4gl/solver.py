"""The RK4/GL solver on the solver contract: stability checks around the batched march."""
from __future__ import annotations

import numpy as np

from ...errors import SolverInterrupted
from ..base import COMMON_DIAGNOSTICS, Capability, DiagnosticSpec, MemoryEstimate, Reason, Solver, SteadyState
from .march import solve_rk4gl
from .settings import RK4GLSettings
from .stability import (RK4_ACCURACY_LIMIT, RK4_REFUSE_AMPLIFICATION, linear_stability, points_needed,
                        refusal_reason, step_stability)

__all__ = ["RK4GLSolver"]

#: Keys of the model file's ``solver:`` section that are RK4/GL settings (format version 1).
MODEL_FILE_KEYS = ("points_per_period", "max_periods", "tolerance", "history")


class RK4GLSolver(Solver):
    """RK4 with Grünwald-Letnikov fractional derivatives, marched to the periodic steady state.

    The paper's algorithm (section 5.2), batched over rows; see
    :mod:`bushframe.solvers.rk4gl.march`. Around the march it estimates the
    stability of the explicit step for the network linearised at rest
    (:mod:`~bushframe.solvers.rk4gl.stability`): rows far beyond the limit are
    refused (:attr:`Reason.UNSTABLE_STEP`), rows with a coarse step or a
    steady state reached only at the last allowed period get a warning.
    """

    name = "rk4gl"
    summary = "RK4 time marching with Grünwald-Letnikov fractional derivatives (the paper's method)"
    Settings = RK4GLSettings
    capabilities = frozenset({Capability.NONLINEAR, Capability.HARMONICS, Capability.TRACES,
                              Capability.ELEMENT_DIAGNOSTICS, Capability.INTERRUPT})
    diagnostics = COMMON_DIAGNOSTICS + (
        DiagnosticSpec("periods", "-", "periods integrated", kind="i"),
        DiagnosticSpec("change", "-", "last period-to-period RMS change of F_T / its peak-to-peak value"),
        DiagnosticSpec("rk4_lambda_h", "-", "largest |lambda h| of the network linearised at rest"),
        DiagnosticSpec("rk4_amplification", "-", "largest RK4 amplification |R(lambda h)| per step"),
        DiagnosticSpec("history_truncation_error", "-", "estimated relative GL error of a truncated history"),
        DiagnosticSpec("start", "-", "initial state: 0 rest, 1 linear response, 2 harmonic balance", kind="i"),
    )

    @classmethod
    def settings_from_model(cls, options, origin: str = "command line") -> RK4GLSettings:
        """Settings from the model file's ``solver:`` keys (``points_per_period``, ... and ``rk4gl:``)."""
        values = {k: options[k] for k in MODEL_FILE_KEYS if options.get(k) is not None}
        values.update(options.get(cls.name) or {})
        return cls.Settings.from_mapping(values, origin=origin)

    def solve(self, asm, prep, freq_hz, amp_pp_m, *, progress=None, start=None, sensitivities=None) -> SteadyState:
        lam_h, ampl = step_stability(asm, prep, freq_hz, self.settings)
        with np.errstate(all="ignore"):
            try:
                res = solve_rk4gl(asm, prep, freq_hz, amp_pp_m, self.settings, progress=progress)
            except SolverInterrupted as stop:
                self._check(stop.partial, lam_h, ampl)
                raise
        self._check(res, lam_h, ampl)
        return res

    def _check(self, res: SteadyState, lam_h: np.ndarray, ampl: np.ndarray) -> None:
        """Refuse rows far beyond the stability limit; warn of coarse steps and slow steady states."""
        res.diagnostics["rk4_lambda_h"] = lam_h
        res.diagnostics["rk4_amplification"] = ampl
        lh, am = np.asarray(lam_h, dtype=float), np.asarray(ampl, dtype=float)
        st = self.settings
        for r in np.flatnonzero(am > RK4_REFUSE_AMPLIFICATION):   # False where the estimate is NaN
            why = refusal_reason(st, lh[r], am[r])
            res.fail([r], Reason.UNSTABLE_STEP, why + (f" ({res.message[r]})" if res.message[r] else ""))
        conv = res.converged
        with np.errstate(invalid="ignore"):
            coarse = conv & ((am > 1 + 1e-6) | (lh > RK4_ACCURACY_LIMIT))
        for i in np.flatnonzero(coarse):
            where = ("beyond the RK4 stability limit" if am[i] > 1 + 1e-6 else
                     f"not resolved by the step (|lambda h| > {RK4_ACCURACY_LIMIT})")
            res.warn(i, f"coarse time step: the fastest mode of the linearised network is {where} "
                        f"(|lambda h| = {lh[i]:.3g}, |R(lambda h)| = {am[i]:.3g}); the result may be inaccurate "
                        f"by 1e-3 or more, check with --points-per-period {points_needed(st, lh[i])}")
        periods = res.diagnostics.get("periods")
        if periods is not None:
            for i in np.flatnonzero(conv & (np.asarray(periods) >= int(st.max_periods))):
                res.warn(i, f"slow steady state: reached only at the last allowed period ({int(st.max_periods)}); "
                            "raise --max-periods to confirm it")

    def advise(self, model, amplitudes_m, freqs_hz) -> list[str]:
        """Which points of the grid explicit RK4 cannot integrate well at this ``N_h`` (said before a long run)."""
        from ...errors import BushframeError  # noqa: PLC0415

        st = self.settings
        a = np.asarray(amplitudes_m, dtype=float).ravel()
        f = np.asarray(freqs_hz, dtype=float).ravel()
        amp, freq = np.repeat(a, len(f)), np.tile(f, len(a))
        try:
            asm = model.assembly()
            prep = asm.prepare(model.parameters.evaluate(amp), len(amp))
            with np.errstate(all="ignore"):
                lh, am = linear_stability(asm, prep, 1.0 / (freq * int(st.points_per_period)))
        except (BushframeError, ArithmeticError, ValueError, np.linalg.LinAlgError):
            return []
        coarse = (am > 1 + 1e-6) | (lh > RK4_ACCURACY_LIMIT)
        if not np.any(coarse):
            return []
        worst = int(np.nanargmax(lh))
        need = int(np.ceil(st.points_per_period * lh[worst] / (0.9 * RK4_ACCURACY_LIMIT)))
        refused = int(np.sum(am > RK4_REFUSE_AMPLIFICATION))
        return [f"{int(coarse.sum())} of {len(lh)} points have a time step too coarse for the fastest mode of the "
                f"linearised network at --points-per-period {st.points_per_period} (worst at {freq[worst]:g} Hz)"
                + (f"; {refused} of them will be reported as not converged" if refused else "")
                + f"; use --points-per-period {need} or more"]

    def memory_per_row(self, asm) -> MemoryEstimate:
        """The GL history (``max_periods x N_h`` steps x fractional elements x 16 bytes) and the period's work arrays."""
        lay = asm.layout
        st = self.settings
        n_max = int(st.max_periods) * int(st.points_per_period) + 2
        per_engine = 16.0 * n_max          # samples + pending far sums, 8 bytes each
        n_tr = max(1, len(asm.network.elements) + lay.n_hyd_nodes + lay.n_states + 3)
        trace = 8.0 * st.points_per_period * (n_tr * 3 + 8)   # traces and per-period work arrays
        nf = len(lay.frac)
        detail = (f"{int(st.max_periods)} periods x {int(st.points_per_period)} points = "
                  f"{int(st.max_periods) * int(st.points_per_period):,} steps x {nf} fractional element(s) x 16 bytes")
        hint = ("reduce --points-per-period or --max-periods (the GL history keeps every step of the run; "
                "--history does not shrink it)")
        return MemoryEstimate(per_engine * nf + trace, per_engine, detail, hint)
