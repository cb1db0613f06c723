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

For time marching, :meth:`Assembly.block_plan` orders the algebraic
equations block-triangularly (maximum bipartite matching of the incidence,
then strongly connected components of the matched dependency graph) and
:class:`Stepper` solves them block by block: blocks linear in their own
unknowns take one pass with a precomputed inverse (no Newton iteration; in
every shipped model, including the nonlinear IV models, all blocks are 1 x 1
and linear in their unknown, because the friction and turbulent-track terms
only read unknowns of earlier blocks), only blocks nonlinear in their own
unknowns iterate. :meth:`Assembly.solve` (Newton on the full Jacobian) is
unchanged and gives the same solution to its tolerance.

The same bookkeeping gives the linearised network's transfer function
``K(s) = F_T(s)/X(s)`` at any complex ``s``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, maximum_bipartite_matching

from .errors import NetworkError
from .network import GROUND, Network

__all__ = ["Assembly", "Prepared", "Stepper", "BlockPlan", "assemble"]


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
        inc = self.incidence_pattern(self.vdep)
        nmf = len(self.mech_free)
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
                # rows that became non-finite are left out of the test (reported by ok below),
                # so one diverging row cannot hold the others back or spoil their scale
                fin = np.all(np.isfinite(y), axis=1) & np.all(np.isfinite(dy), axis=1)
                ay = np.abs(np.where(fin[:, None], y, 0.0))
                ref = ay + 1e-9 * np.max(ay, axis=0, keepdims=True) + 1e-30
                step = np.where(fin, np.max(np.abs(np.where(fin[:, None], dy, 0.0)) / ref, axis=1), np.inf)
                if np.all((step < tol) | ~fin):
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

    # ------------------------------------------------------------------ fast time stepping
    def incidence_pattern(self, vdep) -> np.ndarray:
        """Structural incidence ``inc[equation, unknown]`` of the algebraic equations.

        ``vdep`` lists the mechanical positions whose force depends on the
        velocity (``Prepared.vdep`` of a batch, or ``Assembly.vdep`` for the
        class-level worst case).
        """
        m = self.m
        inc = np.zeros((m, m), dtype=bool)
        nmf = len(self.mech_free)

        def vcol(col):
            return col - 2 if col >= 2 else None

        def pcol(col):
            return nmf + col - 1 if col >= 1 else None

        for k in vdep:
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
        return inc

    def block_plan(self, prep: Prepared) -> "BlockPlan | None":
        """Block-triangular ordering of the algebraic equations for a batch.

        Equations are matched to unknowns (maximum bipartite matching of the
        incidence), the dependency graph of the matched equations is split
        into strongly connected components (the blocks) and the blocks are
        grouped into levels: a block's level is one more than the highest
        level it depends on, so the blocks of a level can be solved together
        once the earlier levels are known. A block is *linear* when no
        element term depending on its own unknowns is nonlinear: it is solved
        in one pass without iteration. Returns None when the equations are
        structurally singular for this batch (the Newton solve of
        :meth:`solve` is used then). Cached per velocity-dependence pattern.
        """
        key = tuple(prep.vdep)
        cache = self.__dict__.setdefault("_plan_cache", {})
        if key not in cache:
            cache[key] = BlockPlan.build(self, prep.vdep)
        return cache[key]

    def stepper(self, prep: Prepared, newton: bool = False) -> "Stepper":
        """Fast evaluator of time-marching stages for a batch (see :class:`Stepper`).

        ``newton=True`` makes it use :meth:`solve` (Newton on the full Jacobian)
        instead of the block-triangular solve, for cross-checks and benchmarks.
        """
        return Stepper(self, prep, newton=newton)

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



# ---------------------------------------------------------------------- block plan
@dataclass
class _Term:
    """An element term of the residual that depends on the unknowns.

    ``kind`` is ``"mech"`` (force of a velocity-dependent mechanical element
    at position ``pos`` of ``Assembly.mech``) or ``"res"`` (pressure drop of
    resistance ``pos``). ``vsrc`` are the node columns of the velocity
    ``v = V[a] - V[b]`` (mech) and ``deps`` the unknown columns it reads;
    ``rows`` the equation rows it enters with their signs.
    """

    kind: str
    pos: int
    elem: int
    deps: tuple
    rows: tuple  #: ((row, sign), ...)
    linear: bool
    level: int = -1  #: level after which all its unknowns are known


@dataclass
class _Level:
    rows: np.ndarray  #: equations solved at this level
    cols: np.ndarray  #: their matched unknowns (same order)
    blocks: list  #: (rows, cols) of each strongly connected component
    self_terms: list  #: terms reading this level's unknowns and entering its rows
    diagonal: bool  #: every block is 1 x 1 and has no self term


