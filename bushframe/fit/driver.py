"""The fit: argument checks, point selection, the stages of a fit and its result."""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..errors import InputError
from ..model import Model
from ..parameters import amplitude_key
from ..solvers import get_solver
from .evaluator import default_method, default_settings
from .identify import bound_warnings
from .options import FitOptions
from .priors import make_priors
from .problem import _Problem, _scaling, _table_weights, _used_parameters, resolve_vary
from .result import (FitParameter, FitResult, PerAmplitudeFit, _distinct, _uncertainty, rms_by_amplitude,
                     static_stiffness)
from .stages import FitRun
from .starts import thin
from .static import StaticTerm

__all__ = ["fit", "Normalisation"]

#: Finite-difference steps in scaled units (relative): (LM Jacobian, final central Jacobian), for
#: ``jacobian="fd"`` and solvers without sensitivities.
#:
#: hb: the perturbed sets are warm-started on the base point's discretisation (H, M) (see
#: :meth:`_Problem.jac`), so a difference no longer jumps where a cold solve would settle on
#: another (H, M) (a jump of up to ~k_tol in K, divided by the step; this is why cold
#: differences needed the large step 2e-3). What remains is the truncation error, measured on
#: IV-1 (k_r, eta_c, mu_c, xi_R; 0.1 and 2 mm x 50 frequencies) against central differences of
#: the same discretisation: about 0.4 h per column (8e-4 at h = 2e-3, 2e-4 at 5e-4, 4e-5 at
#: 1e-4), so the LM step is 5e-4. The final central Jacobian (uncertainty only) keeps 1e-2.
_DIFF_STEPS = {"tf": (1e-6, 1e-4), "hb": (5e-4, 1e-2), "rk4gl": (1e-3, 1e-2)}
#: hb without warm starts (``fit(..., warm_start=False)``): the former steps, large against the jumps.
_DIFF_STEPS_HB_COLD = (2e-3, 1e-2)
#: Relative singular value below which a direction counts as non-identifiable [-].
_RCOND = {"tf": 1e-6, "hb": 1e-4, "rk4gl": 1e-4}


class Normalisation:
    """The ``K0`` of a fit: the value that normalises eq. (13) and, when measured, the static datum.

    Attributes
    ----------
    K0 : float
        Normalising static stiffness [N/m].
    measured : float or None
        The measured static stiffness [N/m] (None when the data give none).
    source : str
        ``K0=`` argument, data set, or the start model's K(0).
    """

    def __init__(self, model: Model, data, K0: float | None):
        if K0 is not None:
            self.K0, self.measured, self.source = float(K0), float(K0), "given (--k0)"
        elif getattr(data, "K0", None):
            self.K0, self.measured, self.source = float(data.K0), float(data.K0), "data set"
        else:
            self.K0 = static_stiffness(model)
            self.measured = None
            self.source = "start model's K(0)"

    def note(self) -> str | None:
        if self.measured is not None:
            return None
        return (f"K0 = {self.K0:.6g} N/m normalises the RMS error (eq. 13): the start model's static stiffness "
                f"K(0), held fixed during the fit, because the data give no K0 (add '# K0: ... N/m' to the CSV, "
                f"a <name>.meta.yaml sidecar or --k0)")


