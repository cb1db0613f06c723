"""What HB needs to know of an assembly (:class:`_Structure`) and of a batch of rows (:class:`_Rows`).

Also the keys of an evaluation (the dict of :meth:`_HB.evaluate`) and
:func:`_ev_take`, which selects rows of one.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ...assembler import Assembly, Prepared
from .linalg import _HarmonicSplit


class _Structure:
    """Index maps from an :class:`Assembly` that HB needs (independent of the batch)."""

    def __init__(self, asm: Assembly):
        self.asm = asm
        els = asm.network.elements
        self.els = els
        self.n_s, self.m = asm.layout.n_states, asm.layout.m
        self.nmf, self.nhf = len(asm.layout.mech_free), len(asm.layout.hyd_free)
        self.nr, self.ni, self.nc = len(asm.layout.res), len(asm.layout.ine), len(asm.layout.com)
        self.nmech = len(asm.layout.mech)
        n_s = self.n_s
        lay = asm.layout
        # element displacement u_k = sum_l Cu[k, l] z_l + cx[k] x
        self.Cu, self.cx = lay.displacement, lay.displacement_x
        # force-balance rows: r[n] gets Dm[k, 2+n] F_k
        self.Dmf = lay.force_balance                               # (nmech, nmf)
        self.Su = self.Dmf[:, :, None] * self.Cu[:, None, :]       # (nmech, nmf, n_s)
        self.frac = list(asm.layout.frac)
        self.fpos = [asm.layout.frac_position[i] for i in self.frac]
        self.nf = len(self.frac)
        self.Cf = self.Cu[self.fpos] if self.nf else np.zeros((0, n_s))
        self.cxf = self.cx[self.fpos] if self.nf else np.zeros(0)
        self.fparam = [type(els[i].element).fractional for i in self.frac]
        # fractional elements whose displacement involves states (the others depend on x only)
        self.fe = [f for f in range(self.nf) if np.any(self.Cf[f] != 0.0)]
        self.fe_elem = {self.frac[f]: j for j, f in enumerate(self.fe)}
        # constant state couplings of the algebraic residual
        self.rz_const = lay.state_coupling
        # state rates h: u' = v, (conservative) compliance volume rate q
        self.hy_const = lay.rate_coupling
        # inertance pressure columns in y (None for ground)
        self.ine_p = [lay.branch_pressure_ends(self.nr + k) for k in range(self.ni)]
        self.is_com = np.zeros(n_s, dtype=bool)
        self.is_com[asm.layout.z_com_pressure] = True
        self.zint = dict(asm.layout.z_internal)
        self.invariants = self._find_invariants()
        self._frac_maps: dict = {}
        self._splits: dict = {}

    def harmonic_split(self, H: int, states: tuple):
        """The :class:`~bushframe.solvers.hb.linalg._HarmonicSplit` of ``H`` harmonics and ``states`` (cached)."""
        got = self._splits.get((H, states))
        if got is None:
            got = self._splits[(H, states)] = _HarmonicSplit(self.n_s, H, states)
        return got

    def frac_maps(self, sel: tuple | None):
        """``(Cf, cxf, indices)`` of the fractional elements ``sel`` (None: all), cached."""
        got = self._frac_maps.get(sel)
        if got is None:
            idx = np.arange(self.nf) if sel is None else np.asarray(sel, dtype=int)
            got = self._frac_maps[sel] = (np.ascontiguousarray(self.Cf[idx]), self.cxf[idx], idx)
        return got

    def _find_invariants(self) -> list[dict]:
        """Volume balances of closed incompressible hydraulic regions.

        Returns one dict per region: ``pivot`` (state whose mean equation it
        replaces), ``u`` list of ``(state, transformer, sign)``, ``x`` list of
        ``(transformer, sign)``, ``c`` list of ``(compliance k, sign)``.
        """
        asm = self.asm
        nh = asm.layout.n_hyd_nodes
        parent = list(range(nh))

        def find(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for k in range(self.nr + self.ni):
            a, b = find(asm.layout.branch_a[k]), find(asm.layout.branch_b[k])
            if a != b:
                parent[max(a, b)] = min(a, b)
        comps: dict[int, set] = {}
        for n in range(1, nh):
            comps.setdefault(find(n), set()).add(n)
        g0 = find(0)
        out, used = [], set()
        for root, region in comps.items():
            if root == g0:
                continue
            inv = {"u": [], "x": [], "c": []}
            for t in range(len(asm.layout.tr)):
                s = float((asm.layout.tr_ha[t] in region) - (asm.layout.tr_hb[t] in region))
                if s == 0.0:
                    continue
                for col, sg in ((asm.layout.tr_ma[t], 1.0), (asm.layout.tr_mb[t], -1.0)):
                    if col >= 2:
                        inv["u"].append((int(asm.layout.z_displacement[col - 2]), t, s * sg))
                    elif col == 1:
                        inv["x"].append((t, s * sg))
            for k in range(self.nc):
                kk = self.nr + self.ni + k
                s = float((asm.layout.branch_b[kk] in region) - (asm.layout.branch_a[kk] in region))
                if s != 0.0:
                    inv["c"].append((k, s))
            # net structural coefficient per state
            coef: dict[int, float] = {}
            for l, t, s in inv["u"]:
                coef[l] = coef.get(l, 0.0) + s
            for k, s in inv["c"]:
                coef[int(asm.layout.z_com_pressure[k])] = coef.get(int(asm.layout.z_com_pressure[k]), 0.0) + s
            cands = [l for l, c in coef.items() if c != 0.0 and l not in used]
            if not cands:
                continue
            inv["pivot"] = min(cands)
            used.add(inv["pivot"])
            out.append(inv)
        return out


#: the length of the stride-0 views of the uniform parameters (any batch of instants is shorter)
_LONGEST = 2 ** 48


class _Rows:
    """Batch rows solved together: parameters, excitation, rest values, scales."""

    def __init__(self, structure: _Structure, prep: Prepared, omega, amp, zrest, yrest):
        self.prep = prep
        self.R = prep.B
        self.omega = np.asarray(omega, dtype=float)
        self.amp = np.asarray(amp, dtype=float)
        self.zrest, self.yrest = zrest, yrest
        self.alpha = (np.stack([prep.eparams[i][p] for i, p in zip(structure.frac, structure.fparam)], axis=1)
                      if structure.nf else np.zeros((self.R, 0)))
        self.zscale = np.ones((self.R, structure.n_s))
        self.yscale = np.ones((self.R, structure.m))
        self.gscale = np.ones((self.R, structure.n_s))
        self.rscale = None
        self._flat: dict = {}
        self._memo: dict = {}
        # per element parameter: its value where equal in every row (None where it varies)
        self._uniform = [{k: (float(v[0]) if np.size(v) and np.all(v == v.flat[0]) else None) for k, v in ep.items()}
                         for ep in prep.eparams]
        #: the uniform parameters as read-only views of one value (stride 0), long enough for any batch: a
        #: batch of N instants reads the first N (shared with the rows taken)
        self._views = [{k: np.broadcast_to(np.float64(u), (_LONGEST,)) for k, u in un.items() if u is not None}
                       for un in self._uniform]

    def memo(self, key, make):
        """``make()`` cached per key while ``omega`` is the same array (continuation changes it)."""
        got = self._memo.get(key)
        if got is None or got[0] is not self.omega:
            got = (self.omega, make())
            self._memo[key] = got
        return got[1]

    _ARRAYS = ("omega", "amp", "zrest", "yrest", "alpha", "zscale", "yscale", "gscale")

    def take(self, idx) -> "_Rows":
        """The rows ``idx`` (scales and residual scales included)."""
        idx = np.asarray(idx, dtype=int)
        new = object.__new__(_Rows)
        new.prep = self.prep.take(idx)
        new.R = len(idx)
        for a in self._ARRAYS:
            setattr(new, a, getattr(self, a)[idx])
        new.rscale = None if self.rscale is None else self.rscale[idx]
        new._flat = {}
        new._memo = {}
        new._uniform, new._views = self._uniform, self._views
        return new

    def flat(self, M: int, k0: bool = True) -> Prepared:
        """The rows' Prepared repeated over M instants (row-major: row, instant).

        With ``k0=False`` the constant Jacobian ``K0`` is left out (a
        placeholder), for evaluations that do not ask the assembler for its
        Jacobian; a parameter equal in every row is then a read-only view of
        one value (no copy), the others are repeated once per array (arrays
        shared between elements are repeated once).
        """
        key = (M, k0)
        if key not in self._flat:
            p = self.prep
            if k0:
                self._flat = {key: p.take(np.repeat(np.arange(self.R), M))}
            else:
                m = p.K0.shape[1]
                N = self.R * M
                done: dict = {}

                def rep(v):
                    got = done.get(id(v))
                    if got is None:
                        got = done[id(v)] = np.repeat(v, M)
                    return got
                self._flat = {key: replace(p, B=N, K0=np.zeros((0, m, m)), areas=np.repeat(p.areas, M, axis=0),
                                           eparams=[{k: vw[k][:N] if k in vw else rep(v) for k, v in ep.items()}
                                                    for ep, vw in zip(p.eparams, self._views)])}
        return self._flat[key]

# ---------------------------------------------------------------------------
# evaluations
# ---------------------------------------------------------------------------

_ROW_KEYS = ("Rs", "Reff", "r", "FT", "J", "phi", "Pmin", "hz", "hd", "gp")
_FLAT_KEYS = ("Gt",)  #: instants-last arrays (..., R*M)
_SPARSE_KEYS = ("_G", "_hz", "_hd")  #: sparse entries (key -> float, (R, 1) or (R, M))


class _Evaluation(dict):
    """The dict of :meth:`_HB.evaluate <bushframe.solvers.hb.residual._Residual.evaluate>`.

    Where the kernel evaluates, the eliminated partials are held sparse
    (``_G``, ``_hz``, ``_hd``: entry -> float, (R, 1) or (R, M)); the dense
    ``Gt`` (m, q, R*M) and, for the matrix-free solve, ``hz``
    (R, n_s, n_s, M) and ``hd`` (R, n_s, nfe, M) are built from them on
    first access (``ev["Gt"]``), so every documented key is there.
    """

    def __missing__(self, key):
        if key == "Gt" and "_G" in self:
            m, q, R, M = self["_shape"]
            out = np.zeros((m, q, R, M))
            for (i, j), v in self["_G"].items():
                out[i, j] = v
            val = out.reshape(m, q, R * M)
        elif key == "J" and "J_system" in self:
            val = self["J_system"].dense()
        elif key in ("hz", "hd") and "_hz" in self:
            n_s, nfe, R, M = self["_partial_shape"]
            out = np.zeros((R, n_s, n_s if key == "hz" else nfe, M))
            for (l, k), v in self["_" + key].items():
                out[:, l, k] = v
            val = out
        else:
            raise KeyError(key)
        self[key] = val
        return val

    def __contains__(self, key) -> bool:
        if dict.__contains__(self, key):
            return True
        if key == "Gt":
            return dict.__contains__(self, "_G")
        if key == "J":
            return dict.__contains__(self, "J_system")
        return False


def _take_entry(v, idx):
    return v if np.ndim(v) == 0 else v[idx]


def _ev_take(ev: dict, idx: np.ndarray, M: int) -> dict:
    """The rows ``idx`` of an evaluation."""
    flat = (idx[:, None] * M + np.arange(M)).reshape(-1)
    out = _Evaluation()
    for k, v in ev.items():
        if k in _ROW_KEYS:
            out[k] = v[idx]
        elif k in _FLAT_KEYS:
            out[k] = v[..., flat]
        elif k in _SPARSE_KEYS:
            out[k] = {key: _take_entry(x, idx) for key, x in v.items()}
        elif k == "_shape":
            out[k] = v[:2] + (len(idx), v[3])
        elif k == "_partial_shape":
            out[k] = v[:2] + (len(idx), v[3])
        elif k == "J_system":
            out[k] = v.take(idx)
    return out
