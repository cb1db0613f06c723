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
    """Residuals and batched Jacobians in scaled units for one fit."""

    def __init__(self, ev: Evaluator, scl: _Scaling, K_meas: np.ndarray, K0: float, diff_step: float,
                 progress=None, warm_start: bool | None = None):
        self.ev, self.scl, self.Km, self.K0 = ev, scl, K_meas, K0
        self.h = diff_step
        self.progress = progress
        #: per free parameter: indices of the points it affects (None: all)
        self.affected: list = [None] * len(scl.keys)
        self.cache: tuple | None = None
        #: hb: warm-start the Jacobian's perturbed sets from the base evaluation's state
        warmable = ev.warm_solver is not None
        self.warm = warmable if warm_start is None else bool(warm_start and warmable)
        #: hb: HBStart of the points at ``cache[0]`` (None otherwise)
        self.cache_state = None
        self.nfev = 0
        self.njev = 0
        self.lo, self.hi = scl.bounds_u()

    def sets(self, U) -> list[dict[str, float]]:
        return [dict(zip(self.scl.keys, self.scl.to_x(u))) for u in U]

    def residual_of(self, K, ok):
        d = np.where(ok, (K - self.Km) / self.K0, PENALTY * (1 + 1j))
        return np.concatenate([d.real, d.imag])

    def fun(self, u):
        u = np.asarray(u, dtype=float)
        if self.cache is not None and np.array_equal(self.cache[0], u):
            return self.cache[1]
        b = self.ev.evaluate(self.sets([u]))
        r = self.residual_of(b.K[0], b.ok[0])
        self.cache = (u.copy(), r, b.K[0], b.ok[0], b.reason[0], b.min_pressure[0])
        self.cache_state = b.state[0] if b.state is not None else None
        self.nfev += 1
        if self.progress is not None:
            self.progress({"event": "residual", "nfev": self.nfev, "cost": 0.5 * float(r @ r),
                           "values": dict(zip(self.scl.keys, self.scl.to_x(u).tolist()))})
        return r

    def jac(self, u, central: bool = False, h: float | None = None):
        """Finite-difference Jacobian ``d r / d u``; all perturbed sets in one batched evaluation.

        A perturbation of parameter ``j`` is evaluated only at the points it
        affects (a table entry ``A_x@0.1mm``: the points whose amplitude
        interpolates it); elsewhere its column is zero. Steps stay inside the
        bounds (one-sided at a bound). A forward-difference column with
        failed points is retried with the opposite step in one more batch.
        hb (``self.warm``): the perturbed sets start from the base point's
        harmonic-balance state at its ``(H, M)``, without refinement.
        """
        u = np.asarray(u, dtype=float)
        n, m = u.size, self.Km.size
        h = self.h if h is None else h
        self.fun(u)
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
        J = np.concatenate([dK.real, dK.imag]) / self.K0
        self.njev += 1
        if self.progress is not None:
            self.progress({"event": "jacobian", "njev": self.njev})
        return J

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
