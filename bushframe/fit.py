"""Levenberg-Marquardt fitting of model parameters to measured dynamic stiffness.

The objective is the complex residual of eq. (13) of the paper,

    r_k = (K_model(f_k, x_a,k) - K_meas(f_k, x_a,k)) / K0,

real and imaginary parts stacked, over every measured point (joint fit) or
over the points of one amplitude (``per_amplitude=True``, the quasi-linear
approach of the paper's section 4). ``K0`` is the data set's static stiffness,
else the model's ``k_r``.

Free parameters are the entries marked ``vary: true`` in the model file, or
the names given by ``vary=[...]`` (which override the file). A name may be a
scalar parameter (``eta_c``), an amplitude table (``A_x`` of model IV-2: all
its entries) or one table entry (``A_x@0.1mm``).

Scaling. Parameter values span 1e-23 .. 1e12, so LM works in scaled units
``u``: ``u = ln(x / x0)`` for a strictly positive parameter (a positive lower
bound, or an element range open at 0 such as an area), else ``u = (x - x0) /
|x0|`` (a relative change too, and a parameter with ``min: 0`` such as a
damping or friction coefficient can reach 0, where it is flagged on its bound). Bounds are the model
file's ``min``/``max`` intersected with the admissible range of every
element parameter the model parameter feeds.

Jacobian. Finite differences in ``u``; all perturbed parameter sets are
evaluated in ONE batched model evaluation whose rows are (parameter set x
measured point): :meth:`Assembly.stiffness` for ``tf``, ``solve_rk4gl`` for
``rk4gl``, ``solve_hb`` for ``hb``. With ``hb`` the residual evaluation at
the current parameters resolves ``K`` to ``k_tol`` (full refinement) and
keeps each point's final harmonic-balance state; the perturbed sets are
warm-started from it and solved by Newton at the base point's harmonics and
instants, without refinement (a point whose warm Newton iteration fails is
solved cold). Base and perturbed ``K`` then share one discretisation, so
their difference carries no jump from a change of ``(H, M)``, and each
perturbed row costs a few Newton iterations instead of the refinement
ladder.

Uncertainty. At the solution a central-difference Jacobian ``J`` (scaled
units) gives the covariance ``s^2 (J^T J)^-1`` with the residual variance
``s^2 = sum r^2 / (m - n)``, mapped to SI. Its singular value decomposition
reveals non-identifiable combinations (relative singular value below
``rcond``: for example only ``k_c/A_c^2`` is identifiable, and in the
linear models I and II the scaling ``A_x^2 -> l A_x^2``, ``k_c, eta_c, I_i,
R_i -> /l`` leaves ``K`` unchanged), which are reported as weighted sums of
``ln x``; their parameters get no standard error. Parameters on a bound are
held there for the covariance and flagged.
"""
from __future__ import annotations

import copy as _copy
import json
import math
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .output import jsonable
from .errors import BushframeError, InputError, NetworkError
from .model import Model
from .parameters import Parameters, amplitude_key
from .solvers.rk4gl import RK4GLSettings, solve_rk4gl
from .sweep import VAPOUR_PRESSURE_PA, rk4_refusal

__all__ = [
    "FitParameter",
    "FitResult",
    "PerAmplitudeFit",
    "EvalBatch",
    "Evaluator",
    "fit",
    "rms_error",
    "rms_by_amplitude",
    "hb_available",
    "default_method",
    "default_settings",
    "resolve_vary",
    "static_stiffness",
    "fitted_model_text",
    "write_fit",
    "fit_figure",
    "fit_figure_png",
    "FIT_METHODS",
]

FIT_METHODS = ("tf", "rk4gl", "hb")

#: Residual given to a point the model could not evaluate at a trial parameter set [-].
PENALTY = 1.0e3

#: Finite-difference steps in scaled units (relative): (LM Jacobian, final central Jacobian).
#:
#: hb: the perturbed sets are warm-started on the base point's discretisation (H, M) (see
#: :meth:`_Problem.jac`), so a difference no longer jumps where a cold solve would settle on
#: another (H, M) (a jump of up to ~k_tol in K, divided by the step; this is why cold
#: differences needed the large step 2e-3). What remains is the truncation error, measured on
#: IV-1 (k_r, eta_c, mu_c, xi_R; 0.1 and 2 mm x 50 frequencies) against central differences of
#: the same discretisation: about 0.4 h per column (8e-4 at h = 2e-3, 2e-4 at 5e-4, 4e-5 at
#: 1e-4; no noise floor down to 1e-4), so the LM step is 5e-4, where LM needed fewer
#: evaluations than at 2e-3 (IV-1 fits: 15 -> 8 residual evaluations; the study's joint fit
#: reached the cold-start fit's final cost in 119 s instead of 167 s). A warm row that falls back to a cold
#: solve can still mix discretisations; fits record how many did (``warm_start_fallbacks``).
#: Against the derivative of the resolved K all these Jacobians differ by the k_tol = 1e-4
#: discretisation (about 5e-3 in the eta_c and xi_R columns), which no step changes. The
#: final central Jacobian (uncertainty only) keeps 1e-2 (truncation error below 5e-4).
_DIFF_STEPS = {"tf": (1e-6, 1e-4), "hb": (5e-4, 1e-2), "rk4gl": (1e-3, 1e-2)}
#: hb without warm starts (``fit(..., warm_start=False)``): the former steps, large against the jumps.
_DIFF_STEPS_HB_COLD = (2e-3, 1e-2)
#: Relative singular value below which a direction counts as non-identifiable [-].
_RCOND = {"tf": 1e-6, "hb": 1e-4, "rk4gl": 1e-4}


