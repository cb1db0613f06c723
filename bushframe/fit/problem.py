"""The least-squares problem of one fit: free parameters, scaling, residuals and Jacobians.

:func:`resolve_vary` picks the free parameters; :func:`_scaling` maps them to
the scaled units ``u`` the optimiser works in, with bounds from the model file
intersected with the element's admissible ranges (:func:`_element_bounds`);
:class:`_Problem` evaluates residuals and batched finite-difference Jacobians
in ``u`` through an :class:`~bushframe.fit.evaluator.Evaluator`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..model import Model
from ..parameters import amplitude_key
from .evaluator import Evaluator

__all__ = ["PENALTY", "resolve_vary"]

#: Residual given to a point the model could not evaluate at a trial parameter set [-].
PENALTY = 1.0e3


def _element_bounds(model: Model) -> dict[str, tuple[float | None, bool, float | None, bool]]:
    """Parameter name -> admissible (lo, lo_inclusive, hi, hi_inclusive) over every element use."""
    out: dict[str, list] = {}
    for el in model.network.elements:
        for spec in type(el.element).parameters:
            b = el.bindings.get(spec.name)
            if not isinstance(b, str):
                continue
            lo, loi, hi, hii = out.setdefault(b, [None, True, None, True])
            if spec.min is not None and (lo is None or spec.min > lo or (spec.min == lo and not spec.min_inclusive)):
                lo, loi = spec.min, spec.min_inclusive
            if spec.max is not None and (hi is None or spec.max < hi or (spec.max == hi and not spec.max_inclusive)):
                hi, hii = spec.max, spec.max_inclusive
            out[b] = [lo, loi, hi, hii]
    return {k: tuple(v) for k, v in out.items()}


def _used_parameters(model: Model) -> set[str]:
    return {b for el in model.network.elements for b in el.bindings.values() if isinstance(b, str)}


def resolve_vary(model: Model, vary=None) -> list[str]:
    """Entry keys of the free parameters (``vary`` overrides the model file's flags).

    Parameters
    ----------
    vary : list of str, optional
        Parameter names (a table name frees all its entries) or entry keys
        ``A_x@0.1mm``.

    Raises
    ------
    InputError
        An unknown name (the hint lists the known ones), or no free parameter.
    """
    entries = model.parameters.entries()
    by_name: dict[str, list[str]] = {}
    for e in entries:
        by_name.setdefault(e.name, []).append(e.key)
    keys = [e.key for e in entries]
    if vary is None:
        free = [e.key for e in entries if e.vary]
        origin = f"the model file {model.path} (no parameter has 'vary: true')"
    else:
        free = []
        for raw in vary:
            name = str(raw).strip()
            if not name:
                continue
            if name in by_name:
                new = by_name[name]
            elif name in keys:
                new = [name]
            else:
                from ..yamlio import did_you_mean  # noqa: PLC0415

                sugg = did_you_mean(name, list(by_name) + keys)
                tables = [k for k in keys if "@" in k]
                raise InputError(
                    f"--vary: model {model.name!r} has no parameter {name!r}", file="command line",
                    hint=f"known parameters: {', '.join(by_name)}"
                         + (f"; table entries: {', '.join(tables)}" if tables else "")
                         + (f"; did you mean {sugg!r}?" if sugg else ""))
            free += [k for k in new if k not in free]
        origin = "--vary"
    if not free:
        raise InputError(f"no free parameters to fit in model {model.name!r}", file=model.path,
                         hint=f"mark parameters 'vary: true' in {origin} or name them with --vary a,b,c; "
                              f"parameters: {', '.join(by_name)}")
    return free


@dataclass
class _Scaling:
    keys: list
    x0: np.ndarray
    log: np.ndarray
    scale: np.ndarray
    lo: np.ndarray      # SI bounds (-inf/inf when none)
    hi: np.ndarray

    def to_x(self, u):
        u = np.asarray(u, dtype=float)
        return np.where(self.log, self.x0 * np.exp(np.where(self.log, u, 0.0)), self.x0 + self.scale * u)

    def to_u(self, x):
        x = np.asarray(x, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            ul = np.log(np.where(self.log, x / self.x0, 1.0))
        return np.where(self.log, ul, (x - self.x0) / self.scale)

    def dx_du(self, u):
        return np.where(self.log, self.to_x(u), self.scale)

    def bounds_u(self):
        with np.errstate(divide="ignore"):
            lo = np.where(self.log, np.log(np.where(self.lo > 0, self.lo, 1.0) / self.x0), (self.lo - self.x0) / self.scale)
            lo = np.where(self.log & (self.lo <= 0), -np.inf, lo)
            hi = np.where(self.log, np.log(np.where(np.isfinite(self.hi), self.hi, 1.0) / self.x0),
                          (self.hi - self.x0) / self.scale)
            hi = np.where(~np.isfinite(self.hi), np.inf, hi)
        return lo, hi


def _scaling(model: Model, keys: list[str]) -> tuple[_Scaling, list[str]]:
    ebounds = _element_bounds(model)
    entries = {e.key: e for e in model.parameters.entries()}
    x0, log, scale, lo, hi, notes = [], [], [], [], [], []
    for k in keys:
        e = entries[k]
        elo, eloi, ehi, ehii = ebounds.get(e.name, (None, True, None, True))
        low, high = e.min, e.max
        # strictly positive: a positive lower bound, or an exclusive one at 0 (an area, sigma of tanh)
        positive = (low is not None and low > 0) or (elo is not None and (elo > 0 or (elo == 0 and not eloi)))
        if elo is not None and (low is None or elo > low):
            low = elo if eloi or elo == 0 else elo * (1 + 1e-12) + 1e-300
        if ehi is not None and (high is None or ehi < high):
            high = ehi if ehii else ehi * (1 - 1e-12)
        if low is not None and high is not None and low > high:
            raise InputError(f"free parameter {k!r}: bounds [{low:g}, {high:g}] are empty", file=model.path)
        v = e.value
        if low is not None and high is not None and v == low == high:
            raise InputError(f"free parameter {k!r} has min = max = {v:g}: nothing to fit", file=model.path,
                             hint="widen its bounds or remove it from the free parameters")
        # log scaling for strictly positive parameters; linear (in units of the start value) for those
        # that may reach a bound of 0 (damping, friction: the fit can switch an element off)
        use_log = v > 0 and positive
        if use_log:
            s = 1.0
        elif v != 0:
            s = abs(v)
        elif low is not None and high is not None:
            s = (high - low) / 2
        else:
            lacks = "bounds" if low is None and high is None else ("a max bound" if high is None else "a min bound")
            raise InputError(
                f"free parameter {k!r} starts at 0 and lacks {lacks}: the fitter cannot choose its scale",
                file=model.path,
                hint=f"give {e.name!r} a nonzero start value, or both 'min:' and 'max:' in the model file")
        x0.append(v)
        log.append(use_log)
        scale.append(s)
        lo.append(-np.inf if low is None else low)
        hi.append(np.inf if high is None else high)
        if (e.min is None and elo is not None) or (e.max is None and ehi is not None):
            notes.append(f"{k}: bounds [{lo[-1]:g}, {hi[-1]:g}] taken from the element's admissible range")
    return _Scaling(list(keys), np.array(x0, float), np.array(log, bool), np.array(scale, float),
                    np.array(lo, float), np.array(hi, float)), notes


def _table_weights(model: Model, key: str, amps: np.ndarray) -> np.ndarray:
    """How much table entry ``key`` affects the value at each amplitude [-]."""
    name, _, lab = key.partition("@")
    p = model.parameters[name]
    labels = [amplitude_key(a) for a in p.table_amplitudes]
    unit = np.zeros(len(labels))
    unit[labels.index(lab)] = 1.0
    return np.interp(amps, p.table_amplitudes, unit)


class _Problem:
    """Residuals and Jacobians in scaled units ``u`` for one fit.

    The residual is ``[Re d, Im d, static, priors]`` with ``d = (K_model -
    K_meas) / K0`` at every point, the static term ``sqrt(w) (K(0) - K0_meas)
    / K0`` (:class:`~bushframe.fit.static.StaticTerm`, optional) and one
    term ``(u_j - u_prior) / sd`` per prior (:class:`~bushframe.fit.priors.Prior`).

    Parameters
    ----------
    ev : Evaluator
    scl : _Scaling
    K_meas : complex ndarray (n,)
    K0 : float
        Normalising static stiffness [N/m].
    diff_step : float
        Finite-difference step in ``u`` (``jacobian="fd"``).
    progress : callable, optional
    warm_start : bool, optional
        ``jacobian="fd"`` with hb: warm-start the perturbed sets from the base state.
    jacobian : {"fd", "solver"}
        ``dK/dtheta`` from the solver's sensitivities, computed with every
        residual evaluation (one solver call per LM step), or batched finite
        differences (the fallback for solvers without them).
    discretisation : {"resolve", "fixed"}
        ``resolve``: every residual evaluation solved from scratch with the
        solver's full refinement; ``fixed`` (hb): each evaluation starts from
        the previous one's states and stays at their harmonics and instants
        (a smooth objective; :meth:`reset_discretisation` re-resolves at the next one).
    static : StaticTerm, optional
    priors : list of Prior, optional
    """

    def __init__(self, ev: Evaluator, scl: _Scaling, K_meas: np.ndarray, K0: float, diff_step: float,
                 progress=None, warm_start: bool | None = None, *, jacobian: str = "fd",
                 discretisation: str = "resolve", static=None, priors=None):
        self.ev, self.scl, self.Km, self.K0 = ev, scl, K_meas, K0
        self.h = diff_step
        self.progress = progress
        #: per free parameter: indices of the points it affects (None: all)
        self.affected: list = [None] * len(scl.keys)
        #: per free parameter: weight of its value at each point (table entries), None: 1
        self.weights: list = [None] * len(scl.keys)
        self.cache: tuple | None = None
        self.cache_jac: np.ndarray | None = None
        #: hb: warm-start the Jacobian's perturbed sets from the base evaluation's state
        warmable = ev.warm_solver is not None
        self.warm = warmable if warm_start is None else bool(warm_start and warmable)
        #: hb: HBStart of the points at ``cache[0]`` (None otherwise)
        self.cache_state = None
        if jacobian not in ("fd", "solver"):
            raise ValueError(f"jacobian must be 'fd' or 'solver', got {jacobian!r}")
        if discretisation not in ("resolve", "fixed"):
            raise ValueError(f"discretisation must be 'resolve' or 'fixed', got {discretisation!r}")
        self.jacobian = jacobian if ev.has_sensitivities else "fd"
        self.fixed = discretisation == "fixed" and warmable
        #: fixed discretisation: the latest state of every point (None before the first evaluation)
        self.state = None
        self.static = static
        self.priors = list(priors or [])
        self.names = list(dict.fromkeys(k.partition("@")[0] for k in scl.keys))
        self.targets = ev.sensitivity_targets(self.names)
        #: entry keys held by the fit: their sensitivities are not computed (zero columns)
        self.held: set = set()
        self.nfev = 0
        self.njev = 0
        #: set when the fit polished at this problem's resolution after the iterations
        self.repolished = False
        self.lo, self.hi = scl.bounds_u()

    # ------------------------------------------------------------------ layout of the residual
    @property
    def n_extra(self) -> int:
        """Residual rows after the 2 n data rows (static term, priors)."""
        return (1 if self.static is not None else 0) + len(self.priors)

    def row_mask(self, ok) -> np.ndarray:
        """Rows of the residual that carry information: data rows of converged points, static, priors."""
        return np.concatenate([ok, ok, np.ones(self.n_extra, dtype=bool)])

    def sets(self, U) -> list[dict[str, float]]:
        return [dict(zip(self.scl.keys, self.scl.to_x(u))) for u in U]

    def residual_of(self, K, ok):
        d = np.where(ok, (K - self.Km) / self.K0, PENALTY * (1 + 1j))
        return np.concatenate([d.real, d.imag])

    def reset_discretisation(self) -> None:
        """Fixed discretisation: solve the next evaluation from scratch (new harmonics and instants)."""
        self.state = None
        self.cache = None

    # ------------------------------------------------------------------ residual
    def fun(self, u, jacobian: bool = True):
        """The residual at ``u`` (cached); with solver sensitivities their Jacobian too, unless ``jacobian=False``.

        Sensitivities come with every evaluation: LM rejects few steps (about 1 in 5 on IV-1), fewer
        than a second solve at each accepted point would cost. A point evaluated without them gets
        them from one more solve, warm-started at its own states, when :meth:`jac` asks.
        """
        u = np.asarray(u, dtype=float)
        if self.cache is not None and np.array_equal(self.cache[0], u):
            return self.cache[1]
        sens = self._live_targets() if self.jacobian == "solver" and jacobian else None
        start = self.state if self.fixed else None
        b = self.ev.evaluate(self.sets([u]), start=start, sensitivities=sens)
        K, ok = b.K[0], b.ok[0]
        parts = [self.residual_of(K, ok)]
        jac = [self._data_jacobian(u, {k: v[0] for k, v in b.dK.items()}, ok)] if sens else None
        self.cache_state = b.state[0] if b.state is not None else None
        if self.fixed and self.cache_state is not None:
            self._remember(self.cache_state)
        self._extra_terms(u, parts, jac)
        r = np.concatenate(parts)
        self.cache = (u.copy(), r, K, ok, b.reason[0], b.min_pressure[0])
        self.cache_jac = np.concatenate(jac) if jac is not None else None
        self.nfev += 1
        if self.progress is not None:
            self.progress({"event": "residual", "nfev": self.nfev, "cost": 0.5 * float(r @ r),
                           "values": dict(zip(self.scl.keys, self.scl.to_x(u).tolist()))})
        return r

    def _live_targets(self) -> dict:
        """The sensitivity request without the parameters whose every entry is held."""
        live = {k.partition("@")[0] for k in self.scl.keys if k not in self.held}
        return {n: t for n, t in self.targets.items() if n in live}

    def _remember(self, st) -> None:
        """Keep the newest state of every point (a point that failed keeps its older one)."""
        if self.state is None:
            self.state = st
            return
        Z = [z if z is not None else z0 for z, z0 in zip(st.Z, self.state.Z)]
        Y = [y if y is not None else y0 for y, y0 in zip(st.Y, self.state.Y)]
        self.state = type(st)(Z, Y)

    def _extra_terms(self, u, parts: list, jac: list | None) -> None:
        """Append the static term and the priors (and their Jacobian rows when ``jac`` is a list)."""
        if self.static is not None:
            r_s, J_s = self.static.residual(self, u, with_jacobian=jac is not None)
            parts.append(r_s)
            if jac is not None:
                jac.append(J_s)
        for pr in self.priors:
            parts.append(np.array([pr.residual(u)]))
            if jac is not None:
                jac.append(pr.jacobian_row(u.size))

    def _data_jacobian(self, u, dK: dict, ok) -> np.ndarray:
        """``d [Re d, Im d] / du`` (2n, n_free) from the solver's ``dK/dtheta`` per parameter name."""
        dxdu = self.scl.dx_du(u)
        cols = np.zeros((self.Km.size, u.size), dtype=complex)
        for j, key in enumerate(self.scl.keys):
            name = key.partition("@")[0]
            if name not in dK:
                continue
            c = dK[name] * dxdu[j]
            if self.weights[j] is not None:
                c = c * self.weights[j]
            cols[:, j] = np.where(ok, c, 0.0)
        return np.concatenate([cols.real, cols.imag]) / self.K0

    # ------------------------------------------------------------------ Jacobian
    def jac(self, u, central: bool = False, h: float | None = None):
        """Jacobian ``d r / d u``: the solver's sensitivities, or batched finite differences.

        Finite differences (``jacobian="fd"``, or ``central``): all perturbed
        sets in one batched evaluation. A perturbation of parameter ``j`` is
        evaluated only at the points it affects (a table entry
        ``A_x@0.1mm``: the points whose amplitude interpolates it); elsewhere
        its column is zero. Steps stay inside the bounds (one-sided at a
        bound). A forward-difference column with failed points is retried
        with the opposite step in one more batch. hb (``self.warm``): the
        perturbed sets start from the base point's harmonic-balance state at
        its ``(H, M)``, without refinement.
        """
        u = np.asarray(u, dtype=float)
        self.fun(u)
        if self.jacobian == "solver" and not central and self.cache_jac is None:
            self._sensitivities_at(u)
        if self.jacobian == "solver" and not central and self.cache_jac is not None:
            self.njev += 1
            if self.progress is not None:
                self.progress({"event": "jacobian", "njev": self.njev})
            return self.cache_jac
        J = self._fd_data_jacobian(u, central, self.h if h is None else h)
        jac: list = [J]
        self._extra_terms(u, [], jac)
        self.njev += 1
        if self.progress is not None:
            self.progress({"event": "jacobian", "njev": self.njev})
        return np.concatenate(jac)

    def _sensitivities_at(self, u) -> None:
        """The Jacobian at the cached point ``u`` from one more solve with sensitivities (warm at its states)."""
        ok = self.cache[3]
        b = self.ev.evaluate(self.sets([u]), start=self.cache_state, sensitivities=self._live_targets())
        jac = [self._data_jacobian(u, {k: v[0] for k, v in b.dK.items()}, ok & b.ok[0])]
        self._extra_terms(u, [], jac)
        self.cache_jac = np.concatenate(jac)

    def _fd_data_jacobian(self, u, central: bool, h: float) -> np.ndarray:
        """Finite-difference ``d [Re d, Im d] / du`` (see :meth:`jac`)."""
        n, m = u.size, self.Km.size
        Kb, okb = self.cache[2], self.cache[3]
        fwd_ok = u + h <= self.hi
        bwd_ok = u - h >= self.lo
        pert: list[tuple[int, float]] = []
        for j in range(n):
            if central:
                pert += [(j, h)] * bool(fwd_ok[j]) + [(j, -h)] * bool(bwd_ok[j])
            else:
                pert.append((j, h if fwd_ok[j] or not bwd_ok[j] else -h))
        b = self._perturbed(u, pert)
        dK = np.zeros((m, n), dtype=complex)
        have = np.zeros((m, n), dtype=bool)
        for j in range(n):
            mine = [(d, b.K[q], b.ok[q]) for q, (jj, d) in enumerate(pert) if jj == j]
            if len(mine) == 2:
                (dp, Kp, okp), (dm, Km_, okm) = mine
                both = okp & okm
                dK[both, j] = (Kp[both] - Km_[both]) / (dp - dm)
                have[both, j] = True
                mine = [(dp, Kp, okp & ~both), (dm, Km_, okm & ~both)]
            for d, Kd, okd in mine:
                one = okd & okb & ~have[:, j]
                dK[one, j] = (Kd[one] - Kb[one]) / d
                have[one, j] = True
        # points a parameter does not affect have zero derivative
        for j in range(n):
            if self.affected[j] is not None:
                out = np.ones(m, dtype=bool)
                out[self.affected[j]] = False
                have[out, j] = True
        missing = sorted({j for j in range(n) if not np.all(have[okb, j])})
        if missing and not central:   # retry with the opposite step, one more batch
            retry = [(j, -d) for j in missing for (jj, d) in pert if jj == j]
            b2 = self._perturbed(u, retry)
            for q, (j, d) in enumerate(retry):
                one = b2.ok[q] & okb & ~have[:, j]
                dK[one, j] = (b2.K[q][one] - Kb[one]) / d
                have[one, j] = True
        dK[~have] = 0.0
        dK[~okb] = 0.0   # points carrying the penalty at the base: no information
        return np.concatenate([dK.real, dK.imag]) / self.K0

    def _perturbed(self, u, pert):
        U, rows = [], []
        for j, d in pert:
            uj = u.copy()
            uj[j] += d
            U.append(uj)
            rows.append(self.affected[j])
        if self.warm and self.cache_state is not None and np.array_equal(self.cache[0], u):
            return self.ev.evaluate(self.sets(U), rows=rows, start=self.cache_state)
        return self.ev.evaluate(self.sets(U), rows=rows)
