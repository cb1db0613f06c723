"""The HB equations at the collocation instants, instants last (:class:`_Kernel`).

For networks whose algebraic equations have a block-triangular plan
(:meth:`Assembly.block_plan <bushframe.assembler.Assembly.block_plan>`) and
no element with internal states, this evaluates what
:meth:`_Residual.evaluate <bushframe.solvers.hb.residual._Residual.evaluate>`
returns with every array in the *instants-last* layout ``(variable, R, M)``:
one element call per element over all ``R M`` instants, the algebraic
Jacobian kept sparse (the constant entries as per-row coefficients ``(R, 1)``,
the element partials as per-instant ones ``(R, M)``) and the elimination
``G = r_y^-1 [r, r_z, r_d]`` as a forward substitution over the plan's
``1 x 1`` blocks (larger blocks, and instants with a vanishing pivot, by
small dense solves). The formulation is that of :mod:`bushframe.solvers.hb`;
:func:`tests.test_hb` checks the kernel against the assembler's own
residual (:meth:`Assembly.evaluate`) instant by instant.
"""
from __future__ import annotations

import numpy as np

from ...element import MechanicalElement
from .fourier import _synth
from .linalg import _solve_small
from .structure import _Rows

__all__ = ["_Kernel", "dense_entries"]


def _nonzero_entries(A: np.ndarray) -> list:
    """``(i, j, A[i, j])`` of the nonzero entries of a constant matrix."""
    return [(int(i), int(j), float(A[i, j])) for i, j in zip(*np.nonzero(A))]


