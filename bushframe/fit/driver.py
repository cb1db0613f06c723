"""The fit: argument checks, point selection, the least-squares run and its result."""
from __future__ import annotations

import time
import warnings
from dataclasses import replace

import numpy as np

from ..errors import InputError
from ..model import Model
from ..parameters import amplitude_key
from ..solvers import get_solver
from .evaluator import Evaluator, default_method, default_settings
from .problem import _Problem, _scaling, _table_weights, _used_parameters, resolve_vary
from .result import (FitParameter, FitResult, PerAmplitudeFit, _distinct, _uncertainty, rms_by_amplitude,
                     static_stiffness)

__all__ = ["fit"]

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
    _check_method(method, final_jacobian)
    free = _free_parameters(model, vary)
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


def _fit_one(model, data, free, method, settings, max_nfev, K0, diff_step, rcond, final_jacobian,
             xtol, ftol, progress, warm_start: bool = True) -> FitResult:
    """One least-squares fit of the entries ``free`` to all points of ``data`` (see :func:`fit`)."""
    t0 = time.perf_counter()
    notes: list[str] = []
    amp, freq, Km = np.asarray(data.amplitude_pp_m), np.asarray(data.frequency_hz), np.asarray(data.K)
    keys = _fitted_keys(model, data, free, method, amp, notes)
    scl, more = _scaling(model, keys)
    notes += more
    ev = Evaluator(model, amp, freq, method, settings)
    h_lm, h_final = _diff_steps(method, warm_start, diff_step)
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
    _check_start(model, data, method, prob.cache)
    K_start = prob.cache[2].copy()
    rms_start = rms_by_amplitude(amp, K_start, Km, K0)
    if max_nfev is None:
        max_nfev = 100 * (len(keys) + 1) if method == "tf" else 100
    finite_bounds = np.isfinite(lo_u).any() or np.isfinite(hi_u).any()
    solver = "trf" if finite_bounds or r0.size < len(keys) else "lm"
    opt = _least_squares(prob, u0, solver, max_nfev, xtol, ftol)
    u = opt.x
    r = prob.fun(u)
    _, _, K_fit, ok_fit, reason_fit, pmin_fit = prob.cache
    x = scl.to_x(u)
    # snap values that round-off pushed outside the bounds
    x = np.clip(x, scl.lo, scl.hi)
    # uncertainty from a central-difference Jacobian at the solution
    if final_jacobian == "central" or opt.jac is None:
        J_final = prob.jac(u, central=True, h=h_final)
    else:
        J_final = np.asarray(opt.jac)
    at_bound = _at_bounds(u, lo_u, hi_u)
    rcond_used = rcond if rcond is not None else _RCOND[method]
    stderr, corr, svals, combos, ident = _uncertainty(J_final, r, u, scl, at_bound, rcond_used, ok_fit)
    fitted_values = dict(zip(keys, x))
    fitted = model.with_values(fitted_values, origin="fit")
    params = _fit_parameters(model, keys, scl, x, stderr, at_bound, ident)
    notes += _bound_notes(keys, x, at_bound)
    notes += _cavitation_notes(model, amp, ok_fit, pmin_fit)
    n_bad = int(np.sum(~ok_fit))
    success = bool(opt.success) and n_bad == 0
    message = str(opt.message)
    if n_bad:
        message += f"; {n_bad} model point(s) did not converge at the solution"
    dof = max(r.size - int(np.sum(ident & np.array([b is None for b in at_bound]))), 1)
    fit_settings = {"solver": solver, "max_nfev": max_nfev, "xtol": xtol, "ftol": ftol, "diff_step": h_lm,
                    "final_diff_step": h_final, "rcond": rcond_used, "free": keys}
    fit_settings.update(_solver_settings_record(method, settings, prob, ev))
    fit_settings["final_jacobian"] = final_jacobian
    return FitResult(
        model=fitted, start_model=model, method=method, parameters=params, correlation=corr,
        rms=rms_by_amplitude(amp, K_fit, Km, K0, ok_fit), rms_start=rms_start, K0=K0,
        amplitude_m=amp.copy(), frequency_hz=freq.copy(), K_meas=Km.copy(), K_model=np.where(ok_fit, K_fit, 0),
        converged=ok_fit.copy(), reason=np.asarray(reason_fit, dtype=object).copy(),
        iterations=int(opt.njev or 0), nfev=int(opt.nfev), n_model_evals=ev.n_sets, n_batches=ev.n_batches,
        elapsed_s=time.perf_counter() - t0, success=success, message=message,
        cost=0.5 * float(np.sum(np.where(np.concatenate([ok_fit] * 2), r, 0.0) ** 2)),
        residual_std=float(np.sqrt(np.sum(r[np.concatenate([ok_fit] * 2)] ** 2) / dof)),
        singular_values=svals, non_identifiable=combos,
        notes=notes, settings=fit_settings, data_source=str(getattr(data, "source", "")),
        min_pressure_pa=np.asarray(pmin_fit, dtype=float).copy())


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


def _least_squares(prob: _Problem, u0: np.ndarray, solver: str, max_nfev: int, xtol: float, ftol: float):
    """``scipy.optimize.least_squares`` on ``prob`` from ``u0`` (bounds with ``trf`` only)."""
    from scipy.optimize import least_squares  # noqa: PLC0415

    lo_u, hi_u = prob.lo, prob.hi
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return least_squares(prob.fun, u0, jac=prob.jac,
                             bounds=(lo_u, hi_u) if solver == "trf" else (-np.inf, np.inf),
                             method=solver, x_scale=1.0, max_nfev=max_nfev, xtol=xtol, ftol=ftol, gtol=1e-12)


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


def _fit_parameters(model, keys, scl, x, stderr, at_bound, ident) -> dict[str, FitParameter]:
    """The :class:`FitParameter` of every free entry key, in fit order."""
    params = {}
    for j, k in enumerate(keys):
        e = next(e for e in model.parameters.entries() if e.key == k)
        params[k] = FitParameter(k, e.unit, float(scl.x0[j]), float(x[j]), stderr[j],
                                 None if not np.isfinite(scl.lo[j]) else float(scl.lo[j]),
                                 None if not np.isfinite(scl.hi[j]) else float(scl.hi[j]),
                                 "log" if scl.log[j] else "linear", at_bound[j], bool(ident[j]))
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


def _solver_settings_record(method: str, settings, prob: _Problem, ev: Evaluator) -> dict:
    """The rk4gl or hb settings (and hb's warm-start counts) for :attr:`FitResult.settings`."""
    record: dict = {}
    if method == "rk4gl":
        record.update(points_per_period=settings.points_per_period, max_periods=settings.max_periods,
                      tolerance=settings.tolerance, history=settings.history)
    elif method != "tf" and settings is not None:
        record[f"{method}_settings"] = settings.as_dict()
    if ev.warm_solver is not None:
        record["warm_start_jacobian"] = prob.warm
        record["warm_start_rows"] = ev.n_warm
        record["warm_start_fallbacks"] = ev.n_warm_fallback
    return record
