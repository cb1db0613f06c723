"""Generic assembly of a network into reduced equations and transfer functions.

Formulation (modified nodal analysis, massless mechanical nodes):

* **states** ``z``: the displacement of every free mechanical node, the flow
  of every inertance, the pressure difference of every compliance, and the
  internal states of mechanical elements;
* **algebraic unknowns** ``y`` at each instant: the velocity of every free
  mechanical node, the pressure of every free hydraulic node, the flow of
  every resistance and compliance;
* **equations**: force balance at each free mechanical node (walls are
  massless), continuity at each free hydraulic node, the pressure-drop law of
  each resistance and the pressure constraint ``p_a - p_b = s`` of each
  compliance.

With massless chamber walls and no fluid compliance this reduces the paper's
network to the state ``{y1, y2, q}`` of eq. (24); a node with a compliance keeps
its pressure as a state (model III). The algebraic system is solved by
Newton's method (one step when every element is linear in the unknowns),
batched over all rows ``B`` of a sweep. Fractional derivatives ``D^alpha u``
of the fractional elements are inputs supplied by the solver (Grünwald-Letnikov
in time marching, ``(i k omega)^alpha`` in harmonic balance).

The same bookkeeping gives the linearised network's transfer function
``K(s) = F_T(s)/X(s)`` at any complex ``s``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from .errors import NetworkError
from .network import GROUND, Network

__all__ = ["Assembly", "Prepared", "assemble"]


@dataclass
class Prepared:
    """Batch-specific data of an :class:`Assembly` (parameters resolved to arrays)."""

    B: int
    eparams: list  #: per element: dict of parameter arrays (B,)
    K0: np.ndarray  #: constant part of the Jacobian (B, m, m)
    areas: np.ndarray  #: transformer areas (B, n_tr)
    linear_unknowns: bool
    vdep: list  #: mechanical positions whose force depends on velocity in this batch
    vstatic: list  #: the others

    def take(self, idx: np.ndarray) -> "Prepared":
        """The same batch restricted to rows ``idx`` (row compaction in sweeps)."""
        return Prepared(len(idx), [{k: v[idx] for k, v in ep.items()} for ep in self.eparams],
                        self.K0[idx], self.areas[idx], self.linear_unknowns,
                        self.vdep, self.vstatic)


class Assembly:
    """Index bookkeeping of an assembled network; see the module docstring."""

    def __init__(self, network: Network):
        network.validate()
        self.network = network
        doms = network.node_domains()
        exc = network.excitation
        # mechanical node columns: 0 ground, 1 excitation, 2.. free
        self.mech_free = sorted(n for n, d in doms.items() if d == "mechanical" and n != exc)
        self.mcol = {GROUND: 0, exc: 1} | {n: 2 + i for i, n in enumerate(self.mech_free)}
        # hydraulic node columns: 0 ground, 1.. free
        self.hyd_free = sorted(n for n, d in doms.items() if d == "hydraulic")
        self.hcol = {GROUND: 0} | {n: 1 + i for i, n in enumerate(self.hyd_free)}
        self.nm_all = 2 + len(self.mech_free)
        self.nh_all = 1 + len(self.hyd_free)

        els = network.elements
        self.mech = [i for i, e in enumerate(els) if e.role == "mechanical"]
        self.res = [i for i, e in enumerate(els) if e.role == "resistance"]
        self.ine = [i for i, e in enumerate(els) if e.role == "inertance"]
        self.com = [i for i, e in enumerate(els) if e.role == "compliance"]
        self.tr = [i for i, e in enumerate(els) if e.role == "transformer"]

        # ---- unknown layout y = [v_free | p_free | q_res | q_com]
        nmf, nhf = len(self.mech_free), len(self.hyd_free)
        self.iv = np.arange(nmf)
        self.ip = nmf + np.arange(nhf)
        self.iqr = nmf + nhf + np.arange(len(self.res))
        self.iqc = nmf + nhf + len(self.res) + np.arange(len(self.com))
        self.m = nmf + nhf + len(self.res) + len(self.com)
        self.unknown_names = ([f"v[{n}]" for n in self.mech_free] + [f"p[{n}]" for n in self.hyd_free]
                              + [f"q[{els[i].name}]" for i in self.res] + [f"q[{els[i].name}]" for i in self.com])
        # equation rows: same sizes, [force balance | continuity | resistance law | compliance constraint]

        # ---- state layout z = [u_free | q_ine | s_com | internal]
        self.zu = np.arange(nmf)
        self.zq = nmf + np.arange(len(self.ine))
        self.zs = nmf + len(self.ine) + np.arange(len(self.com))
        off = nmf + len(self.ine) + len(self.com)
        self.zint: dict[int, np.ndarray] = {}
        for i in self.mech:
            k = len(type(els[i].element).states)
            if k:
                self.zint[i] = off + np.arange(k)
                off += k
        self.n_states = off
        self.state_names = ([f"u[{n}]" for n in self.mech_free] + [f"q[{els[i].name}]" for i in self.ine]
                            + [f"dp[{els[i].name}]" for i in self.com])
        for i, idx in self.zint.items():
            self.state_names += [f"{els[i].name}.{s}" for s in type(els[i].element).states]

        # ---- port column arrays
        def mc(i, g="between"):
            a, b = els[i].ports[g]
            return self.mcol[a], self.mcol[b]

        def hc(i, g="between"):
            a, b = els[i].ports[g]
            return self.hcol[a], self.hcol[b]

        self.mech_a = np.array([mc(i)[0] for i in self.mech], dtype=int)
        self.mech_b = np.array([mc(i)[1] for i in self.mech], dtype=int)
        self.br = self.res + self.ine + self.com  # hydraulic branches
        self.br_a = np.array([hc(i)[0] for i in self.br], dtype=int)
        self.br_b = np.array([hc(i)[1] for i in self.br], dtype=int)
        self.tr_ma = np.array([mc(i, "mechanical")[0] for i in self.tr], dtype=int)
        self.tr_mb = np.array([mc(i, "mechanical")[1] for i in self.tr], dtype=int)
        self.tr_ha = np.array([hc(i, "hydraulic")[0] for i in self.tr], dtype=int)
        self.tr_hb = np.array([hc(i, "hydraulic")[1] for i in self.tr], dtype=int)

        # incidence of element through-variables onto all node columns
        self.Dm = self._incidence(self.mech_a, self.mech_b, self.nm_all)      # mech elems -> mech nodes
        self.Dtm = self._incidence(self.tr_ma, self.tr_mb, self.nm_all)       # transformer force -> mech
        self.Dth = self._incidence(self.tr_ha, self.tr_hb, self.nh_all)       # transformer flow: +A v into h_a
        self.Dbr = -self._incidence(self.br_a, self.br_b, self.nh_all)        # branch flow a->b: -q at a, +q at b

        self.frac = [i for i in self.mech if type(els[i].element).fractional]
        self.frac_pos = {i: k for k, i in enumerate(self.mech)}
        self.vdep = [k for k, i in enumerate(self.mech) if "v" in type(els[i].element).depends_on]
        self.linear_in_unknowns = all(type(els[self.mech[k]].element).linear for k in self.vdep) and \
            all(type(els[i].element).linear for i in self.res)
        self._structural_check()

    @staticmethod
    def _incidence(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
        D = np.zeros((len(a), n))
        for k, (i, j) in enumerate(zip(a, b)):
            D[k, i] += 1.0
            D[k, j] -= 1.0
        return D

    # ------------------------------------------------------------------ structure
    def _structural_check(self) -> None:
        """Refuse networks whose algebraic equations cannot determine the unknowns."""
        els = self.network.elements
        m = self.m
        if m == 0:
            return
        inc = np.zeros((m, m), dtype=bool)
        nmf = len(self.mech_free)

        def vcol(col):
            return col - 2 if col >= 2 else None

        def pcol(col):
            return nmf + col - 1 if col >= 1 else None

        for k in self.vdep:
            a, b = self.mech_a[k], self.mech_b[k]
            for r in (vcol(a), vcol(b)):
                for c in (vcol(a), vcol(b)):
                    if r is not None and c is not None:
                        inc[r, c] = True
        for t in range(len(self.tr)):
            for r in (vcol(self.tr_ma[t]), vcol(self.tr_mb[t])):
                for c in (pcol(self.tr_ha[t]), pcol(self.tr_hb[t])):
                    if r is not None and c is not None:
                        inc[r, c] = True
            for r in (pcol(self.tr_ha[t]), pcol(self.tr_hb[t])):
                for c in (vcol(self.tr_ma[t]), vcol(self.tr_mb[t])):
                    if r is not None and c is not None:
                        inc[r, c] = True
        nr = len(self.res)
        for k, i in enumerate(self.res + self.com):
            row = nmf + len(self.hyd_free) + k
            kk = self.br.index(i)
            for col in (self.br_a[kk], self.br_b[kk]):
                pc = pcol(col)
                if pc is not None:
                    inc[row, pc] = True
                    inc[pc, (self.iqr if k < nr else self.iqc)[k if k < nr else k - nr]] = True
            if k < nr:
                inc[row, self.iqr[k]] = True
        match = maximum_bipartite_matching(csr_matrix(inc.astype(float)), perm_type="column")
        if np.all(match >= 0):
            return
        bad_rows = np.flatnonzero(match < 0)
        msgs = []
        for r in bad_rows:
            if r < nmf:
                n = self.mech_free[r]
                msgs.append(f"mechanical node {n!r}: its velocity is not fixed by any element (massless nodes need "
                            f"a velocity-dependent element such as tanh_friction or fractional_damper with "
                            f"alpha = 1, or a pumping_area coupling to an incompressible chamber)")
            elif r < nmf + len(self.hyd_free):
                n = self.hyd_free[r - nmf]
                msgs.append(f"hydraulic node {n!r}: its pressure is not determined (for example a node joined "
                            f"only to inertances, or a chamber with no wall, compliance or resistance)")
            else:
                i = (self.res + self.com)[r - nmf - len(self.hyd_free)]
                msgs.append(f"element {els[i].name!r}: its flow is not determined by the network")
        first = self.network.elements[0].path if self.network.elements else ()
        raise self.network.error(first[:1] if first else (), "the network cannot be assembled: " + "; ".join(msgs),
                                 "check the node names and add the missing element (docs: Theory, network formulation)")

    # ------------------------------------------------------------------ batch
    def prepare(self, values: dict[str, np.ndarray], B: int) -> Prepared:
        """Resolve parameter arrays for a batch of ``B`` rows and build the constant Jacobian."""
        els = self.network.elements
        shape = (B,)
        eparams = [e.resolve(values, shape) for e in els]
        for e, ep in zip(els, eparams):
            for k in list(ep):
                ep[k] = np.broadcast_to(np.asarray(ep[k], dtype=float), shape)
        areas = np.stack([np.asarray(els[i].element.area(eparams[i]), dtype=float) * np.ones(B)
                          for i in self.tr], axis=1) if self.tr else np.zeros((B, 0))
        K0 = np.zeros((B, self.m, self.m))
        nmf, nhf = len(self.mech_free), len(self.hyd_free)
        # transformer: force A(p_ha - p_hb) in mech rows, flow A(v_ma - v_mb) in hyd rows
        for t in range(len(self.tr)):
            A = areas[:, t]
            for (mcl, sm) in ((self.tr_ma[t], 1.0), (self.tr_mb[t], -1.0)):
                for (hcl, sh) in ((self.tr_ha[t], 1.0), (self.tr_hb[t], -1.0)):
                    if mcl >= 2 and hcl >= 1:
                        K0[:, mcl - 2, nmf + hcl - 1] += sm * sh * A
                        K0[:, nmf + hcl - 1, mcl - 2] += sm * sh * A
        # branches with algebraic flow: continuity -q at a, +q at b; law/constraint rows: p_a - p_b
        for k, i in enumerate(self.res + self.com):
            kk = self.br.index(i)
            qcol = (self.iqr[k] if k < len(self.res) else self.iqc[k - len(self.res)])
            row = nmf + nhf + k
            for col, sgn in ((self.br_a[kk], 1.0), (self.br_b[kk], -1.0)):
                if col >= 1:
                    K0[:, nmf + col - 1, qcol] += -sgn
                    K0[:, row, nmf + col - 1] += sgn
        for e, ep in zip(els, eparams):
            problems = e.element.check(ep)
            if problems:
                raise self.network.error(e.path, f"element {e.name!r} ({e.type_name}): " + "; ".join(problems),
                                         "change the parameters so that the element is physically admissible")
        vdep = [k for k in self.vdep if els[self.mech[k]].element.uses_velocity(eparams[self.mech[k]])]
        vstatic = [k for k in range(len(self.mech)) if k not in vdep]
        linear = all(type(els[self.mech[k]].element).linear for k in vdep) and \
            all(type(els[i].element).linear for i in self.res)
        return Prepared(B, eparams, K0, areas, linear, vdep, vstatic)

    # ------------------------------------------------------------------ time domain
    def rest_state(self, prep: Prepared) -> np.ndarray:
        """State vector at rest, shape (B, n_states)."""
        els = self.network.elements
        z = np.zeros((prep.B, self.n_states))
        for k, i in enumerate(self.com):
            z[:, self.zs[k]] = els[i].element.rest_pressure(prep.eparams[i])
        for i, idx in self.zint.items():
            z[:, idx] = np.asarray(els[i].element.rest_state(prep.eparams[i])).T
        return z

    def node_values(self, z, x, xdot, y):
        """Full node arrays (B, nm_all) displacement, velocity and (B, nh_all) pressure."""
        B = z.shape[0]
        U = np.empty((B, self.nm_all))
        U[:, 0] = 0.0
        U[:, 1] = x
        U[:, 2:] = z[:, self.zu]
        V = np.empty((B, self.nm_all))
        V[:, 0] = 0.0
        V[:, 1] = xdot
        V[:, 2:] = y[:, self.iv]
        P = np.empty((B, self.nh_all))
        P[:, 0] = 0.0
        P[:, 1:] = y[:, self.ip]
        return U, V, P

    def element_displacements(self, z, x) -> np.ndarray:
        """Relative displacement of every mechanical element, (B, n_mech)."""
        B = z.shape[0]
        U = np.empty((B, self.nm_all))
        U[:, 0] = 0.0
        U[:, 1] = x
        U[:, 2:] = z[:, self.zu]
        return U[:, self.mech_a] - U[:, self.mech_b]

    def frozen(self, prep: Prepared, z, x, xdot, d) -> dict:
        """Everything of one instant that does not depend on the unknowns ``y``.

        Forces of the mechanical elements that do not depend on velocity are
        computed here once per solve; only velocity-dependent elements and
        resistances are re-evaluated in Newton iterations.
        """
        els = self.network.elements
        B = z.shape[0]
        U = np.empty((B, self.nm_all))
        U[:, 0] = 0.0
        U[:, 1] = x
        U[:, 2:] = z[:, self.zu]
        u = U[:, self.mech_a] - U[:, self.mech_b]
        F = np.empty((B, len(self.mech)))
        for k in prep.vstatic:
            i = self.mech[k]
            zi = z[:, self.zint[i]].T if i in self.zint else None
            F[:, k] = els[i].element.force(prep.eparams[i], u[:, k], None, d.get(i), zi)
        return {"z": z, "x": x, "xdot": xdot, "d": d, "u": u, "F": F}

    def evaluate(self, prep: Prepared, fz: dict, y, jac: bool = True):
        """Residual, Jacobian and element through-variables at one instant.

        Parameters
        ----------
        prep : Prepared
        fz : dict
            From :meth:`frozen` (states ``z``, excitation ``x``, ``xdot``,
            fractional derivatives ``d`` of each fractional element).
        y : ndarray (B, m)
            Algebraic unknowns.

        Returns
        -------
        r : ndarray (B, m)
            Residual.
        J : ndarray (B, m, m) or None
            Jacobian ``dr/dy``.
        F : ndarray (B, n_mech)
            Force of every mechanical element [N].
        Rm : ndarray (B, nm_all)
            Net force required at every mechanical node; column 1 is ``F_T``.
        """
        els = self.network.elements
        z, u, d = fz["z"], fz["u"], fz["d"]
        B = z.shape[0]
        V = np.empty((B, self.nm_all))
        V[:, 0] = 0.0
        V[:, 1] = fz["xdot"]
        V[:, 2:] = y[:, self.iv]
        P = np.empty((B, self.nh_all))
        P[:, 0] = 0.0
        P[:, 1:] = y[:, self.ip]
        v = V[:, self.mech_a] - V[:, self.mech_b]
        F = fz["F"].copy()
        Fv = {}
        for k in prep.vdep:
            i = self.mech[k]
            el = els[i].element
            zi = z[:, self.zint[i]].T if i in self.zint else None
            F[:, k] = el.force(prep.eparams[i], u[:, k], v[:, k], d.get(i), zi)
            if jac:
                Fv[k] = el.partials(prep.eparams[i], u[:, k], v[:, k], d.get(i), zi)[1]
        Ftr = prep.areas * (P[:, self.tr_ha] - P[:, self.tr_hb])
        Qtr = prep.areas * (V[:, self.tr_ma] - V[:, self.tr_mb])
        qb = np.concatenate([y[:, self.iqr], z[:, self.zq], y[:, self.iqc]], axis=1)
        Rm = F @ self.Dm + Ftr @ self.Dtm           # (B, nm_all): net force required at each node
        Ch = Qtr @ self.Dth + qb @ self.Dbr          # (B, nh_all): net inflow at each node
        dpb = P[:, self.br_a] - P[:, self.br_b]
        nr = len(self.res)
        rres = np.empty((B, nr))
        dres = []
        for k, i in enumerate(self.res):
            el = els[i].element
            q = y[:, self.iqr[k]]
            rres[:, k] = dpb[:, k] - el.pressure_drop(prep.eparams[i], q)
            if jac:
                dres.append(el.dpressure_drop(prep.eparams[i], q))
        rcom = dpb[:, nr + len(self.ine):] - z[:, self.zs]
        r = np.concatenate([Rm[:, 2:], Ch[:, 1:], rres, rcom], axis=1)
        J = None
        if jac:
            J = prep.K0.copy()
            for k, fv in Fv.items():
                a, b = self.mech_a[k] - 2, self.mech_b[k] - 2
                if a >= 0:
                    J[:, a, a] += fv
                if b >= 0:
                    J[:, b, b] += fv
                if a >= 0 and b >= 0:
                    J[:, a, b] -= fv
                    J[:, b, a] -= fv
            nmf, nhf = len(self.mech_free), len(self.hyd_free)
            for k in range(nr):
                J[:, nmf + nhf + k, self.iqr[k]] -= dres[k]
        return r, J, F, Rm

    def solve(self, prep: Prepared, z, x, xdot, d, y0, tol: float = 1e-7, maxiter: int = 40,
              forces: bool = False):
        """Solve the algebraic equations for ``y`` by batched Newton iteration.

        Newton stops when the largest relative update is below ``tol`` (the
        error after that update is of order ``tol^2`` by quadratic
        convergence); networks linear in the unknowns take one step.

        Returns
        -------
        y : ndarray (B, m)
        ok : ndarray of bool (B,)
            Rows whose iteration converged to finite values.
        extra : tuple or None
            With ``forces=True``: ``(F, Rm)`` evaluated at the solution (element
            forces and net node forces, column 1 of ``Rm`` being ``F_T``).
        """
        fz = self.frozen(prep, z, x, xdot, d)
        y = y0
        B = z.shape[0]
        ok = np.ones(B, dtype=bool)
        if self.m:
            for it in range(maxiter):
                r, J, _, _ = self.evaluate(prep, fz, y)
                try:
                    dy = np.linalg.solve(J, r[..., None])[..., 0]
                except np.linalg.LinAlgError:
                    dy = _lstsq_rows(J, r)
                y = y - dy
                if prep.linear_unknowns:
                    break
                ref = np.abs(y) + 1e-9 * np.max(np.abs(y), axis=0, keepdims=True) + 1e-300
                step = np.max(np.abs(dy) / ref, axis=1)
                if np.all(step < tol):
                    break
            else:
                ok = step < 1e-4
            ok &= np.all(np.isfinite(y), axis=1)
        extra = None
        if forces:
            _, _, F, Rm = self.evaluate(prep, fz, y, jac=False)
            extra = (F, Rm)
        return y, ok, extra

    def pressures(self, y) -> np.ndarray:
        """Node pressures (B, nh_all) with the ground column 0."""
        P = np.zeros((y.shape[0], self.nh_all))
        P[:, 1:] = y[:, self.ip]
        return P

    def derivatives(self, prep: Prepared, z, y, x, xdot, d) -> np.ndarray:
        """State derivatives dz/dt (B, n_states) given the solved unknowns."""
        els = self.network.elements
        P = self.pressures(y)
        dz = np.empty_like(z)
        dz[:, self.zu] = y[:, self.iv]
        nr = len(self.res)
        dpb = P[:, self.br_a] - P[:, self.br_b]
        for k, i in enumerate(self.ine):
            dz[:, self.zq[k]] = els[i].element.flow_derivative(prep.eparams[i], dpb[:, nr + k], z[:, self.zq[k]])
        for k, i in enumerate(self.com):
            s = z[:, self.zs[k]]
            dz[:, self.zs[k]] = y[:, self.iqc[k]] / els[i].element.compliance(prep.eparams[i], s)
        if self.zint:
            U, V, _ = self.node_values(z, x, xdot, y)
            for i, idx in self.zint.items():
                k = self.frac_pos[i]
                u = U[:, self.mech_a[k]] - U[:, self.mech_b[k]]
                v = V[:, self.mech_a[k]] - V[:, self.mech_b[k]]
                dz[:, idx] = np.asarray(els[i].element.state_rhs(prep.eparams[i], u, v, d.get(i), z[:, idx].T)).T
        return dz

    def rest_unknowns(self, prep: Prepared) -> np.ndarray:
        """Algebraic unknowns at rest (pressures p0 of preloaded chambers etc.)."""
        z = self.rest_state(prep)
        zero = np.zeros(prep.B)
        d = {i: zero for i in self.frac}
        y, ok, _ = self.solve(prep, z, zero, zero, d, np.zeros((prep.B, self.m)), tol=1e-12)
        if not np.all(ok):
            raise NetworkError(f"{self.network.source}: the network has no consistent rest state "
                               f"(Newton failed at x = 0)")
        # numeric regularity of the Jacobian at rest
        if self.m:
            _, J, *_ = self.evaluate(prep, self.frozen(prep, z, zero, zero, d), y)
            Js = J / np.maximum(np.abs(J).max(axis=2, keepdims=True), 1e-300)   # equilibrate rows
            Js = Js / np.maximum(np.abs(Js).max(axis=1, keepdims=True), 1e-300)  # and columns
            cond = np.linalg.cond(Js)
            if not np.all(np.isfinite(cond)) or np.max(cond) > 1e14:
                raise self.network.error((), "the network's algebraic equations are singular at rest "
                                         f"(condition number {np.max(cond):.3g})",
                                         "a massless node needs an element that fixes its velocity "
                                         "(friction, viscous damper or a pumping area into a chamber)")
        return y

    # ------------------------------------------------------------------ frequency domain
    def transfer_matrix(self, prep: Prepared, s: np.ndarray):
        """Linearised MNA matrix ``M(s)`` and right-hand side for a unit excitation.

        Unknowns: ``[U_free | P_free | Q_branch]`` with branches in the order
        resistances, inertances, compliances.
        """
        els = self.network.elements
        B = prep.B
        s = np.broadcast_to(np.asarray(s, dtype=complex), (B,))
        nmf, nhf, nb = len(self.mech_free), len(self.hyd_free), len(self.br)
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

        for k, i in enumerate(self.mech):
            Z = np.broadcast_to(els[i].element.impedance(prep.eparams[i], s), (B,))
            a, b = self.mech_a[k], self.mech_b[k]
            for row, sr in ((a, 1.0), (b, -1.0)):
                for colnode, sc in ((a, 1.0), (b, -1.0)):
                    if colnode >= 2:
                        add_mech_row(row, ucol(colnode), sr * sc * Z)
                    elif colnode == 1:
                        add_mech_row(row, None, None, xval=sr * sc * Z)
        for t in range(len(self.tr)):
            A = prep.areas[:, t]
            for mrow, sm in ((self.tr_ma[t], 1.0), (self.tr_mb[t], -1.0)):
                for hc, sh in ((self.tr_ha[t], 1.0), (self.tr_hb[t], -1.0)):
                    pc = pcol(hc)
                    if pc is not None:
                        add_mech_row(mrow, pc, sm * sh * A)
                    # flow A s (U_ma - U_mb) into h_a
                    if hc >= 1:
                        if mrow >= 2:
                            M[:, nmf + hc - 1, mrow - 2] += sh * sm * A * s
                        elif mrow == 1:
                            rhs[:, nmf + hc - 1] -= sh * sm * A * s
        for k, i in enumerate(self.br):
            qc = nmf + nhf + k
            Z = np.broadcast_to(els[i].element.impedance(prep.eparams[i], s), (B,))
            for hc, sgn in ((self.br_a[k], 1.0), (self.br_b[k], -1.0)):
                pc = pcol(hc)
                if pc is not None:
                    M[:, pc, qc] += -sgn        # flow leaves a, enters b
                    M[:, qc, pc] += sgn         # P_a - P_b
            M[:, qc, qc] -= Z                   # - Z Q
        return M, rhs, out, out_x

    def stiffness(self, prep: Prepared, s: np.ndarray) -> np.ndarray:
        """Linearised dynamic stiffness ``K(s) = F_T/X`` [N/m], shape (B,)."""
        M, rhs, out, out_x = self.transfer_matrix(prep, s)
        if M.shape[1] == 0:
            return out_x
        w = np.linalg.solve(M, rhs[..., None])[..., 0]
        return np.einsum("bi,bi->b", out, w) + out_x


def _lstsq_rows(J, r):
    out = np.empty_like(r)
    for b in range(J.shape[0]):
        out[b] = np.linalg.lstsq(J[b], r[b], rcond=None)[0]
    return out


def assemble(network: Network) -> Assembly:
    """Assemble a network (see :class:`Assembly`)."""
    return Assembly(network)