class _Kernel:
    """Instants-last evaluation of the HB equations of one assembly (see the module docstring).

    Parameters
    ----------
    hb : _HB
        The machinery it serves (``asm``, ``structure``, ``settings`` and the residual helpers).
    plan : BlockPlan
        The block-triangular order of the algebraic equations for the batch.
    prep : Prepared
        The batch (velocity dependence, the pattern of the constant Jacobian).
    """

    def __init__(self, hb, plan, prep):
        asm, st = hb.asm, hb.structure
        lay = asm.layout
        self.hb, self.asm, self.st, self.lay = hb, asm, st, lay
        self.m, self.n_s = lay.m, lay.n_states
        self.nmf, self.nhf, self.nr = st.nmf, st.nhf, st.nr
        els = asm.network.elements
        self.els = [els[i].element for i in lay.mech]
        self.vdep = list(prep.vdep)
        self.vstatic = list(prep.vstatic)
        nmech = len(lay.mech)
        self.frac_of = {k: lay.frac.index(i) for k, i in enumerate(lay.mech) if i in lay.frac}
        #: positions whose displacement depends on the states (their dF/du enters r_z)
        self.state_u = [k for k in range(nmech) if np.any(st.Cu[k] != 0.0)]
        self.partial_pos = sorted(set(self.state_u) | set(self.vdep))
        #: positions differentiated by eliminate() whose element computes force and partials together
        self.joint = {k for k in self.partial_pos
                      if type(self.els[k]).force_and_partials is not MechanicalElement.force_and_partials}
        self.fe_pos = {st.fpos[f]: j for j, f in enumerate(st.fe)}
        self.u_entries = [[(l, c) for l, c in enumerate(st.Cu[k]) if c != 0.0] for k in range(nmech)]
        self.x_moves = [k for k in range(nmech) if st.cx[k] != 0.0]
        self.force_rows = [[(j, c) for j, c in enumerate(st.Dmf[k]) if c != 0.0] for k in range(nmech)]
        self.rz_entries = _nonzero_entries(st.rz_const)
        self.k0_pattern = np.any(prep.K0 != 0.0, axis=0)
        self.k0_entries = [(int(i), int(j)) for i, j in zip(*np.nonzero(self.k0_pattern))]
        self.gx = self._excitation_coupling()
        self.ft_out = [(k, float(lay.force_out[k])) for k in range(nmech) if lay.force_out[k]]
        self.ft_tr = [(t, float(lay.tr_mech_incidence[t, 1])) for t in range(len(lay.tr))
                      if lay.tr_mech_incidence[t, 1]]
        self.stamps = self._stamp_pattern()
        #: relative velocity of every mechanical element from the node velocities (n_mech, n_mech_nodes)
        self.node_to_element = lay.mech_incidence.copy()
        #: the constant couplings of the residual as matrices (n_free_mech, n_mech), (m, n_states)
        self.force_matrix = np.ascontiguousarray(st.Dmf.T)
        self.steps = self._steps(plan)

    # ---------------------------------------------------------------- set-up
    def _excitation_coupling(self) -> list:
        """``(row, transformer, coefficient)``: the excitation velocity in the continuity rows."""
        lay, out = self.lay, []
        for t in range(len(lay.tr)):
            for mcl, sm in ((lay.tr_ma[t], 1.0), (lay.tr_mb[t], -1.0)):
                if mcl != 1:
                    continue
                for hcl, sh in ((lay.tr_ha[t], 1.0), (lay.tr_hb[t], -1.0)):
                    if hcl >= 1:
                        out.append((self.nmf + hcl - 1, t, sm * sh))
        return out

    def _stamp_pattern(self) -> dict:
        """Entries of the algebraic Jacobian that element partials change: ``(row, col) -> [(source, sign)]``."""
        lay, out = self.lay, {}
        for k in self.vdep:
            a, b = int(lay.mech_a[k]) - 2, int(lay.mech_b[k]) - 2
            for r, c, s in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
                if r >= 0 and c >= 0:
                    out.setdefault((r, c), []).append((("fv", k), s))
        for k in range(self.nr):
            out.setdefault((lay.law_row(k), int(lay.y_res_flow[k])), []).append((("res", k), -1.0))
        return out

    def _steps(self, plan) -> list:
        """The forward substitution: ``(rows, cols, prev)`` per block, ``prev`` the earlier columns it reads."""
        nz = self.k0_pattern.copy()
        for (r, c) in self.stamps:
            nz[r, c] = True
        done: list = []
        steps = []
        for lv in plan.levels:
            for br, bc in lv.blocks:
                br = [int(r) for r in br]
                bc = [int(c) for c in bc]
                prev = [c for c in done if any(nz[r, c] for r in br)]
                steps.append((br, bc, prev))
            done += [int(c) for c in lv.cols]
        return steps

    # ---------------------------------------------------------------- instants
    def instants(self, rows: _Rows, Z: np.ndarray, Y: np.ndarray, H: int, with_partials: bool = False) -> dict:
        """Everything at the M instants that does not need partials: states, unknowns, forces, residuals.

        Returns a dict of instants-last arrays: ``z`` (n_s, R, M), ``zt`` (R, n_s, M), ``y`` (m, R, M),
        ``x``, ``xdot`` (R, M), ``d`` (nf, R, M), ``u``, ``v``, ``F`` (n_mech, R, M), ``P`` (n_hyd, R, M),
        ``r`` (m, R, M), ``FT`` (R, M), ``h``, ``g``, ``gp`` (n_s, R, M) and the flat parameters ``ep``;
        ``with_partials``: also ``partials``, position -> ``(fu, fv, fd)`` of the elements
        :meth:`eliminate` differentiates that give them with their force (``force_and_partials``).
        """
        ins = self.forces(rows, Z, Y, H, with_partials)
        z, y, F, P, ep = ins["z"], ins["y"], ins["F"], ins["P"], ins["ep"]
        ins["r"] = self._residual(rows, z, y, ins["xdot"], F, P, ep)
        ins["h"], ins["g"], ins["gp"] = self._rates(rows, z, y, P, ep, Y.shape[1])
        return ins

    def forces(self, rows: _Rows, Z: np.ndarray, Y: np.ndarray, H: int, with_partials: bool = False) -> dict:
        """The part of :meth:`instants` up to the transmitted force: every key but ``r``, ``h``, ``g``, ``gp``."""
        st, lay, hb = self.st, self.lay, self.hb
        R, M = rows.R, Y.shape[1]
        ep = rows.flat(M, k0=False).eparams
        zt = _synth(Z, M)                                         # (R, n_s, M)
        z = zt.transpose(1, 0, 2)
        xs, vs = hb.excitation(rows, M)
        d = hb.frac_inputs(rows, Z, H, M).transpose(1, 0, 2) if st.nf else np.zeros((0, R, M))
        y = np.ascontiguousarray(Y.transpose(2, 0, 1))             # (m, R, M)
        nmech = len(lay.mech)
        u = self._displacements(z, xs)
        v = self._velocities(y, vs)
        F = np.empty((nmech, R, M))
        partials = {}
        for k in range(nmech):
            i = lay.mech[k]
            dk = d[self.frac_of[k]].reshape(-1) if k in self.frac_of else None
            if with_partials and k in self.joint:
                Fk, partials[k] = self.els[k].force_and_partials(ep[i], u[k].reshape(-1), v[k].reshape(-1), dk, None)
            else:
                vk = v[k].reshape(-1) if k in self.vdep else None
                Fk = self.els[k].force(ep[i], u[k].reshape(-1), vk, dk, None)
            F[k] = np.reshape(Fk, (R, M))
        P = self._pressures(y)
        return {"z": z, "zt": zt, "y": y, "x": xs, "xdot": vs, "d": d, "u": u, "v": v, "F": F, "P": P,
                "FT": self._transmitted(rows, F, P), "ep": ep, "partials": partials}

    # the maps from the states and unknowns (instants last) to the element inputs, the node pressures and the
    # transmitted force: shared by the evaluation and by its linearisation (force_change)
    def _displacements(self, z: np.ndarray, xs: np.ndarray | None) -> np.ndarray:
        """``u = C_u z + c_x x`` (n_mech, n, M) from the states z (n_s, n, M) and the excitation xs (or None)."""
        nmech, (n, M) = len(self.lay.mech), z.shape[1:]
        u = (np.matmul(self.st.Cu, z.reshape(self.n_s, n * M)).reshape(nmech, n, M) if self.n_s
             else np.zeros((nmech, n, M)))
        for k in self.x_moves if xs is not None else ():
            u[k] += self.st.cx[k] * xs
        return u

    def _velocities(self, y: np.ndarray, xdot) -> np.ndarray:
        """Relative velocities (n_mech, n, M) from the node velocities ``[0, xdot, y_velocity]``, y (m, n, M)."""
        lay = self.lay
        n, M = y.shape[1:]
        V = np.empty((lay.n_mech_nodes, n, M))
        V[0] = 0.0
        V[1] = xdot
        V[2:] = y[lay.y_velocity]
        return np.matmul(self.node_to_element, V.reshape(lay.n_mech_nodes, n * M)).reshape(len(lay.mech), n, M)

    def _pressures(self, y: np.ndarray) -> np.ndarray:
        """Node pressures (n_hyd, n, M), the reference node 0 at zero, from the unknowns y (m, n, M)."""
        P = np.zeros((self.lay.n_hyd_nodes,) + y.shape[1:])
        P[1:] = y[self.lay.y_pressure]
        return P

    def _transmitted(self, rows: _Rows, F, P: np.ndarray) -> np.ndarray:
        """``F_T`` (n, M) from the element forces ``F[k]`` of the force's elements and the node pressures P."""
        lay = self.lay
        FT = np.zeros(P.shape[1:])
        for k, s in self.ft_out:
            FT += s * F[k]
        for t, s in self.ft_tr:
            FT += (s * rows.prep.areas[:, t])[:, None] * (P[lay.tr_ha[t]] - P[lay.tr_hb[t]])
        return FT

    def _residual(self, rows: _Rows, z, y, xdot, F, P, ep) -> np.ndarray:
        """Algebraic residual (m, R, M): constant Jacobian, state coupling, excitation, element terms."""
        lay, st = self.lay, self.st
        R, M = xdot.shape
        m = self.m
        # K0 y per row: (R, m, m) @ (R, m, M)
        r = np.matmul(rows.prep.K0, y.transpose(1, 0, 2)).transpose(1, 0, 2).copy()
        if self.rz_entries:
            r += np.matmul(st.rz_const, z.reshape(self.n_s, R * M)).reshape(m, R, M)
        for i, t, c in self.gx:
            r[i] += (c * rows.prep.areas[:, t])[:, None] * xdot
        if self.nmf:
            r[:self.nmf] += np.matmul(self.force_matrix, F.reshape(F.shape[0], R * M)).reshape(self.nmf, R, M)
        for k, i in enumerate(lay.res):
            q = y[lay.y_res_flow[k]]
            r[lay.law_row(k)] -= np.reshape(self.asm.network.elements[i].element.pressure_drop(ep[i], q.reshape(-1)),
                                            q.shape)
        return r

    def _rates(self, rows: _Rows, z, y, P, ep, M: int):
        """State rates ``h``, conserved quantities ``g`` and ``gp = dg/dz`` (n_s, R, M) each."""
        lay, st, hb = self.lay, self.st, self.hb
        h = np.empty_like(z)
        g = z.copy()
        gp = np.ones_like(z)
        h[lay.z_displacement] = y[lay.y_velocity]
        els = self.asm.network.elements
        for k, i in enumerate(lay.ine):
            kk = self.nr + k
            dp = P[lay.branch_a[kk]] - P[lay.branch_b[kk]]
            q = z[lay.z_ine_flow[k]]
            h[lay.z_ine_flow[k]] = np.reshape(els[i].element.flow_derivative(ep[i], dp.reshape(-1), q.reshape(-1)),
                                              q.shape)
        for k in range(st.nc):
            l = lay.z_com_pressure[k]
            h[l] = y[lay.y_com_flow[k]]
            s0 = np.broadcast_to(rows.zrest[:, l, None], z[l].shape)
            W, C = hb.compliance_volume(rows.flat(M, k0=False), k, z[l].reshape(-1), s0.reshape(-1))
            g[l], gp[l] = W.reshape(z[l].shape), C.reshape(z[l].shape)
        return h, g, gp

    # ---------------------------------------------------------------- partials and elimination
    def eliminate(self, rows: _Rows, ins: dict, residual_only: bool = False):
        """Partials at the instants and ``G = r_y^-1 [r, r_z, r_d]``, kept sparse.

        Every entry is ``None`` (structurally zero), a per-row constant
        ``(R, 1)`` (or a float) or a per-instant array ``(R, M)``: element
        partials that do not vary over the period are compressed to ``(R, 1)``,
        so that what follows from them stays cheap (and their blocks of the
        state Jacobian are scaled identities). With ``residual_only`` (rows
        with residual scales) only the column ``G_r = r_y^-1 r`` is formed and
        only the partials ``r_y`` needs (``hz``, ``hd`` then lack the state
        and fractional columns): what a derivative in a parameter at fixed
        ``(Z, Y)`` reads.

        Returns
        -------
        G : dict
            ``(unknown, column) -> value``, columns ``0`` (``r``), ``1 + l``
            (``r_z``, state l) and ``1 + n_s + j`` (``r_d``, fractional input j).
        hz, hd : dict
            ``(state, state) -> value`` and ``(state, j) -> value`` of the
            eliminated rate partials ``h_z - h_y G_z`` and ``-h_y G_d``.
        h_lin : ndarray (n_s, R, M)
            ``h - h_y G_r``.
        Jm, rzm : ndarray (R, m, m), (R, m, n_s) or None
            ``max_j |dr/dy|`` and ``max_j |dr/dz|`` over the instants (only while
            the rows have no residual scales).
        force_partials : dict
            Position -> ``(fu, fv, fd)`` of the elements in the transmitted force whose
            partials were evaluated (compressed like ``G``; what :meth:`force_change` reads).
        """
        lay = self.lay
        R, M = ins["FT"].shape
        n_s = self.n_s
        ep, u, v, d = ins["ep"], ins["u"], ins["v"], ins["d"]
        residual_only = residual_only and rows.rscale is not None
        sources = {}
        force_partials = {}
        in_force = {k for k, _ in self.ft_out}
        b = {(i, 0): ins["r"][i] for i in range(self.m)}
        for i, l, c in () if residual_only else self.rz_entries:
            b[(i, 1 + l)] = c
        for k in self.vdep if residual_only else self.partial_pos:
            i = lay.mech[k]
            given = ins["partials"].get(k)
            if given is None:
                dk = d[self.frac_of[k]].reshape(-1) if k in self.frac_of else None
                given = self.els[k].partials(ep[i], u[k].reshape(-1), v[k].reshape(-1), dk, None)
            fu, fv, fd = given
            if k in self.vdep:
                sources[("fv", k)] = _compress(fv, R, M)
            if residual_only:
                continue
            fu = _compress(fu, R, M) if k in self.state_u else None
            if fu is not None:
                for j, c in self.force_rows[k]:
                    for l, cu in self.u_entries[k]:
                        b[(j, 1 + l)] = _add(b.get((j, 1 + l)), (c * cu) * fu)
            fd = _compress(fd, R, M) if k in self.fe_pos else None
            if fd is not None:
                for j, c in self.force_rows[k]:
                    b[(j, 1 + n_s + self.fe_pos[k])] = c * fd
            if k in in_force:
                force_partials[k] = (fu, sources.get(("fv", k)), fd)
        els = self.asm.network.elements
        for k, i in enumerate(lay.res):
            qk = ins["y"][lay.y_res_flow[k]]
            sources[("res", k)] = _compress(els[i].element.dpressure_drop(ep[i], qk.reshape(-1)), R, M)
        coef = self._coefficients(rows, sources)
        Jm, rzm = self._maxima(rows, coef, b) if rows.rscale is None else (None, None)
        G = self._substitute(coef, b, R, M, 1 if residual_only else None)
        hz, hd, h_lin = self._rate_partials(ins, G, ep)
        return G, hz, hd, h_lin, Jm, rzm, force_partials

    def force_change(self, rows: _Rows, force_partials: dict, dz, dy, dd) -> np.ndarray:
        """Change (n, M) of the transmitted force along changes of the states and unknowns, parameters fixed.

        ``rows``: the n rows; ``force_partials``: :meth:`eliminate`'s of rows whose
        samples repeat over these (n a multiple of them: the rows stacked
        ``n / R`` times, as the sensitivities stack parameters); ``dz`` (n, n_s, M)
        state, ``dy`` (n, M, m) unknown and ``dd`` (n, nfe, M) fractional-input
        changes at the instants (the excitation fixed). The linearisation
        ``sum_k s_k (f_u du + f_v dv + f_d dd)`` over the elements of the
        transmitted force, plus the transformer pressures.
        """
        n = dy.shape[0]
        dyt = dy.transpose(2, 0, 1)                               # (m, n, M)
        du = self._displacements(dz.transpose(1, 0, 2), None)
        dv = self._velocities(dyt, 0.0)
        dF = {}
        for k, _ in self.ft_out:
            fu, fv, fd = (_stacked(v, n) for v in force_partials.get(k, (None, None, None)))
            dF[k] = ((0.0 if fu is None else fu * du[k]) + (0.0 if fv is None else fv * dv[k])
                     + (0.0 if fd is None else fd * dd[:, self.fe_pos[k]]))
        return self._transmitted(rows, dF, self._pressures(dyt))

    def _coefficients(self, rows: _Rows, sources: dict) -> dict:
        """Entries of the algebraic Jacobian ``(row, col) -> (R, 1) or (R, M)`` array."""
        K0 = rows.prep.K0
        coef = {(i, j): K0[:, i, j][:, None] for i, j in self.k0_entries}
        for key, parts in self.stamps.items():
            val = coef.get(key)
            for src, s in parts:
                if sources[src] is not None:
                    val = _add(val, s * sources[src])
            if val is not None:
                coef[key] = val
        return coef

    def _maxima(self, rows: _Rows, coef: dict, b: dict):
        """``max_j |dr/dy|`` (R, m, m) and ``max_j |dr/dz|`` (R, m, n_s) over the instants."""
        R, m, n_s = rows.R, self.m, self.n_s
        Jm = np.zeros((R, m, m))
        for (i, j), c in coef.items():
            Jm[:, i, j] = _row_max(c, R)
        rzm = np.zeros((R, m, n_s))
        for (i, col), c in b.items():
            if 1 <= col <= n_s:
                rzm[:, i, col - 1] = _row_max(c, R)
        return Jm, rzm

    def _substitute(self, coef: dict, b: dict, R: int, M: int, q: int | None = None) -> dict:
        """``X = J^-1 b`` by forward substitution over the blocks, sparse (dense at vanishing pivots).

        ``q``: the columns of ``b`` solved for (default all, ``1 + n_s + nfe``).
        """
        q = 1 + self.n_s + len(self.st.fe) if q is None else q
        X: dict = {}
        for br, bc, prev in self.steps:
            if len(bc) > 1:
                return self._substitute_dense(coef, b, R, M, q)
            r, c = br[0], bc[0]
            piv = coef[(r, c)]
            scale = None                                      # the row's largest entry, per instant
            for (rr, _), v in coef.items():
                if rr == r:
                    scale = np.abs(v) if scale is None else np.maximum(scale, np.abs(v))
            if np.any(np.abs(piv) <= 1e-13 * scale):
                return self._substitute_dense(coef, b, R, M, q)
            inv = 1.0 / piv
            for j in range(q):
                acc = b.get((r, j))
                for c2 in prev:
                    a, x = coef.get((r, c2)), X.get((c2, j))
                    if a is not None and x is not None:
                        acc = -(a * x) if acc is None else acc - a * x
                if acc is not None:
                    X[(c, j)] = acc * inv
        return X

    def _substitute_dense(self, coef: dict, b: dict, R: int, M: int, q: int) -> dict:
        """:meth:`_substitute` with dense arrays: blocks larger than 1 x 1 and instants with a vanishing pivot."""
        m = self.m
        A = np.zeros((R, M, m, m))
        for (i, j), c in coef.items():
            A[:, :, i, j] = c
        rhs = np.zeros((R, M, m, q))
        for (i, j), c in b.items():
            rhs[:, :, i, j] = c
        sol = _solve_small(A.reshape(R * M, m, m), rhs.reshape(R * M, m, q)).reshape(R, M, m, q)
        return {(i, j): sol[:, :, i, j] for i in range(m) for j in range(q)}

    def _rate_partials(self, ins: dict, G: dict, ep):
        """``hz = h_z - h_y G_z``, ``hd = -h_y G_d`` and ``h_lin = h - h_y G_r`` from the structure of ``h_y``."""
        st, lay = self.st, self.lay
        n_s, nfe = self.n_s, len(st.fe)
        R, M = ins["FT"].shape
        q = 1 + n_s + nfe
        hyG: dict = {}
        for zl, yc in list(zip(lay.z_displacement, lay.y_velocity)) + list(zip(lay.z_com_pressure, lay.y_com_flow)):
            for j in range(q):
                if (int(yc), j) in G:
                    hyG[(int(zl), j)] = G[(int(yc), j)]
        els = self.asm.network.elements
        hz: dict = {}
        for k, i in enumerate(lay.ine):
            pa, pb = st.ine_p[k]
            kk = self.nr + k
            l = int(lay.z_ine_flow[k])
            dp = ins["P"][lay.branch_a[kk]] - ins["P"][lay.branch_b[kk]]
            a, c = els[i].element.flow_partials(ep[i], dp.reshape(-1), ins["z"][l].reshape(-1))
            a = _compress(a, R, M)
            for j in range(q if a is not None else 0):
                val = None
                if pa is not None and (pa, j) in G:
                    val = G[(pa, j)]
                if pb is not None and (pb, j) in G:
                    val = -G[(pb, j)] if val is None else val - G[(pb, j)]
                if val is not None:
                    hyG[(l, j)] = a * val
            c = _compress(c, R, M)
            if c is not None:
                hz[(l, l)] = c
        h_lin = ins["h"].copy()
        for l in range(n_s):
            if (l, 0) in hyG:
                h_lin[l] -= hyG[(l, 0)]
            for k in range(n_s):
                if (l, 1 + k) in hyG:
                    hz[(l, k)] = _add(hz.get((l, k)), -hyG[(l, 1 + k)])
        hd = {(l, j): -hyG[(l, 1 + n_s + j)] for l in range(n_s) for j in range(nfe) if (l, 1 + n_s + j) in hyG}
        return hz, hd, h_lin


