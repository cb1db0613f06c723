"""Batched evaluation of a model at the measured points for many parameter sets.

:class:`Evaluator` stacks the rows (parameter set x measured point) of several
parameter sets into one solver call through the solver contract
(:mod:`bushframe.solvers`); with ``hb`` the rows can be warm-started from a
base evaluation's harmonic-balance state.
"""
from __future__ import annotations

import copy as _copy
import time
from dataclasses import dataclass

import numpy as np

from ..errors import BushframeError, NetworkError
from ..model import Model
from ..parameters import Parameters
from ..solvers import Capability, Reason, Solver, SteadyState, available, get_solver

__all__ = ["FIT_METHODS", "EvalBatch", "Evaluator", "hb_available", "default_method", "default_settings",
           "fit_methods"]

#: The built-in methods the fitter is tuned for (any installed solver may be used).
FIT_METHODS = ("tf", "rk4gl", "hb")


def fit_methods() -> list[str]:
    """Every installed solver the fitter can evaluate with."""
    return available()


def hb_available() -> bool:
    """Whether the harmonic-balance solver is installed and imports."""
    try:
        get_solver("hb")
    except BushframeError:
        return False
    return True


def default_method(model: Model) -> str:
    """Evaluation method of the fitter: tf for linear models, hb for nonlinear ones if available, else rk4gl."""
    if model.is_linear():
        return "tf"
    return "hb" if hb_available() else "rk4gl"


def default_settings(model: Model, method: str, sensitivities: bool = False):
    """Solver settings for fitting with ``method``.

    rk4gl: ``N_h = 64`` points per period (|K| within about 0.1 % of
    ``N_h = 512`` for the paper's models up to 50 Hz) and a steady-state
    tolerance of 1e-5, so that finite differences are not swamped by the
    transient residue. hb: ``k_tol = 1e-4`` for finite-difference Jacobians
    (K resolved to 1e-4 between harmonic counts; the steps are chosen
    accordingly); with the solver's sensitivities (``sensitivities=True``,
    exact derivatives of the discretisation they are evaluated at) the
    solver's own default ``k_tol = 1e-3``, K to about 5e-4, ten times below
    the 0.5 % noise of the shipped data, as ``bushframe run`` computes it.
    Any other solver: its settings from the model file.
    """
    cls = get_solver(method)
    opts = model.solver_options
    if method == "hb":
        return cls.Settings(k_tol=1e-3 if sensitivities else 1e-4)
    if method == "rk4gl":
        return cls.Settings(points_per_period=64, max_periods=max(int(opts.get("max_periods", 400)), 400),
                            tolerance=1e-5, history=opts.get("history"))
    return cls.settings_from_model(opts, origin=model.path)


@dataclass
class EvalBatch:
    """Model stiffness for several parameter sets at the same points.

    Attributes
    ----------
    K : complex ndarray (P, n)
        Dynamic stiffness [N/m]; 0 where ``ok`` is False.
    ok : bool ndarray (P, n)
    reason : object ndarray (P, n)
        '' or why a point could not be evaluated.
    min_pressure : ndarray (P, n)
        Lowest node pressure over the period [Pa] (rk4gl, hb; NaN if unknown).
    state : list of HBStart, optional
        hb only: per set, the final harmonic-balance state of each of the
        ``n`` points (``None`` entries where not evaluated or not converged),
        the warm start of :meth:`Evaluator.evaluate` for nearby sets.
    dK : dict of str to complex ndarray (P, n), optional
        With ``sensitivities=``: ``dK/dtheta`` [N/m per SI unit] of every
        requested parameter name (0 where not ``ok``).
    """

    K: np.ndarray
    ok: np.ndarray
    reason: np.ndarray
    min_pressure: np.ndarray
    state: list | None = None
    dK: dict | None = None


