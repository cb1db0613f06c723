"""The linearised transfer function ``K(i w)`` on the solver contract.

For networks whose elements are all linear this is the exact dynamic
stiffness; for nonlinear ones it is their small-amplitude limit (the
linearisation about rest does not depend on the amplitude). Microseconds per
row: one batched complex solve of the modified nodal analysis
(:mod:`bushframe.assembler.transfer`), with a conditioning check so that a
numerically singular system is reported, never written as a number.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import DiagnosticSpec, MemoryEstimate, Reason, Solver, SolverSettings, SteadyState

__all__ = ["TransferFunctionSettings", "TransferFunctionSolver"]

#: Condition number (rows and columns equilibrated) from which a solve is refused.
MAX_CONDITION = 1e15


@dataclass
class TransferFunctionSettings(SolverSettings):
    """The transfer function has no settings."""


class TransferFunctionSolver(Solver):
    """``K(i w)`` of the network linearised about rest (see the module docstring)."""

    name = "tf"
    summary = "linearised transfer function (exact for linear models, the small-amplitude limit otherwise)"
    Settings = TransferFunctionSettings
    capabilities = frozenset()
    diagnostics = (DiagnosticSpec("condition_number", "-", "condition number of the equilibrated MNA matrix"),)
    parallel = False
    default_chunk_rows = 100_000

    def solve(self, asm, prep, freq_hz, amp_pp_m, *, progress=None, start=None, sensitivities=None) -> SteadyState:
        freq = np.asarray(freq_hz, dtype=float) * np.ones(prep.B)
        B = len(freq)
        with np.errstate(all="ignore"):
            K = _stiffness_by_rows(asm, prep, freq)
            finite = np.isfinite(K)
            reason = np.where(finite, Reason.OK, Reason.SINGULAR)
            message = np.array(["" if c else "singular linear system (non-finite K)" for c in finite], dtype=object)
            cond = _condition(asm, prep, freq)
        # numerically singular (but finite) solves would be silent wrong numbers
        ill = finite & ~(cond < MAX_CONDITION) if cond is not None else np.zeros(B, dtype=bool)
        for r in np.flatnonzero(ill):
            message[r] = f"ill-conditioned linear system (condition number {cond[r]:.2g})"
            reason[r] = Reason.SINGULAR
        ok = finite & ~ill
        if progress is not None:
            progress(B, B)
        return SteadyState(self.name, np.where(ok, K, np.nan + 0j), ok, reason, message,
                           diagnostics={"condition_number": cond if cond is not None else np.full(B, np.nan)},
                           settings=self.settings)

    def memory_per_row(self, asm) -> MemoryEstimate:
        lay = asm.layout
        n = len(lay.mech_free) + len(lay.hyd_free) + len(lay.branches) + 1
        return MemoryEstimate(16.0 * (3 * n * n + 4 * n), 0.0, "the transfer function")


def _stiffness_by_rows(asm, prep, freq: np.ndarray) -> np.ndarray:
    """K of every row; an exactly singular row fails the batched solve: then row by row."""
    try:
        return np.asarray(asm.stiffness(prep, 2j * np.pi * freq), dtype=complex)
    except np.linalg.LinAlgError:
        K = np.full(len(freq), np.nan + 0j)
        for r in range(len(freq)):
            try:
                K[r] = asm.stiffness(prep.take(np.array([r])), 2j * np.pi * freq[r:r + 1])[0]
            except np.linalg.LinAlgError:
                pass
        return K


def _condition(asm, prep, freq: np.ndarray) -> np.ndarray | None:
    """Condition number per row of the MNA matrix with rows and columns equilibrated (None if unknown)."""
    try:
        M, *_ = asm.transfer_matrix(prep, 2j * np.pi * freq)
        if not M.shape[1]:
            return np.ones(len(freq))
        Ms = M / np.maximum(np.abs(M).max(axis=2, keepdims=True), 1e-300)
        Ms = Ms / np.maximum(np.abs(Ms).max(axis=1, keepdims=True), 1e-300)
        return np.linalg.cond(Ms)
    except (np.linalg.LinAlgError, ValueError):  # pragma: no cover - conditioning is advisory
        return None