def fit(model: Model, data, *, vary=None, per_amplitude: bool = False, method: str | None = None,
        settings=None, max_nfev: int | None = None, K0: float | None = None, amplitudes=None,
        diff_step: float | None = None, rcond: float | None = None, final_jacobian: str = "central",
        xtol: float | None = None, ftol: float | None = None, progress=None, warm_start: bool = True,
        options: FitOptions | None = None, log=None, **option_changes) -> FitResult | PerAmplitudeFit:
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
    method : str, optional
        Evaluation method (an installed solver: tf, rk4gl, hb, ...); default :func:`default_method`.
    settings : SolverSettings, optional
        Settings of that solver; default :func:`default_settings`.
    max_nfev : int, optional
        Most residual evaluations of the polish on all points (default 100 x (n + 1) for tf, 100
        for the others); the multi-start's short fits have their own small budget.
    K0 : float, optional
        Measured static stiffness [N/m]; default the data set's. It normalises the residual and the
        RMS error and (``options.static``) is a datum at 0 Hz. Without one the start model's K(0)
        normalises (a note says so).
    amplitudes : list of float, optional
        Fit only the points at these amplitudes [m].
    diff_step : float, optional
        Finite-difference step in scaled units (finite-difference Jacobians).
    rcond : float, optional
        Relative singular value below which a direction is non-identifiable.
    final_jacobian : {"central", "last"}
        Finite-difference Jacobians: the Jacobian of the uncertainty analysis, a central one at the
        solution or the last LM one (with solver sensitivities: the solver's at the solution).
    xtol, ftol : float, optional
        Termination tolerances of ``scipy.optimize.least_squares``; default 1e-10 for tf, 1e-8 else.
    progress : callable, optional
        Called with a dict after each residual or Jacobian evaluation.
    warm_start : bool
        hb, finite-difference Jacobians: perturbed sets warm-started from the base state.
    options : FitOptions, optional
        Jacobian, starts, static datum, identifiability, priors (default :class:`FitOptions`;
        :meth:`FitOptions.legacy` is the fitter before solver sensitivities).
    log : callable, optional
        One line per stage of the fit.
    **option_changes
        Fields of :class:`FitOptions` to change (``static=False``, ``start="file"``, ...).

    Returns
    -------
    FitResult or PerAmplitudeFit

    Raises
    ------
    InputError
        Unknown free parameter, a free parameter that cannot be scaled, data the model cannot
        evaluate at the start values, too few points, a bad prior.
    """
    opts = (options or FitOptions()).replace(**option_changes) if option_changes else (options or FitOptions())
    method = method or default_method(model)
    _check_method(method, final_jacobian)
    free = _free_parameters(model, vary)
    if amplitudes is not None:
        data = _select_amplitudes(data, amplitudes)
    norm = Normalisation(model, data, K0)
    settings = settings if settings is not None else default_settings(model, method, opts.jacobian != "fd")
    _check_settings(method, settings)
    tol = 1e-10 if method == "tf" else 1e-8
    ctl = {"max_nfev": max_nfev, "diff_step": diff_step, "rcond": rcond, "final_jacobian": final_jacobian,
           "xtol": tol if xtol is None else xtol, "ftol": tol if ftol is None else ftol, "progress": progress,
           "warm_start": warm_start, "log": log or (lambda msg: None)}
    if per_amplitude:
        t0 = time.perf_counter()
        results = {}
        prev = None
        for a in data.amplitudes():
            extra = list(opts.extra_starts) + ([prev.values] if prev is not None else [])
            res = _fit_one(model, data.at_amplitude(a), free, method, settings,
                           opts.replace(extra_starts=extra, static=opts.uses_static(True)), norm, ctl)
            results[float(a)] = prev = res
        return PerAmplitudeFit(results, time.perf_counter() - t0)
    return _fit_one(model, data, free, method, settings, opts.replace(static=opts.uses_static(False)), norm, ctl)


def _check_method(method: str, final_jacobian: str) -> None:
    """Raise on an unknown final Jacobian or method, or on ``hb`` when it cannot be imported."""
    if final_jacobian not in ("central", "last"):
        raise ValueError(f"final_jacobian must be 'central' or 'last', got {final_jacobian!r}")
    get_solver(method)   # InputError naming the installed solvers, PluginError if it does not load


def _free_parameters(model: Model, vary) -> list[str]:
    """Entry keys of the free parameters (:func:`resolve_vary`), each used by some element."""
    free = resolve_vary(model, vary)
    unused = [k for k in free if k.partition("@")[0] not in _used_parameters(model)]
    if unused:
        raise InputError(f"free parameter(s) {', '.join(unused)} are not used by any element of model "
                         f"{model.name!r}: the data cannot determine them", file=model.path,
                         hint="remove them from --vary (or set 'vary: false')")
    return free


def _check_settings(method, settings) -> None:
    if settings is None:
        return
    want = get_solver(method).Settings
    if not isinstance(settings, want):
        raise TypeError(f"method {method!r} takes {want.__name__}, got {type(settings).__name__}")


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


def _fit_one(model, data, free, method, settings, opts: FitOptions, norm: Normalisation, ctl: dict) -> FitResult:
    """One fit of the entries ``free`` to all points of ``data``: start, polish, weak combinations, result."""
    t0 = time.perf_counter()
    notes: list[str] = []
    amp, Km = np.asarray(data.amplitude_pp_m), np.asarray(data.K)
    keys = _fitted_keys(model, data, free, method, amp, notes)
    scl, more = _scaling(model, keys)
    notes += more + ([norm.note()] if norm.note() else [])
    static = _static_term(model, data, keys, norm, opts)
    priors = [p.bind(scl) for p in make_priors(opts.priors, model)]
    h_lm, h_final = _diff_steps(method, ctl["warm_start"], ctl["diff_step"])
    run = FitRun(model, data, keys, scl, method, settings, _iterate_settings(method, settings, opts), norm.K0,
                 static, priors, opts, h_lm, ctl["progress"], ctl["log"], ctl["warm_start"])
    prob = run.problem()
    if opts.jacobian != "fd" and prob.jacobian == "fd":
        notes.append(f"solver {method!r} computes no sensitivities (Capability.SENSITIVITIES): the Jacobian "
                     "is batched finite differences of K, and the fit starts without a multi-start")
    lo_u, hi_u = prob.lo, prob.hi
    span = np.where(np.isfinite(hi_u - lo_u), hi_u - lo_u, 1.0)
    u0 = np.clip(np.zeros(len(keys)), lo_u + 1e-9 * span, hi_u - 1e-9 * span)
    prob.fun(u0, jacobian=False)
    _check_start(model, data, method, prob.cache)
    rms_start = rms_by_amplitude(amp, prob.cache[2], Km, norm.K0, prob.cache[3])
    u_start = _choose_start(run, prob, u0)
    max_nfev = ctl["max_nfev"] or (100 * (len(keys) + 1) if method == "tf" else 100)
    rcond_used = ctl["rcond"] if ctl["rcond"] is not None else _RCOND.get(method, 1e-4)
    u, opt = _polish_and_hold(run, prob, u_start, max_nfev, ctl["xtol"], ctl["ftol"], rcond_used)
    final, u = _final_resolution(run, prob, u, ctl["xtol"], ctl["ftol"])
    r = final.fun(u)
    J_final, final_how = _final_jacobian(run, final, u, opt, ctl["final_jacobian"], h_final,
                                         prob if final is not prob else None)
    prob = final
    return _result(run, prob, u, r, J_final, final_how, opt, rms_start, rcond_used, norm, notes, max_nfev,
                   (ctl["xtol"], ctl["ftol"], h_lm, h_final), t0)


#: Residual evaluations of one polish phase before the weak combinations are looked for (slow solvers).
_PHASE_NFEV = 25
#: The first polish phase of slow solvers uses every ``_PHASE_THIN``-th frequency.
_PHASE_THIN = 2


def _polish_and_hold(run: FitRun, prob: _Problem, u: np.ndarray, max_nfev: int, xtol: float, ftol: float,
                     rcond: float):
    """The fit on all points, in phases: after each, hold the weak combinations (``freeze``) and go on
    until LM converges with nothing new to hold or the budget ``max_nfev`` is spent.

    Slow solvers (hb with sensitivities) walk the first phase on every second frequency (half the
    cost of an evaluation, the same valley), then finish on all points.
    """
    freeze = run.opts.identifiability == "freeze"
    if freeze:
        # directions the data cannot determine at all: held before LM walks along them (the weakly
        # determined ones too with ``hold_at_start``)
        run.hold_once(prob, u, rcond, only_null=not run.opts.hold_at_start)
    phase = max_nfev if run.method == "tf" or not freeze else min(_PHASE_NFEV, max_nfev)
    used = 0
    opt, on_all = None, False
    if freeze and run.method != "tf" and prob.fixed and len(run.data) >= 4 * len(run.keys):
        half = run.problem(thin(run.data, max(2, int(len(run.data) / len(run.data.amplitudes()) / _PHASE_THIN))))
        u, opt, used = run.polish(half, u, phase, xtol, ftol, "fit on every second frequency")
        phase = max_nfev
    while used < max_nfev and run.free_mask().any():
        new = run.hold_once(prob, u, rcond) if freeze and opt is not None else []
        if on_all and not new and opt.status != 0:
            break
        u, opt, n = run.polish(prob, u, min(phase, max_nfev - used), xtol, ftol,
                               "refit on all points" if on_all else "fit on all points")
        used, on_all, phase = used + n, True, max_nfev
        if not freeze or n == 0:   # n == 0: LM found every point it asked for cached (no step left to take)
            break
    return u, opt


def _iterate_settings(method: str, settings, opts: FitOptions):
    """Solver settings of the LM iterations: hb with sensitivities at ``opts.iterate_k_tol`` (coarser), else ``settings``."""
    if (method == "hb" and opts.iterate_k_tol and opts.jacobian != "fd" and hasattr(settings, "k_tol")
            and opts.iterate_k_tol > settings.k_tol):
        return settings.replace(k_tol=float(opts.iterate_k_tol),
                                harmonics=min(int(settings.harmonics), int(opts.iterate_harmonics)))
    return settings


def _static_term(model, data, keys, norm: Normalisation, opts: FitOptions):
    """The static datum (None without a measured K0 or with ``static=False``)."""
    if not opts.uses_static(False) or norm.measured is None:
        return None
    n_amp = max(len(data.amplitudes()), 1)
    weight = opts.static_weight if opts.static_weight is not None else len(data) / n_amp
    return StaticTerm(model, keys, norm.measured, weight, norm.source)


def _choose_start(run: FitRun, prob: _Problem, u0: np.ndarray) -> np.ndarray:
    """The start of the polish: the file values, the staged start, or the best of a multi-start."""
    centre = u0
    labelled: list[tuple[str, np.ndarray]] = []
    if run.uses_staged():
        centre = run.small_signal_start(u0)
        labelled.append(("file", u0))
    scl = run.scl
    lo, hi = prob.lo, prob.hi
    for i, vals in enumerate(run.opts.extra_starts):
        x = np.array([float(vals.get(k, scl.x0[j])) for j, k in enumerate(run.keys)])
        with np.errstate(divide="ignore", invalid="ignore"):
            ue = np.nan_to_num(scl.to_u(np.clip(x, scl.lo, scl.hi)), nan=0.0, posinf=0.0, neginf=0.0)
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        labelled.append((f"given {i + 1}", np.clip(ue, lo + 1e-9 * span, hi - 1e-9 * span)))
    if run.uses_multistart():
        return run.best_start(centre, labelled)
    if labelled and run.opts.start != "file":
        cands = [centre] + [u for _, u in labelled]
        costs = [float(prob.fun(c) @ prob.fun(c)) for c in cands]
        return cands[int(np.argmin(costs))]
    return centre


def _final_resolution(run: FitRun, prob: _Problem, u: np.ndarray, xtol: float, ftol: float):
    """The solution at the final solver settings (hb: iterations at a coarser resolution).

    Repolished there when one Gauss-Newton step at the final resolution would
    move it by more than 0.1 standard error (its predicted cost decrease
    above 0.01 of the residual variance).
    """
    if run.iterate_settings is run.settings or not run.opts.final_resolution:
        return prob, u
    t0 = (time.perf_counter(), time.process_time())
    cost_it = 0.5 * float(prob.fun(u) @ prob.fun(u))
    final = run.problem(settings=run.settings)
    r = final.fun(u, jacobian=False)
    cost = 0.5 * float(r @ r)
    free = run.free_mask()
    # the iterations' Jacobian at u (the resolutions differ by about k_tol) with the final residual
    step = _gauss_newton_decrease(prob.jac(u), r, free)
    dof = max(int(np.sum(final.row_mask(final.cache[3]))) - int(free.sum()), 1)
    s2 = 2.0 * cost / dof
    run.log(f"  final resolution (k_tol {run.settings.k_tol:g}): cost {cost:.6g} (iterations: {cost_it:.6g}); "
            f"a Gauss-Newton step would gain {step:.3g} ({step / s2:.3g} residual variances)")
    run.stages.append({"stage": "final resolution", "elapsed_s": time.perf_counter() - t0[0],
                       "cpu_s": time.process_time() - t0[1], "cost": cost, "cost_iterations": cost_it,
                       "gauss_newton_gain": step})
    if step > 0.01 * s2 and free.any():
        u, _, _ = run.polish(final, u, 4, xtol, ftol, "polish at the final resolution")
        final.repolished = True
    return final, u


def _gauss_newton_decrease(J: np.ndarray, r: np.ndarray, free: np.ndarray) -> float:
    """Predicted cost decrease of one Gauss-Newton step over the entries ``free`` (inside the bounds or not)."""
    if not free.any():
        return 0.0
    J = J[:, free]
    g, *_ = np.linalg.lstsq(J, -r, rcond=1e-10)
    return float(0.5 * (r @ r - (r + J @ g) @ (r + J @ g)))


def _final_jacobian(run: FitRun, prob: _Problem, u, opt, final_jacobian: str, h_final: float, iterate=None):
    """The Jacobian of the uncertainty analysis and how it was made.

    With solver sensitivities and a solution not repolished at the final resolution: the
    iterations' Jacobian at the same point (``iterate``; it differs by about k_tol).
    """
    if prob.jacobian == "solver":
        if iterate is not None and not getattr(prob, "repolished", False):
            return iterate.jac(u), "solver sensitivities (iteration resolution)"
        return prob.jac(u), "solver sensitivities"
    if final_jacobian == "central" or opt is None or opt.jac is None:
        return prob.jac(u, central=True, h=h_final), "central differences"
    J = np.zeros((prob.fun(u).size, len(run.keys)))
    J[:, run.free_mask()] = np.asarray(opt.jac)
    return J, "last LM Jacobian"


def _result(run: FitRun, prob: _Problem, u, r, J_final, final_how, opt, rms_start, rcond_used, norm,
            notes, max_nfev, tols, t0) -> FitResult:
    """The :class:`FitResult` of a finished fit."""
    model, keys, scl, method = run.model, run.keys, run.scl, run.method
    data = run.data
    amp, freq, Km = np.asarray(data.amplitude_pp_m), np.asarray(data.frequency_hz), np.asarray(data.K)
    _, _, K_fit, ok_fit, reason_fit, pmin_fit = prob.cache
    x = np.clip(scl.to_x(u), scl.lo, scl.hi)
    held = run.free_mask() == 0
    at_bound = [None if h else b for h, b in zip(held, _at_bounds(u, prob.lo, prob.hi))]
    at_for_cov = ["held" if h else b for h, b in zip(held, at_bound)]
    rows = prob.row_mask(ok_fit)
    stderr, corr, svals, combos, ident = _uncertainty(J_final, r, u, scl, at_for_cov, rcond_used, rows)
    fitted = model.with_values(dict(zip(keys, x)), origin="fit")
    params = _fit_parameters(model, keys, scl, x, stderr, at_bound, ident, held)
    notes += _bound_notes(keys, x, at_bound) + list(run.held.values())
    notes += _cavitation_notes(model, amp, ok_fit, pmin_fit)
    warnings_ = bound_warnings(params, model, run.static is not None, _static_keys(run, J_final))
    n_bad = int(np.sum(~ok_fit))
    success = bool(opt is None or opt.success) and n_bad == 0
    message = str(opt.message) if opt is not None else "all parameters held"
    if n_bad:
        message += f"; {n_bad} model point(s) did not converge at the solution"
    n_free = int(np.sum(ident & np.array([b is None for b in at_for_cov])))
    dof = max(int(np.sum(rows)) - n_free, 1)
    xtol, ftol, h_lm, h_final = tols
    fit_settings = {"solver": getattr(opt, "solver", None), "max_nfev": max_nfev, "xtol": xtol, "ftol": ftol,
                    "diff_step": h_lm, "final_diff_step": h_final, "rcond": rcond_used, "free": keys,
                    "jacobian": prob.jacobian, "discretisation": "fixed" if prob.fixed else "resolve",
                    "final_jacobian": final_how, "options": run.opts.record()}
    fit_settings.update(_solver_settings_record(run, prob))
    n_sets, n_batches, _ = run.count()
    static_rec = run.static.record(_static_value(run, x)) if run.static is not None else None
    return FitResult(
        model=fitted, start_model=model, method=method, parameters=params, correlation=corr,
        rms=rms_by_amplitude(amp, K_fit, Km, norm.K0, ok_fit), rms_start=rms_start, K0=norm.K0,
        amplitude_m=amp.copy(), frequency_hz=freq.copy(), K_meas=Km.copy(), K_model=np.where(ok_fit, K_fit, 0),
        converged=ok_fit.copy(), reason=np.asarray(reason_fit, dtype=object).copy(),
        iterations=sum(p.njev for p in run.problems), nfev=sum(p.nfev for p in run.problems),
        n_model_evals=n_sets, n_batches=n_batches, elapsed_s=time.perf_counter() - t0, success=success,
        message=message, cost=0.5 * float(np.sum(np.where(rows, r, 0.0) ** 2)),
        residual_std=float(np.sqrt(np.sum(r[rows] ** 2) / dof)), singular_values=svals, non_identifiable=combos,
        notes=notes, settings=fit_settings, data_source=str(getattr(data, "source", "")),
        min_pressure_pa=np.asarray(pmin_fit, dtype=float).copy(), K0_source=norm.source, static=static_rec,
        held=dict(run.held), warnings=warnings_, priors=[p.record() for p in run.priors], stages=run.stages)


def _static_value(run: FitRun, x) -> float | None:
    K, _ = run.static.model_value(dict(zip(run.keys, x)))
    return float(K) if np.isfinite(K) else None


def _static_keys(run: FitRun, J_final) -> set:
    """Free entries that change the model's static stiffness K(0)."""
    term = run.static or StaticTerm(run.model, run.keys, run.K0, 1.0, "")
    _, dK = term.model_value(dict(zip(run.keys, run.scl.x0)), with_sensitivities=True)
    return {k for k in run.keys if abs(dK.get(k.partition("@")[0], 0.0)) > 0}


def _fitted_keys(model, data, free, method, amp, notes: list[str]) -> list[str]:
    """The free entries the fitted points depend on; notes on held entries and on tf for a nonlinear model."""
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
    return keys


def _diff_steps(method: str, warm_start: bool, diff_step: float | None) -> tuple[float, float]:
    """Finite-difference steps (LM Jacobian, final central Jacobian) in scaled units."""
    h_lm, h_final = (_DIFF_STEPS_HB_COLD if method == "hb" and not warm_start
                     else _DIFF_STEPS.get(method, _DIFF_STEPS["rk4gl"]))
    if diff_step is not None:
        h_lm, h_final = diff_step, max(diff_step, h_final)
    return h_lm, h_final


def _check_start(model, data, method: str, cache: tuple) -> None:
    """Raise when the model cannot be evaluated at some measured point with its start values."""
    amp, freq = np.asarray(data.amplitude_pp_m), np.asarray(data.frequency_hz)
    ok, reason = cache[3], cache[4]
    if not ok.all():
        bad = np.flatnonzero(~ok)
        where = "; ".join(f"{amp[i] * 1e3:g} mm {freq[i]:g} Hz: {reason[i]}" for i in bad[:5])
        raise InputError(f"model {model.name} cannot be evaluated ({method}) at {bad.size} of {amp.size} "
                         f"measured points with its start values: {where}" + (" ..." if bad.size > 5 else ""),
                         file=data.source or None,
                         hint="check the amplitudes/frequencies of the data, the start values, or the "
                              "solver settings (--method, --points-per-period, max periods)")


def _at_bounds(u: np.ndarray, lo_u: np.ndarray, hi_u: np.ndarray) -> list[str | None]:
    """Per free parameter: ``min`` or ``max`` when the solution ``u`` sits on that bound, else None."""
    at_bound = []
    for j in range(u.size):
        tol = 1e-3   # within 0.1 % (log scaling) or 0.1 % of |x0| of the bound
        if np.isfinite(lo_u[j]) and u[j] - lo_u[j] <= tol:
            at_bound.append("min")
        elif np.isfinite(hi_u[j]) and hi_u[j] - u[j] <= tol:
            at_bound.append("max")
        else:
            at_bound.append(None)
    return at_bound


def _fit_parameters(model, keys, scl, x, stderr, at_bound, ident, held) -> dict[str, FitParameter]:
    """The :class:`FitParameter` of every free entry key, in fit order."""
    params = {}
    for j, k in enumerate(keys):
        e = next(e for e in model.parameters.entries() if e.key == k)
        params[k] = FitParameter(k, e.unit, float(scl.x0[j]), float(x[j]), None if held[j] else stderr[j],
                                 None if not np.isfinite(scl.lo[j]) else float(scl.lo[j]),
                                 None if not np.isfinite(scl.hi[j]) else float(scl.hi[j]),
                                 "log" if scl.log[j] else "linear", at_bound[j],
                                 bool(ident[j]) and not held[j], bool(held[j]))
    return params


def _bound_notes(keys, x, at_bound) -> list[str]:
    """A note per free parameter that ended on a bound."""
    return [f"{k} ended on its {at_bound[j]} bound ({x[j]:.6g}); held there for the uncertainty"
            for j, k in enumerate(keys) if at_bound[j]]


def _cavitation_notes(model, amp, ok_fit, pmin_fit) -> list[str]:
    """A note when an absolute-pressure model falls below the vapour pressure at a fitted point."""
    vapour = model.vapour_pressure_pa
    if model.pressure_datum == "absolute" and np.any(ok_fit & (pmin_fit < vapour)):
        low = ok_fit & (pmin_fit < vapour)
        amps_low = ", ".join(amplitude_key(a) for a in _distinct(amp[low]))
        return [f"cavitation: at {int(low.sum())} fitted point(s) ({amps_low}) the chamber absolute pressure "
                f"falls below the vapour pressure {vapour / 1e3:g} kPa (lowest "
                f"{np.nanmin(pmin_fit[low]) / 1e3:.3g} kPa); the model has no cavitation"]
    return []


def _solver_settings_record(run: FitRun, prob: _Problem) -> dict:
    """The rk4gl or hb settings (and hb's warm-start counts) for :attr:`FitResult.settings`."""
    method, settings, ev = run.method, run.settings, prob.ev
    record: dict = {}
    if run.iterate_settings is not run.settings:
        record["iterate_settings"] = run.iterate_settings.as_dict()
    if method == "rk4gl":
        record.update(points_per_period=settings.points_per_period, max_periods=settings.max_periods,
                      tolerance=settings.tolerance, history=settings.history)
    elif method != "tf" and settings is not None:
        record[f"{method}_settings"] = settings.as_dict()
    if ev.warm_solver is not None:
        record["warm_start_jacobian"] = prob.warm
        record["warm_start_rows"] = sum(p.ev.n_warm for p in run.problems)
        record["warm_start_fallbacks"] = sum(p.ev.n_warm_fallback for p in run.problems)
    return record
