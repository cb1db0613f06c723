"""The state Jacobian of HB after the elimination of the algebraic unknowns (the :class:`_Jacobian` mixin).

Assembled densely from the DFT of the partials at the instants, or applied
matrix-free inside GMRES with a preconditioner from the lower harmonics.
"""
from __future__ import annotations

import numpy as np

from .fourier import _analyse, _ddt, _ddt_rows, _frac_coeffs, _frac_cols, _product_matrix, _synth
from .linalg import _gmres, _solve_small, _SplitJacobian
from .structure import _Rows


def _as_entry(g: np.ndarray):
    """Samples (R, M) of a partial as ``(R, 1)`` when constant over the period, else as they are."""
    scale = np.max(np.abs(g)) if g.size else 0.0
    if np.all(np.abs(g - g[:, :1]) <= 1e-14 * scale):
        return g[:, :1]
    return g


def _diagonal(A: np.ndarray) -> np.ndarray:
    """Writable view (R, N) of the diagonals of the square matrices A (R, N, N) (any strides)."""
    return np.lib.stride_tricks.as_strided(A, shape=A.shape[:2], strides=(A.strides[0], A.strides[1] + A.strides[2]),
                                           writeable=True)


def _varies(v) -> bool:
    """Whether a partial is a per-instant array (R, M) rather than a float or (R, 1) constant."""
    return np.ndim(v) == 2 and v.shape[1] > 1


def _per_row(v, R: int):
    """A float or (R, 1) value, broadcastable against (R, n)."""
    return v if np.ndim(v) == 2 else float(v)