# ----------------------------------------------------------------------------- helpers
def hb_available() -> bool:
    """Whether the harmonic-balance solver ``bushframe.solvers.hb`` can be imported."""
    try:
        from .solvers.hb import solve_hb  # noqa: F401, PLC0415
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
        from .solvers.hb import HBSettings  # noqa: PLC0415

        return HBSettings(k_tol=1e-4)
    return RK4GLSettings(points_per_period=64, max_periods=max(int(opts.get("max_periods", 400)), 400),
                         tolerance=1e-5, history=opts.get("history"))


def rms_error(K_model, K_meas, K0: float) -> float:
    """RMS error of eq. (13): ``sqrt(mean |K_model - K_meas|^2) / K0`` [-].

    Parameters
    ----------
    K_model, K_meas : array_like of complex
        Model and measured dynamic stiffness at the same frequencies [N/m].
    K0 : float
        Static stiffness [N/m].
    """
    d = np.asarray(K_model, dtype=complex) - np.asarray(K_meas, dtype=complex)
    if d.size == 0:
        raise ValueError("rms_error needs at least one point")
    return float(np.sqrt(np.mean(np.abs(d) ** 2)) / K0)


def rms_by_amplitude(amplitude_m, K_model, K_meas, K0: float, ok=None) -> dict[float, float | None]:
    """Eq. (13) per amplitude: amplitude [m] -> RMS error [-] over the points that converged.

    An amplitude with no converged point maps to None.
    """
    a = np.asarray(amplitude_m, dtype=float)
    ok = np.ones(a.shape, dtype=bool) if ok is None else np.asarray(ok, dtype=bool)
    out: dict[float, float | None] = {}
    for amp in _distinct(a):
        sel = np.isclose(a, amp, rtol=1e-9, atol=0) & ok
        out[float(amp)] = rms_error(np.asarray(K_model)[sel], np.asarray(K_meas)[sel], K0) if sel.any() else None
    return out


def _distinct(a: np.ndarray) -> list[float]:
    out: list[float] = []
    for v in np.unique(a):
        if not out or v - out[-1] > 1e-9 * abs(v):
            out.append(float(v))
    return out


def static_stiffness(model: Model, data=None, K0: float | None = None) -> float:
    """``K0`` for error norms [N/m]: given, else the data set's, else the model's ``k_r``."""
    if K0 is not None:
        return float(K0)
    if data is not None and getattr(data, "K0", None):
        return float(data.K0)
    if "k_r" in model.parameters and not model.parameters["k_r"].is_table:
        return float(model.parameters["k_r"].value)
    asm = model.assembly()
    prep = asm.prepare(model.parameters.evaluate(np.array([1e-3])), 1)
    return float(abs(asm.stiffness(prep, np.array([2j * np.pi * 1e-3]))[0]))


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
                from .yamlio import did_you_mean  # noqa: PLC0415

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


# ----------------------------------------------------------------------------- evaluation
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
            from .solvers.hb import HBStart  # noqa: PLC0415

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
                state = [type(st)(st.Z, st.Y) for st in state]   # harmonics/samples of the filled rows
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
                from .solvers.hb import solve_hb  # noqa: PLC0415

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


# ----------------------------------------------------------------------------- results
@dataclass
class FitParameter:
    """One free parameter of a fit.

    Attributes
    ----------
    key : str
        Entry key (``eta_c``, ``A_x@0.1mm``).
    unit : str or None
        Unit of the model file (display only); values are SI.
    start, value : float
        Start and fitted value [SI].
    stderr : float or None
        Standard error [SI]; None when not identifiable or held on a bound.
    min, max : float or None
        Bounds used [SI].
    transform : str
        ``log`` or ``linear`` scaling.
    at_bound : str or None
        ``min`` or ``max`` when the fit ended on that bound.
    identifiable : bool
        False when the parameter takes part in a non-identifiable combination.
    """

    key: str
    unit: str | None
    start: float
    value: float
    stderr: float | None
    min: float | None
    max: float | None
    transform: str
    at_bound: str | None = None
    identifiable: bool = True

    @property
    def relative_stderr(self) -> float | None:
        if self.stderr is None or self.value == 0:
            return None
        return abs(self.stderr / self.value)


