"""Residuals of HB and their partials at the collocation instants (the :class:`_Residual` mixin of :class:`_HB`).

Evaluates the algebraic and the projected state equations of a batch of rows
at the ``M`` instants, the invariants of closed hydraulic regions, the scaled
merit and, for Newton, the partials with the algebraic unknowns eliminated
instant by instant.
"""
from __future__ import annotations

import numpy as np

from ...assembler import Prepared
from .fourier import _analyse, _ddt, _frac_apply, _frac_coeffs, _synth
from .linalg import _solve_small
from .structure import _Evaluation, _Rows

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(6)


def _fd(fun, x: np.ndarray) -> np.ndarray:
    h = 1e-6 * np.maximum(np.abs(x), 1e-9) + 1e-12
    return (fun(x + h) - fun(x - h)) / (2 * h)


def _fd_vec(fun, x):
    h = 1e-6 * np.maximum(np.abs(x), 1e-9) + 1e-12
    return (fun(x + h) - fun(x - h)) / (2 * h)[:, None]


class _Residual:
    """Evaluation of the HB equations; needs ``asm``, ``structure``, ``settings``, ``tri`` and ``kernel`` of
    :class:`_HB`."""

    # ---------------------------------------------------------------- instants
    def excitation(self, rows: _Rows, M: int):
        """``x`` [m] and ``xdot`` [m/s] at the M instants, (R, M) each (cached per rows and M: do not write)."""
        def make():
            th = 2 * np.pi * np.arange(M) / M
            half = 0.5 * rows.amp[:, None]
            return half * np.sin(th), half * rows.omega[:, None] * np.cos(th)
        return rows.memo(("x", M), make)

    def frac_inputs(self, rows: _Rows, Z: np.ndarray, H: int, M: int, sel=None, with_x: bool = True):
        """Samples (R, n, M) of ``D^alpha u`` of fractional elements ``sel`` (default all)."""
        return _synth(self.frac_coefficients(rows, Z, H, sel, with_x), M)

    def frac_coefficients(self, rows: _Rows, Z: np.ndarray, H: int, sel=None, with_x: bool = True):
        """Fourier coefficients (R, n, 2H+1) of ``D^alpha u`` of fractional elements ``sel`` (default all)."""
        structure = self.structure
        key = None if sel is None else tuple(int(f) for f in sel)
        Cf, cxf, idx = structure.frac_maps(key)
        U = np.matmul(Cf, Z)                                  # (R, n, 2H+1)
        if with_x:
            U[:, :, H + 1] += cxf[None, :] * (0.5 * rows.amp[:, None])
        mc, ms = rows.memo(("frac", H, key), lambda: _frac_coeffs(rows.omega, rows.alpha[:, idx], H))
        return _frac_apply(U, mc, ms)

    def compliance_volume(self, P: Prepared, k: int, s: np.ndarray, s0: np.ndarray):
        """``W = int_{s0}^{s} C`` [m^3] and ``C(s)`` [m^5/N] of compliance k (Gauss-Legendre)."""
        i = self.asm.layout.com[k]
        el, ep = self.structure.els[i].element, P.eparams[i]
        half = 0.5 * (s - s0)
        mid = 0.5 * (s + s0)
        W = np.zeros_like(s)
        for xq, wq in zip(_GAUSS_X, _GAUSS_W):
            W += wq * el.compliance(ep, mid + half * xq)
        return W * half, el.compliance(ep, s)

    # ---------------------------------------------------------------- evaluation
    def frac_samples(self, rows: _Rows, Z: np.ndarray, H: int, M: int) -> dict:
        """``D^alpha u`` (R*M,) at the M instants of every fractional element, by element index."""
        structure = self.structure
        d = {}
        if structure.nf:
            dsm = self.frac_inputs(rows, Z, H, M)
            d = {i: dsm[:, f, :].reshape(-1) for f, i in enumerate(structure.frac)}
        return d

    def evaluate(self, rows: _Rows, Z: np.ndarray, Y: np.ndarray, H: int, jac: bool, full: bool = False,
                 jacobian: bool = True, residual_only: bool = False, force_only: bool = False) -> dict:
        """Residuals, merit and (with ``jac``) the Newton system at the M instants.

        Returns a dict: ``Rs`` (R, n_s, N1) state residual with the invariants
        in place, ``r`` (R, M, m) algebraic residual, ``FT`` (R, M) [N],
        ``Pmin`` (R,) lowest node pressure [Pa], ``phi`` (R,) merit and, with
        ``jac``, ``Reff`` (state residual after the elimination of y), ``Gt``
        (m, 1 + n_s + nfe, R*M) = ``r_y^-1 [r, r_z, r_d]`` (instants last) and
        ``J`` (R, n_s N1, n_s N1) (held as ``J_system``, a
        :class:`~bushframe.solvers.hb.linalg._SplitJacobian`, where states can
        be eliminated first; ``J`` is then formed on first access) or, above
        ``dense_max`` unknowns, the
        eliminated partials ``hz`` (R, n_s, n_s, M), ``hd`` (R, n_s, nfe, M)
        and ``gp`` (R, M, n_s) for the matrix-free solve. With ``full`` also
        ``F`` (R*M, n_mech) element forces, ``P`` (R*M, n_hyd) node pressures
        and ``z`` (R*M, n_s) states. Always ``signals``: the instants-last
        arrays ``z`` (n_s, R, M), ``y`` (m, R, M), ``x``, ``xdot`` (R, M) and
        ``F`` (n_mech, R, M) the element diagnostics read
        (:meth:`element_signals`). With ``jac`` and ``jacobian=False`` the
        elimination (``Reff``, ``Gt``) is made but the state Jacobian is not
        formed (a chord step reuses an earlier one); with ``residual_only`` as
        well, the instants-last kernel forms only the column ``G_r`` of the
        elimination (the other columns of ``Gt`` are then zero, ``hz`` and
        ``hd`` incomplete): ``Reff`` and ``G_r`` are what the derivative in a
        parameter at fixed ``(Z, Y)`` needs (:mod:`.sensitivity`). With
        ``force_only`` (and not ``jac``) the kernel returns only ``FT`` (and
        ``signals``): no residuals, no merit.
        """
        if residual_only and jacobian:
            raise ValueError("residual_only needs jacobian=False (the state Jacobian reads every column)")
        if force_only and not jac and self.kernel is not None:
            ins = self.kernel.forces(rows, Z, Y, H)
            return {"FT": ins["FT"], "signals": ins}
        if self.kernel is not None:
            return self._evaluate_kernel(rows, Z, Y, H, jac, full, jacobian, residual_only)
        return self._evaluate_generic(rows, Z, Y, H, jac, full, jacobian)

    def _evaluate_kernel(self, rows: _Rows, Z, Y, H: int, jac: bool, full: bool, jacobian: bool = True,
                         residual_only: bool = False) -> dict:
        """:meth:`evaluate` by the instants-last :class:`~bushframe.solvers.hb.kernel._Kernel`."""
        kernel, structure = self.kernel, self.structure
        R, M = rows.R, Y.shape[1]
        n_s = structure.n_s
        ins = kernel.instants(rows, Z, Y, H, with_partials=jac and not residual_only)
        omega = rows.omega
        gt = ins["g"].transpose(1, 0, 2)
        Rg = _ddt(_analyse(gt, H), omega)
        Phi = self.invariant_values(rows, ins["zt"], gt, ins["x"])
        Rs = Rg - _analyse(ins["h"].transpose(1, 0, 2), H)
        self.put_invariants(Rs, Phi)
        P = ins["P"]
        out = {"Rs": Rs, "r": ins["r"].transpose(1, 2, 0), "FT": ins["FT"],
               "Pmin": P[1:].min(axis=(0, 2)) if P.shape[0] > 1 else np.full(R, np.nan), "signals": ins}
        if full:
            out.update(F=ins["F"].transpose(1, 2, 0).reshape(R * M, -1), P=P.transpose(1, 2, 0).reshape(R * M, -1),
                       z=ins["z"].transpose(1, 2, 0).reshape(R * M, n_s))
        if not (jac or rows.rscale is None):
            out["phi"] = self.merit(rows, out)
            return out
        G, hz, hd, h_lin, Jm, rzm, force_partials = kernel.eliminate(rows, ins, residual_only and jac)
        if rows.rscale is None:
            rows.rscale = self._scale_from(rows, Jm, rzm)
        out["phi"] = self.merit(rows, out)
        if not jac:
            return out
        Reff = Rg - _analyse(h_lin.transpose(1, 0, 2), H)
        self.put_invariants(Reff, Phi)
        nfe = len(structure.fe)
        out = _Evaluation(out, Reff=Reff, _G=G, _shape=(structure.m, 1 + n_s + nfe, R, M), _hz=hz, _hd=hd,
                          _partial_shape=(n_s, nfe, R, M))
        if not residual_only:
            out["_force_partials"] = force_partials
        gp = ins["gp"].transpose(1, 2, 0)
        if not jacobian:
            return out
        if n_s * (2 * H + 1) <= self.settings.dense_max:
            com = {int(l): ins["gp"][l] for l in np.flatnonzero(structure.is_com)}
            self._put_jacobian(out, rows, H, hz, hd, com)
        else:
            out["gp"] = gp
            out["hz"], out["hd"]                       # built now: the matrix-free solve reads them
        return out

    def _evaluate_generic(self, rows: _Rows, Z, Y, H: int, jac: bool, full: bool, jacobian: bool = True) -> dict:
        """:meth:`evaluate` through the assembler (internal element states, no block plan)."""
        asm, structure = self.asm, self.structure
        R, M = rows.R, Y.shape[1]
        P = rows.flat(M)
        n_s, m = structure.n_s, structure.m
        RM = R * M
        zt = _synth(Z, M)                                     # (R, n_s, M)
        z = zt.transpose(0, 2, 1).reshape(RM, n_s)
        xs, vs = self.excitation(rows, M)
        x, xdot = xs.reshape(-1), vs.reshape(-1)
        d = self.frac_samples(rows, Z, H, M)
        y = Y.reshape(RM, m)
        instant = asm.frozen(P, z, x, xdot, d)
        need_jac = jac or rows.rscale is None
        r, Jy, F, Rm = asm.evaluate(P, instant, y, jac=need_jac)
        Pn = np.zeros((RM, asm.layout.n_hyd_nodes))
        Pn[:, 1:] = y[:, asm.layout.y_pressure]
        h, g, gp, vrel, dq_dp, dq_dq = self._rates(rows, P, instant, z, y, Pn, xdot, d, M, need_jac)
        gt = g.reshape(R, M, n_s).transpose(0, 2, 1)
        Rg = _ddt(_analyse(gt, H), rows.omega)
        Phi = self.invariant_values(rows, zt, gt, xs)
        Rs = Rg - _analyse(h.reshape(R, M, n_s).transpose(0, 2, 1), H)
        self.put_invariants(Rs, Phi)
        pmin = Pn[:, 1:].reshape(R, -1).min(axis=1) if asm.layout.n_hyd_nodes > 1 else np.full(R, np.nan)
        out = _Evaluation({"Rs": Rs, "r": r.reshape(R, M, m), "FT": Rm[:, 1].reshape(R, M), "Pmin": pmin,
                           "signals": {"z": z.T.reshape(n_s, R, M), "y": y.T.reshape(m, R, M), "x": xs,
                                       "xdot": vs, "F": F.T.reshape(F.shape[1], R, M)}})
        if full:
            out.update(F=F, Rm=Rm, P=Pn, z=z)
        if not need_jac:
            out["phi"] = self.merit(rows, out)
            return out
        partials = self._partials_generic(rows, P, instant, z, y, vrel, d, r, Jy, h, dq_dp, dq_dq, M, jac)
        out["phi"] = self.merit(rows, out)
        if partials is None or not jac:
            return out
        return self._newton_system(rows, out, Rg, Phi, partials, gp, H, M, jacobian)

    def _put_jacobian(self, out: dict, rows: _Rows, H: int, hz: dict, hd: dict, com: dict) -> None:
        """The state Jacobian into the evaluation: ``J_system`` in split form where it has one, else ``J``."""
        split = self.state_system(H, hz, hd)
        if split is None:
            out["J"] = self.assemble_jacobian(rows, H, hz, hd, com)
        else:
            out["J_system"] = self.assemble_jacobian(rows, H, hz, hd, com, split)

    def element_signals(self, ev: dict) -> dict:
        """Signals (element -> name -> (R, M)) of the diagnosed elements at the instants of an evaluation."""
        sig = ev["signals"]
        lay = self.asm.layout
        return {i: lay.signals(i, sig["z"], sig["y"], sig["x"], sig["xdot"], sig["F"]) for i in self.diagnosed}

    def _rates(self, rows: _Rows, P: Prepared, instant, z, y, Pn, xdot, d, M: int, need_jac: bool):
        """State rates ``h`` and conserved quantities ``g`` (with ``gp = dg/dz``) at the instants, (R*M, n_s) each.

        Also returns the relative velocities ``vrel`` (R*M, nmech) of the
        mechanical elements and, with ``need_jac``, the inertance partials
        ``dq_dp``, ``dq_dq`` (one (R*M,) array per inertance; empty lists
        otherwise).
        """
        asm, structure = self.asm, self.structure
        els = structure.els
        RM, n_s = z.shape[0], structure.n_s
        h = np.empty((RM, n_s))
        g = z.copy()
        gp = np.ones((RM, n_s))
        h[:, asm.layout.z_displacement] = y[:, asm.layout.y_velocity]
        dpb = Pn[:, asm.layout.branch_a] - Pn[:, asm.layout.branch_b]
        dq_dp, dq_dq = [], []
        for k, i in enumerate(asm.layout.ine):
            el, ep = els[i].element, P.eparams[i]
            dp, q = dpb[:, structure.nr + k], z[:, asm.layout.z_ine_flow[k]]
            h[:, asm.layout.z_ine_flow[k]] = el.flow_derivative(ep, dp, q)
            if need_jac:
                a, b = el.flow_partials(ep, dp, q)
                dq_dp.append(a)
                dq_dq.append(b)
        for k in range(structure.nc):
            l = asm.layout.z_com_pressure[k]
            h[:, l] = y[:, asm.layout.y_com_flow[k]]
            g[:, l], gp[:, l] = self.compliance_volume(P, k, z[:, l], np.repeat(rows.zrest[:, l], M))
        V = asm.layout.node_velocities(xdot, y)
        vrel = V[:, asm.layout.mech_a] - V[:, asm.layout.mech_b]
        for i, idx in structure.zint.items():
            k = asm.layout.frac_position[i]
            h[:, idx] = np.asarray(els[i].element.state_rhs(P.eparams[i], instant.u[:, k], vrel[:, k], d.get(i),
                                                             z[:, idx].T)).T
        return h, g, gp, vrel, dq_dp, dq_dq

    def _newton_system(self, rows: _Rows, out: dict, Rg, Phi, partials, gp, H: int, M: int,
                       jacobian: bool = True) -> dict:
        """Add the Newton system to the evaluation ``out``: ``Reff``, ``Gt`` and ``J`` (dense) or the partials.

        ``partials`` is ``(G_t, hz_t, hd_t, h_lin)`` of :meth:`_partials_generic`;
        above ``dense_max`` unknowns ``hz``, ``hd`` and ``gp`` are kept for the
        matrix-free solve instead of ``J``.
        """
        structure = self.structure
        R, n_s = rows.R, structure.n_s
        G_t, hz_t, hd_t, h_lin = partials
        Reff = Rg - _analyse(h_lin.reshape(R, M, n_s).transpose(0, 2, 1), H)
        self.put_invariants(Reff, Phi)
        nfe = len(structure.fe)
        hz = hz_t.reshape(n_s, n_s, R, M).transpose(2, 0, 1, 3)
        hd = hd_t.reshape(n_s, nfe, R, M).transpose(2, 0, 1, 3)
        out.update(Reff=Reff, Gt=G_t)
        if not jacobian:
            return out
        if n_s * (2 * H + 1) <= self.settings.dense_max:
            self._put_jacobian(out, rows, H, *self.sparse_partials(rows, M, hz, hd, gp))
        else:
            out.update(hz=hz, hd=hd, gp=gp.reshape(R, M, n_s))
        return out

    def _partials_generic(self, rows, P, instant, z, y, vrel, d, r, Jy, h, dq_dp, dq_dq, M, jac):
        """Eliminated partials in instants-last layout: ``G_t`` (m, 1 + n_s + nfe, R*M) = ``r_y^-1 [r, r_z, r_d]``,
        ``hz_t`` (n_s, n_s, R*M), ``hd_t`` (n_s, nfe, R*M) and ``h_lin`` (R*M, n_s), by dense (or
        block-triangular) solves per instant; finite differences for elements with internal states.
        Only sets the residual scales (and returns None) when no Jacobian is wanted."""
        asm, structure = self.asm, self.structure
        els = structure.els
        RM = z.shape[0]
        m, n_s = structure.m, structure.n_s
        u = instant.u
        fe = structure.fe
        nfe = len(fe)
        FU = np.zeros((RM, structure.nmech))
        FD = np.zeros((RM, nfe))
        for k, i in enumerate(asm.layout.mech):
            el, ep = els[i].element, P.eparams[i]
            zi = z[:, structure.zint[i]].T if i in structure.zint else None
            fu, _, fdd = el.partials(ep, u[:, k], vrel[:, k], d.get(i), zi)
            FU[:, k] = fu
            if i in structure.fe_elem:
                FD[:, structure.fe_elem[i]] = fdd
        r_z = np.broadcast_to(structure.rz_const, (RM, m, n_s)).copy()
        if structure.nmf:
            r_z_mech = FU @ structure.Su.reshape(structure.nmech, -1)      # force-balance rows
            r_z[:, :structure.nmf, :] += r_z_mech.reshape(RM, structure.nmf, n_s)
        h_y = np.broadcast_to(structure.hy_const, (RM, n_s, m)).copy()
        h_z = np.zeros((RM, n_s, n_s))
        h_d = np.zeros((RM, n_s, nfe))
        if structure.zint:
            self._internal_partials(P, instant, z, vrel, d, r_z, h_y, h_z, h_d)
        if rows.rscale is None:
            R = rows.R
            Jm = np.abs(Jy).reshape(R, M, m, m).max(axis=1) if m else np.zeros((R, 0, 0))
            rzm = np.abs(r_z).reshape(R, M, m, n_s).max(axis=1)
            rows.rscale = self._scale_from(rows, Jm, rzm)
        if not jac:
            return None
        r_d = np.zeros((RM, m, nfe))
        for j, f in enumerate(fe):
            r_d[:, :structure.nmf, j] = FD[:, j, None] * structure.Dmf[structure.fpos[f]][None, :]
        for k in range(structure.ni):
            l = asm.layout.z_ine_flow[k]
            pa, pb = structure.ine_p[k]
            if pa is not None:
                h_y[:, l, pa] += dq_dp[k]
            if pb is not None:
                h_y[:, l, pb] -= dq_dp[k]
            h_z[:, l, l] += dq_dq[k]
        rhs = np.concatenate([r[:, :, None], r_z, r_d], axis=2)
        G = (self.tri.solve(Jy, rhs) if self.tri is not None else _solve_small(Jy, rhs)) if m else rhs
        hyG = np.einsum("qlm,qmc->qlc", h_y, G) if m else np.zeros((RM, n_s, rhs.shape[2]))
        h_lin = h - hyG[:, :, 0]
        hz_t = (h_z - hyG[:, :, 1:1 + n_s]).transpose(1, 2, 0)
        hd_t = (h_d - hyG[:, :, 1 + n_s:]).transpose(1, 2, 0)
        return G.transpose(1, 2, 0), hz_t, hd_t, h_lin

    def _internal_partials(self, P, instant, z, vrel, d, r_z, h_y, h_z, h_d):
        """Finite-difference partials of mechanical elements with internal states."""
        asm, structure = self.asm, self.structure
        els = structure.els
        u = instant.u
        for i, idx in structure.zint.items():
            k = asm.layout.frac_position[i]
            el, ep = els[i].element, P.eparams[i]
            zi = z[:, idx].T.copy()
            v = vrel[:, k] if k in P.vdep else None
            di = d.get(i)

            def rhs(uu, vv, dd, zz):
                return np.asarray(el.state_rhs(ep, uu, vv, dd, zz)).T

            for j in range(len(idx)):
                def with_j(t, j=j):
                    zz = zi.copy()
                    zz[j] = t
                    return zz

                dF = _fd(lambda t: el.force(ep, u[:, k], v, di, with_j(t)), zi[j])
                r_z[:, :structure.nmf, idx[j]] += dF[:, None] * structure.Dmf[k][None, :]
                h_z[:, idx, idx[j]] += _fd_vec(lambda t: rhs(u[:, k], vrel[:, k], di, with_j(t)), zi[j])
            du = _fd_vec(lambda t: rhs(t, vrel[:, k], di, zi), u[:, k])
            h_z[:, idx, :] += du[:, :, None] * structure.Cu[k][None, None, :]
            dv = _fd_vec(lambda t: rhs(u[:, k], t, di, zi), vrel[:, k])
            for col, sg in ((asm.layout.mech_a[k], 1.0), (asm.layout.mech_b[k], -1.0)):
                if col >= 2:
                    h_y[:, idx, asm.layout.y_velocity[col - 2]] += sg * dv
            if di is not None and i in structure.fe_elem:
                h_d[:, idx, structure.fe_elem[i]] += _fd_vec(lambda t: rhs(u[:, k], vrel[:, k], t, zi), di)

    def algebraic(self, rows: _Rows, Z: np.ndarray, Y0: np.ndarray, H: int, tol: float = 1e-13,
                  maxiter: int = 30) -> np.ndarray:
        """Solve the algebraic equations at the M instants of Y0 (R, M, m) for given states Z."""
        asm, structure = self.asm, self.structure
        R, M = rows.R, Y0.shape[1]
        if structure.m == 0:
            return Y0.copy()
        P = rows.flat(M)
        z = _synth(Z, M).transpose(0, 2, 1).reshape(R * M, structure.n_s)
        xs, vs = self.excitation(rows, M)
        d = self.frac_samples(rows, Z, H, M)
        instant = asm.frozen(P, z, xs.reshape(-1), vs.reshape(-1), d)
        y = Y0.reshape(R * M, structure.m).copy()
        ysc = np.repeat(rows.yscale, M, axis=0)
        for _ in range(maxiter):
            r, J, _, _ = asm.evaluate(P, instant, y)
            rhs = r[:, :, None]
            dy = (self.tri.solve(J, rhs) if self.tri is not None else _solve_small(J, rhs))[:, :, 0]
            y = y - dy
            if not np.all(np.abs(dy) <= tol * np.maximum(np.abs(y), ysc)):
                continue
            break
        return y.reshape(R, M, structure.m)

    # ---------------------------------------------------------------- invariants
    def invariant_values(self, rows: _Rows, zt, gt, xs) -> list:
        """Mean over the period of each region's volume balance [m^3], (R,) each."""
        out = []
        for inv in self.structure.invariants:
            phi = np.zeros(rows.R)
            for l, t, s in inv["u"]:
                phi += s * rows.prep.areas[:, t] * zt[:, l].mean(axis=1)
            for t, s in inv["x"]:
                phi += s * rows.prep.areas[:, t] * xs.mean(axis=1)
            for k, s in inv["c"]:
                phi += s * gt[:, self.asm.layout.z_com_pressure[k]].mean(axis=1)
            out.append(phi)
        return out

    def put_invariants(self, Rs, Phi) -> None:
        for inv, phi in zip(self.structure.invariants, Phi):
            Rs[:, inv["pivot"], 0] = phi

    def invariant_scale(self, rows: _Rows, inv) -> np.ndarray:
        sc = np.zeros(rows.R)
        for l, t, s in inv["u"]:
            sc += np.abs(rows.prep.areas[:, t]) * rows.zscale[:, l]
        for k, s in inv["c"]:
            sc += rows.gscale[:, self.asm.layout.z_com_pressure[k]]
        return np.maximum(sc, 1e-300)

    # ---------------------------------------------------------------- merit
    def merit(self, rows: _Rows, ev: dict) -> np.ndarray:
        """Mean square of the scaled state and algebraic residuals, (R,) [-]."""
        Rs = ev["Rs"] / (rows.omega[:, None, None] * rows.gscale[:, :, None])
        for inv in self.structure.invariants:
            Rs[:, inv["pivot"], 0] = ev["Rs"][:, inv["pivot"], 0] / self.invariant_scale(rows, inv)
        phi = np.mean(Rs ** 2, axis=(1, 2)) if Rs.size else np.zeros(rows.R)
        if ev["r"].size:
            phi = phi + np.mean((ev["r"] / rows.rscale[:, None, :]) ** 2, axis=(1, 2))
        return np.where(np.isfinite(phi), phi, np.inf)

    def _scale_from(self, rows: _Rows, Jm, rzm) -> np.ndarray:
        """Scale (R, m) of each algebraic equation from the largest partials over the instants.

        ``Jm`` (R, m, m) and ``rzm`` (R, m, n_s) are ``max_j |dr/dy|`` and
        ``max_j |dr/dz|``; the scale is ``sum |d r/d var| * scale(var)``.
        """
        if self.structure.m == 0:
            return np.ones((rows.R, 0))
        sc = np.einsum("ric,rc->ri", Jm, rows.yscale) + np.einsum("ril,rl->ri", rzm, rows.zscale)
        return np.maximum(sc, 1e-300 + 1e-12 * sc.max(axis=1, keepdims=True))