class _Jacobian:
    """State Jacobian of :class:`_HB`; needs ``asm``, ``structure``, ``settings`` and the residual mixin."""

    # ---------------------------------------------------------------- Jacobian
    def jacobian(self, rows: _Rows, H: int, M: int, hz4, hd4, gp) -> np.ndarray:
        """State Jacobian (R, n_s N1, n_s N1) after the elimination of y.

        ``hz4`` (R, n_s, n_s, M), ``hd4`` (R, n_s, nfe, M): eliminated partials
        of the state rates at the instants; ``gp`` (R*M, n_s) or (R, M, n_s):
        ``dg/dz`` (any strides).
        """
        return self.assemble_jacobian(rows, H, *self.sparse_partials(rows, M, hz4, hd4, gp))

    def sparse_partials(self, rows: _Rows, M: int, hz4, hd4, gp):
        """The dense partials of :meth:`jacobian` as the sparse ``hz``, ``hd``, ``com`` of :meth:`assemble_jacobian`."""
        structure = self.structure
        R, n_s = rows.R, structure.n_s
        hz = {(l, k): _as_entry(hz4[:, l, k]) for l in range(n_s) for k in range(n_s) if np.any(hz4[:, l, k])}
        hd = {(l, j): _as_entry(hd4[:, l, j]) for l in range(n_s) for j in range(len(structure.fe))
              if np.any(hd4[:, l, j])}
        gpr = gp.reshape(R, M, n_s)
        com = {int(l): gpr[:, :, l] for l in np.flatnonzero(structure.is_com)}
        return hz, hd, com

    def harmonic_states(self, hz: dict, hd: dict) -> tuple:
        """States to eliminate first from the state Newton system (:class:`~.linalg._HarmonicSplit`).

        A candidate is a state that is not a compliance state and whose
        eliminated rate partials (``hz``, ``hd`` as for
        :meth:`assemble_jacobian`) are all constant over the period: its rows
        hold ``D``, scaled identities and fractional factors ``Lambda`` only,
        so each harmonic couples to itself. Of these, the states taken are
        chosen in order so that none of them couples to another (in either
        direction): each then has one 2 x 2 block per harmonic.
        """
        structure = self.structure
        fe = structure.fe
        varying = {l for (l, _), v in list(hz.items()) + list(hd.items()) if _varies(v)}
        reads = {l: set() for l in range(structure.n_s)}
        for (l, k) in hz:
            reads[l].add(k)
        for (l, j) in hd:
            reads[l].update(int(k) for k in np.flatnonzero(structure.Cf[fe[j]]))
        taken: list = []
        for l in range(structure.n_s):
            if structure.is_com[l] or l in varying:
                continue
            if any(k != l and k in reads[l] for k in taken) or any(l in reads[k] for k in taken):
                continue
            taken.append(l)
        return tuple(taken)

    def state_system(self, H: int, hz: dict, hd: dict):
        """The split of the state Newton system (:class:`~.linalg._HarmonicSplit`), or None where none helps."""
        states = self.harmonic_states(hz, hd)
        if not states or H == 0:
            return None
        return self.structure.harmonic_split(H, states)

    def assemble_jacobian(self, rows: _Rows, H: int, hz: dict, hd: dict, com: dict, split=None):
        """State Jacobian (R, n_s N1, n_s N1) from sparse partials, or its split form.

        ``hz`` ``(state, state) ->`` and ``hd`` ``(state, j) ->`` values of
        the eliminated rate partials (floats or ``(R, 1)`` arrays for
        partials constant over the period, ``(R, M)`` otherwise), ``com``
        ``state -> dg/dz (R, M)`` of the compliance states. The blocks are
        written into one (R, n_s, N1, n_s, N1) array: ``D`` (``D T(g')`` for
        compliance states) on the diagonal, ``-T(h_z)`` and ``-T(h_d) Lambda``
        with ``T`` the product matrices of the time-varying partials and
        scaled identities (``Lambda``) for the constant ones, the invariants
        in the pivots' mean rows. With ``split`` (:meth:`state_system`) the
        rows of the other states are written so, the rows of the states
        ``split.states`` as their 2 x 2 blocks per harmonic and their mean
        rows: a :class:`~.linalg._SplitJacobian`.
        """
        structure = self.structure
        R, n_s = rows.R, structure.n_s
        N1 = 2 * H + 1
        whole = tuple(range(n_s)) if split is None else split.others
        at = {l: i for i, l in enumerate(whole)}
        n_mean = 0 if split is None else len(split.states)
        JV = np.zeros((R, len(whole) * N1 + n_mean, n_s * N1))     # the rows kept whole, then the means of S
        if n_s == 0:
            return JV.reshape(R, 0, 0)
        J = JV[:, :len(whole) * N1].reshape(R, len(whole), N1, n_s, N1)
        varying = [(("d",) + key, v) for key, v in hd.items() if _varies(v)]
        varying += [(("c", l, None), v) for l, v in com.items()]
        blocks = _product_matrix(np.stack([v for _, v in varying], axis=1), H) if varying else None
        T_of = {key: blocks[:, n] for n, (key, _) in enumerate(varying)}
        ia, ib = 1 + np.arange(H), H + 1 + np.arange(H)
        fe = structure.fe
        mc, ms = _frac_coeffs(rows.omega, rows.alpha[:, np.asarray(fe)], H) if len(fe) else (None, None)
        for (l, k), v in hz.items():
            if l not in at:
                continue
            Jlk = J[:, at[l], :, k, :]
            if _varies(v):
                _product_matrix(v, H, out=Jlk, sign=-1.0)
            else:
                _diagonal(Jlk)[...] -= _per_row(v, R)
        for (l, j), v in hd.items():
            if l not in at:
                continue
            f = fe[j]
            if ("d", l, j) in T_of:
                TL = _frac_cols(T_of[("d", l, j)][:, None, None], mc[:, j:j + 1], ms[:, j:j + 1])[:, 0, 0]
            else:
                TL = None
                c = _per_row(v, R)
            for lp in np.flatnonzero(structure.Cf[f]):
                Jl = J[:, at[l], :, lp, :]
                if TL is not None:
                    Jl -= structure.Cf[f, lp] * TL
                    continue
                w = structure.Cf[f, lp] * c
                Jl[:, ia, ia] -= w * mc[:, j]
                Jl[:, ib, ib] -= w * mc[:, j]
                Jl[:, ia, ib] -= w * ms[:, j]
                Jl[:, ib, ia] += w * ms[:, j]
        kw = rows.omega[:, None] * np.arange(1, H + 1)
        for l, i in at.items():
            Jll = J[:, i, :, l, :]
            if structure.is_com[l]:
                Jll += _ddt_rows(T_of[("c", l, None)], rows.omega)
            else:
                Jll[:, ia, ib] += kw
                Jll[:, ib, ia] -= kw
        means = JV[:, len(whole) * N1:].reshape(R, n_mean, n_s, N1)
        for inv in structure.invariants:
            p = inv["pivot"]
            row = J[:, at[p], 0] if p in at else means[:, split.states.index(p)]
            row[...] = 0.0
            for l, t, s in inv["u"]:
                row[:, l, 0] += s * rows.prep.areas[:, t]
            for k, s in inv["c"]:
                l = self.asm.layout.z_com_pressure[k]
                row[:, l, :] += s * T_of[("c", l, None)][:, 0, :]
        if split is None:
            return JV.reshape(R, n_s * N1, n_s * N1)
        return self._split_rows(rows, H, hz, hd, split, JV, kw, mc, ms)

    def _split_rows(self, rows: _Rows, H: int, hz: dict, hd: dict, split, JV, kw, mc, ms):
        """The :class:`~.linalg._SplitJacobian` of :meth:`assemble_jacobian`: the rows of ``split.states``.

        A row of such a state at harmonic k reads ``alpha a_k + beta b_k``
        (cosine row) and ``-beta a_k + alpha b_k`` (sine row) of every state
        it couples to: ``alpha = -h_z - sum_j h_d Cf mc`` and ``beta = k w
        (itself) - sum_j h_d Cf ms``; the mean rows are in ``JV`` (``-h_z``
        at the means here, except in an invariant's row, which
        :meth:`assemble_jacobian` wrote whole, as in the dense form).
        """
        structure = self.structure
        R, n_s, N1 = rows.R, structure.n_s, 2 * H + 1
        S = split.states
        nS, n_whole = len(S), len(split.others) * N1
        means = JV[:, n_whole:].reshape(R, nS, n_s, N1)
        pivots = {inv["pivot"] for inv in structure.invariants}
        alpha = np.zeros((R, nS, n_s, H))
        beta = np.zeros((R, nS, n_s, H))
        for i, l in enumerate(S):
            beta[:, i, l] += kw
        for (l, k), v in hz.items():
            if l in S:
                i = S.index(l)
                c = _per_row(v, R)
                alpha[:, i, k] -= c
                if l not in pivots:
                    means[:, i, k, 0] -= np.reshape(c, (-1,)) if np.ndim(c) else c
        for (l, j), v in hd.items():
            if l in S:
                i, f = S.index(l), structure.fe[j]
                c = _per_row(v, R)
                for lp in np.flatnonzero(structure.Cf[f]):
                    w = structure.Cf[f, lp] * c
                    alpha[:, i, lp] -= w * mc[:, j]
                    beta[:, i, lp] -= w * ms[:, j]
        own = np.arange(nS)
        a, p = alpha[:, own, S], beta[:, own, S]                             # (R, n_S, H)
        others = list(split.others)
        ra = np.concatenate([alpha[:, :, others], beta[:, :, others]], axis=2)
        rb = np.concatenate([-beta[:, :, others], alpha[:, :, others]], axis=2)
        return _SplitJacobian(split, JV, a, p, -p, a, ra, rb)      # [[a, p], [-p, a]]: solve only reads them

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
