"""The linearised network's transfer function ``K(s) = F_T(s) / X(s)`` at any complex ``s``.

Modified nodal analysis of the small-signal network about rest: every
element contributes its :meth:`impedance <bushframe.element.Element.impedance>`.
Unknowns are ``[U_free | P_free | Q_branch]`` (free mechanical node
displacements [m], free hydraulic node pressures [Pa], branch flows
[m^3/s], branches in the order of ``layout.branches``) for a unit
excitation ``X = 1``; the force on the excitation node is the output.
"""
from __future__ import annotations

import numpy as np

__all__ = ["transfer_matrix", "stiffness"]


def transfer_matrix(asm, prep, s: np.ndarray):
    """Linearised MNA matrix ``M(s)``, right-hand side and output row for a unit excitation.

    Parameters
    ----------
    asm : Assembly
    prep : Prepared
        Batch of ``B`` rows.
    s : complex array_like (B,)
        Laplace variable [1/s].

    Returns
    -------
    M : complex ndarray (B, n, n)
    rhs : complex ndarray (B, n)
    out : complex ndarray (B, n)
        Coefficients of the unknowns in the excitation-node force.
    out_x : complex ndarray (B,)
        Coefficient of ``X`` in the excitation-node force [N/m].
    """
    lay, els = asm.layout, asm.network.elements
    B = prep.B
    s = np.broadcast_to(np.asarray(s, dtype=complex), (B,))
    nmf, nhf, nb = len(lay.mech_free), len(lay.hyd_free), len(lay.branches)
    n = nmf + nhf + nb
    M = np.zeros((B, n, n), dtype=complex)
    rhs = np.zeros((B, n), dtype=complex)
    # row for the excitation node force (output), same columns + X coefficient
    out = np.zeros((B, n), dtype=complex)
    out_x = np.zeros(B, dtype=complex)

    def ucol(c):
        return c - 2 if c >= 2 else None

    def pcol(c):
        return nmf + c - 1 if c >= 1 else None

    def add_mech_row(c, col, val, xval=None):
        # contribution to the force balance of mech node column c
        if c >= 2:
            if col is not None:
                M[:, c - 2, col] += val
            if xval is not None:
                rhs[:, c - 2] -= xval
        elif c == 1:
            if col is not None:
                out[:, col] += val
            if xval is not None:
                out_x[:] += xval

    for k, i in enumerate(lay.mech):
        Z = np.broadcast_to(els[i].element.impedance(prep.eparams[i], s), (B,))
        a, b = lay.mech_a[k], lay.mech_b[k]
        for row, sr in ((a, 1.0), (b, -1.0)):
            for colnode, sc in ((a, 1.0), (b, -1.0)):
                if colnode >= 2:
                    add_mech_row(row, ucol(colnode), sr * sc * Z)
                elif colnode == 1:
                    add_mech_row(row, None, None, xval=sr * sc * Z)
    for t in range(len(lay.tr)):
        A = prep.areas[:, t]
        for mrow, sm in ((lay.tr_ma[t], 1.0), (lay.tr_mb[t], -1.0)):
            for hc, sh in ((lay.tr_ha[t], 1.0), (lay.tr_hb[t], -1.0)):
                pc = pcol(hc)
                if pc is not None:
                    add_mech_row(mrow, pc, sm * sh * A)
                # flow A s (U_ma - U_mb) into h_a
                if hc >= 1:
                    if mrow >= 2:
                        M[:, nmf + hc - 1, mrow - 2] += sh * sm * A * s
                    elif mrow == 1:
                        rhs[:, nmf + hc - 1] -= sh * sm * A * s
    for k, i in enumerate(lay.branches):
        qc = nmf + nhf + k
        Z = np.broadcast_to(els[i].element.impedance(prep.eparams[i], s), (B,))
        for hc, sgn in ((lay.branch_a[k], 1.0), (lay.branch_b[k], -1.0)):
            pc = pcol(hc)
            if pc is not None:
                M[:, pc, qc] += -sgn        # flow leaves a, enters b
                M[:, qc, pc] += sgn         # P_a - P_b
        M[:, qc, qc] -= Z                   # - Z Q
    return M, rhs, out, out_x


def stiffness(asm, prep, s: np.ndarray) -> np.ndarray:
    """Linearised dynamic stiffness ``K(s) = F_T/X`` [N/m], shape (B,).

    A row whose matrix is exactly singular gives NaN; the other rows are solved.
    """
    M, rhs, out, out_x = transfer_matrix(asm, prep, s)
    if M.shape[1] == 0:
        return out_x
    try:
        w = np.linalg.solve(M, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:  # an exactly singular row: NaN there, the others solved
        w = np.full(rhs.shape, np.nan + 0j)
        for b in range(M.shape[0]):
            try:
                w[b] = np.linalg.solve(M[b], rhs[b])
            except np.linalg.LinAlgError:
                pass
    return np.einsum("bi,bi->b", out, w) + out_x
