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

from .base import Capability, DiagnosticSpec, MemoryEstimate, Reason, Solver, SolverSettings, SteadyState
from .perturbation import check_targets, sensitivity_steps, stacked_perturbation

__all__ = ["TransferFunctionSettings", "TransferFunctionSolver", "tf_sensitivities"]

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
    capabilities = frozenset({Capability.SENSITIVITIES})
    diagnostics = (DiagnosticSpec("condition_number", "-", "condition number of the equilibrated MNA matrix"),)
    parallel = False
    default_chunk_rows = 100_000

    def solve(self, asm, prep, freq_hz, amp_pp_m, *, progress=None, start=None, sensitivities=None) -> SteadyState:
        """``K(i w)`` of every row (see :meth:`Solver.solve <bushframe.solvers.base.Solver.solve>`); with
        ``sensitivities`` also ``dK/dtheta`` (:func:`tf_sensitivities`)."""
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
        sens = None
        if sensitivities:
            with np.errstate(all="ignore"):
                sens = {k: np.where(ok, v, np.nan + 0j)
                        for k, v in tf_sensitivities(asm, prep, 2j * np.pi * freq, sensitivities).items()}
        return SteadyState(self.name, np.where(ok, K, np.nan + 0j), ok, reason, message,
                           diagnostics={"condition_number": cond if cond is not None else np.full(B, np.nan)},
                           sensitivities=sens, settings=self.settings)

    def memory_per_row(self, asm) -> MemoryEstimate:
        """Small dense complex systems per row."""
        lay = asm.layout
        n = len(lay.mech_free) + len(lay.hyd_free) + len(lay.branches) + 1
        return MemoryEstimate(16.0 * (3 * n * n + 4 * n), 0.0, "the transfer function")


def tf_sensitivities(asm, prep, s: np.ndarray, targets, rel_step: float = 1e-5) -> dict[str, np.ndarray]:
    """``dK/dtheta`` [N/m per SI unit] of the linearised ``K(s)`` for every requested parameter.

    ``K = out . w + out_x`` with ``M w = rhs`` (the MNA system of
    :func:`~bushframe.assembler.transfer.transfer_matrix`), so
    ``dK = dout . w + out . M^-1 (drhs - dM w) + dout_x``: exact linear algebra
    with one factorisation per row for all parameters. The derivatives of the
    stamped element impedances in theta (``dM``, ``drhs``, ``dout``) are
    central differences of the assembled matrices at relative step
    ``rel_step`` (impedances are smooth closed forms: error about 1e-10).

    Parameters
    ----------
    asm : Assembly
    prep : Prepared
        ``B`` rows.
    s : complex ndarray (B,)
        Laplace variable [1/s].
    targets : mapping
        Parameter name -> ``{element index: element parameter name}``.

    Returns
    -------
    dict of str to complex ndarray (B,)
    """
    targets = check_targets(asm, targets)
    B, P = prep.B, len(targets)
    if not P:
        return {}
    s = np.broadcast_to(np.asarray(s, dtype=complex), (B,))
    steps = sensitivity_steps(prep, targets, rel_step)
    # the batch, then every parameter moved up, then down: one assembly of all matrices
    both = stacked_perturbation(asm, prep, targets, steps, signs=(1.0, -1.0), include_base=True)
    M_all, rhs_all, out_all, outx_all = asm.transfer_matrix(both, np.tile(s, 2 * P + 1))
    M, rhs, out = M_all[:B], rhs_all[:B], out_all[:B]
    up, dn = slice(B, B + P * B), slice(B + P * B, None)
    den = 2.0 * steps.reshape(P * B)
    dM, drhs, dout, doutx = [((a[up] - a[dn]).T / den).T for a in (M_all, rhs_all, out_all, outx_all)]
    n = M.shape[1]
    if n == 0:
        dK = doutx
    else:
        w = _solve_rows(M, rhs[..., None])[..., 0]                                     # (B, n)
        wt = np.tile(w, (P, 1))
        g = drhs - np.einsum("rij,rj->ri", dM, wt)                                    # (P B, n)
        dw = _solve_rows(M, g.reshape(P, B, n).transpose(1, 2, 0))                    # (B, n, P)
        dw = dw.transpose(2, 0, 1).reshape(P * B, n)
        dK = np.einsum("ri,ri->r", dout, wt) + np.einsum("ri,ri->r", np.tile(out, (P, 1)), dw) + doutx
    return {name: dK[p * B:(p + 1) * B] for p, name in enumerate(targets)}


def _solve_rows(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``M^-1 b``; rows with a singular M give NaN."""
    try:
        return np.linalg.solve(M, b)
    except np.linalg.LinAlgError:
        x = np.full(np.broadcast_shapes(M.shape[:-2], b.shape[:-2]) + b.shape[-2:], np.nan + 0j)
        for r in range(M.shape[0]):
            try:
                x[r] = np.linalg.solve(M[r], b[r])
            except np.linalg.LinAlgError:
                pass
        return x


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