@dataclass
class FitResult:
    """Outcome of one least-squares fit (one parameter set).

    Attributes
    ----------
    model : Model
        The fitted model (``start_model.with_values(values)``).
    method : str
        Evaluation method (tf, rk4gl, hb).
    parameters : dict of str to FitParameter
        The free parameters, in fit order.
    correlation : ndarray (n, n)
        Correlation matrix of the free parameters (NaN where undefined).
    rms : dict of float to float or None
        Eq. (13) RMS error per amplitude [m] -> fraction of ``K0`` at the solution.
    rms_start : dict of float to float or None
        The same at the start values.
    K0 : float
        Normalising static stiffness [N/m].
    amplitude_m, frequency_hz : ndarray (n,)
        The fitted points [m], [Hz].
    K_meas, K_model : complex ndarray (n,)
        Measured and fitted-model stiffness [N/m] (``K_model`` 0 where not converged).
    converged : bool ndarray (n,)
    reason : object ndarray (n,)
        Why a model point did not converge ('' if it did).
    iterations, nfev : int
        LM iterations (Jacobian evaluations) and residual evaluations.
    n_model_evals, n_batches : int
        Parameter sets evaluated and batched solver calls, in all.
    elapsed_s : float
        Wall time of the fit [s].
    success : bool
    message : str
    cost : float
        ``0.5 * sum r^2`` at the solution [-].
    residual_std : float
        ``s = sqrt(sum r^2 / (m - n))`` [-].
    singular_values : ndarray
        Relative singular values of the scaled Jacobian (free, not on a bound).
    non_identifiable : list of dict
        Each: ``combination`` (key -> weight of ``ln|x|``, or of the scaled
        unit for a parameter at 0), ``relative_singular_value``, ``kind``
        (``non-identifiable`` or ``poorly determined``) and ``text``.
    notes : list of str
    settings : dict
        Solver and fitter settings used.
    data_source : str
        The data file.
    min_pressure_pa : ndarray (n,), optional
        Lowest node pressure over the period of each fitted point [Pa] (rk4gl,
        hb; NaN if unknown). With absolute pressures, values below the vapour
        pressure mean the fitted model cavitates there (not modelled).
    """

    model: Model
    start_model: Model
    method: str
    parameters: dict[str, FitParameter]
    correlation: np.ndarray
    rms: dict
    rms_start: dict
    K0: float
    amplitude_m: np.ndarray
    frequency_hz: np.ndarray
    K_meas: np.ndarray
    K_model: np.ndarray
    converged: np.ndarray
    reason: np.ndarray
    iterations: int
    nfev: int
    n_model_evals: int
    n_batches: int
    elapsed_s: float
    success: bool
    message: str
    cost: float
    residual_std: float
    singular_values: np.ndarray
    non_identifiable: list
    notes: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    data_source: str = ""
    min_pressure_pa: np.ndarray | None = None

    def min_pressure_by_amplitude(self) -> dict:
        """Amplitude [m] -> lowest node pressure over its converged points [Pa] (None if unknown)."""
        out = {}
        for a in self.rms:
            sel = np.isclose(self.amplitude_m, a, rtol=1e-9, atol=0) & self.converged
            p = self.min_pressure_pa[sel] if self.min_pressure_pa is not None else np.zeros(0)
            p = p[np.isfinite(p)]
            out[a] = float(p.min()) if p.size else None
        return out

    @property
    def keys(self) -> list[str]:
        return list(self.parameters)

    @property
    def values(self) -> dict[str, float]:
        """Fitted values of the free parameters [SI]."""
        return {k: p.value for k, p in self.parameters.items()}

    @property
    def stderr(self) -> dict[str, float | None]:
        """Standard errors of the free parameters [SI] (None: not available)."""
        return {k: p.stderr for k, p in self.parameters.items()}

    @property
    def amplitudes(self) -> list[float]:
        return list(self.rms)

    def record(self) -> dict:
        """JSON-ready dictionary (no NaN: undefined numbers are null)."""
        pts = []
        for i in range(self.amplitude_m.size):
            pt = {"amplitude_pp_mm": self.amplitude_m[i] * 1e3, "frequency_hz": self.frequency_hz[i],
                  "k_meas_real_n_per_m": self.K_meas[i].real, "k_meas_imag_n_per_m": self.K_meas[i].imag,
                  "converged": bool(self.converged[i])}
            if self.min_pressure_pa is not None and np.isfinite(self.min_pressure_pa[i]):
                pt["min_pressure_pa"] = float(self.min_pressure_pa[i])
            if self.converged[i]:
                K = complex(self.K_model[i])
                pt.update(k_model_real_n_per_m=K.real, k_model_imag_n_per_m=K.imag,
                          stiffness_magnitude_n_per_mm=abs(K) / 1e3,
                          loss_angle_deg=math.degrees(math.atan2(K.imag, K.real)))
            else:
                pt["error"] = str(self.reason[i]) or "not converged"
            pts.append(pt)
        keys = self.keys
        return jsonable({
            "model": {"name": self.model.name, "file": self.start_model.path, "sha256": self.start_model.sha256},
            "data": self.data_source,
            "method": self.method,
            "settings": self.settings,
            "K0_n_per_m": self.K0,
            "amplitudes_pp_mm": [a * 1e3 for a in self.rms],
            "success": self.success,
            "message": self.message,
            "iterations": self.iterations,
            "function_evaluations": self.nfev,
            "model_evaluations": self.n_model_evals,
            "batched_solver_calls": self.n_batches,
            "elapsed_s": self.elapsed_s,
            "cost": self.cost,
            "residual_std": self.residual_std,
            "rms_error": {amplitude_key(a): v for a, v in self.rms.items()},
            "rms_error_start": {amplitude_key(a): v for a, v in self.rms_start.items()},
            "min_pressure_pa": {amplitude_key(a): v for a, v in self.min_pressure_by_amplitude().items()},
            "pressure_datum": self.model.pressure_datum,
            "parameters": {k: {"value": p.value, "start": p.start, "stderr": p.stderr,
                               "relative_stderr": p.relative_stderr, "unit_of_file": p.unit,
                               "min": p.min, "max": p.max, "scaling": p.transform,
                               "at_bound": p.at_bound, "identifiable": p.identifiable}
                           for k, p in self.parameters.items()},
            "correlation": {"keys": keys, "matrix": [[_finite_or_none(v) for v in row]
                                                     for row in self.correlation]},
            "singular_values_relative": self.singular_values,
            "non_identifiable": self.non_identifiable,
            "parameters_si": self.model.parameters.as_si(),
            "notes": self.notes,
            "points": pts,
        })


@dataclass
class PerAmplitudeFit:
    """Separate fits at each amplitude (quasi-linear models, paper section 4).

    Attributes
    ----------
    results : dict of float to FitResult
        Amplitude [m] -> its fit.
    elapsed_s : float
        Wall time of all fits [s].
    """

    results: dict
    elapsed_s: float

    @property
    def rms(self) -> dict:
        """Amplitude [m] -> RMS error of its own fit [-]."""
        return {a: r.rms.get(a) for a, r in self.results.items()}

    @property
    def success(self) -> bool:
        return all(r.success for r in self.results.values())

    @property
    def method(self) -> str:
        return next(iter(self.results.values())).method

    @property
    def model_name(self) -> str:
        return next(iter(self.results.values())).model.name

    def record(self) -> dict:
        return jsonable({"per_amplitude": True, "model": self.model_name, "method": self.method,
                          "success": self.success, "elapsed_s": self.elapsed_s,
                          "rms_error": {amplitude_key(a): v for a, v in self.rms.items()},
                          "fits": {amplitude_key(a): r.record() for a, r in self.results.items()}})


