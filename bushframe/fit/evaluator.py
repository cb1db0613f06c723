"""Batched evaluation of a model at the measured points for many parameter sets.

:class:`Evaluator` stacks the rows (parameter set x measured point) of several
parameter sets into one solver call: :meth:`Assembly.stiffness` for ``tf``,
``solve_rk4gl`` for ``rk4gl``, ``solve_hb`` for ``hb`` (optionally
warm-started from a base evaluation's harmonic-balance state).
"""
from __future__ import annotations

import copy as _copy
import time
from dataclasses import dataclass

import numpy as np

from ..errors import BushframeError, InputError, NetworkError
from ..model import Model
from ..parameters import Parameters
from ..solvers.rk4gl import RK4GLSettings, solve_rk4gl
from ..sweep import rk4_refusal

__all__ = ["FIT_METHODS", "EvalBatch", "Evaluator", "hb_available", "default_method", "default_settings"]

FIT_METHODS = ("tf", "rk4gl", "hb")


def hb_available() -> bool:
    """Whether the harmonic-balance solver ``bushframe.solvers.hb`` can be imported."""
    try:
        from ..solvers.hb import solve_hb  # noqa: F401, PLC0415
    except ImportError:
        return False
    return True


def default_method(model: Model) -> str:
    """Evaluation method of the fitter: tf for linear models, hb for nonlinear ones if available, else rk4gl."""
    if model.is_linear():
        return "tf"
    return "hb" if hb_available() else "rk4gl"


