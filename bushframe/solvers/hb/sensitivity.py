"""Sensitivities ``dK/dtheta`` of harmonic balance by the implicit function theorem.

At a converged row the HB equations ``R(Z, Y; theta) = 0`` hold at its final
``(H, M)``; the solution moves with a parameter as ``J dZ/dtheta =
-dReff/dtheta`` with ``J`` the Newton Jacobian after the elimination of the
algebraic unknowns and ``Reff`` the state residual after that elimination
(both from :meth:`_HB.evaluate <bushframe.solvers.hb.residual._Residual.evaluate>`, by the
instants-last kernel where the network has one, exactly the equations the solve converged),
and ``dY/dtheta = -(dG0/dtheta + G_z dz + G_d dd)`` with ``G0 = r_y^-1 r``.
``dReff/dtheta`` and ``dG0/dtheta`` are central differences of the residual
in the parameter at fixed ``(Z, Y)`` (the residual is smooth in theta there:
no solve, no discretisation change), all parameters of all rows in one
batched evaluation per direction (the elimination there forms only the
residual column ``G_r``); the linear solves share ``J``. ``dK/dtheta`` is
then the directional derivative of ``K = F_1/X_1`` along ``(dZ, dY, 1)``:
the change of the transmitted force in theta at fixed ``(Z, Y)`` (from the
same batched evaluation) plus its linearisation along ``(dZ, dY)`` from the
partials of the force's elements at the solution
(:meth:`_Kernel.force_change <bushframe.solvers.hb.kernel._Kernel.force_change>`);
without the instants-last kernel, and with ``central``, the force is
evaluated at ``(Z, Y, theta) +- h (dZ, dY, 1)`` instead.

The result is the derivative of the ``K`` the solver reports (that
discretisation); it matches central differences of converged solutions at
the same ``(H, M)`` to about 1e-7 (``tests/test_fit_sensitivity.py``).
"""
from __future__ import annotations

import numpy as np

from ..perturbation import check_targets, sensitivity_steps, stacked_perturbation
from .fourier import _synth
from .kernel import dense_entries
from .linalg import _blas_threads, _solve_small
from .machinery import _HB
from .settings import HBSettings
from .structure import _Rows

__all__ = ["hb_sensitivities"]

#: Instants (rows x M x parameters) evaluated together at most (memory of the batched evaluations).
_MAX_INSTANTS = 400_000