def _finite_or_none(v):
    return float(v) if v is not None and np.isfinite(v) else None


# ----------------------------------------------------------------------------- the fit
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
        self.warm = (ev.method == "hb") if warm_start is None else bool(warm_start and ev.method == "hb")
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


def fit(model: Model, data, *, vary=None, per_amplitude: bool = False, method: str | None = None,
        settings=None,
        max_nfev: int | None = None, K0: float | None = None, amplitudes=None,
        diff_step: float | None = None, rcond: float | None = None, final_jacobian: str = "central",
        xtol: float | None = None, ftol: float | None = None, progress=None,
        warm_start: bool = True) -> FitResult | PerAmplitudeFit:
    """Fit the free parameters of ``model`` to measured dynamic stiffness.

    Parameters
    ----------
    model : Model
        Start values, bounds and ``vary`` flags.
    data : MeasuredData
        Measured points (``bushframe.data.load_measured``).
    vary : list of str, optional
        Free parameters (names, table names or entry keys ``A_x@0.1mm``);
        overrides the model file's ``vary`` flags.
    per_amplitude : bool
        Fit a separate parameter set at each amplitude (returns
        :class:`PerAmplitudeFit`); default one joint set for all amplitudes.
    method : {"tf", "rk4gl", "hb"}, optional
        Evaluation method; default :func:`default_method`.
    settings : RK4GLSettings or HBSettings, optional
        Settings of the rk4gl or hb solver; default :func:`default_settings`.
    max_nfev : int, optional
        Most residual evaluations per fit (default 100 x (n + 1) for tf, 100 for the others).
    K0 : float, optional
        Static stiffness for the residual and the RMS error [N/m]; default
        the data set's ``K0``, else the model's ``k_r``.
    amplitudes : list of float, optional
        Fit only the points at these amplitudes [m].
    diff_step : float, optional
        Finite-difference step in scaled units (relative) for the LM Jacobian.
    rcond : float, optional
        Relative singular value below which a direction is non-identifiable.
    xtol, ftol : float, optional
        Termination tolerances of ``scipy.optimize.least_squares`` on the
        scaled step and the relative cost change; default 1e-10 for tf and
        1e-8 for rk4gl and hb (whose K carry solver errors of order 1e-5).
    final_jacobian : {"central", "last"}
        Jacobian for the uncertainty analysis: a central-difference one at the
        solution (one more batched evaluation of 2n sets), or the last LM one.
    progress : callable, optional
        Called with a dict after each residual or Jacobian evaluation.
    warm_start : bool
        hb only: evaluate the Jacobians' perturbed sets by Newton from the
        base evaluation's harmonic-balance state at its harmonics and
        instants (True, default), or each from the linear start with full
        refinement (False, as before; slower, and noisier differences where
        base and perturbed rows settle on different discretisations).

    Returns
    -------
    FitResult or PerAmplitudeFit

    Raises
    ------
    InputError
        Unknown free parameter, a free parameter that cannot be scaled, data
        the model cannot evaluate at the start values, too few points.
    """
    method = method or default_method(model)
    if final_jacobian not in ("central", "last"):
        raise ValueError(f"final_jacobian must be 'central' or 'last', got {final_jacobian!r}")
    if method not in FIT_METHODS:
        raise InputError(f"unknown method {method!r}", file="command line",
                         hint=f"choose one of {', '.join(FIT_METHODS)}")
    if method == "hb" and not hb_available():
        raise InputError("method 'hb' is not available: bushframe.solvers.hb cannot be imported",
                         file="command line", hint="use --method rk4gl (slower) or update bushframe")
    free = resolve_vary(model, vary)
    unused = [k for k in free if k.partition("@")[0] not in _used_parameters(model)]
    if unused:
        raise InputError(f"free parameter(s) {', '.join(unused)} are not used by any element of model "
                         f"{model.name!r}: the data cannot determine them", file=model.path,
                         hint="remove them from --vary (or set 'vary: false')")
    if amplitudes is not None:
        data = _select_amplitudes(data, amplitudes)
    K0v = static_stiffness(model, data, K0)
    settings = settings if settings is not None else default_settings(model, method)
    _check_settings(method, settings)
    tol = 1e-10 if method == "tf" else 1e-8
    xtol = tol if xtol is None else xtol
    ftol = tol if ftol is None else ftol
    if per_amplitude:
        t0 = time.perf_counter()
        results = {}
        for a in data.amplitudes():
            results[float(a)] = _fit_one(model, data.at_amplitude(a), free, method, settings,
                                         max_nfev, K0v, diff_step, rcond, final_jacobian, xtol, ftol, progress,
                                         warm_start)
        return PerAmplitudeFit(results, time.perf_counter() - t0)
    return _fit_one(model, data, free, method, settings, max_nfev, K0v, diff_step, rcond,
                    final_jacobian, xtol, ftol, progress, warm_start)


def _check_settings(method, settings) -> None:
    if settings is None or method == "tf":
        return
    want = "RK4GLSettings" if method == "rk4gl" else "HBSettings"
    if type(settings).__name__ != want:
        raise TypeError(f"method {method!r} takes {want}, got {type(settings).__name__}")