@dataclass
class BlockPlan:
    """Block-triangular solve order of the algebraic equations (see :meth:`Assembly.block_plan`).

    Attributes
    ----------
    match : ndarray of int (m,)
        Unknown column matched to each equation row.
    levels : list
        Levels in solve order, each with its equation rows, unknown columns and blocks.
    terms : list
        Element terms that read unknowns (velocity-dependent mechanical forces, resistances).
    """

    match: np.ndarray
    levels: list
    terms: list

    @property
    def n_blocks(self) -> int:
        return sum(len(lv.blocks) for lv in self.levels)

    @property
    def nonlinear_blocks(self) -> int:
        """Blocks whose own unknowns enter a nonlinear element term (these iterate)."""
        return sum(1 for lv in self.levels if any(not t.linear for t in lv.self_terms))

    def describe(self, asm: "Assembly") -> list[str]:
        """One line per level: ``equation -> unknown`` pairs and the solve kind."""
        out = []
        for n, lv in enumerate(self.levels):
            kind = "direct" if not lv.self_terms else (
                "newton" if any(not t.linear for t in lv.self_terms) else "linear step")
            pairs = ", ".join(asm.unknown_names[c] for c in lv.cols)
            out.append(f"level {n}: {pairs} ({kind})")
        return out

    @staticmethod
    def build(asm: "Assembly", vdep) -> "BlockPlan | None":
        m = asm.m
        els = asm.network.elements
        if m == 0:  # no algebraic unknowns: velocity-dependent forces read the excitation only
            terms = [_Term("mech", k, asm.mech[k], (), (), bool(type(els[asm.mech[k]].element).linear))
                     for k in vdep]
            return BlockPlan(np.zeros(0, dtype=int), [], terms)
        inc = asm.incidence_pattern(vdep)
        match = maximum_bipartite_matching(csr_matrix(inc.astype(float)), perm_type="column")
        if np.any(match < 0):
            return None
        # row r depends on row r2 when r reads the unknown matched to r2
        adj = inc[:, match].copy()
        np.fill_diagonal(adj, False)
        ncomp, labels = connected_components(csr_matrix(adj.astype(float)), directed=True,
                                             connection="strong")
        deps = [set() for _ in range(ncomp)]
        for r, r2 in zip(*np.nonzero(adj)):
            if labels[r] != labels[r2]:
                deps[labels[r]].add(labels[r2])
        clev = [-1] * ncomp

        def lev(c, stack=()):
            if clev[c] < 0:
                clev[c] = 1 + max((lev(d) for d in deps[c]), default=-1)
            return clev[c]

        for c in range(ncomp):
            lev(c)
        row_level = np.array([clev[labels[r]] for r in range(m)])
        col_level = np.empty(m, dtype=int)
        col_level[match] = row_level
        # element terms reading the unknowns
        nmf, nhf = len(asm.mech_free), len(asm.hyd_free)
        terms = []
        for k in vdep:
            i = asm.mech[k]
            a, b = int(asm.mech_a[k]), int(asm.mech_b[k])
            d_ = tuple(c - 2 for c in (a, b) if c >= 2)
            rows = tuple((c - 2, float(asm.Dm[k, c])) for c in (a, b) if c >= 2)
            terms.append(_Term("mech", k, i, d_, rows, bool(type(els[i].element).linear)))
        for k, i in enumerate(asm.res):
            terms.append(_Term("res", k, i, (int(asm.iqr[k]),), ((nmf + nhf + k, -1.0),),
                               bool(type(els[i].element).linear)))
        levels = []
        nlev = int(row_level.max()) + 1
        for L in range(nlev):
            rows = np.flatnonzero(row_level == L)
            cols = match[rows]
            comps = sorted(set(labels[rows]))
            blocks = [(np.flatnonzero(labels == c), match[np.flatnonzero(labels == c)]) for c in comps]
            levels.append(_Level(rows, cols, blocks, [], True))
        for t in terms:
            t.level = max((int(col_level[c]) for c in t.deps), default=-1)
            for r, _ in t.rows:
                if row_level[r] < t.level:  # cannot happen: the incidence holds the term's unknowns
                    return None
                if row_level[r] == t.level and t not in levels[t.level].self_terms:
                    levels[t.level].self_terms.append(t)
        for lv in levels:
            lv.diagonal = not lv.self_terms and all(len(br) == 1 for br, _ in lv.blocks)
        return BlockPlan(match, levels, terms)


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

    def __init__(self, asm: "Assembly", prep: Prepared, tol: float = 1e-7, maxiter: int = 40,
                 newton: bool = False):
        self.asm, self.prep = asm, prep
        self.tol, self.maxiter = tol, maxiter
        self.newton = newton
        B = prep.B
        self.B = B
        els = asm.network.elements
        m, ns = asm.m, asm.n_states
        nmf, nhf = len(asm.mech_free), len(asm.hyd_free)
        self.nmf, self.nhf = nmf, nhf
        fidx = {i: j for j, i in enumerate(asm.frac)}
        self._fidx = np.array([fidx.get(i, -1) for i in asm.mech], dtype=int)
        # displacement map u = Mu z + mx x
        Mu = np.zeros((len(asm.mech), ns))
        mx = np.zeros(len(asm.mech))
        for k in range(len(asm.mech)):
            for c, s in ((asm.mech_a[k], 1.0), (asm.mech_b[k], -1.0)):
                if c == 1:
                    mx[k] += s
                elif c >= 2:
                    Mu[k, asm.zu[c - 2]] += s
        self._Mu, self._mx = Mu, mx[:, None]
        self.fallback = ""
        self.plan = None
        if newton:
            self.fallback = "Newton solve requested"
        elif asm.zint:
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
        asm, B, m = self.asm, self.B, self.asm.m
        nmf, nhf = self.nmf, self.nhf
        plan = self.plan
        # static mechanical forces, grouped by class
        self._vstatic = list(prep.vstatic)
        spos = {k: j for j, k in enumerate(self._vstatic)}
        self._static_calls = _calls(els, prep, [(asm.mech[k], spos[k]) for k in self._vstatic])
        for c in self._static_calls:
            c.pos_mech = np.array([self._vstatic[j] for j in c.pos], dtype=int)
            fr = self._fidx[c.pos_mech]
            c.dsel = None if np.all(fr < 0) else (int(fr[0]) if c.n == 1 else fr)
            c.usel = int(c.pos_mech[0]) if c.n == 1 else c.pos_mech
        # constant part of the residual: c = Gs Fs + Gz z + gx xdot
        Gs = np.zeros((m, len(self._vstatic)))
        for j, k in enumerate(self._vstatic):
            for col in (asm.mech_a[k], asm.mech_b[k]):
                if col >= 2:
                    Gs[col - 2, j] += asm.Dm[k, col]
        Gz = np.zeros((m, asm.n_states))
        nr = len(asm.res)
        for k, i in enumerate(asm.ine):
            kk = nr + k
            for col, sgn in ((asm.br_a[kk], -1.0), (asm.br_b[kk], 1.0)):
                if col >= 1:
                    Gz[nmf + col - 1, asm.zq[k]] += sgn
        for k in range(len(asm.com)):
            Gz[nmf + nhf + nr + k, asm.zs[k]] -= 1.0
        gx = np.zeros((m, B))
        for t in range(len(asm.tr)):
            for mcl, sm in ((asm.tr_ma[t], 1.0), (asm.tr_mb[t], -1.0)):
                if mcl != 1:
                    continue
                for hcl, sh in ((asm.tr_ha[t], 1.0), (asm.tr_hb[t], -1.0)):
                    if hcl >= 1:
                        gx[nmf + hcl - 1] += sm * sh * prep.areas[:, t]
        self._Gs, self._Gz = Gs, Gz
        self._gx = gx if np.any(gx) else None
        K0 = np.ascontiguousarray(np.moveaxis(prep.K0, 0, -1))   # (m, m, B)
        # element terms
        terms = plan.terms
        self._tidx = {id(t): n for n, t in enumerate(terms)}
        self._vdep = [t.pos for t in terms if t.kind == "mech"]
        vpos = {k: j for j, k in enumerate(self._vdep)}
        self._nres = nr
        levels = [-1] + list(range(len(plan.levels)))
        self._ready = {}
        for L in levels:
            items_m = [(t.elem, vpos[t.pos]) for t in terms if t.kind == "mech" and t.level == L]
            items_r = [(t.elem, t.pos) for t in terms if t.kind == "res" and t.level == L]
            calls = []
            for c in _calls(els, prep, items_m):
                c.kind = "mech"
                c.pos_mech = np.array([self._vdep[j] for j in c.pos], dtype=int)
                fr = self._fidx[c.pos_mech]
                c.dsel = None if np.all(fr < 0) else (int(fr[0]) if c.n == 1 else fr)
                c.usel = int(c.pos_mech[0]) if c.n == 1 else c.pos_mech
                c.va = asm.mech_a[c.pos_mech]
                c.vb = asm.mech_b[c.pos_mech]
                c.scatter = self._scatter([t for t in terms if t.kind == "mech" and vpos.get(t.pos) in set(c.pos)],
                                          lambda t: list(c.pos).index(vpos[t.pos]), L)
                calls.append(c)
            for c in _calls(els, prep, items_r):
                c.kind = "res"
                c.qsel = int(asm.iqr[c.pos[0]]) if c.n == 1 else asm.iqr[c.pos]
                c.scatter = self._scatter([t for t in terms if t.kind == "res" and t.pos in set(c.pos)],
                                          lambda t: list(c.pos).index(t.pos), L)
                calls.append(c)
            self._ready[L] = calls
        # levels: known-part pulls from K0 and inverses of the diagonal blocks
        self._lv = []
        known = np.zeros(m, dtype=bool)
        for lv in plan.levels:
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
        # transmitted force F_T = ws Fs + wv Fv + transformer forces at the excitation node
        self._ws = asm.Dm[self._vstatic, 1].copy()
        self._wv = asm.Dm[self._vdep, 1].copy() if self._vdep else np.zeros(0)
        self._ftr = [(int(asm.tr_ha[t]), int(asm.tr_hb[t]), asm.Dtm[t, 1] * prep.areas[:, t])
                     for t in range(len(asm.tr)) if asm.Dtm[t, 1]]
        # derivatives
        self._ine_calls = _calls(els, prep, [(i, k) for k, i in enumerate(asm.ine)])
        for c in self._ine_calls:
            kk = nr + c.pos
            c.ha, c.hb = asm.br_a[kk], asm.br_b[kk]
            c.zsel = asm.zq[c.pos]
        self._com_calls = _calls(els, prep, [(i, k) for k, i in enumerate(asm.com)])
        for c in self._com_calls:
            c.zsel = asm.zs[c.pos]
            c.qsel = asm.iqc[c.pos]

        self._make_program()

    def _make_program(self):
        """Flatten the solve into a list of instructions (fewer lookups per stage)."""
        asm = self.asm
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
        B = self.B
        # forces of the elements that do not depend on the unknowns
        Fs = np.empty((len(self._vstatic), B))
        for c in self._static_calls:
            if c.n == 1:
                Fs[c.pos[0]] = c.el.force(c.p, u[c.usel], None, None if c.dsel is None else d[c.dsel], None)
            else:
                dd = None if c.dsel is None else d[c.dsel].reshape(-1)
                Fs[c.pos] = np.reshape(c.el.force(c.p, u[c.usel].reshape(-1), None, dd, None), (c.n, B))
        # known part of the residual of every equation
        acc = self._Gs @ Fs
        if self._Gz.shape[1]:
            acc += self._Gz @ z
        if self._gx is not None:
            acc += self._gx * xdot
        y = y0.copy()
        Fv = np.empty((len(self._vdep), B))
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
        ok = np.isfinite(y).all(axis=0)
        if okn is not None:
            ok &= okn
        # state derivatives
        nmf, nhf = self.nmf, self.nhf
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
        extra = None
        if forces:
            FT = self._ws @ Fs
            if len(self._wv):
                FT += self._wv @ Fv
            for fun, w in self._ftr_fun:
                FT += w * fun(y)
            F = None
            if forces == "all":
                F = np.empty((len(self.asm.mech), B))
                F[self._vstatic] = Fs
                if self._vdep:
                    F[self._vdep] = Fv
            extra = (FT, y[nmf:nmf + nhf], F)
        return y, ok, dz, extra

    def _vel_array(self, y, xdot):
        """Velocities of all mechanical node columns (nm_all, B)."""
        V = np.empty((self.asm.nm_all, self.B))
        V[0] = 0.0
        V[1] = xdot
        V[2:] = y[:self.nmf]
        return V

    def _pressure_array(self, y):
        """Pressures of all hydraulic node columns (nh_all, B), ground first."""
        P = np.empty((self.asm.nh_all, self.B))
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
            a, b = self.asm.mech_a[k], self.asm.mech_b[k]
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
        col = int(self.asm.iqr[t.pos])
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
                dy = _lstsq_rows(Jb, r.T).T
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
        dd = {i: d[j] for j, i in enumerate(asm.frac)}
        zb = z.T
        yb, ok, ex = asm.solve(self.prep, zb, x, xdot, dd, y0.T, forces=forces)
        dz = asm.derivatives(self.prep, zb, yb, x, xdot, dd).T
        extra = None
        if forces:
            F, Rm = ex
            extra = (Rm[:, 1], asm.pressures(yb)[:, 1:].T, F.T)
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


def _lstsq_rows(J, r):
    """Row-by-row least squares for batches with a singular matrix; non-finite rows give NaN."""
    out = np.full_like(r, np.nan)
    for b in range(J.shape[0]):
        if np.all(np.isfinite(J[b])) and np.all(np.isfinite(r[b])):
            try:
                out[b] = np.linalg.lstsq(J[b], r[b], rcond=None)[0]
            except np.linalg.LinAlgError:
                pass
    return out


def assemble(network: Network) -> Assembly:
    """Assemble a network (see :class:`Assembly`)."""
    return Assembly(network)