def hb_sensitivities(asm, prep, freq_hz, amp_pp_m, result, targets, settings: HBSettings | None = None,
                     rel_step: float | None = None, central: bool = False) -> dict[str, np.ndarray]:
    """``dK/dtheta`` [N/m per SI unit] of every converged row of a harmonic-balance result.

    Parameters
    ----------
    asm : Assembly
    prep : Prepared
        The batch that was solved (``B`` rows).
    freq_hz, amp_pp_m : array_like (B,)
        Frequency [Hz] and peak-to-peak amplitude [m] per row.
    result : SteadyState
        The solve's result; its ``state`` (an :class:`HBStart`) holds the converged ``Z``, ``Y``.
    targets : mapping
        Parameter name -> ``{element index: element parameter name}``.
    settings : HBSettings, optional
    rel_step : float, optional
        Relative step of the parameter differences at fixed ``(Z, Y)`` [-]; default 1e-7
        (forward) or 1e-5 (central).
    central : bool
        Central differences of the residual in theta (twice the evaluations) instead of
        forward differences from the converged point.

    Returns
    -------
    dict of str to complex ndarray (B,)
        NaN where the row did not converge.
    """
    settings = settings or HBSettings()
    targets = check_targets(asm, targets)
    B = prep.B
    out = {name: np.full(B, np.nan + 0j) for name in targets}
    state = result.state
    if not targets or state is None:
        return out
    freq = np.broadcast_to(np.asarray(freq_hz, dtype=float), (B,))
    amp = np.broadcast_to(np.asarray(amp_pp_m, dtype=float), (B,))
    hb = _HB(asm, settings)
    hb.use_block_plan(prep)     # the solve's own evaluation (the instants-last kernel where it applies)
    groups: dict = {}
    for b in range(B):
        if result.converged[b] and state.Z[b] is not None:
            groups.setdefault((int(state.harmonics[b]), int(state.samples[b])), []).append(b)
    if rel_step is None:
        rel_step = 1e-5 if central else 1e-7
    steps = sensitivity_steps(prep, targets, rel_step)
    P = len(targets)
    with _blas_threads(settings.blas_threads), np.errstate(all="ignore"):
        for (H, M), rows_b in groups.items():
            chunk = max(1, _MAX_INSTANTS // (M * 2 * P))
            for a in range(0, len(rows_b), chunk):
                idx = np.array(rows_b[a:a + chunk])
                Z = np.stack([state.Z[b] for b in idx])
                Y = np.stack([state.Y[b] for b in idx])
                dK = _group(hb, prep.take(idx), 2 * np.pi * freq[idx], amp[idx], Z, Y, H, targets,
                            steps[:, idx], central)
                for p, name in enumerate(targets):
                    out[name][idx] = dK[p]
    return out


def _rows(hb: _HB, prep, omega, amp) -> _Rows:
    """Rows of HB for ``prep`` with unit scales (the scales only weigh merits and steps, unused here)."""
    structure = hb.structure
    zrest = hb.asm.rest_state(prep)
    yrest = np.zeros((prep.B, structure.m))
    rows = _Rows(structure, prep, omega, amp, zrest, yrest)
    rows.rscale = np.ones((prep.B, structure.m))
    return rows


def _group(hb: _HB, prep, omega, amp, Z, Y, H: int, targets: dict, steps, central: bool) -> np.ndarray:
    """``dK/dtheta`` (P, R) of R rows solved at the same ``(H, M)``."""
    asm, structure = hb.asm, hb.structure
    R, M, P = prep.B, Y.shape[1], len(targets)
    n_s, N1 = structure.n_s, 2 * H + 1
    rows = _rows(hb, prep, omega, amp)
    ev = hb.evaluate(rows, Z, Y, H, jac=True)
    # the residual's derivative in every parameter at fixed (Z, Y): one batched evaluation per side
    signs = (1.0, -1.0) if central else (1.0,)
    big = {sg: _rows(hb, stacked_perturbation(asm, prep, targets, steps, sg), np.tile(omega, P), np.tile(amp, P))
           for sg in signs}
    Zt, Yt = np.tile(Z, (P, 1, 1)), np.tile(Y, (P, 1, 1))
    # the perturbed evaluations eliminate y for the residual only (Reff, G_r): no state Jacobian
    e_p = hb.evaluate(big[1.0], Zt, Yt, H, jac=True, jacobian=False, residual_only=True)
    if central:
        e_m = hb.evaluate(big[-1.0], Zt, Yt, H, jac=True, jacobian=False, residual_only=True)
        g0_m = _residual_column(e_m, structure.m, P * R, M)
    else:
        e_m = {"Reff": np.tile(ev["Reff"], (P, 1, 1))}
        g0_m = np.tile(_residual_column(ev, structure.m, R, M), (1, P))
    den = (2.0 if central else 1.0) * steps.reshape(P * R)                    # (P R,)
    dReff = (e_p["Reff"] - e_m["Reff"]) / den[:, None, None]                   # (P R, n_s, N1)
    dZ = _state_sensitivity(hb, rows, ev, dReff.reshape(P, R, n_s * N1), H, M).reshape(P * R, n_s, N1)
    tiled = rows.take(np.tile(np.arange(R), P))
    dz = _synth(dZ, M)                                                          # (P R, n_s, M)
    dd = (hb.frac_inputs(tiled, dZ, H, M, sel=structure.fe, with_x=False) if len(structure.fe)
          else np.zeros((P * R, 0, M)))                                         # (P R, nfe, M)
    dY = np.zeros((P * R, M, structure.m))
    if structure.m:
        dG0 = (_residual_column(e_p, structure.m, P * R, M) - g0_m) / np.repeat(den, M)[None, :]   # (m, P R M)
        dY = _unknown_sensitivity(structure, ev["_G"] if "_G" in ev else ev["Gt"], dG0, dz, dd, R, M, P)
    # dK along (dZ, dY, theta): F_T's change at fixed (Z, Y) plus, where the kernel gives the partials of the
    # force's elements, its linearisation along (dZ, dY); else differences of F_T at the instants
    if "_force_partials" in ev and not central:
        dFT = ((e_p["FT"] - np.tile(ev["FT"], (P, 1))) / den[:, None]
               + hb.kernel.force_change(tiled, ev["_force_partials"], dz, dY, dd))
    else:
        h = steps.reshape(P * R)[:, None, None]
        f_p = hb.evaluate(big[1.0], Zt + h * dZ, Yt + h * dY, H, jac=False, force_only=True)["FT"]
        f_m = (hb.evaluate(big[-1.0], Zt - h * dZ, Yt - h * dY, H, jac=False, force_only=True)["FT"] if central
               else np.tile(ev["FT"], (P, 1)))
        dFT = (f_p - f_m) / den[:, None]
    X1 = -0.25j * np.tile(amp, P) * M                    # DFT coefficient of x = (amp/2) sin(w t)
    dK = np.fft.rfft(dFT, axis=1)[:, 1] / X1
    good = np.all(np.isfinite(dZ.reshape(P * R, -1)), axis=1)
    return np.where(good, dK, np.nan).reshape(P, R)


def _residual_column(ev: dict, m: int, R: int, M: int) -> np.ndarray:
    """``G_r = r_y^-1 r`` (m, R M) of an evaluation: from its sparse entries where the kernel made it."""
    if "_G" not in ev:
        return ev["Gt"][:, 0, :]
    return dense_entries({i: v for (i, j), v in ev["_G"].items() if j == 0}, (m,), R, M).reshape(m, R * M)


def _state_sensitivity(hb: _HB, rows: _Rows, ev: dict, dReff, H: int, M: int) -> np.ndarray:
    """``dZ/dtheta = -J^-1 dReff/dtheta`` (P, R, N) for all parameters with one factorisation per row."""
    P, R, N = dReff.shape
    if N == 0:
        return np.zeros((P, R, 0))
    rhs = -dReff.transpose(1, 2, 0)                       # (R, N, P)
    system = ev.get("J_system")
    if system is not None:                                # the split form (states eliminated first)
        x, finite = system.solve_finite(rhs)
    else:
        J = ev.get("J")
        if J is None:   # above dense_max Newton is matrix-free; the sensitivities assemble J once
            J = hb.jacobian(rows, H, M, ev["hz"], ev["hd"], ev["gp"])
        finite = np.all(np.isfinite(J), axis=(1, 2)) & np.all(np.isfinite(rhs), axis=(1, 2))
        J = np.where(finite[:, None, None], J, np.eye(N))
        x = _solve_small(J, np.where(finite[:, None, None], rhs, 0.0))
    x[~finite] = np.nan
    return x.transpose(2, 0, 1)


def _unknown_sensitivity(structure, G, dG0, dz, dd, R: int, M: int, P: int) -> np.ndarray:
    """``dY/dtheta = -(dG0 + G_z dz + G_d dd)`` (P R, M, m) at the instants.

    ``G``: the elimination of the base point, sparse (the kernel's ``_G``: ``(unknown, column) -> value``)
    or dense ``Gt`` (m, 1 + n_s + nfe, R M); ``dz`` (P R, n_s, M) and ``dd`` (P R, nfe, M): the state and
    fractional-input sensitivities at the instants.
    """
    m, n_s = structure.m, structure.n_s
    corr = dG0.reshape(m, P, R, M).copy()
    cols = []                                             # the inputs of the columns 1, 2, ...: dz, then dd
    if n_s:
        cols += list(dz.reshape(P, R, n_s, M).transpose(2, 0, 1, 3))
    if len(structure.fe):
        cols += list(dd.reshape(P, R, len(structure.fe), M).transpose(2, 0, 1, 3))
    if isinstance(G, dict):                               # the kernel's sparse entries: (R, M), (R, 1) or floats
        for (i, j), v in G.items():
            if j:
                corr[i] += v * cols[j - 1]
    else:
        for j, col in enumerate(cols):
            corr += G[:, 1 + j].reshape(m, 1, R, M) * col[None]
    return -corr.reshape(m, P * R * M).T.reshape(P * R, M, m)