def _select_amplitudes(data, amplitudes):
    present = data.amplitudes()
    idx = []
    for a in amplitudes:
        hit = np.flatnonzero(np.isclose(present, a, rtol=1e-6, atol=0))
        if hit.size == 0:
            raise InputError(f"no measured points at amplitude {a * 1e3:g} mm", file=data.source or None,
                             hint=f"amplitudes present: {', '.join(f'{p * 1e3:g}' for p in present)} mm")
        idx.append(present[hit[0]])
    sel = np.zeros(len(data), dtype=bool)
    for a in idx:
        sel |= np.isclose(data.amplitude_pp_m, a, rtol=1e-9, atol=0)
    return replace(data, amplitude_pp_m=data.amplitude_pp_m[sel], frequency_hz=data.frequency_hz[sel],
                   K=data.K[sel])


def _fit_one(model, data, free, method, settings, max_nfev, K0, diff_step, rcond, final_jacobian,
             xtol, ftol, progress, warm_start: bool = True) -> FitResult:
    from scipy.optimize import least_squares  # noqa: PLC0415

    t0 = time.perf_counter()
    notes: list[str] = []
    amp, freq, Km = np.asarray(data.amplitude_pp_m), np.asarray(data.frequency_hz), np.asarray(data.K)
    # table entries that no fitted amplitude depends on are held
    keys = []
    for k in free:
        if "@" in k and not np.any(_table_weights(model, k, amp) > 0):
            notes.append(f"{k}: held at its start value (no fitted amplitude depends on this table entry)")
            continue
        keys.append(k)
    if not keys:
        raise InputError(f"none of the free parameters {', '.join(free)} affects the fitted amplitudes",
                         file=data.source or None)
    if 2 * amp.size < len(keys):
        raise InputError(f"{amp.size} measured points (2 residuals each) cannot determine {len(keys)} "
                         f"free parameters", file=data.source or None,
                         hint="use more points or fewer free parameters")
    if method == "tf" and not model.is_linear():
        notes.append(f"model {model.name} is nonlinear: tf evaluates its linearisation about rest, "
                     "which does not depend on the amplitude")
    scl, more = _scaling(model, keys)
    notes += more
    ev = Evaluator(model, amp, freq, method, settings)
    h_lm, h_final = _DIFF_STEPS_HB_COLD if method == "hb" and not warm_start else _DIFF_STEPS[method]
    if diff_step is not None:
        h_lm, h_final = diff_step, max(diff_step, h_final)
    prob = _Problem(ev, scl, Km, K0, h_lm, progress, warm_start=warm_start)
    for j, k in enumerate(keys):
        if "@" in k:
            prob.affected[j] = np.flatnonzero(_table_weights(model, k, amp) > 0)
    lo_u, hi_u = prob.lo, prob.hi
    u0 = np.zeros(len(keys))
    # start strictly inside the bounds
    span = np.where(np.isfinite(hi_u - lo_u), hi_u - lo_u, 1.0)
    u0 = np.clip(u0, lo_u + 1e-9 * span, hi_u - 1e-9 * span)
    r0 = prob.fun(u0)
    c = prob.cache
    if not c[3].all():
        bad = np.flatnonzero(~c[3])
        where = "; ".join(f"{amp[i] * 1e3:g} mm {freq[i]:g} Hz: {c[4][i]}" for i in bad[:5])
        raise InputError(f"model {model.name} cannot be evaluated ({method}) at {bad.size} of {amp.size} "
                         f"measured points with its start values: {where}" + (" ..." if bad.size > 5 else ""),
                         file=data.source or None,
                         hint="check the amplitudes/frequencies of the data, the start values, or the "
                              "solver settings (--method, --points-per-period, max periods)")
    K_start = c[2].copy()
    rms_start = rms_by_amplitude(amp, K_start, Km, K0)
    if max_nfev is None:
        max_nfev = 100 * (len(keys) + 1) if method == "tf" else 100
    finite_bounds = np.isfinite(lo_u).any() or np.isfinite(hi_u).any()
    solver = "trf" if finite_bounds or r0.size < len(keys) else "lm"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        opt = least_squares(prob.fun, u0, jac=prob.jac, bounds=(lo_u, hi_u) if solver == "trf" else (-np.inf, np.inf),
                            method=solver, x_scale=1.0, max_nfev=max_nfev, xtol=xtol, ftol=ftol, gtol=1e-12)
    u = opt.x
    r = prob.fun(u)
    _, _, K_fit, ok_fit, reason_fit, pmin_fit = prob.cache
    x = scl.to_x(u)
    # snap values that round-off pushed outside the bounds
    x = np.clip(x, scl.lo, scl.hi)
    # uncertainty from a central-difference Jacobian at the solution
    if final_jacobian == "central" or opt.jac is None:
        Jc = prob.jac(u, central=True, h=h_final)
    else:
        Jc = np.asarray(opt.jac)
    at_bound = []
    for j in range(len(keys)):
        tol = 1e-3   # within 0.1 % (log scaling) or 0.1 % of |x0| of the bound
        if np.isfinite(lo_u[j]) and u[j] - lo_u[j] <= tol:
            at_bound.append("min")
        elif np.isfinite(hi_u[j]) and hi_u[j] - u[j] <= tol:
            at_bound.append("max")
        else:
            at_bound.append(None)
    rc = rcond if rcond is not None else _RCOND[method]
    stderr, corr, svals, combos, ident = _uncertainty(Jc, r, u, scl, at_bound, rc, ok_fit)
    fitted_values = dict(zip(keys, x))
    fitted = model.with_values(fitted_values, origin="fit")
    params = {}
    for j, k in enumerate(keys):
        e = next(e for e in model.parameters.entries() if e.key == k)
        params[k] = FitParameter(k, e.unit, float(scl.x0[j]), float(x[j]), stderr[j],
                                 None if not np.isfinite(scl.lo[j]) else float(scl.lo[j]),
                                 None if not np.isfinite(scl.hi[j]) else float(scl.hi[j]),
                                 "log" if scl.log[j] else "linear", at_bound[j], bool(ident[j]))
    for j, k in enumerate(keys):
        if at_bound[j]:
            notes.append(f"{k} ended on its {at_bound[j]} bound ({x[j]:.6g}); held there for the uncertainty")
    if model.pressure_datum == "absolute" and np.any(ok_fit & (pmin_fit < VAPOUR_PRESSURE_PA)):
        low = ok_fit & (pmin_fit < VAPOUR_PRESSURE_PA)
        amps_low = ", ".join(amplitude_key(a) for a in _distinct(amp[low]))
        notes.append(f"cavitation: at {int(low.sum())} fitted point(s) ({amps_low}) the chamber absolute pressure "
                     f"falls below the vapour pressure {VAPOUR_PRESSURE_PA / 1e3:g} kPa (lowest "
                     f"{np.nanmin(pmin_fit[low]) / 1e3:.3g} kPa); the model has no cavitation")
    n_bad = int(np.sum(~ok_fit))
    success = bool(opt.success) and n_bad == 0
    message = str(opt.message)
    if n_bad:
        message += f"; {n_bad} model point(s) did not converge at the solution"
    dof = max(r.size - int(np.sum(ident & np.array([b is None for b in at_bound]))), 1)
    sett = {"solver": solver, "max_nfev": max_nfev, "xtol": xtol, "ftol": ftol, "diff_step": h_lm,
            "final_diff_step": h_final, "rcond": rc, "free": keys}
    if method == "rk4gl":
        sett.update(points_per_period=settings.points_per_period, max_periods=settings.max_periods,
                    tolerance=settings.tolerance, history=settings.history)
    if method == "hb" and settings is not None:
        from dataclasses import asdict  # noqa: PLC0415

        sett["hb_settings"] = asdict(settings)
        sett["warm_start_jacobian"] = prob.warm
        sett["warm_start_rows"] = ev.n_warm
        sett["warm_start_fallbacks"] = ev.n_warm_fallback
    sett["final_jacobian"] = final_jacobian
    return FitResult(
        model=fitted, start_model=model, method=method, parameters=params, correlation=corr,
        rms=rms_by_amplitude(amp, K_fit, Km, K0, ok_fit), rms_start=rms_start, K0=K0,
        amplitude_m=amp.copy(), frequency_hz=freq.copy(), K_meas=Km.copy(), K_model=np.where(ok_fit, K_fit, 0),
        converged=ok_fit.copy(), reason=np.asarray(reason_fit, dtype=object).copy(),
        iterations=int(opt.njev or 0), nfev=int(opt.nfev), n_model_evals=ev.n_sets, n_batches=ev.n_batches,
        elapsed_s=time.perf_counter() - t0, success=success, message=message,
        cost=0.5 * float(np.sum(np.where(np.concatenate([ok_fit] * 2), r, 0.0) ** 2)),
        residual_std=float(np.sqrt(np.sum(r[np.concatenate([ok_fit] * 2)] ** 2) / dof)), singular_values=svals, non_identifiable=combos,
        notes=notes, settings=sett, data_source=str(getattr(data, "source", "")),
        min_pressure_pa=np.asarray(pmin_fit, dtype=float).copy())


