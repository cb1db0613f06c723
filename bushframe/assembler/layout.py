"""Where every quantity of an assembled network lives: the one layout every solver reads.

:class:`Layout` is built once per network by :func:`build_layout` and
published as :attr:`Assembly.layout <bushframe.assembler.Assembly.layout>`.
Solvers, the transfer function and the diagnostics read positions and maps
from it; no other module computes an index from the network.

Columns of the node arrays
--------------------------
Mechanical node columns: ``0`` ground, ``1`` the excitation node, ``2..``
the free mechanical nodes (sorted by name). Hydraulic node columns: ``0``
ground, ``1..`` the free hydraulic nodes (sorted by name).

Algebraic unknowns ``y`` (length ``m``)
---------------------------------------
``[v_free | p_free | q_res | q_com]``: the velocity of every free
mechanical node [m/s], the pressure of every free hydraulic node [Pa], the
flow of every resistance and of every compliance [m^3/s]. The equation rows
have the same sizes in the same order: force balance at each free
mechanical node, continuity at each free hydraulic node, the pressure-drop
law of each resistance, the pressure constraint of each compliance.

States ``z`` (length ``n_states``)
----------------------------------
``[u_free | q_ine | dp_com | internal]``: the displacement of every free
mechanical node [m], the flow of every inertance [m^3/s], the pressure
difference of every compliance [Pa] and the internal states of mechanical
elements, element by element.

Maps (constant, batch independent)
----------------------------------
``u = displacement @ z + displacement_x * x`` (relative displacement of
every mechanical element), ``v = velocity @ y + velocity_x * xdot``
(relative velocity), ``force_balance`` (how each element force enters the
force-balance rows), ``force_out`` (the sign of each element force in
``F_T``), ``state_coupling`` (the constant ``dr/dz`` of the algebraic
equations: inertance flows in continuity rows, compliance states in their
constraint rows), ``rate_coupling`` (the unknowns in the state rates in
conservative form).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..network import GROUND, Network

__all__ = ["Layout", "build_layout"]


def _incidence(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """Rows ``+1`` at column ``a[k]`` and ``-1`` at ``b[k]`` (n columns)."""
    out = np.zeros((len(a), n))
    for k, (i, j) in enumerate(zip(a, b)):
        out[k, i] += 1.0
        out[k, j] -= 1.0
    return out


@dataclass(eq=False)
class Layout:
    """Positions and constant maps of one assembled network (see the module docstring).

    Element lists hold indices into ``network.elements``; position arrays
    hold node columns (mechanical: 0 ground, 1 excitation, 2.. free;
    hydraulic: 0 ground, 1.. free).

    Attributes
    ----------
    mech_free, hyd_free : list of str
        Free mechanical / hydraulic node names (columns 2.. / 1..).
    mech_column, hyd_column : dict of str to int
        Node name -> column.
    n_mech_nodes, n_hyd_nodes : int
        Columns of the node arrays (ground and excitation included).
    mech, res, ine, com, tr : list of int
        Elements by role: mechanical, resistance, inertance, compliance, transformer.
    branches : list of int
        Hydraulic branches in the order resistances, inertances, compliances.
    frac : list of int
        Fractional mechanical elements; ``frac_position[i]`` is element ``i``'s position in ``mech``.
    velocity_dependent : list of int
        Positions in ``mech`` whose force may depend on the velocity (class level).
    y_velocity, y_pressure, y_res_flow, y_com_flow : ndarray of int
        Positions of the unknowns in ``y`` (and of their equation rows).
    m : int
        Number of algebraic unknowns.
    z_displacement, z_ine_flow, z_com_pressure : ndarray of int
        Positions of the states in ``z``.
    z_internal : dict of int to ndarray
        Element index -> positions of its internal states.
    n_states : int
    unknown_names, state_names : list of str
    mech_a, mech_b : ndarray of int (n_mech,)
        Node columns of each mechanical element's ports.
    branch_a, branch_b : ndarray of int (n_branches,)
        Node columns of each hydraulic branch.
    tr_ma, tr_mb, tr_ha, tr_hb : ndarray of int (n_tr,)
        Mechanical and hydraulic port columns of each transformer.
    mech_incidence : ndarray (n_mech, n_mech_nodes)
        ``F @ mech_incidence`` is the net force each node needs [N].
    tr_mech_incidence : ndarray (n_tr, n_mech_nodes)
        The same for the transformer forces.
    tr_hyd_incidence : ndarray (n_tr, n_hyd_nodes)
        ``Q @ tr_hyd_incidence``: transformer flow ``A v`` into ``h_a``, out of ``h_b``.
    branch_incidence : ndarray (n_branches, n_hyd_nodes)
        ``q @ branch_incidence``: branch flow leaves ``a`` and enters ``b``.
    displacement, displacement_x : ndarray (n_mech, n_states), (n_mech,)
    velocity, velocity_x : ndarray (n_mech, m), (n_mech,)
    force_balance : ndarray (n_mech, n_free_mech)
    force_out : ndarray (n_mech,)
    state_coupling : ndarray (m, n_states)
    rate_coupling : ndarray (n_states, m)
        The unknowns in the state rates in conservative form: ``du/dt = v`` of a
        free node, the volume rate ``q`` of a compliance.
    """

    mech_free: list
    hyd_free: list
    mech_column: dict
    hyd_column: dict
    mech: list
    res: list
    ine: list
    com: list
    tr: list
    frac: list
    frac_position: dict
    velocity_dependent: list
    mech_a: np.ndarray
    mech_b: np.ndarray
    branch_a: np.ndarray
    branch_b: np.ndarray
    tr_ma: np.ndarray
    tr_mb: np.ndarray
    tr_ha: np.ndarray
    tr_hb: np.ndarray
    z_internal: dict = field(default_factory=dict)
    state_names: list = field(default_factory=list)
    unknown_names: list = field(default_factory=list)

    def __post_init__(self) -> None:
        nmf, nhf = len(self.mech_free), len(self.hyd_free)
        nr, nc = len(self.res), len(self.com)
        self.branches = self.res + self.ine + self.com
        self.n_mech_nodes = 2 + nmf
        self.n_hyd_nodes = 1 + nhf
        self.y_velocity = np.arange(nmf)
        self.y_pressure = nmf + np.arange(nhf)
        self.y_res_flow = nmf + nhf + np.arange(nr)
        self.y_com_flow = nmf + nhf + nr + np.arange(nc)
        self.m = nmf + nhf + nr + nc
        self.z_displacement = np.arange(nmf)
        self.z_ine_flow = nmf + np.arange(len(self.ine))
        self.z_com_pressure = nmf + len(self.ine) + np.arange(nc)
        self.n_states = nmf + len(self.ine) + nc + sum(len(v) for v in self.z_internal.values())
        self.mech_incidence = _incidence(self.mech_a, self.mech_b, self.n_mech_nodes)
        self.tr_mech_incidence = _incidence(self.tr_ma, self.tr_mb, self.n_mech_nodes)
        self.tr_hyd_incidence = _incidence(self.tr_ha, self.tr_hb, self.n_hyd_nodes)
        self.branch_incidence = -_incidence(self.branch_a, self.branch_b, self.n_hyd_nodes)
        self._build_maps()

    # ------------------------------------------------------------------ maps
    def _build_maps(self) -> None:
        n_mech = len(self.mech)
        self.displacement = np.zeros((n_mech, self.n_states))
        self.displacement_x = np.zeros(n_mech)
        self.velocity = np.zeros((n_mech, self.m))
        self.velocity_x = np.zeros(n_mech)
        for k in range(n_mech):
            for col, sign in ((self.mech_a[k], 1.0), (self.mech_b[k], -1.0)):
                if col >= 2:
                    self.displacement[k, self.z_displacement[col - 2]] += sign
                    self.velocity[k, self.y_velocity[col - 2]] += sign
                elif col == 1:
                    self.displacement_x[k] += sign
                    self.velocity_x[k] += sign
        self.force_balance = self.mech_incidence[:, 2:]
        self.force_out = self.mech_incidence[:, 1].copy()
        self.state_coupling = np.zeros((self.m, self.n_states))
        nr = len(self.res)
        for k in range(len(self.ine)):
            for h in range(1, self.n_hyd_nodes):
                self.state_coupling[self.y_pressure[h - 1], self.z_ine_flow[k]] += self.branch_incidence[nr + k, h]
        for k in range(len(self.com)):
            self.state_coupling[self.law_row(nr + k), self.z_com_pressure[k]] = -1.0
        self.rate_coupling = np.zeros((self.n_states, self.m))
        for i in range(len(self.mech_free)):
            self.rate_coupling[self.z_displacement[i], self.y_velocity[i]] = 1.0
        for k in range(len(self.com)):
            self.rate_coupling[self.z_com_pressure[k], self.y_com_flow[k]] = 1.0

    # ------------------------------------------------------------------ positions
    def pressure_unknown(self, hyd_col: int) -> int | None:
        """Position in ``y`` of the pressure of hydraulic node column ``hyd_col`` (None for ground)."""
        return int(self.y_pressure[hyd_col - 1]) if hyd_col >= 1 else None

    def velocity_unknown(self, mech_col: int) -> int | None:
        """Position in ``y`` of the velocity of mechanical node column ``mech_col`` (None for ground and
        the excitation node, whose velocity is given)."""
        return int(self.y_velocity[mech_col - 2]) if mech_col >= 2 else None

    def law_row(self, k: int) -> int:
        """Equation row of the law of algebraic branch ``k`` (resistances first, then compliances)."""
        return len(self.mech_free) + len(self.hyd_free) + k

    def branch_pressure_ends(self, k: int) -> tuple:
        """``(position of p_a, position of p_b)`` in ``y`` of branch ``k`` (None for ground)."""
        return self.pressure_unknown(self.branch_a[k]), self.pressure_unknown(self.branch_b[k])

    def signals(self, i: int, z, y, x, xdot, F) -> dict:
        """Signals of element ``i`` for :meth:`Element.diagnose <bushframe.element.Element.diagnose>`.

        Arrays hold the variables on the first axis: ``z`` (n_states, ...),
        ``y`` (m, ...), ``x`` and ``xdot`` (...), ``F`` (n_mech, ...) the
        mechanical element forces; the signals have the trailing shape.
        """
        return _signals(self, i, z, y, x, xdot, F, None)

    def excitation_signs(self) -> dict:
        """Element index -> sign with which its force enters ``F_T`` (elements at the excitation node)."""
        out = {}
        for k, i in enumerate(self.mech):
            if self.force_out[k]:
                out[i] = float(self.force_out[k])
        for t, i in enumerate(self.tr):
            if self.tr_mech_incidence[t, 1]:
                out[i] = float(self.tr_mech_incidence[t, 1])
        return out

    # ------------------------------------------------------------------ stamps
    def stamp_velocity(self, J: np.ndarray, k: int, fv) -> None:
        """Add ``dF/dv = fv`` of mechanical element position ``k`` to the Jacobian of the force balance.

        ``J`` is indexed ``J[row, column, ...]`` (batch axes last) or, with
        batch axes first, pass ``np.moveaxis`` views; ``fv`` broadcasts over
        the batch axes.
        """
        a, b = self.mech_a[k] - 2, self.mech_b[k] - 2
        if a >= 0:
            J[a, a] += fv
        if b >= 0:
            J[b, b] += fv
        if a >= 0 and b >= 0:
            J[a, b] -= fv
            J[b, a] -= fv

    def node_arrays(self, z, x, xdot, y):
        """Node displacement and velocity (B, n_mech_nodes) and pressure (B, n_hyd_nodes), batch first."""
        B = z.shape[0]
        U = np.empty((B, self.n_mech_nodes))
        U[:, 0] = 0.0
        U[:, 1] = x
        U[:, 2:] = z[:, self.z_displacement]
        V = np.empty((B, self.n_mech_nodes))
        V[:, 0] = 0.0
        V[:, 1] = xdot
        V[:, 2:] = y[:, self.y_velocity]
        return U, V, self.pressures(y)

    def node_velocities(self, xdot, y) -> np.ndarray:
        """Node velocities (B, n_mech_nodes), batch first."""
        V = np.empty((y.shape[0], self.n_mech_nodes))
        V[:, 0] = 0.0
        V[:, 1] = xdot
        V[:, 2:] = y[:, self.y_velocity]
        return V

    def pressures(self, y) -> np.ndarray:
        """Node pressures (B, n_hyd_nodes) with the ground column 0, batch first."""
        P = np.zeros((y.shape[0], self.n_hyd_nodes))
        P[:, 1:] = y[:, self.y_pressure]
        return P

    def element_displacements(self, z, x) -> np.ndarray:
        """Relative displacement of every mechanical element (B, n_mech), batch first."""
        B = z.shape[0]
        U = np.empty((B, self.n_mech_nodes))
        U[:, 0] = 0.0
        U[:, 1] = x
        U[:, 2:] = z[:, self.z_displacement]
        return U[:, self.mech_a] - U[:, self.mech_b]


def _signals(lay: "Layout", i: int, z, y, x, xdot, F, areas) -> dict:
    """Signals of element ``i`` (see :data:`bushframe.element.SIGNALS`), variables on the first axis.

    ``z`` (n_states, ...), ``y`` (m, ...), ``x``/``xdot`` (...), ``F`` (n_mech, ...) forces of the
    mechanical elements; every array returned has the trailing shape ``...``.
    """
    def pressure(col):
        return y[lay.y_pressure[col - 1]] if col >= 1 else 0.0 * x

    def velocity(col):
        return y[lay.y_velocity[col - 2]] if col >= 2 else (xdot if col == 1 else 0.0 * x)

    if i in lay.mech:
        k = lay.mech.index(i)
        u = np.tensordot(lay.displacement[k], z, axes=(0, 0)) + lay.displacement_x[k] * x
        return {"u": u, "v": velocity(lay.mech_a[k]) - velocity(lay.mech_b[k]), "F": F[k]}
    if i in lay.tr:
        t = lay.tr.index(i)
        return {"v": velocity(lay.tr_ma[t]) - velocity(lay.tr_mb[t]),
                "dp": pressure(lay.tr_ha[t]) - pressure(lay.tr_hb[t])}
    k = lay.branches.index(i)
    dp = pressure(lay.branch_a[k]) - pressure(lay.branch_b[k])
    if i in lay.res:
        return {"q": y[lay.y_res_flow[lay.res.index(i)]], "dp": dp}
    if i in lay.ine:
        return {"q": z[lay.z_ine_flow[lay.ine.index(i)]], "dp": dp}
    c = lay.com.index(i)
    return {"q": y[lay.y_com_flow[c]], "dp": z[lay.z_com_pressure[c]]}


def build_layout(network: Network) -> Layout:
    """The :class:`Layout` of a validated network."""
    doms = network.node_domains()
    exc = network.excitation
    mech_free = sorted(n for n, d in doms.items() if d == "mechanical" and n != exc)
    hyd_free = sorted(n for n, d in doms.items() if d == "hydraulic")
    mcol = {GROUND: 0, exc: 1} | {n: 2 + i for i, n in enumerate(mech_free)}
    hcol = {GROUND: 0} | {n: 1 + i for i, n in enumerate(hyd_free)}
    els = network.elements
    by_role = {r: [i for i, e in enumerate(els) if e.role == r]
               for r in ("mechanical", "resistance", "inertance", "compliance", "transformer")}
    mech, res, ine, com, tr = (by_role[r] for r in ("mechanical", "resistance", "inertance", "compliance",
                                                    "transformer"))
    off = len(mech_free) + len(ine) + len(com)
    z_internal: dict[int, np.ndarray] = {}
    for i in mech:
        n_int = len(type(els[i].element).states)
        if n_int:
            z_internal[i] = off + np.arange(n_int)
            off += n_int

    def cols(i, group, table):
        a, b = els[i].ports[group]
        return table[a], table[b]

    def column_array(items, group, table, end):
        return np.array([cols(i, group, table)[end] for i in items], dtype=int)

    branches = res + ine + com
    state_names = ([f"u[{n}]" for n in mech_free] + [f"q[{els[i].name}]" for i in ine]
                   + [f"dp[{els[i].name}]" for i in com])
    for i, idx in z_internal.items():
        state_names += [f"{els[i].name}.{s}" for s in type(els[i].element).states]
    unknown_names = ([f"v[{n}]" for n in mech_free] + [f"p[{n}]" for n in hyd_free]
                     + [f"q[{els[i].name}]" for i in res] + [f"q[{els[i].name}]" for i in com])
    frac = [i for i in mech if type(els[i].element).fractional]
    return Layout(
        mech_free=mech_free, hyd_free=hyd_free, mech_column=mcol, hyd_column=hcol,
        mech=mech, res=res, ine=ine, com=com, tr=tr, frac=frac,
        frac_position={i: k for k, i in enumerate(mech)},
        velocity_dependent=[k for k, i in enumerate(mech) if "v" in type(els[i].element).depends_on],
        mech_a=column_array(mech, "between", mcol, 0), mech_b=column_array(mech, "between", mcol, 1),
        branch_a=column_array(branches, "between", hcol, 0), branch_b=column_array(branches, "between", hcol, 1),
        tr_ma=column_array(tr, "mechanical", mcol, 0), tr_mb=column_array(tr, "mechanical", mcol, 1),
        tr_ha=column_array(tr, "hydraulic", hcol, 0), tr_hb=column_array(tr, "hydraulic", hcol, 1),
        z_internal=z_internal, state_names=state_names, unknown_names=unknown_names)
