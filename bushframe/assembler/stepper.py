"""Fast evaluation of time-marching stages: the algebraic equations solved block by block.

:class:`Stepper` solves the algebraic equations of one instant in the
block-triangular order of :class:`~bushframe.assembler.blocks.BlockPlan` and
returns the state derivatives; RK4/GL calls it four times per step.
"""
from __future__ import annotations

import numpy as np

from ..linalg import lstsq_rows
from .equations import Prepared

__all__ = ["Stepper"]


def _groups(els, items):
    """Group element calls by class: items are (element index, position); returns
    ``[(element, positions array, element indices)]``."""
    out = {}
    for i, pos in items:
        el = els[i].element
        key = (type(el), getattr(el, "group_key", None))
        out.setdefault(key, (el, [], []))
        out[key][1].append(pos)
        out[key][2].append(i)
    return [(el, np.array(p, dtype=int), list(ii)) for el, p, ii in out.values()]


def _stack_params(prep, idx):
    """Parameter mapping of elements ``idx`` stacked along the batch axis (n*B,)."""
    if len(idx) == 1:
        return prep.eparams[idx[0]]
    keys = prep.eparams[idx[0]].keys()
    if any(prep.eparams[i].keys() != keys for i in idx):
        return None
    return {k: np.concatenate([np.asarray(prep.eparams[i][k], dtype=float) for i in idx]) for k in keys}


class _Call:
    """One vectorised call of an element method for a group of same-class elements."""

    def __init__(self, el, pos, idx, p):
        self.el, self.pos, self.idx, self.p = el, pos, idx, p
        self.n = len(pos)
        self.single = int(pos[0]) if self.n == 1 else None
        # contiguous positions -> slice (no fancy indexing)
        self.sl = slice(int(pos[0]), int(pos[-1]) + 1) if np.all(np.diff(pos) == 1) else pos

    def take(self, a):
        """Rows ``pos`` of a (n, B) array, raveled to (n*B,)."""
        if self.single is not None:
            return a[self.single]
        return a[self.sl].reshape(-1)


def _calls(els, prep, items):
    """Split items (element index, position) into grouped calls with stacked parameters."""
    out = []
    for el, pos, idx in _groups(els, items):
        p = _stack_params(prep, idx)
        if p is None:  # parameter sets differ: one call per element
            out += [_Call(el, pos[j:j + 1], [idx[j]], prep.eparams[idx[j]]) for j in range(len(idx))]
        else:
            out.append(_Call(el, pos, idx, p))
    return out


