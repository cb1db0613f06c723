"""Harmonic balance on the solver contract."""
from __future__ import annotations

from ..base import COMMON_DIAGNOSTICS, Capability, DiagnosticSpec, MemoryEstimate, Solver, SteadyState
from .driver import solve_hb
from .settings import HBSettings

__all__ = ["HarmonicBalanceSolver"]


class HarmonicBalanceSolver(Solver):
    """The periodic steady state solved directly by harmonic balance (see :mod:`bushframe.solvers.hb`).

    Exact fractional derivatives per harmonic, exact Jacobians from the element
    partials, harmonics and instants adapted per row until ``K`` settles to
    ``k_tol``; every converged row hands back its state as a warm start. With
    ``sensitivities=`` also ``dK/dtheta`` at the converged balance, by the
    implicit function theorem (:mod:`bushframe.solvers.hb.sensitivity`).
    """

    name = "hb"
    summary = "harmonic balance: the periodic steady state directly, adaptive harmonics, warm starts"
    Settings = HBSettings
    capabilities = frozenset({Capability.NONLINEAR, Capability.HARMONICS, Capability.TRACES,
                              Capability.ELEMENT_DIAGNOSTICS, Capability.WARM_START, Capability.INTERRUPT,
                              Capability.SENSITIVITIES})
    diagnostics = COMMON_DIAGNOSTICS + (
        DiagnosticSpec("harmonics", "-", "harmonics H of the reported solution", kind="i"),
        DiagnosticSpec("samples", "-", "instants M per period of the reported solution", kind="i"),
        DiagnosticSpec("residual", "-", "scaled residual RMS after the last Newton step"),
        DiagnosticSpec("k_change", "-", "relative change of K at the last refinement"),
        DiagnosticSpec("iterations", "-", "Newton iterations over all levels", kind="i"),
        DiagnosticSpec("K_last", "N/m", "last computed K, also of rows that did not settle", kind="c"),
        DiagnosticSpec("warm_start", "-", "with a warm start: rows whose solution came from the given state",
                       kind="b"),
    )

    def solve(self, asm, prep, freq_hz, amp_pp_m, *, progress=None, start=None, sensitivities=None) -> SteadyState:
        import numpy as np  # noqa: PLC0415

        with np.errstate(all="ignore"):
            res = solve_hb(asm, prep, freq_hz, amp_pp_m, settings=self.settings, progress=progress, start=start)
        if sensitivities:   # dK/dtheta at the converged balance (implicit function theorem)
            from .sensitivity import hb_sensitivities  # noqa: PLC0415

            res.sensitivities = hb_sensitivities(asm, prep, freq_hz, amp_pp_m, res, sensitivities, self.settings)
        return res

    def memory_per_row(self, asm) -> MemoryEstimate:
        """Dense Jacobians of the largest harmonic count and the instants' work arrays."""
        lay = asm.layout
        hmax = int(self.settings.max_harmonics)
        spm = int(self.settings.samples_per_harmonic)
        n = max(1, lay.n_states) * (2 * hmax + 1)
        M = spm * hmax
        return MemoryEstimate(8.0 * (4 * n * n + 6 * M * (lay.m + 1) ** 2), 0.0,
                              "harmonic balance (dense Jacobians)", "reduce the harmonics (max_harmonics)")