class Evaluator:
    """Batched evaluation of a model at fixed measured points for many parameter sets.

    Parameters
    ----------
    model : Model
    amplitude_m, frequency_hz : array_like (n,)
        Peak-to-peak amplitude [m] and frequency [Hz] of every point.
    method : str
        An installed solver (``tf``, ``rk4gl``, ``hb``, ...).
    settings : SolverSettings, optional
        Settings of that solver; default :func:`default_settings`.
    """

    def __init__(self, model: Model, amplitude_m, frequency_hz, method: str,
                 settings=None):
        cls = get_solver(method)
        self.solver: Solver = cls(settings if settings is not None else default_settings(model, method))
        #: the same solver for warm-started Jacobian rows: Newton at the given (H, M), no refinement
        self.warm_solver: Solver | None = None
        if self.solver.supports(Capability.WARM_START):
            self.warm_solver = cls(self.solver.settings.replace(warm_refine=False, warm_fallback=True))
        self.model = model
        self.asm = model.assembly()
        self.amp = np.asarray(amplitude_m, dtype=float)
        self.freq = np.asarray(frequency_hz, dtype=float)
        self.method = method
        self.settings = self.solver.settings
        self.base = model.parameters
        self.base_values = self.base.evaluate(self.amp)
        self.n_sets = 0      #: parameter sets evaluated so far
        self.n_batches = 0   #: batched solver calls so far
        self.solver_time = 0.0
        self._batch_state = None   #: hb: HBStart of the rows of the last batch (handed from _solve)
        self.n_warm = 0            #: hb: rows evaluated warm-started from a given state so far
        self.n_warm_fallback = 0   #: hb: of those, rows whose warm Newton failed and were solved cold

    @property
    def n(self) -> int:
        """Number of points."""
        return self.amp.size

    def values_for(self, overrides: dict[str, float]) -> dict[str, np.ndarray]:
        """Parameter arrays (name -> (n,)) of one parameter set: the base with ``overrides`` (entry keys, SI)."""
        vals = dict(self.base_values)
        touched: dict[str, object] = {}
        for key, v in overrides.items():
            name, _, amp = key.partition("@")
            if not amp and not self.base[name].is_table:
                vals[name] = np.full(self.n, float(v))
                continue
            p = touched.get(name)
            if p is None:
                p = touched[name] = _copy.deepcopy(self.base[name])
            Parameters({name: p}).set_entry(key, float(v))
        for name, p in touched.items():
            vals[name] = p.evaluate(self.amp)
        return vals

    def sensitivity_targets(self, names) -> dict[str, dict[int, str]]:
        """The solver's sensitivity request for model parameters ``names``: name -> {element: its parameter}."""
        return {n: {i: k for i, el in enumerate(self.asm.network.elements) for k, b in el.bindings.items()
                    if b == n} for n in names}

    @property
    def has_sensitivities(self) -> bool:
        """Whether the solver computes ``dK/dtheta`` itself (:attr:`Capability.SENSITIVITIES`)."""
        return self.solver.supports(Capability.SENSITIVITIES)

    def evaluate(self, sets: list[dict[str, float]], rows: list | None = None, start=None,
                 sensitivities: dict | None = None, refine: bool = False) -> EvalBatch:
        """Evaluate parameter sets (entry key -> SI value) in ONE batched solver call.

        Parameters
        ----------
        sets : list of dict
            Parameter sets: overrides of the model's values.
        rows : list of (array of int or None), optional
            Per set, the points to evaluate (default all); the others are
            returned with ``ok = False`` and reason ``'not evaluated'``.
        start : HBStart, optional
            Solvers with warm starts (hb): a state per point (``n`` rows, e.g.
            ``EvalBatch.state[0]`` of a base set). Every set's rows are then
            solved by Newton from their point's state at its harmonics and
            instants, without refinement (``warm_refine=False``); points
            without a state, and those whose warm Newton iteration fails, are
            solved cold with full refinement.
        sensitivities : dict, optional
            The solver's sensitivity request (:meth:`sensitivity_targets`);
            the batch then carries ``dK`` (solvers with
            :attr:`~bushframe.solvers.Capability.SENSITIVITIES`).
        refine : bool
            With ``start``: continue the refinement ladder from the given
            states (the solver's own settings) instead of stopping there.
        """
        P, n = len(sets), self.n
        K = np.zeros((P, n), dtype=complex)
        ok = np.zeros((P, n), dtype=bool)
        reason = np.full((P, n), "not evaluated", dtype=object)
        pmin = np.full((P, n), np.nan)
        if start is not None and self.warm_solver is None:
            raise ValueError(f"method {self.method!r} takes no warm start")
        if start is not None and len(start) != n:
            raise ValueError(f"start has {len(start)} rows, the evaluator {n} points")
        state = None
        if self.warm_solver is not None:
            from ..solvers.hb import HBStart  # noqa: PLC0415

            state = [HBStart.empty(n) for _ in range(P)]
        if P == 0:
            return EvalBatch(K, ok, reason, pmin, state)
        idx = [np.arange(n) if rows is None or rows[i] is None else np.asarray(rows[i], dtype=int)
               for i in range(P)]
        vals = [self.values_for(s) for s in sets]
        good = [i for i in range(P) if idx[i].size]
        try:
            prep = self._prepare([vals[i] for i in good], [idx[i] for i in good])
        except BushframeError:
            # find the inadmissible sets one by one, evaluate the others together
            bad = []
            for i in good:
                try:
                    self._prepare([vals[i]], [idx[i]])
                except BushframeError as exc:
                    bad.append(i)
                    reason[i, idx[i]] = f"inadmissible parameters: {_first_line(exc)}"
            good = [i for i in good if i not in bad]
            prep = self._prepare([vals[i] for i in good], [idx[i] for i in good]) if good else None
        if good:
            amp = np.concatenate([self.amp[idx[i]] for i in good])
            freq = np.concatenate([self.freq[idx[i]] for i in good])
            self._batch_state = None
            rows_start = None if start is None else start.take(np.concatenate([idx[i] for i in good]))
            res = self._solve(prep, amp, freq, start=rows_start, sensitivities=sensitivities, refine=refine)
            Kf, okf, rf = res.K, res.converged, res.message
            pf = res.diagnostics.get("min_pressure_pa", np.full(len(res), np.nan))
            bstate, self._batch_state = self._batch_state, None
            sens = res.sensitivities or {}
            if sensitivities:
                dK = {k: np.zeros((P, n), dtype=complex) for k in sensitivities}
            off = 0
            for i in good:
                m = idx[i].size
                for k in sensitivities or ():
                    v = np.asarray(sens.get(k, np.full(len(res), np.nan)))[off:off + m]
                    dK[k][i, idx[i]] = np.where(okf[off:off + m] & np.isfinite(v), v, 0.0)
                K[i, idx[i]] = Kf[off:off + m]
                ok[i, idx[i]] = okf[off:off + m]
                reason[i, idx[i]] = rf[off:off + m]
                pmin[i, idx[i]] = pf[off:off + m]
                if state is not None and bstate is not None:
                    for q, j in enumerate(idx[i]):
                        if okf[off + q]:
                            state[i].Z[j], state[i].Y[j] = bstate.Z[off + q], bstate.Y[off + q]
                off += m
            if state is not None:
                # harmonics/samples of the filled rows
                state = [type(hb_start)(hb_start.Z, hb_start.Y) for hb_start in state]
        self.n_sets += P
        K[~ok] = 0.0
        if sensitivities and not good:
            dK = {k: np.zeros((P, n), dtype=complex) for k in sensitivities}
        return EvalBatch(K, ok, reason, pmin, state, dK if sensitivities else None)

    def _prepare(self, vals: list[dict], idx: list[np.ndarray]):
        stacked = {k: np.concatenate([v[k][i] for v, i in zip(vals, idx)]) for k in vals[0]}
        return self.asm.prepare(stacked, int(sum(i.size for i in idx)))

    def _solve(self, prep, amp: np.ndarray, freq: np.ndarray, start=None, sensitivities=None,
               refine: bool = False) -> SteadyState:
        """The :class:`SteadyState` of every row of one batch (rows: set x point), through the solver contract.

        ``start`` (a warm-start state aligned with the rows) warm-starts the
        rows that have one, without refinement; the batch's final states are
        left in ``self._batch_state``. A network error (no consistent rest
        state for some set) fails every row with its message.
        """
        B = amp.size
        t0 = time.perf_counter()
        try:
            sens = sensitivities if sensitivities and self.has_sensitivities else None
            if start is None:
                res = self.solver.solve(self.asm, prep, freq, amp, sensitivities=sens)
            else:
                solver = self.solver if refine else self.warm_solver
                res = solver.solve(self.asm, prep, freq, amp, start=start, sensitivities=sens)
        except NetworkError as exc:   # e.g. no consistent rest state for some set
            res = SteadyState(self.method, np.full(B, np.nan + 0j), np.zeros(B, dtype=bool),
                              np.full(B, int(Reason.INADMISSIBLE)), [_first_line(exc)] * B)
        self._batch_state = res.state
        if start is not None and "warm_start" in res.diagnostics:
            has = start.has
            self.n_warm += int(np.count_nonzero(has))
            self.n_warm_fallback += int(np.count_nonzero(has & ~res.diagnostics["warm_start"]))
        self.solver_time += time.perf_counter() - t0
        self.n_batches += 1
        bad = ~res.converged & (res.message == "")
        res.message[bad] = f"{self.method} did not converge"
        res.fail(res.converged & ~np.isfinite(res.K), Reason.NON_FINITE, "non-finite stiffness")
        res.message[res.converged] = ""
        return res


def _first_line(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