def _uncertainty(J, r, u, scl: _Scaling, at_bound, rcond, ok):
    """Standard errors [SI], correlation, relative singular values, weak combinations, identifiable flags.

    The analysis runs in relative units ``d ln|x|`` for every parameter
    (whatever its fit scaling), so that singular values and combinations do
    not depend on the units; a parameter at 0 uses its scaled unit instead.
    Parameters held on a bound are left out.
    """
    n = u.size
    stderr: list[float | None] = [None] * n
    corr = np.full((n, n), np.nan)
    ident = np.ones(n, dtype=bool)
    act = [j for j in range(n) if at_bound[j] is None]
    combos: list[dict] = []
    rows = np.concatenate([ok] * 2)
    if not act:
        return stderr, corr, np.zeros(0), combos, ident
    x = scl.to_x(u)[act]
    dxdu = scl.dx_du(u)[act]
    rel_unit = x != 0
    # dx / d(coordinate of the analysis): x for ln|x|, dx/du where x = 0
    dxdc = np.where(rel_unit, np.abs(x), dxdu)
    Ja = J[rows][:, act] * (dxdc / dxdu)
    ra = r[rows]
    _, S, Vt = np.linalg.svd(Ja, full_matrices=False)
    smax = S[0] if S.size and S[0] > 0 else 1.0
    rel = S / smax
    keep = rel >= rcond
    dof = max(ra.size - int(np.sum(keep)), 1)
    s2 = float(ra @ ra) / dof
    s = math.sqrt(s2)
    weak = np.zeros(len(act), dtype=bool)
    for i in range(S.size):
        v = Vt[i] * np.sign(Vt[i][np.argmax(np.abs(Vt[i]))])
        sd_dir = s / S[i] if S[i] > 0 else np.inf
        if keep[i] and sd_dir <= 1.0:
            continue
        kind = "non-identifiable" if not keep[i] else "poorly determined"
        comp = {scl.keys[act[j]]: float(v[j]) for j in np.argsort(-np.abs(v)) if abs(v[j]) >= 0.05}
        terms = " ".join(f"{w:+.3f}*{'ln ' if rel_unit[act.index(scl.keys.index(k))] else 'u '}{k}"
                         for k, w in comp.items())
        combos.append({"kind": kind, "relative_singular_value": float(rel[i]),
                       "std_along_direction": _finite_or_none(sd_dir), "combination": comp,
                       "text": f"{terms} is {kind} (relative singular value {rel[i]:.2e})"})
        if not keep[i]:
            weak |= np.abs(v) >= 0.1
    Vk = Vt[keep].T
    cov_c = s2 * (Vk / S[keep] ** 2) @ Vk.T
    cov_x = cov_c * np.outer(dxdc, dxdc)
    sd = np.sqrt(np.clip(np.diag(cov_x), 0, None))
    for a, j in enumerate(act):
        if weak[a]:
            ident[j] = False
        else:
            stderr[j] = float(sd[a])
    for a, j in enumerate(act):
        for b, k in enumerate(act):
            if ident[j] and ident[k] and sd[a] > 0 and sd[b] > 0:
                corr[j, k] = cov_x[a, b] / (sd[a] * sd[b])
    return stderr, corr, rel, combos, ident