class Stepper:
    """Fast evaluation of time-marching stages of one batch.

    The algebraic equations are solved level by level in the block-triangular
    order of :meth:`Assembly.block_plan`: a block whose own unknowns enter only
    linearly (in the constant Jacobian ``K0`` and linear element terms) is
    solved in one pass with a precomputed inverse, only blocks that are
    nonlinear in their own unknowns run Newton's method (same stopping rule as
    :meth:`Assembly.solve`). Element laws are evaluated once per stage, same-class
    elements in one call (their arrays stacked along the batch axis), and only
    where their inputs are known. The result equals :meth:`Assembly.solve`
    followed by :meth:`Assembly.derivatives` to the Newton tolerance (exactly,
    up to rounding, for networks linear in the unknowns).

    Arrays use the *row-last* layout: states ``z`` (n_states, B), unknowns
    ``y`` (m, B), mechanical displacements ``u`` (n_mech, B) and fractional
    derivatives ``d`` (n_frac, B) in the order of ``Assembly.frac``.
    Networks the plan does not cover (elements with internal states,
    structurally singular equations, singular diagonal blocks) fall back to
    :meth:`Assembly.solve` and :meth:`Assembly.derivatives`; ``fallback`` then
    says why.

    Parameters
    ----------
    asm : Assembly
    prep : Prepared
    tol, maxiter : float, int
        Newton stopping rule of the nonlinear blocks (as in :meth:`Assembly.solve`).
    newton : bool
        Use :meth:`Assembly.solve` for every stage instead of the block solve.
    """

    def __init__(self, asm, prep: Prepared, tol: float = 1e-7, maxiter: int = 40,
                 newton: bool = False):
        self.asm, self.prep = asm, prep
        self.tol, self.maxiter = tol, maxiter
        self.newton = newton
        B = prep.B
        self.B = B
        els = asm.network.elements
        nmf, nhf = len(asm.layout.mech_free), len(asm.layout.hyd_free)
        self.nmf, self.nhf = nmf, nhf
        fidx = {i: j for j, i in enumerate(asm.layout.frac)}
        self._fidx = np.array([fidx.get(i, -1) for i in asm.layout.mech], dtype=int)
        # displacement map u = Mu z + mx x
        self._Mu, self._mx = asm.layout.displacement, asm.layout.displacement_x[:, None]
        self.fallback = ""
        self.plan = None
        if newton:
            self.fallback = "Newton solve requested"
        elif asm.layout.z_internal:
            self.fallback = "elements with internal states"
        else:
            self.plan = asm.block_plan(prep)
            if self.plan is None:
                self.fallback = "equations structurally singular for this batch"
        if self.plan is not None:
            try:
                self._build(els, prep)
            except _Singular as exc:
                self.plan = None
                self.fallback = str(exc)

    # ------------------------------------------------------------------ set-up
    def _build(self, els, prep):
        """Precompute the solve of this batch: static forces, constant residual, element terms, levels, outputs."""
        K0 = np.ascontiguousarray(np.moveaxis(prep.K0, 0, -1))   # (m, m, B)
        self._build_static(els, prep)
        self._build_terms(els, prep)
        self._build_levels(K0)
        self._build_outputs(els, prep)
        self._make_program()

    def _build_static(self, els, prep):
        """Static mechanical forces grouped by class, and the constant part ``c = Gs Fs + Gz z + gx xdot``."""
        asm, B, m = self.asm, self.B, self.asm.layout.m
        nmf = self.nmf
        self._vstatic = list(prep.vstatic)
        spos = {k: j for j, k in enumerate(self._vstatic)}
        self._static_calls = _calls(els, prep, [(asm.layout.mech[k], spos[k]) for k in self._vstatic])
        for c in self._static_calls:
            c.pos_mech = np.array([self._vstatic[j] for j in c.pos], dtype=int)
            fr = self._fidx[c.pos_mech]
            c.dsel = None if np.all(fr < 0) else (int(fr[0]) if c.n == 1 else fr)
            c.usel = int(c.pos_mech[0]) if c.n == 1 else c.pos_mech
        Gs = np.zeros((m, len(self._vstatic)))
        for j, k in enumerate(self._vstatic):
            for col in (asm.layout.mech_a[k], asm.layout.mech_b[k]):
                if col >= 2:
                    Gs[col - 2, j] += asm.layout.mech_incidence[k, col]
        Gz = asm.layout.state_coupling
        gx = np.zeros((m, B))
        for t in range(len(asm.layout.tr)):
            for mcl, sm in ((asm.layout.tr_ma[t], 1.0), (asm.layout.tr_mb[t], -1.0)):
                if mcl != 1:
                    continue
                for hcl, sh in ((asm.layout.tr_ha[t], 1.0), (asm.layout.tr_hb[t], -1.0)):
                    if hcl >= 1:
                        gx[nmf + hcl - 1] += sm * sh * prep.areas[:, t]
        self._Gs, self._Gz = Gs, Gz
        self._gx = gx if np.any(gx) else None

    def _build_terms(self, els, prep):
        """Element terms that read unknowns, grouped into calls per level (-1: before the first level)."""
        asm, plan = self.asm, self.plan
        terms = plan.terms
        self._tidx = {id(t): n for n, t in enumerate(terms)}
        self._vdep = [t.pos for t in terms if t.kind == "mech"]
        vpos = {k: j for j, k in enumerate(self._vdep)}
        self._nres = len(asm.layout.res)
        self._ready = {}
        for L in [-1] + list(range(len(plan.levels))):
            items_m = [(t.elem, vpos[t.pos]) for t in terms if t.kind == "mech" and t.level == L]
            items_r = [(t.elem, t.pos) for t in terms if t.kind == "res" and t.level == L]
            calls = []
            for c in _calls(els, prep, items_m):
                c.kind = "mech"
                c.pos_mech = np.array([self._vdep[j] for j in c.pos], dtype=int)
                fr = self._fidx[c.pos_mech]
                c.dsel = None if np.all(fr < 0) else (int(fr[0]) if c.n == 1 else fr)
                c.usel = int(c.pos_mech[0]) if c.n == 1 else c.pos_mech
                c.va = asm.layout.mech_a[c.pos_mech]
                c.vb = asm.layout.mech_b[c.pos_mech]
                c.scatter = self._scatter([t for t in terms if t.kind == "mech" and vpos.get(t.pos) in set(c.pos)],
                                          lambda t: list(c.pos).index(vpos[t.pos]), L)
                calls.append(c)
            for c in _calls(els, prep, items_r):
                c.kind = "res"
                c.qsel = int(asm.layout.y_res_flow[c.pos[0]]) if c.n == 1 else asm.layout.y_res_flow[c.pos]
                c.scatter = self._scatter([t for t in terms if t.kind == "res" and t.pos in set(c.pos)],
                                          lambda t: list(c.pos).index(t.pos), L)
                calls.append(c)
            self._ready[L] = calls

    def _build_levels(self, K0):
        """Per level: the pulls of known unknowns from ``K0`` and the inverses of the diagonal blocks."""
        m = self.asm.layout.m
        self._lv = []
        known = np.zeros(m, dtype=bool)
        for lv in self.plan.levels:
            E, U = lv.rows, lv.cols
            pull = []
            for ei, e in enumerate(E):
                for j in np.flatnonzero(np.any(K0[e] != 0, axis=1)):
                    if known[j]:
                        pull.append((ei, int(j), K0[e, j].copy()))
                    elif j not in U:
                        raise _Singular("equation order inconsistent with the incidence")
            J = K0[np.ix_(E, U)]                     # (nE, nU, B)
            rec = {"E": E, "U": U, "pull": pull, "self": lv.self_terms, "diag": lv.diagonal}
            if lv.diagonal:
                dj = J[np.arange(len(E)), np.arange(len(E))]
                with np.errstate(divide="ignore", invalid="ignore"):
                    inv = 1.0 / dj
                if not np.all(np.isfinite(inv)) or np.any(dj == 0):
                    raise _Singular("a diagonal block of the algebraic equations is singular")
                rec["inv"] = inv
            elif not lv.self_terms:
                Jb = np.moveaxis(J, -1, 0)
                cond = np.linalg.cond(Jb)
                if not np.all(np.isfinite(cond)) or np.max(cond) > 1e14:
                    raise _Singular("a block of the algebraic equations is singular")
                rec["Minv"] = np.ascontiguousarray(np.moveaxis(np.linalg.inv(Jb), 0, -1))
            else:
                rec["J0"] = J
                rec["Upos"] = {int(c): n for n, c in enumerate(U)}
                rec["Epos"] = {int(e): n for n, e in enumerate(E)}
                rec["linear"] = all(t.linear for t in lv.self_terms)
            known[U] = True
            self._lv.append(rec)

    def _build_outputs(self, els, prep):
        """``F_T = ws Fs + wv Fv + transformer forces``, and the element calls of the state derivatives."""
        asm, nr = self.asm, len(self.asm.layout.res)
        lay = asm.layout
        self._ws = lay.mech_incidence[self._vstatic, 1].copy()
        self._wv = lay.mech_incidence[self._vdep, 1].copy() if self._vdep else np.zeros(0)
        self._ftr = [(int(lay.tr_ha[t]), int(lay.tr_hb[t]), lay.tr_mech_incidence[t, 1] * prep.areas[:, t])
                     for t in range(len(lay.tr)) if lay.tr_mech_incidence[t, 1]]
        self._ine_calls = _calls(els, prep, [(i, k) for k, i in enumerate(lay.ine)])
        for c in self._ine_calls:
            kk = nr + c.pos
            c.ha, c.hb = lay.branch_a[kk], lay.branch_b[kk]
            c.zsel = lay.z_ine_flow[c.pos]
        self._com_calls = _calls(els, prep, [(i, k) for k, i in enumerate(lay.com)])
        for c in self._com_calls:
            c.zsel = lay.z_com_pressure[c.pos]
            c.qsel = lay.y_com_flow[c.pos]

    def _make_program(self):
        """Flatten the solve into a list of instructions (fewer lookups per stage)."""
        nmf = self.nmf
        prog = []

        def terms(L):
            calls = self._ready.get(L, [])
            for c in calls:
                if c.kind == "mech" and c.n == 1:
                    c.vfun = _velocity_fun(int(c.va[0]), int(c.vb[0]))
                if c.n == 1:
                    c.scat1 = [(r, s) for _, r, s in c.scatter]
            if calls:
                prog.append((3, calls))

        terms(-1)
        for L, rec in enumerate(self._lv):
            if rec["diag"]:
                for i, (e, u) in enumerate(zip(rec["E"], rec["U"])):
                    pulls = [(j, coef) for ei, j, coef in rec["pull"] if ei == i]
                    prog.append((0, int(e), int(u), pulls, -rec["inv"][i]))
            elif "Minv" in rec:
                prog.append((1, rec))
            else:
                prog.append((2, rec))
            terms(L)
        self._prog = prog
        self._newton_levels = any(op[0] == 2 for op in prog)
        # derivatives of the inertances (one element per call) from the pressure unknowns
        for c in self._ine_calls:
            c.dpfun = _pressure_fun(nmf, int(c.ha[0]), int(c.hb[0])) if c.n == 1 else None
        self._ftr_fun = [(_pressure_fun(nmf, ha, hb), w) for ha, hb, w in self._ftr]

    def _scatter(self, terms, local, L):
        """(local index in the call, row, sign) for the rows of later levels."""
        row_level = {}
        for n, lv in enumerate(self.plan.levels):
            for r in lv.rows:
                row_level[int(r)] = n
        out = []
        for t in terms:
            for r, s in t.rows:
                if row_level[r] > L:
                    out.append((local(t), int(r), s))
        return out

    # ------------------------------------------------------------------ API
    def take(self, rows) -> "Stepper":
        """The same stepper for the batch restricted to ``rows``."""
        return Stepper(self.asm, self.prep.take(np.asarray(rows)), self.tol, self.maxiter, self.newton)

    def rest(self):
        """Rest state (n_states, B) and rest unknowns (m, B)."""
        return (np.ascontiguousarray(self.asm.rest_state(self.prep).T),
                np.ascontiguousarray(self.asm.rest_unknowns(self.prep).T))

    def displacements(self, z, x) -> np.ndarray:
        """Relative displacement of every mechanical element (n_mech, B)."""
        return self._Mu @ z + self._mx * x

    def stage(self, z, x, xdot, u, d, y0, forces: bool = False):
        """Solve the algebraic equations and return the state derivatives at one instant.

        Parameters
        ----------
        z : ndarray (n_states, B)
        x, xdot : ndarray (B,)
            Excitation displacement [m] and velocity [m/s].
        u : ndarray (n_mech, B)
            From :meth:`displacements`.
        d : ndarray (n_frac, B)
            Fractional derivatives ``D^alpha u`` of ``Assembly.frac``.
        y0 : ndarray (m, B)
            Starting values (used by nonlinear blocks only).
        forces : bool or "all"
            Also return ``F_T`` (B,) and the pressures of the free hydraulic
            nodes (nh_all - 1, B); with ``"all"`` the forces of all mechanical
            elements (n_mech, B) too (None otherwise).

        Returns
        -------
        y : ndarray (m, B)
        ok : ndarray of bool (B,)
        dz : ndarray (n_states, B)
        extra : tuple or None
            ``(F_T, P, F_mech)`` when ``forces`` is set.
        """
        if self.plan is None:
            return self._stage_fallback(z, x, xdot, d, y0, forces)
        Fs = self._static_forces(u, d)
        # known part of the residual of every equation
        acc = self._Gs @ Fs
        if self._Gz.shape[1]:
            acc += self._Gz @ z
        if self._gx is not None:
            acc += self._gx * xdot
        y = y0.copy()
        Fv = np.empty((len(self._vdep), self.B))
        okn = self._solve_program(acc, y, u, d, xdot, Fv)
        ok = np.isfinite(y).all(axis=0)
        if okn is not None:
            ok &= okn
        dz = self._derivatives(z, y)
        extra = self._outputs(Fs, Fv, y, forces) if forces else None
        return y, ok, dz, extra

    def _static_forces(self, u, d) -> np.ndarray:
        """Forces (n_static, B) of the elements that do not depend on the unknowns."""
        B = self.B
        Fs = np.empty((len(self._vstatic), B))
        for c in self._static_calls:
            if c.n == 1:
                Fs[c.pos[0]] = c.el.force(c.p, u[c.usel], None, None if c.dsel is None else d[c.dsel], None)
            else:
                dd = None if c.dsel is None else d[c.dsel].reshape(-1)
                Fs[c.pos] = np.reshape(c.el.force(c.p, u[c.usel].reshape(-1), None, dd, None), (c.n, B))
        return Fs

    def _solve_program(self, acc, y, u, d, xdot, Fv):
        """Run the solve program level by level into ``y`` (in place); the Newton flags of nonlinear blocks or None."""
        okn = None
        for op in self._prog:
            kind = op[0]
            if kind == 0:                       # 1 x 1 block, linear in its unknown
                _, e, col, pulls, ninv = op
                if pulls:
                    t = acc[e].copy()
                    for j, coef in pulls:
                        t += coef * y[j]
                    np.multiply(t, ninv, out=y[col])
                else:
                    np.multiply(acc[e], ninv, out=y[col])
            elif kind == 3:                     # element terms whose unknowns are now known
                self._eval_terms(op[1], y, u, d, xdot, acc, Fv)
            elif kind == 1:                     # larger linear block: precomputed inverse
                rec = op[1]
                rk = acc[rec["E"]]
                for ei, j, coef in rec["pull"]:
                    rk[ei] += coef * y[j]
                y[rec["U"]] = -np.einsum("ieb,eb->ib", rec["Minv"], rk)
            else:                               # nonlinear block: Newton
                rec = op[1]
                rk = acc[rec["E"]]
                for ei, j, coef in rec["pull"]:
                    rk[ei] += coef * y[j]
                okb = self._newton(rec, rk, y, u, d, self._vel_array(y, xdot))
                okn = okb if okn is None else okn & okb
        return okn

    def _derivatives(self, z, y) -> np.ndarray:
        """State derivatives (n_states, B) from the solved unknowns."""
        nmf, B = self.nmf, self.B
        dz = np.empty_like(z)
        dz[:nmf] = y[:nmf]
        if self._ine_calls:
            P = None
            for c in self._ine_calls:
                if c.n == 1:
                    dz[c.zsel[0]] = c.el.flow_derivative(c.p, c.dpfun(y), z[c.zsel[0]])
                else:
                    if P is None:
                        P = self._pressure_array(y)
                    dp = P[c.ha] - P[c.hb]
                    dz[c.zsel] = np.reshape(c.el.flow_derivative(c.p, dp.reshape(-1), z[c.zsel].reshape(-1)),
                                            (c.n, B))
        for c in self._com_calls:
            if c.n == 1:
                dz[c.zsel[0]] = y[c.qsel[0]] / c.el.compliance(c.p, z[c.zsel[0]])
            else:
                dz[c.zsel] = y[c.qsel] / np.reshape(c.el.compliance(c.p, z[c.zsel].reshape(-1)), (c.n, B))
        return dz

    def _outputs(self, Fs, Fv, y, forces):
        """``(F_T, P, F_mech)`` of :meth:`stage` (``F_mech`` only with ``forces="all"``)."""
        FT = self._ws @ Fs
        if len(self._wv):
            FT += self._wv @ Fv
        for fun, w in self._ftr_fun:
            FT += w * fun(y)
        F = None
        if forces == "all":
            F = np.empty((len(self.asm.layout.mech), self.B))
            F[self._vstatic] = Fs
            if self._vdep:
                F[self._vdep] = Fv
        return FT, y[self.nmf:self.nmf + self.nhf], F

    def _vel_array(self, y, xdot):
        """Velocities of all mechanical node columns (nm_all, B)."""
        V = np.empty((self.asm.layout.n_mech_nodes, self.B))
        V[0] = 0.0
        V[1] = xdot
        V[2:] = y[:self.nmf]
        return V

    def _pressure_array(self, y):
        """Pressures of all hydraulic node columns (nh_all, B), ground first."""
        P = np.empty((self.asm.layout.n_hyd_nodes, self.B))
        P[0] = 0.0
        P[1:] = y[self.nmf:self.nmf + self.nhf]
        return P

    def _eval_terms(self, calls, y, u, d, xdot, acc, Fv):
        """Evaluate element terms and add them to the residuals of later levels."""
        V = None
        for c in calls:
            if c.kind == "mech":
                if c.n == 1:
                    f = c.el.force(c.p, u[c.usel], c.vfun(y, xdot), None if c.dsel is None else d[c.dsel], None)
                    Fv[c.pos[0]] = f
                else:
                    if V is None:
                        V = self._vel_array(y, xdot)
                    dd = None if c.dsel is None else d[c.dsel].reshape(-1)
                    f = np.reshape(c.el.force(c.p, u[c.usel].reshape(-1), (V[c.va] - V[c.vb]).reshape(-1),
                                              dd, None), (c.n, self.B))
                    Fv[c.pos] = f
            else:
                if c.n == 1:
                    f = c.el.pressure_drop(c.p, y[c.qsel])
                else:
                    f = np.reshape(c.el.pressure_drop(c.p, y[c.qsel].reshape(-1)), (c.n, self.B))
            if c.n == 1:
                for r, s in c.scat1:
                    if s == 1.0:
                        acc[r] += f
                    elif s == -1.0:
                        acc[r] -= f
                    else:
                        acc[r] += s * f
            else:
                for li, r, s in c.scatter:
                    acc[r] += s * f[li]

    # ------------------------------------------------------------------ internals
    def _term_value(self, t, y, u, d, V, jac):
        """Value of one term (force or pressure drop) and its derivatives
        ``[(unknown column, d value / d unknown), ...]``."""
        els = self.asm.network.elements
        el = els[t.elem].element
        p = self.prep.eparams[t.elem]
        B = self.B
        if t.kind == "mech":
            k = t.pos
            if self.nmf:
                V[2:] = y[:self.nmf]
            a, b = self.asm.layout.mech_a[k], self.asm.layout.mech_b[k]
            v = V[a] - V[b]
            fi = self._fidx[k]
            dd = d[fi] if fi >= 0 else None
            f = el.force(p, u[k], v, dd, None)
            der = []
            if jac:
                fv = np.broadcast_to(np.asarray(el.partials(p, u[k], v, dd, None)[1], dtype=float), (B,))
                for col, s in ((a, 1.0), (b, -1.0)):
                    if col >= 2:
                        der.append((int(col) - 2, s * fv))
            return f, der
        col = int(self.asm.layout.y_res_flow[t.pos])
        q = y[col]
        f = el.pressure_drop(p, q)
        der = [(col, np.broadcast_to(np.asarray(el.dpressure_drop(p, q), dtype=float), (B,)))] if jac else []
        return f, der

    def _newton(self, rec, rk, y, u, d, V):
        """Newton iteration of one level whose own unknowns enter element terms
        (stopping rule of :meth:`Assembly.solve`; rows that became non-finite
        are left out of the test and reported by the caller)."""
        U, J0 = rec["U"], rec["J0"]
        Epos, Upos = rec["Epos"], rec["Upos"]
        B = self.B
        ok = np.ones(B, dtype=bool)
        step = np.zeros(B)
        for it in range(self.maxiter):
            r = rk + np.einsum("eub,ub->eb", J0, y[U])
            J = J0.copy()
            for t in rec["self"]:
                f, der = self._term_value(t, y, u, d, V, True)
                for row, s in t.rows:
                    if row in Epos:
                        r[Epos[row]] += s * f
                        for col, dv in der:
                            if col in Upos:
                                J[Epos[row], Upos[col]] += s * dv
            Jb = np.moveaxis(J, -1, 0)
            try:
                dy = np.linalg.solve(Jb, r.T[..., None])[..., 0].T
            except np.linalg.LinAlgError:
                dy = lstsq_rows(Jb, r.T).T
            y[U] = y[U] - dy
            if rec["linear"]:
                break
            yu = y[U]
            fin = np.all(np.isfinite(yu), axis=0) & np.all(np.isfinite(dy), axis=0)
            ayu = np.abs(np.where(fin, yu, 0.0))
            ref = ayu + 1e-9 * np.max(ayu, axis=1, keepdims=True) + 1e-300
            step = np.where(fin, np.max(np.abs(np.where(fin, dy, 0.0)) / ref, axis=0), np.inf)
            if np.all((step < self.tol) | ~fin):
                break
        else:
            ok = step < 1e-4
        return ok

    def _stage_fallback(self, z, x, xdot, d, y0, forces):
        asm = self.asm
        dd = {i: d[j] for j, i in enumerate(asm.layout.frac)}
        zb = z.T
        yb, ok, ex = asm.solve(self.prep, zb, x, xdot, dd, y0.T, forces=forces)
        dz = asm.derivatives(self.prep, zb, yb, x, xdot, dd).T
        extra = None
        if forces:
            F, Rm = ex
            extra = (Rm[:, 1], asm.layout.pressures(yb)[:, 1:].T, F.T)
        return np.ascontiguousarray(yb.T), ok, np.ascontiguousarray(dz), extra