def default_settings(model: Model, method: str):
    """Solver settings for fitting with ``method``.

    rk4gl: :class:`RK4GLSettings` with ``N_h = 64`` points per period (|K|
    within about 0.1 % of ``N_h = 512`` for the paper's models up to 50 Hz)
    and a steady-state tolerance of 1e-5, so that finite differences are not
    swamped by the transient residue. hb: ``HBSettings(k_tol=1e-4)`` (K
    resolved to 1e-4 between harmonic counts; the finite-difference steps are
    chosen accordingly). tf: None.
    """
    opts = model.solver_options
    if method == "tf":
        return None
    if method == "hb":
        from ..solvers.hb import HBSettings  # noqa: PLC0415

        return HBSettings(k_tol=1e-4)
    return RK4GLSettings(points_per_period=64, max_periods=max(int(opts.get("max_periods", 400)), 400),
                         tolerance=1e-5, history=opts.get("history"))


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
    """

    K: np.ndarray
    ok: np.ndarray
    reason: np.ndarray
    min_pressure: np.ndarray
    state: list | None = None


class Evaluator:
    """Batched evaluation of a model at fixed measured points for many parameter sets.

    Parameters
    ----------
    model : Model
    amplitude_m, frequency_hz : array_like (n,)
        Peak-to-peak amplitude [m] and frequency [Hz] of every point.
    method : {"tf", "rk4gl", "hb"}
    settings : RK4GLSettings or HBSettings, optional
        Solver settings of ``method`` (unused by tf); default :func:`default_settings`.
    """

    def __init__(self, model: Model, amplitude_m, frequency_hz, method: str,
                 settings=None):
        if method not in FIT_METHODS:
            raise InputError(f"unknown method {method!r}", file="command line",
                             hint=f"choose one of {', '.join(FIT_METHODS)}")
        if method == "hb" and not hb_available():
            raise InputError("method 'hb' is not available: bushframe.solvers.hb cannot be imported",
                             file="command line", hint="use --method rk4gl")
        self.model = model
        self.asm = model.assembly()
        self.amp = np.asarray(amplitude_m, dtype=float)
        self.freq = np.asarray(frequency_hz, dtype=float)
        self.method = method
        self.settings = settings if settings is not None else default_settings(model, method)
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

    def evaluate(self, sets: list[dict[str, float]], rows: list | None = None, start=None) -> EvalBatch:
        """Evaluate parameter sets (entry key -> SI value) in ONE batched solver call.

        Parameters
        ----------
        sets : list of dict
            Parameter sets: overrides of the model's values.
        rows : list of (array of int or None), optional
            Per set, the points to evaluate (default all); the others are
            returned with ``ok = False`` and reason ``'not evaluated'``.
        start : HBStart, optional
            hb only: a harmonic-balance state per point (``n`` rows, e.g.
            ``EvalBatch.state[0]`` of a base set). Every set's rows are then
            solved by Newton from their point's state at its harmonics and
            instants, without refinement (``solve_hb(..., refine=False)``);
            points without a state, and those whose warm Newton iteration
            fails, are solved cold with full refinement.
        """
        P, n = len(sets), self.n
        K = np.zeros((P, n), dtype=complex)
        ok = np.zeros((P, n), dtype=bool)
        reason = np.full((P, n), "not evaluated", dtype=object)
        pmin = np.full((P, n), np.nan)
        if start is not None and self.method != "hb":
            raise ValueError(f"a warm start applies to method 'hb' only, not {self.method!r}")
        if start is not None and len(start) != n:
            raise ValueError(f"start has {len(start)} rows, the evaluator {n} points")
        state = None
        if self.method == "hb":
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
            if start is None:
                Kf, okf, rf, pf = self._solve(prep, amp, freq)
            else:
                rows_start = start.take(np.concatenate([idx[i] for i in good]))
                Kf, okf, rf, pf = self._solve(prep, amp, freq, start=rows_start)
            bstate, self._batch_state = self._batch_state, None
            off = 0
            for i in good:
                m = idx[i].size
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
        return EvalBatch(K, ok, reason, pmin, state)

    def _prepare(self, vals: list[dict], idx: list[np.ndarray]):
        stacked = {k: np.concatenate([v[k][i] for v, i in zip(vals, idx)]) for k in vals[0]}
        return self.asm.prepare(stacked, int(sum(i.size for i in idx)))

    def _solve(self, prep, amp: np.ndarray, freq: np.ndarray, start=None):
        """K [N/m], ok, reason and minimum pressure [Pa] of every row of one batch (rows: set x point).

        hb: ``start`` (an HBStart aligned with the rows) warm-starts the rows
        that have a state, without refinement; the batch's final states are
        left in ``self._batch_state``.
        """
        B = amp.size
        t0 = time.perf_counter()
        reason = np.full(B, "", dtype=object)
        pmin = np.full(B, np.nan)
        try:
            if self.method == "tf":
                with np.errstate(all="ignore"):
                    try:
                        K = self.asm.stiffness(prep, 2j * np.pi * freq)
                    except np.linalg.LinAlgError:
                        K = np.full(B, np.nan + 0j)
                ok = np.isfinite(K)
                reason[~ok] = "singular linear system"
            elif self.method == "rk4gl":
                with np.errstate(all="ignore"):
                    res = solve_rk4gl(self.asm, prep, freq, amp, self.settings)
                K, ok = res.K, np.asarray(res.converged, dtype=bool)
                reason[:] = np.asarray(res.reason, dtype=object)
                if res.min_pressure is not None:
                    pmin[:] = res.min_pressure
                # as the sweep does: a step far beyond RK4's stability limit gives no trustworthy K
                refuse, why = rk4_refusal(self.asm, prep, freq, self.settings)
                ok = ok & ~refuse
                reason[refuse] = why[refuse]
            else:
                from ..solvers.hb import solve_hb  # noqa: PLC0415

                with np.errstate(all="ignore"):
                    if start is None:
                        res = solve_hb(self.asm, prep, freq, amp, settings=self.settings)
                    else:
                        res = solve_hb(self.asm, prep, freq, amp, settings=self.settings, start=start,
                                       refine=False, fallback=True)
                self._batch_state = getattr(res, "state", None)
                if start is not None:
                    has = start.has
                    self.n_warm += int(np.count_nonzero(has))
                    self.n_warm_fallback += int(np.count_nonzero(has & ~res.diagnostics["warm_start"]))
                K, ok = np.asarray(res.K), np.asarray(res.converged, dtype=bool)
                diag = getattr(res, "diagnostics", None) or {}
                if diag.get("reason") is not None:
                    reason[:] = np.asarray(diag["reason"], dtype=object)
                if diag.get("min_pressure_pa") is not None:
                    pmin[:] = diag["min_pressure_pa"]
                reason[~ok & (reason == "")] = "harmonic balance did not converge"
        except NetworkError as exc:   # e.g. no consistent rest state for some set
            K = np.full(B, np.nan + 0j)
            ok = np.zeros(B, dtype=bool)
            reason[:] = _first_line(exc)
        self.solver_time += time.perf_counter() - t0
        self.n_batches += 1
        K = np.asarray(K, dtype=complex)
        ok = ok & np.isfinite(K)
        reason[ok] = ""
        return K, ok, reason, pmin


def _first_line(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
