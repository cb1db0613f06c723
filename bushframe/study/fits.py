"""The study's fits: models I and II per amplitude, III, IV-1 and IV-2 jointly, and the IV-0 check.

Each step reuses :mod:`bushframe.fit`, writes the fit to ``OUT/fits/<model>/``
and records its RMS errors and wall time in the :class:`StudyRun`.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..fit import Evaluator, FitResult, PerAmplitudeFit, fit, rms_by_amplitude, write_fit
from ..model import Model
from ..parameters import amplitude_key
from .options import StudyRun

__all__ = ["thin", "fit_linear_models", "fit_jointly", "check_iv0", "iv1_start", "iv2_start"]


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
def _best_per_amplitude(model: Model, data, vary, max_nfev, log) -> PerAmplitudeFit:
    """Per-amplitude fits, each started from the model file and from the previous amplitude's solution."""
    t0 = time.perf_counter()
    results = {}
    prev: FitResult | None = None
    for a in data.amplitudes():
        da = data.at_amplitude(a)
        cands = [fit(model, da, vary=vary, method="tf", max_nfev=max_nfev)]
        if prev is not None:
            start = model.with_values(prev.values, origin="previous amplitude")
            cands.append(fit(start, da, vary=vary, method="tf", max_nfev=max_nfev))
        best = min(cands, key=lambda r: r.cost)
        best.start_model = model
        results[float(a)] = best
        prev = best
        log(f"  {model.name} at {a * 1e3:g} mm: RMS {100 * best.rms[float(a)]:.2f} % "
            f"({best.iterations} iterations)")
    return PerAmplitudeFit(results, time.perf_counter() - t0)


def fit_linear_models(run: StudyRun) -> None:
    """Models I and II fitted per amplitude by their transfer function, ``opts.hold_linear`` held."""
    t0 = time.perf_counter()
    for name in ("I", "II"):
        vary = _free_without(run.models[name], run.opts.hold_linear)
        run.fits[name] = _best_per_amplitude(run.models[name], run.data, vary, run.opts.linear_max_nfev, run.log)
        write_fit(run.fits[name], run.out / "fits" / name)
        run.rms[name] = run.fits[name].rms
    run.timings["I, II (per amplitude, tf)"] = time.perf_counter() - t0


# ----------------------------------------------------------------------------- 2. nonlinear III, IV-0, IV-1, IV-2
def fit_jointly(run: StudyRun, name: str, start: Model) -> FitResult:
    """Fit nonlinear model ``name`` from ``start`` to all amplitudes at once; logs the best cost per iteration."""
    t0 = time.perf_counter()
    run.log(f"fitting {name} jointly ({run.method}) ...")
    best_cost = [None]

    def progress(e):
        """The best cost so far, once per LM iteration (at each Jacobian)."""
        if e.get("event") == "residual":
            best_cost[0] = e["cost"] if best_cost[0] is None else min(best_cost[0], e["cost"])
        elif e.get("event") == "jacobian" and best_cost[0] is not None:
            run.log(f"  {name}: iteration {e['njev']}, best cost {best_cost[0]:.5g}")

    nonlinear_vary = run.opts.nonlinear_vary or {}
    r = fit(start, run.data, vary=nonlinear_vary.get(name), method=run.method, settings=run.settings,
            max_nfev=run.opts.nonlinear_max_nfev, final_jacobian=run.opts.final_jacobian, progress=progress)
    r.start_model = run.models[name]
    write_fit(r, run.out / "fits" / name)
    run.timings[f"{name} (joint fit, {run.method})"] = time.perf_counter() - t0
    run.log(f"  {name}: RMS " + ", ".join(f"{amplitude_key(a)} {pct(v)}" for a, v in r.rms.items())
            + f" ({r.iterations} iterations, {r.elapsed_s:.1f} s)")
    run.fits[name] = r
    run.rms[name] = r.rms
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


def iv1_start(run: StudyRun) -> Model:
    """IV-1 started from III's fitted values (when they lie within IV-1's bounds)."""
    fitted_iii = run.fits["III"].model
    values = (_shared_values(fitted_iii, run.models["IV-1"]) if _in_bounds(fitted_iii, run.models["IV-1"])
              else {})
    return run.models["IV-1"].with_values(values, origin="model III fit")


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
