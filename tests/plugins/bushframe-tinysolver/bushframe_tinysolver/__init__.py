"""A tiny third-party solver: the linearised transfer function times a gain (for contract tests)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bushframe.solvers import Reason, Solver, SolverSettings, SteadyState, setting

__all__ = ["ScaledTransferFunction", "ScaledSettings"]


@dataclass
class ScaledSettings(SolverSettings):
    """Settings of the tiny solver."""

    gain: float = setting(1.0, "factor applied to K(i w)", gt=0.0, le=10.0)


class ScaledTransferFunction(Solver):
    """``gain * K(i w)`` of the network linearised about rest."""

    name = "scaledtf"
    summary = "the linearised transfer function times a gain (a third-party test solver)"
    Settings = ScaledSettings

    def solve(self, asm, prep, freq_hz, amp_pp_m, *, progress=None, start=None, sensitivities=None):
        freq = np.asarray(freq_hz, dtype=float) * np.ones(prep.B)
        K = self.settings.gain * asm.stiffness(prep, 2j * np.pi * freq)
        ok = np.isfinite(K)
        return SteadyState(self.name, K, ok, np.where(ok, Reason.OK, Reason.SINGULAR),
                           ["" if c else "singular" for c in ok], settings=self.settings)