class _Singular(Exception):
    pass


def _velocity_fun(a: int, b: int):
    """``v = V[a] - V[b]`` from the unknowns (node columns: 0 ground, 1 excitation, 2.. free)."""
    def node(c):
        return None if c == 0 else ("x" if c == 1 else c - 2)
    na, nb = node(a), node(b)
    if isinstance(na, int) and nb is None:
        return lambda y, xd: y[na]
    if na is None and isinstance(nb, int):
        return lambda y, xd: -y[nb]
    if isinstance(na, int) and isinstance(nb, int):
        return lambda y, xd: y[na] - y[nb]
    if na == "x" and nb is None:
        return lambda y, xd: xd
    if na is None and nb == "x":
        return lambda y, xd: -xd
    if na == "x" and isinstance(nb, int):
        return lambda y, xd: xd - y[nb]
    if isinstance(na, int) and nb == "x":
        return lambda y, xd: y[na] - xd
    return lambda y, xd: 0.0 * xd


def _pressure_fun(nmf: int, a: int, b: int):
    """``P[a] - P[b]`` from the unknowns (hydraulic node columns: 0 ground, 1.. free)."""
    ia, ib = (nmf + a - 1 if a >= 1 else None), (nmf + b - 1 if b >= 1 else None)
    if ia is not None and ib is not None:
        return lambda y: y[ia] - y[ib]
    if ia is not None:
        return lambda y: y[ia]
    if ib is not None:
        return lambda y: -y[ib]
    return lambda y: 0.0 * y[0]