# ----------------------------------------------------------------------------- outputs
def _format_value(si: float, unit: str | None, lo: float | None, hi: float | None):
    """A model-file number (in ``unit`` if given) whose SI value stays within [lo, hi]."""
    from .units import from_si, to_si  # noqa: PLC0415

    if not unit:
        v = float(si)
        if lo is not None and v < lo:
            v = lo
        if hi is not None and v > hi:
            v = hi
        return v, v
    v = float(from_si(si, unit))
    for _ in range(8):
        back = to_si(v, unit)
        if lo is not None and back < lo:
            v = float(np.nextafter(v, np.inf))
        elif hi is not None and back > hi:
            v = float(np.nextafter(v, -np.inf))
        else:
            break
    return v, to_si(v, unit)


def _quantity_unit(spec) -> str | None:
    if isinstance(spec, str):
        parts = spec.strip().split(None, 1)
        return parts[1] if len(parts) > 1 else None
    return None


def fitted_model_text(model: Model, note: str = "") -> str:
    """Model-file YAML of ``model`` with its current parameter values, in the original file's structure.

    The original file's parameters keep their form (``value`` with ``unit``,
    ``"number unit"`` strings, ``by_amplitude`` tables, bounds, ``vary``
    flags); only the values change. The text is validated with the model-file
    loader before it is returned.
    """
    import yaml  # noqa: PLC0415

    from .schema import load_network  # noqa: PLC0415
    from .units import parse_quantity  # noqa: PLC0415
    from .yamlio import load_yaml  # noqa: PLC0415

    path = Path(model.path)
    if model.path != "<python>" and path.is_file():
        data, _ = load_yaml(str(path))
    else:
        data = _network_to_data(model)
    raw_pars = data.setdefault("parameters", {})
    for name, p in model.parameters.items():
        spec = raw_pars.get(name)
        if p.is_table:
            if not isinstance(spec, dict) or "by_amplitude" not in spec:
                spec = {"unit": p.unit} if p.unit else {}
                spec.update({"min": p.min} if p.min is not None else {})
                spec.update({"max": p.max} if p.max is not None else {})
                raw_pars[name] = spec
                spec["by_amplitude"] = {}
                unit = None
            else:
                unit = spec.get("unit")
            old = spec.get("by_amplitude") or {}
            keymap = {}
            for key in old:
                try:
                    keymap[round(parse_quantity(key, expected="m"), 15)] = key
                except InputError:
                    pass
            table = {}
            for a, v in zip(p.table_amplitudes, p.table_values):
                key = keymap.get(round(float(a), 15), f"{a * 1e3:g} mm")
                table[key] = _format_value(v, unit, p.min, p.max)[0]
            spec["by_amplitude"] = table
            spec.pop("value", None)
            continue
        v = float(p.value)
        if isinstance(spec, dict):
            spec.pop("by_amplitude", None)
            unit = spec.get("unit")
            if unit is None and isinstance(spec.get("value"), str):
                qu = _quantity_unit(spec["value"])
                if qu:
                    num, _ = _format_value(v, qu, p.min, p.max)
                    spec["value"] = f"{num!r} {qu}"
                    continue
            spec["value"] = _format_value(v, unit, p.min, p.max)[0]
        elif isinstance(spec, str) and _quantity_unit(spec):
            qu = _quantity_unit(spec)
            num, _ = _format_value(v, qu, p.min, p.max)
            raw_pars[name] = f"{num!r} {qu}"
        else:
            raw_pars[name] = float(v)
    header = "# Written by bushframe fit" + (f": {note}" if note else "") + "\n"
    header += f"# from {model.path}\n" if model.path != "<python>" else ""
    text = header + yaml.safe_dump(data, sort_keys=False, allow_unicode=True, default_flow_style=None, width=110)
    load_network(path if model.path != "<python>" else Path("fitted.yaml"), text=text)  # must load as is
    return text


def _network_to_data(model: Model) -> dict:
    net = model.network
    els = []
    for el in net.elements:
        d = {"name": el.name, "type": el.type_name}
        d.update({g: list(pair) for g, pair in el.ports.items()})
        d.update({k: (b if isinstance(b, str) else float(b)) for k, b in el.bindings.items()})
        els.append(d)
    pars = {}
    for name, p in net.parameters.items():
        spec = {}
        if p.is_table:
            spec["by_amplitude"] = {f"{a * 1e3:g} mm": float(v) for a, v in zip(p.table_amplitudes, p.table_values)}
        else:
            spec["value"] = float(p.value)
        if p.min is not None:
            spec["min"] = float(p.min)
        if p.max is not None:
            spec["max"] = float(p.max)
        if p.vary:
            spec["vary"] = True
        if p.description:
            spec["description"] = p.description
        pars[name] = spec
    solver = {k: v for k, v in net.options.get("solver", {}).items() if v is not None}
    return {"bushframe": 1, "name": net.name, "description": net.description,
            "pressure_datum": net.options.get("pressure_datum", "gauge"), "parameters": pars,
            "network": els, "excitation": {"node": net.excitation}, "solver": solver}


