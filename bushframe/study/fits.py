"""The study's fits: models I and II per amplitude, III, IV-1 and IV-2 jointly, and the IV-0 check.

Each step reuses :mod:`bushframe.fit`, writes the fit to ``OUT/fits/<model>/``
and records its RMS errors and wall time in the :class:`StudyRun`.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..fit import Evaluator, FitResult, cross_validate, fit, rms_by_amplitude, write_fit
from ..model import Model
from ..parameters import amplitude_key
from .options import StudyRun

__all__ = ["thin", "fit_linear_models", "fit_jointly", "check_iv0", "iv1_starts", "iv2_start"]


def thin(data, stride: int):
    """Every ``stride``-th frequency of each amplitude."""
    if stride <= 1:
        return data
    keep = np.zeros(len(data), dtype=bool)
    for a in data.amplitudes():
        idx = np.flatnonzero(np.isclose(data.amplitude_pp_m, a, rtol=1e-9, atol=0))
        idx = idx[np.argsort(data.frequency_hz[idx])]
        keep[idx[::stride]] = True
    return replace(data, amplitude_pp_m=data.amplitude_pp_m[keep], frequency_hz=data.frequency_hz[keep],
                   K=data.K[keep])


def pct(v) -> str:
    """An RMS error as a percentage, ``-`` when there is none."""
    return "-" if v is None else f"{100 * v:.2f} %"


def _free_without(model: Model, held) -> list[str]:
    return [e.key for e in model.parameters.entries() if e.vary and e.name not in held]


def _shared_values(src: Model, dst: Model) -> dict[str, float]:
    """Scalar values of ``src`` for the parameters ``dst`` also has (by name)."""
    out = {}
    for name, p in src.parameters.items():
        if name in dst.parameters and not p.is_table and not dst.parameters[name].is_table:
            out[name] = float(p.value)
    return out


def _in_bounds(src: Model, dst: Model) -> bool:
    """Whether every value ``dst`` would take from ``src`` lies within ``dst``'s bounds."""
    for k, v in _shared_values(src, dst).items():
        p = dst.parameters[k]
        if (p.min is not None and v < p.min) or (p.max is not None and v > p.max):
            return False
    return True


# ----------------------------------------------------------------------------- 1. quasi-linear I, II
def fit_linear_models(run: StudyRun) -> None:
    """Models I and II fitted per amplitude by their transfer function, ``opts.hold_linear`` held.

    The same fit as ``bushframe fit --per-amplitude``: a multi-start per amplitude (the file values,
    the previous amplitude's solution, quasi-random starts) with the static stiffness as a datum.
    """
    t0 = time.perf_counter()
    for name in ("I", "II"):
        vary = _free_without(run.models[name], run.opts.hold_linear)
        res = fit(run.models[name], run.data, vary=vary, method="tf", per_amplitude=True,
                  max_nfev=run.opts.linear_max_nfev)
        for a, r in res.results.items():
            run.log(f"  {name} at {a * 1e3:g} mm: RMS {100 * r.rms[a]:.2f} % ({r.iterations} iterations)")
        run.fits[name] = res
        write_fit(res, run.out / "fits" / name)
        run.rms[name] = res.rms
    run.timings["I, II (per amplitude, tf)"] = time.perf_counter() - t0


# ----------------------------------------------------------------------------- 2. nonlinear III, IV-0, IV-1, IV-2
def fit_jointly(run: StudyRun, name: str, start_model: Model, extra_starts=(), **option_changes) -> FitResult:
    """Fit nonlinear model ``name`` from ``start_model`` to all amplitudes at once (the fitter's own starts, with
    ``extra_starts`` as more candidates, ``option_changes`` of its :class:`~bushframe.fit.FitOptions`);
    logs the stages, then cross-validates when asked."""
    t0 = time.perf_counter()
    run.log(f"fitting {name} jointly ({run.method}) ...")
    nonlinear_vary = run.opts.nonlinear_vary or {}
    r = fit(start_model, run.data, vary=nonlinear_vary.get(name), method=run.method, settings=run.settings,
            max_nfev=run.opts.nonlinear_max_nfev, final_jacobian=run.opts.final_jacobian,
            log=run.log, options=run.opts.fit_options.replace(extra_starts=list(extra_starts), **option_changes))
    r.start_model = run.models[name]
    run.timings[f"{name} (joint fit, {run.method})"] = time.perf_counter() - t0
    run.log(f"  {name}: RMS " + ", ".join(f"{amplitude_key(a)} {pct(v)}" for a, v in r.rms.items())
            + f" ({r.iterations} iterations, {r.elapsed_s:.1f} s)")
    run.fits[name] = r
    run.rms[name] = r.rms
    cv = None
    if run.opts.cross_validate:
        t1 = time.perf_counter()
        cv = cross_validate(start_model, run.data, full_fit=r, method=run.method, settings=run.settings,
                            max_nfev=run.opts.cv_max_nfev, final_jacobian=run.opts.final_jacobian,
                            options=run.opts.fit_options, workers=run.opts.cv_workers, log=run.log)
        run.cv[name] = cv
        run.timings[f"{name} cross-validation (4 folds)"] = time.perf_counter() - t1
    write_fit(r, run.out / "fits" / name, cross_validation=cv)
    return r


def check_iv0(run: StudyRun) -> np.ndarray:
    """IV-0 evaluated with III's fitted parameters (a verification, no fit).

    Records IV-0's RMS errors and :attr:`StudyRun.iv0_deviation`; returns
    IV-0's K at the study's points (NaN where it did not converge).
    """
    t0 = time.perf_counter()
    fit_iii = run.fits["III"]
    iv0 = run.models["IV-0"].with_values(_shared_values(fit_iii.model, run.models["IV-0"]), origin="model III fit")
    evaluator = Evaluator(iv0, run.data.amplitude_pp_m, run.data.frequency_hz, run.method, run.settings)
    batch = evaluator.evaluate([{}])
    K_iv0, ok_iv0 = batch.K[0], batch.ok[0]
    run.rms["IV-0"] = rms_by_amplitude(run.data.amplitude_pp_m, K_iv0, run.data.K, run.K0, ok_iv0)
    both = ok_iv0 & fit_iii.converged
    run.iv0_deviation = (float(np.max(np.abs(K_iv0[both] - fit_iii.K_model[both]) / np.abs(fit_iii.K_model[both])))
                         if both.any() else None)
    run.timings["IV-0 (III parameters)"] = time.perf_counter() - t0
    return np.where(ok_iv0, K_iv0, np.nan)


def iv1_starts(run: StudyRun) -> list[dict]:
    """More candidate starts of IV-1: III's fitted values (when they lie within IV-1's bounds)."""
    fitted_iii = run.fits["III"].model
    return [_shared_values(fitted_iii, run.models["IV-1"])] if _in_bounds(fitted_iii, run.models["IV-1"]) else []


def iv2_start(run: StudyRun) -> Model:
    """IV-2 started from IV-1's fitted values, its ``A_x`` table filled with IV-1's scalar ``A_x``."""
    fitted_iv1 = run.fits["IV-1"].model
    iv2 = run.models["IV-2"]
    values = _shared_values(fitted_iv1, iv2)
    ax_iv1 = fitted_iv1.parameters["A_x"]
    if iv2.parameters["A_x"].is_table and not ax_iv1.is_table:
        for a in iv2.parameters["A_x"].table_amplitudes:
            values[f"A_x@{amplitude_key(a)}"] = float(ax_iv1.value)
    return iv2.with_values(values, origin="model IV-1 fit")
