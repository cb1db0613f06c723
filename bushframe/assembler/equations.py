"""The equations of an assembled network: residual, Jacobian, rest state, state derivatives."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from ..errors import NetworkError
from ..linalg import lstsq_rows
from ..network import Network
from .graph import maximum_matching
from .layout import Layout, build_layout

__all__ = ["Assembly", "Prepared", "Instant", "assemble"]


@dataclass
class Prepared:
    """Batch-specific data of an :class:`Assembly` (parameters resolved to arrays).

    Attributes
    ----------
    B : int
        Rows of the batch.
    eparams : list of dict
        Per element (network order): parameter name -> SI values (B,).
    K0 : ndarray (B, m, m)
        Constant part of the algebraic Jacobian (transformer couplings, branch incidences).
    areas : ndarray (B, n_tr)
        Transformer areas [m^2].
    linear_unknowns : bool
        Whether every term that depends on the unknowns is linear (Newton takes one step).
    vdep, vstatic : list of int
        Positions in ``layout.mech`` whose force depends on the velocity in this batch / does not.
    """

    B: int
    eparams: list
    K0: np.ndarray
    areas: np.ndarray
    linear_unknowns: bool
    vdep: list
    vstatic: list

    def take(self, idx: np.ndarray) -> "Prepared":
        """The same batch restricted to rows ``idx`` (row compaction in sweeps)."""
        return Prepared(len(idx), [{k: v[idx] for k, v in ep.items()} for ep in self.eparams],
                        self.K0[idx], self.areas[idx], self.linear_unknowns,
                        self.vdep, self.vstatic)

    def distinct(self):
        """Rows with distinct parameters: ``(first, inverse)``, ``take(first)`` holds each parameter set once and
        row ``b`` is row ``inverse[b]`` of it (a sweep repeats each amplitude's parameters over its frequencies)."""
        cols = [np.asarray(v, dtype=float).reshape(self.B, -1) for ep in self.eparams for v in ep.values()]
        key = np.concatenate(cols + [self.areas.reshape(self.B, -1), self.K0.reshape(self.B, -1)], axis=1)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        return first, inverse.reshape(-1)


@dataclass
class Instant:
    """What one instant of the algebraic equations knows before they are solved (batch first).

    Attributes
    ----------
    z : ndarray (B, n_states)
    x, xdot : ndarray (B,)
        Excitation displacement [m] and velocity [m/s].
    d : dict of int to ndarray (B,)
        Fractional derivative ``D^alpha u`` of each fractional element (by element index).
    u : ndarray (B, n_mech)
        Relative displacement of every mechanical element [m].
    F : ndarray (B, n_mech)
        Forces of the velocity-independent mechanical elements [N] (the others are filled by
        :meth:`Assembly.evaluate`).
    """

    z: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    d: dict
    u: np.ndarray
    F: np.ndarray = field(repr=False, default=None)


class Assembly:
    """An assembled network: its :class:`~bushframe.assembler.layout.Layout` and equations.

    See the package docstring for the formulation. ``layout`` is the one place
    that knows where each quantity lives; every solver reads it.
    """

    def __init__(self, network: Network):
        network.validate()
        self.network = network
        self.layout: Layout = build_layout(network)
        lay, els = self.layout, network.elements
        self.linear_in_unknowns = all(type(els[lay.mech[k]].element).linear for k in lay.velocity_dependent) and \
            all(type(els[i].element).linear for i in lay.res)
        self._structural_check()

    # ------------------------------------------------------------------ structure
    def _structural_check(self) -> None:
        """Refuse networks whose algebraic equations cannot determine the unknowns."""
        lay, els = self.layout, self.network.elements
        if lay.m == 0:
            return
        inc = self.incidence_pattern(lay.velocity_dependent)
        nmf = len(lay.mech_free)
        match = maximum_matching(inc)
        if np.all(match >= 0):
            return
        msgs = []
        for r in np.flatnonzero(match < 0):
            if r < nmf:
                msgs.append(f"mechanical node {lay.mech_free[r]!r}: its velocity is not fixed by any element "
                            "(massless nodes need a velocity-dependent mechanical element, such as friction or a "
                            "viscous damper, or a transformer coupling to an incompressible chamber)")
            elif r < nmf + len(lay.hyd_free):
                msgs.append(f"hydraulic node {lay.hyd_free[r - nmf]!r}: its pressure is not determined (for example "
                            "a node joined only to inertances, or a chamber with no wall, compliance or resistance)")
            else:
                i = (lay.res + lay.com)[r - nmf - len(lay.hyd_free)]
                msgs.append(f"element {els[i].name!r}: its flow is not determined by the network")
        first = els[0].path if els else ()
        raise self.network.error(first[:1] if first else (), "the network cannot be assembled: " + "; ".join(msgs),
                                 "check the node names and add the missing element (docs: Theory, network formulation)")

    # ------------------------------------------------------------------ batch
    def prepare(self, values: dict[str, np.ndarray], B: int) -> Prepared:
        """Resolve parameter arrays for a batch of ``B`` rows and build the constant Jacobian."""
        lay, els = self.layout, self.network.elements
        shape = (B,)
        eparams = [e.resolve(values, shape) for e in els]
        for e, ep in zip(els, eparams):
            for k in list(ep):
                ep[k] = np.broadcast_to(np.asarray(ep[k], dtype=float), shape)
        areas = np.stack([np.asarray(els[i].element.area(eparams[i]), dtype=float) * np.ones(B)
                          for i in lay.tr], axis=1) if lay.tr else np.zeros((B, 0))
        K0 = self._constant_jacobian(areas, B)
        for e, ep in zip(els, eparams):
            problems = e.element.check(ep)
            if problems:
                raise self.network.error(e.path, f"element {e.name!r} ({e.type_name}): " + "; ".join(problems),
                                         "change the parameters so that the element is physically admissible")
        vdep = [k for k in lay.velocity_dependent if els[lay.mech[k]].element.uses_velocity(eparams[lay.mech[k]])]
        vstatic = [k for k in range(len(lay.mech)) if k not in vdep]
        linear = all(type(els[lay.mech[k]].element).linear for k in vdep) and \
            all(type(els[i].element).linear for i in lay.res)
        return Prepared(B, eparams, K0, areas, linear, vdep, vstatic)

    def _constant_jacobian(self, areas: np.ndarray, B: int) -> np.ndarray:
        """The unknown-independent part of the algebraic Jacobian, (B, m, m)."""
        lay = self.layout
        K0 = np.zeros((B, lay.m, lay.m))
        nmf = len(lay.mech_free)
        # transformer: force A(p_ha - p_hb) in mech rows, flow A(v_ma - v_mb) in hyd rows
        for t in range(len(lay.tr)):
            A = areas[:, t]
            for (mcl, sm) in ((lay.tr_ma[t], 1.0), (lay.tr_mb[t], -1.0)):
                for (hcl, sh) in ((lay.tr_ha[t], 1.0), (lay.tr_hb[t], -1.0)):
                    if mcl >= 2 and hcl >= 1:
                        K0[:, mcl - 2, nmf + hcl - 1] += sm * sh * A
                        K0[:, nmf + hcl - 1, mcl - 2] += sm * sh * A
        # branches with algebraic flow: continuity -q at a, +q at b; law/constraint rows: p_a - p_b
        nr = len(lay.res)
        for k, i in enumerate(lay.res + lay.com):
            kk = lay.branches.index(i)
            qcol = (lay.y_res_flow[k] if k < nr else lay.y_com_flow[k - nr])
            row = lay.law_row(k)
            for col, sgn in ((lay.branch_a[kk], 1.0), (lay.branch_b[kk], -1.0)):
                if col >= 1:
                    K0[:, nmf + col - 1, qcol] += -sgn
                    K0[:, row, nmf + col - 1] += sgn
        return K0

    # ------------------------------------------------------------------ time domain
    def rest_state(self, prep: Prepared) -> np.ndarray:
        """State vector at rest, shape (B, n_states)."""
        lay, els = self.layout, self.network.elements
        z = np.zeros((prep.B, lay.n_states))
        for k, i in enumerate(lay.com):
            z[:, lay.z_com_pressure[k]] = els[i].element.rest_pressure(prep.eparams[i])
        for i, idx in lay.z_internal.items():
            z[:, idx] = np.asarray(els[i].element.rest_state(prep.eparams[i])).T
        return z

    def frozen(self, prep: Prepared, z, x, xdot, d) -> Instant:
        """Everything of one instant that does not depend on the unknowns ``y``.

        Forces of the mechanical elements that do not depend on velocity are
        computed here once per solve; only velocity-dependent elements and
        resistances are re-evaluated in Newton iterations.
        """
        lay, els = self.layout, self.network.elements
        u = lay.element_displacements(z, x)
        F = np.empty((z.shape[0], len(lay.mech)))
        for k in prep.vstatic:
            i = lay.mech[k]
            zi = z[:, lay.z_internal[i]].T if i in lay.z_internal else None
            F[:, k] = els[i].element.force(prep.eparams[i], u[:, k], None, d.get(i), zi)
        return Instant(z, x, xdot, d, u, F)

    def evaluate(self, prep: Prepared, instant: Instant, y, jac: bool = True):
        """Residual, Jacobian and element through-variables at one instant.

        Parameters
        ----------
        prep : Prepared
        instant : Instant
            From :meth:`frozen`.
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
        Rm : ndarray (B, n_mech_nodes)
            Net force required at every mechanical node; column 1 is ``F_T``.
        """
        lay, els = self.layout, self.network.elements
        z, u, d = instant.z, instant.u, instant.d
        B = z.shape[0]
        V = lay.node_velocities(instant.xdot, y)
        P = lay.pressures(y)
        v = V[:, lay.mech_a] - V[:, lay.mech_b]
        F = instant.F.copy()
        Fv = {}
        for k in prep.vdep:
            i = lay.mech[k]
            el = els[i].element
            zi = z[:, lay.z_internal[i]].T if i in lay.z_internal else None
            F[:, k] = el.force(prep.eparams[i], u[:, k], v[:, k], d.get(i), zi)
            if jac:
                Fv[k] = el.partials(prep.eparams[i], u[:, k], v[:, k], d.get(i), zi)[1]
        Ftr = prep.areas * (P[:, lay.tr_ha] - P[:, lay.tr_hb])
        Qtr = prep.areas * (V[:, lay.tr_ma] - V[:, lay.tr_mb])
        qb = np.concatenate([y[:, lay.y_res_flow], z[:, lay.z_ine_flow], y[:, lay.y_com_flow]], axis=1)
        Rm = F @ lay.mech_incidence + Ftr @ lay.tr_mech_incidence    # net force required at each node
        Ch = Qtr @ lay.tr_hyd_incidence + qb @ lay.branch_incidence   # net inflow at each node
        dpb = P[:, lay.branch_a] - P[:, lay.branch_b]
        nr = len(lay.res)
        rres = np.empty((B, nr))
        dres = []
        for k, i in enumerate(lay.res):
            el = els[i].element
            q = y[:, lay.y_res_flow[k]]
            rres[:, k] = dpb[:, k] - el.pressure_drop(prep.eparams[i], q)
            if jac:
                dres.append(el.dpressure_drop(prep.eparams[i], q))
        rcom = dpb[:, nr + len(lay.ine):] - z[:, lay.z_com_pressure]
        r = np.concatenate([Rm[:, 2:], Ch[:, 1:], rres, rcom], axis=1)
        J = None
        if jac:
            J = prep.K0.copy()
            Jt = np.moveaxis(J, 0, -1)
            for k, fv in Fv.items():
                lay.stamp_velocity(Jt, k, fv)
            for k in range(nr):
                J[:, lay.law_row(k), lay.y_res_flow[k]] -= dres[k]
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
        instant = self.frozen(prep, z, x, xdot, d)
        y = y0
        ok = np.ones(z.shape[0], dtype=bool)
        if self.layout.m:
            for _ in range(maxiter):
                r, J, _, _ = self.evaluate(prep, instant, y)
                try:
                    dy = np.linalg.solve(J, r[..., None])[..., 0]
                except np.linalg.LinAlgError:
                    dy = lstsq_rows(J, r)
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
            _, _, F, Rm = self.evaluate(prep, instant, y, jac=False)
            extra = (F, Rm)
        return y, ok, extra

    def derivatives(self, prep: Prepared, z, y, x, xdot, d) -> np.ndarray:
        """State derivatives dz/dt (B, n_states) given the solved unknowns."""
        lay, els = self.layout, self.network.elements
        P = lay.pressures(y)
        dz = np.empty_like(z)
        dz[:, lay.z_displacement] = y[:, lay.y_velocity]
        nr = len(lay.res)
        dpb = P[:, lay.branch_a] - P[:, lay.branch_b]
        for k, i in enumerate(lay.ine):
            q = z[:, lay.z_ine_flow[k]]
            dz[:, lay.z_ine_flow[k]] = els[i].element.flow_derivative(prep.eparams[i], dpb[:, nr + k], q)
        for k, i in enumerate(lay.com):
            s = z[:, lay.z_com_pressure[k]]
            dz[:, lay.z_com_pressure[k]] = y[:, lay.y_com_flow[k]] / els[i].element.compliance(prep.eparams[i], s)
        if lay.z_internal:
            U, V, _ = lay.node_arrays(z, x, xdot, y)
            for i, idx in lay.z_internal.items():
                k = lay.frac_position[i]
                u = U[:, lay.mech_a[k]] - U[:, lay.mech_b[k]]
                v = V[:, lay.mech_a[k]] - V[:, lay.mech_b[k]]
                dz[:, idx] = np.asarray(els[i].element.state_rhs(prep.eparams[i], u, v, d.get(i), z[:, idx].T)).T
        return dz

    def rest_unknowns(self, prep: Prepared) -> np.ndarray:
        """Algebraic unknowns at rest (pressures p0 of preloaded chambers etc.), solved once per parameter set."""
        first, inverse = prep.distinct() if prep.B > 1 else (None, None)
        if first is not None and len(first) < prep.B:
            return self.rest_unknowns(prep.take(first))[inverse]
        lay = self.layout
        z = self.rest_state(prep)
        zero = np.zeros(prep.B)
        d = {i: zero for i in lay.frac}
        y, ok, _ = self.solve(prep, z, zero, zero, d, np.zeros((prep.B, lay.m)), tol=1e-12)
        if not np.all(ok):
            raise NetworkError(f"{self.network.source}: the network has no consistent rest state "
                               f"(Newton failed at x = 0)")
        # numeric regularity of the Jacobian at rest
        if lay.m:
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

    # ------------------------------------------------------------------ structure for the fast paths
    def incidence_pattern(self, vdep) -> np.ndarray:
        """Structural incidence ``inc[equation, unknown]`` of the algebraic equations.

        ``vdep`` lists the mechanical positions whose force depends on the
        velocity (``Prepared.vdep`` of a batch, or ``layout.velocity_dependent``
        for the class-level worst case).
        """
        lay = self.layout
        inc = np.zeros((lay.m, lay.m), dtype=bool)

        def mark(rows, cols):
            for r in rows:
                for c in cols:
                    if r is not None and c is not None:
                        inc[r, c] = True

        for k in vdep:
            ends = (lay.velocity_unknown(lay.mech_a[k]), lay.velocity_unknown(lay.mech_b[k]))
            mark(ends, ends)
        for t in range(len(lay.tr)):
            vel = (lay.velocity_unknown(lay.tr_ma[t]), lay.velocity_unknown(lay.tr_mb[t]))
            pre = (lay.pressure_unknown(lay.tr_ha[t]), lay.pressure_unknown(lay.tr_hb[t]))
            mark(vel, pre)
            mark(pre, vel)
        nr = len(lay.res)
        for k, i in enumerate(lay.res + lay.com):
            row = lay.law_row(k)
            kk = lay.branches.index(i)
            qcol = lay.y_res_flow[k] if k < nr else lay.y_com_flow[k - nr]
            for col in (lay.branch_a[kk], lay.branch_b[kk]):
                pc = lay.pressure_unknown(col)
                if pc is not None:
                    inc[row, pc] = True
                    inc[pc, qcol] = True
            if k < nr:
                inc[row, lay.y_res_flow[k]] = True
        return inc

    def block_plan(self, prep: Prepared):
        """Block-triangular ordering of the algebraic equations for a batch (:class:`BlockPlan`).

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
        from .blocks import BlockPlan  # noqa: PLC0415

        key = tuple(prep.vdep)
        cache = self.__dict__.setdefault("_plan_cache", {})
        if key not in cache:
            cache[key] = BlockPlan.build(self, prep.vdep)
        return cache[key]

    def stepper(self, prep: Prepared, newton: bool = False):
        """Fast evaluator of time-marching stages for a batch (see :class:`Stepper`).

        ``newton=True`` makes it use :meth:`solve` (Newton on the full Jacobian)
        instead of the block-triangular solve, for cross-checks and benchmarks.
        """
        from .stepper import Stepper  # noqa: PLC0415

        return Stepper(self, prep, newton=newton)

    # ------------------------------------------------------------------ frequency domain
    def transfer_matrix(self, prep: Prepared, s: np.ndarray):
        """Linearised MNA matrix ``M(s)`` and right-hand side (see :func:`~bushframe.assembler.transfer.transfer_matrix`)."""
        from .transfer import transfer_matrix  # noqa: PLC0415

        return transfer_matrix(self, prep, s)

    def stiffness(self, prep: Prepared, s: np.ndarray) -> np.ndarray:
        """Linearised dynamic stiffness ``K(s) = F_T/X`` [N/m], shape (B,)."""
        from .transfer import stiffness  # noqa: PLC0415

        return stiffness(self, prep, s)


def assemble(network: Network) -> Assembly:
    """Assemble a network (see :class:`Assembly`)."""
    return Assembly(network)