def fit_figure(results: list, title: str | None = None, labels: list[str] | None = None,
               styles: list[str] | None = None):
    """|K| [N/mm] and loss angle [deg] of fitted models against the data: one column per amplitude.

    Parameters
    ----------
    results : list of FitResult
        Curves to draw; each at its own points. A per-amplitude fit is given
        as the list of its per-amplitude results.
    """
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    amps = sorted({a for r in results for a in r.rms})
    n = len(amps)
    fig, axes = plt.subplots(2, n, figsize=(3.6 * n + 0.8, 6.2), squeeze=False, sharex=True)
    labels = labels or [f"model {r.model.name}" for r in results]
    styles = styles or ["-"] * len(results)
    for c, a in enumerate(amps):
        ax1, ax2 = axes[0, c], axes[1, c]
        drawn_meas = False
        for r, lab, sty in zip(results, labels, styles):
            sel = np.isclose(r.amplitude_m, a, rtol=1e-9, atol=0)
            if not sel.any():
                continue
            o = np.argsort(r.frequency_hz[sel])
            f = r.frequency_hz[sel][o]
            K = r.K_model[sel][o]
            ok = r.converged[sel][o]
            Kp = np.where(ok, K, np.nan)
            if not drawn_meas:
                Kd = r.K_meas[sel][o]
                ax1.plot(f, np.abs(Kd) / 1e3, "x", color="k", ms=4, label="measurement")
                ax2.plot(f, np.degrees(np.angle(Kd)), "x", color="k", ms=4)
                drawn_meas = True
            rms = r.rms.get(a)
            ax1.plot(f, np.abs(Kp) / 1e3, sty, lw=1.4,
                     label=f"{lab}" + (f" (eps {100 * rms:.2f} %)" if rms is not None else ""))
            ax2.plot(f, np.degrees(np.angle(Kp)), sty, lw=1.4)
        ax1.set_title(f"({chr(97 + c)}) {a * 1e3:g} mm peak-to-peak")
        ax1.set_ylabel("|K| [N/mm]")
        ax2.set_ylabel("loss angle [deg]")
        ax2.set_xlabel("frequency [Hz]")
        for ax in (ax1, ax2):
            ax.grid(True, alpha=0.3)
        ax1.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def fit_figure_png(results: list, title: str | None = None, labels=None, styles=None) -> bytes:
    """:func:`fit_figure` as PNG bytes."""
    import io  # noqa: PLC0415

    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig = fit_figure(results, title, labels, styles)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def write_fit(result: FitResult | PerAmplitudeFit, out_dir, *, plot: bool = True,
              extra: dict | None = None) -> dict[str, Path]:
    """Write ``fit.json``, the fitted model file(s) and ``fit.png`` into ``out_dir``, atomically.

    A joint fit writes ``fitted.yaml``; a per-amplitude fit writes one file
    per amplitude, ``fitted-0.1mm.yaml`` etc.

    Returns
    -------
    dict of str to Path
        ``json``, ``png`` and ``yaml`` (joint) or ``yaml@<amplitude>`` paths.
    """
    import sys  # noqa: PLC0415

    from . import __version__  # noqa: PLC0415
    from .output import atomic_write  # noqa: PLC0415

    out = Path(out_dir)
    paths: dict[str, Path] = {}
    rec = result.record()
    rec = {"bushframe_version": __version__, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "command": sys.argv, **rec, **(jsonable(extra) if extra else {})}
    if isinstance(result, PerAmplitudeFit):
        parts = list(result.results.items())
        for a, r in parts:
            p = out / f"fitted-{amplitude_key(a)}.yaml"
            atomic_write(p, fitted_model_text(r.model, _note(r, a)))
            paths[f"yaml@{amplitude_key(a)}"] = p
        rec["fitted_files"] = {amplitude_key(a): f"fitted-{amplitude_key(a)}.yaml" for a, _ in parts}
        curves = [r for _, r in parts]
        name = result.model_name
    else:
        p = out / "fitted.yaml"
        atomic_write(p, fitted_model_text(result.model, _note(result)))
        paths["yaml"] = p
        rec["fitted_files"] = {"all": "fitted.yaml"}
        curves = [result]
        name = result.model.name
    paths["json"] = out / "fit.json"
    atomic_write(paths["json"], json.dumps(rec, indent=1, allow_nan=False) + "\n")
    if plot:
        paths["png"] = out / "fit.png"
        per = isinstance(result, PerAmplitudeFit)
        title = f"Model {name} fitted {'per amplitude' if per else 'jointly'} ({curves[0].method})"
        if per:
            # one merged curve set: each amplitude from its own fit
            atomic_write(paths["png"], fit_figure_png([_merge(curves)], title=title,
                                                      labels=[f"model {name} (fit per amplitude)"]))
        else:
            atomic_write(paths["png"], fit_figure_png(curves, title=title, labels=[f"model {name} (fit)"]))
    return paths


def _merge(parts: list[FitResult]) -> FitResult:
    """Concatenate per-amplitude results into one for plotting."""
    first = parts[0]
    cat = lambda attr: np.concatenate([getattr(p, attr) for p in parts])  # noqa: E731
    rms = {}
    for p in parts:
        rms.update(p.rms)
    return replace(first, amplitude_m=cat("amplitude_m"), frequency_hz=cat("frequency_hz"), K_meas=cat("K_meas"),
                   K_model=cat("K_model"), converged=cat("converged"), reason=cat("reason"), rms=rms)


def _note(r: FitResult, a: float | None = None) -> str:
    eps = ", ".join(f"{amplitude_key(k)} {100 * v:.2f} %" for k, v in r.rms.items() if v is not None)
    where = f" at {amplitude_key(a)}" if a is not None else ""
    return f"model {r.model.name}{where} to {Path(r.data_source).name or 'data'} ({r.method}); RMS error {eps}"
