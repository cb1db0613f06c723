"""The state Jacobian of HB after the elimination of the algebraic unknowns (the :class:`_Jacobian` mixin).

Assembled densely from the DFT of the partials at the instants, or applied
matrix-free inside GMRES with a preconditioner from the lower harmonics.
"""
from __future__ import annotations

import numpy as np

from .fourier import _analyse, _ddt, _ddt_rows, _frac_coeffs, _frac_cols, _product_blocks, _synth
from .linalg import _gmres, _solve_small
from .structure import _Rows


class _Jacobian:
    """State Jacobian of :class:`_HB`; needs ``asm``, ``structure``, ``settings`` and the residual mixin."""

    # ---------------------------------------------------------------- Jacobian
    def jacobian(self, rows: _Rows, H: int, M: int, hz4, hd4, gp) -> np.ndarray:
        """State Jacobian (R, n_s N1, n_s N1) after the elimination of y.

        ``hz4`` (R, n_s, n_s, M), ``hd4`` (R, n_s, nfe, M): eliminated partials
        of the state rates at the instants; ``gp`` (R*M, n_s): ``dg/dz``.
        """
        structure = self.structure
        R, n_s = rows.R, structure.n_s
        N1 = 2 * H + 1
        J = np.zeros((R, n_s, n_s, N1, N1))
        if n_s == 0:
            return J.reshape(R, 0, 0)
        hz = hz4.reshape(R, n_s * n_s, M)
        nz = np.flatnonzero(np.any(hz != 0.0, axis=(0, 2)))
        if len(nz):
            J.reshape(R, n_s * n_s, N1, N1)[:, nz] = -_product_blocks(hz[:, nz], H)
        Dm = _ddt_rows(np.broadcast_to(np.eye(N1), (R, N1, N1)), rows.omega)
        Tc = {}
        gpr = gp.reshape(R, M, n_s)
        for l in range(n_s):
            if structure.is_com[l]:
                Tc[l] = _product_blocks(gpr[:, None, :, l], H)[:, 0]
                J[:, l, l] += _ddt_rows(Tc[l], rows.omega)
            else:
                J[:, l, l] += Dm
        if len(structure.fe):
            hd = hd4
            fidx = np.asarray(structure.fe)
            mc, ms = _frac_coeffs(rows.omega, rows.alpha[:, fidx], H)
            for j, f in enumerate(structure.fe):
                ls = np.flatnonzero(np.any(hd[:, :, j] != 0.0, axis=(0, 2)))
                if not len(ls):
                    continue
                T = _product_blocks(hd[:, ls, j], H)                     # (R, nl, N1, N1)
                TL = _frac_cols(T[:, :, None], mc[:, j:j + 1], ms[:, j:j + 1])[:, :, 0]
                for lp in np.flatnonzero(structure.Cf[f]):
                    J[:, ls, lp] -= structure.Cf[f, lp] * TL
        for inv in structure.invariants:
            p = inv["pivot"]
            J[:, p, :, 0, :] = 0.0
            for l, t, s in inv["u"]:
                J[:, p, l, 0, 0] += s * rows.prep.areas[:, t]
            for k, s in inv["c"]:
                l = self.asm.layout.z_com_pressure[k]
                J[:, p, l, 0, :] += s * Tc[l][:, 0, :]
        return J.transpose(0, 1, 3, 2, 4).reshape(R, n_s * N1, n_s * N1)

    # ---------------------------------------------------------------- matrix-free Newton system
    def matvec(self, rows: _Rows, lin: dict, H: int, M: int, dZ: np.ndarray) -> np.ndarray:
        """State Jacobian (after the elimination of y) times dZ (R, n_s, 2H+1), without forming it."""
        structure = self.structure
        R = rows.R
        dz = _synth(dZ, M)                                                   # (R, n_s, M)
        dh = np.einsum("rlkm,rkm->rlm", lin["hz"], dz)
        if len(structure.fe):
            dd = self.frac_inputs(rows, dZ, H, M, sel=structure.fe, with_x=False)
            dh += np.einsum("rljm,rjm->rlm", lin["hd"], dd)
        dg = dz
        if structure.nc:
            dg = dz.copy()
            dg[:, structure.is_com] *= lin["gp"].transpose(0, 2, 1)[:, structure.is_com]
        out = _ddt(_analyse(dg, H), rows.omega) - _analyse(dh, H)
        for inv in structure.invariants:
            val = np.zeros(R)
            for l, t, s in inv["u"]:
                val += s * rows.prep.areas[:, t] * dZ[:, l, 0]
            for k, s in inv["c"]:
                val += s * dg[:, self.asm.layout.z_com_pressure[k]].mean(axis=1)
            out[:, inv["pivot"], 0] = val
        return out

    def preconditioner(self, rows: _Rows, lin: dict, H: int, M: int):
        """Inverse of the exact Jacobian block of harmonics <= Hc and of the mean-partial blocks above."""
        structure = self.structure
        R, n_s = rows.R, structure.n_s
        Hc = H // 2
        while Hc > 1 and n_s * (2 * Hc + 1) > self.settings.dense_max:
            Hc //= 2
        Jc = self.jacobian(rows, Hc, M, lin["hz"], lin["hd"], lin["gp"])
        try:
            Jc_inv = np.linalg.inv(Jc)
        except np.linalg.LinAlgError:
            Jc_inv = np.linalg.pinv(Jc)
        k = np.arange(Hc + 1, H + 1)
        sk = 1j * rows.omega[:, None] * k                                     # (R, K)
        gm = np.ones((R, n_s))
        if structure.nc:
            gm[:, structure.is_com] = lin["gp"].mean(axis=1)[:, structure.is_com]
        A = sk[:, :, None, None] * (np.eye(n_s) * gm[:, None, :])[:, None] - lin["hz"].mean(axis=3)[:, None]
        if len(structure.fe):
            hdm = lin["hd"].mean(axis=3)                                      # (R, n_s, nfe)
            for j, f in enumerate(structure.fe):
                fr = sk ** rows.alpha[:, f, None]                             # (R, K)
                A -= (hdm[:, None, :, j, None] * fr[:, :, None, None]) * structure.Cf[f][None, None, None, :]
        try:
            A_inv = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            A_inv = np.linalg.pinv(A)
        return Hc, Jc_inv, A_inv

    def apply_preconditioner(self, pre, v: np.ndarray, H: int) -> np.ndarray:
        """Preconditioner times v (R, n_s, 2H+1)."""
        Hc, Jc_inv, A_inv = pre
        R, n_s = v.shape[:2]
        out = np.empty_like(v)
        low = np.concatenate([np.arange(Hc + 1), H + 1 + np.arange(Hc)])
        vl = v[:, :, low].reshape(R, -1)
        out[:, :, low] = np.einsum("rij,rj->ri", Jc_inv, vl).reshape(R, n_s, len(low))
        if Hc < H:
            a = v[:, :, Hc + 1:H + 1]
            b = v[:, :, H + 1 + Hc:]
            c = (a - 1j * b).transpose(0, 2, 1)                               # (R, K, n_s)
            x = np.einsum("rkij,rkj->rki", A_inv, c).transpose(0, 2, 1)
            out[:, :, Hc + 1:H + 1] = x.real
            out[:, :, H + 1 + Hc:] = -x.imag
        return out

    def krylov_step(self, rows: _Rows, ev: dict, H: int, M: int, good: np.ndarray) -> np.ndarray:
        """Newton update by preconditioned GMRES (dense LU for rows where GMRES stalls)."""
        structure = self.structure
        R, n_s, N1 = rows.R, structure.n_s, 2 * H + 1
        lin = {k: ev[k] for k in ("hz", "hd", "gp")}
        for k in lin:
            lin[k] = np.where(good.reshape((-1,) + (1,) * (lin[k].ndim - 1)), lin[k], 0.0)
        rhs = np.where(good[:, None, None], -ev["Reff"], 0.0)
        pre = self.preconditioner(rows, lin, H, M)
        x, conv = _gmres(lambda u: self.matvec(rows, lin, H, M, u.reshape(R, n_s, N1)).reshape(R, -1),
                         lambda u: self.apply_preconditioner(pre, u.reshape(R, n_s, N1), H).reshape(R, -1),
                         rhs.reshape(R, -1), tol=1e-11, restart=min(40, n_s * N1), max_restarts=4)
        bad = np.flatnonzero(~conv & good)
        if len(bad):
            sr = rows.take(bad)
            J = self.jacobian(sr, H, M, lin["hz"][bad], lin["hd"][bad], lin["gp"][bad])
            x[bad] = _solve_small(J, rhs.reshape(R, -1)[bad][..., None])[..., 0]
        return x.reshape(R, n_s, N1)