def _compress(v, R: int, M: int):
    """An element partial as None (zero), a float, a per-row constant (R, 1) or a per-instant array (R, M)."""
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return float(a) if a != 0.0 else None
    a = np.broadcast_to(a, (R * M,)).reshape(R, M) if a.size != R * M else a.reshape(R, M)
    if M > 1 and np.array_equal(a[:, 1:], a[:, :-1]):
        return a[:, :1].copy()
    return a


def _stacked(v, n: int):
    """A compressed partial of R rows (None, float, (R, 1) or (R, M)) repeated to n = p R rows."""
    if v is None or np.ndim(v) == 0 or v.shape[0] == n:
        return v
    return np.tile(v, (n // v.shape[0], 1))


def _add(a, b):
    """``a + b`` where ``None`` is a structural zero."""
    if a is None:
        return b
    if b is None:
        return a
    return a + b


def _row_max(v, R: int) -> np.ndarray:
    """``max_j |v|`` per row (R,) of a float, (R, 1) or (R, M) value."""
    a = np.abs(np.asarray(v, dtype=float))
    if a.ndim == 0:
        return np.full(R, float(a))
    return a.max(axis=1)


def dense_entries(entries: dict, shape: tuple, R: int, M: int) -> np.ndarray:
    """Sparse entries ``(i, j) -> value`` as a dense array ``shape + (R, M)``."""
    out = np.zeros(shape + (R, M))
    for key, v in entries.items():
        out[key] = v
    return out
