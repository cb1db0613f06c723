"""One candidate of a comparison: its fit, its cross-validation, its information criterion and warnings.

:func:`fit_candidate` fits the model file to the data with the fitter's
defaults, :func:`fold_jobs_of` makes its cross-validation folds (fits to all
amplitudes but one, :func:`bushframe.fit.crossval.run_fold`), and
:func:`finish_candidate` predicts the left-out amplitudes, writes
``<out>/<model name>/`` (``fitted.yaml``, ``fit.json`` with the
cross-validation, ``fit.png``, ``cv.png``) and returns a
:class:`CandidateResult`, small and picklable. Each is a task of
:mod:`bushframe.compare.schedule`, in a worker process or in this one.

Information criterion. With ``m`` real residuals (real and imaginary part
of every measured point, each ``(K_model - K_meas) / K0``), their sum of
squares ``RSS`` and ``k`` free parameters the fit determined (held ones
excluded), ``AIC = m ln(RSS / m) + 2 k`` and ``BIC = m ln(RSS / m) + k ln m``
(Gaussian residuals of one unknown variance; the static datum, when the fit
uses one, is not counted). Only differences between candidates on the same
data mean anything; lower is better.
"""
from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..parameters import amplitude_key

__all__ = ["CandidateJob", "CandidateResult", "finish_candidate", "fit_candidate", "fold_jobs_of", "information_criteria",
           "summarise_warnings"]


@dataclass
class CandidateJob:
    """What one candidate's evaluation needs (picklable).

    Attributes
    ----------
    path : str
        The model file (a variant with ``extends:`` too).
    data : MeasuredData
    out_dir : str
        The comparison's folder; the candidate writes ``out_dir/<model name>/``.
    fit_kwargs : dict
        Passed to :func:`bushframe.fit.fit` (``method``, ``K0``); empty: the fitter's defaults.
    plot : bool
        Write ``fit.png``.
    """

    path: str
    data: object
    out_dir: str
    fit_kwargs: dict = field(default_factory=dict)
    plot: bool = True


@dataclass
class CandidateResult:
    """A candidate's numbers for the ranking.

    Attributes
    ----------
    model : str
        The model's name (its folder under the output).
    path : str
        The model file given.
    method : str
        The solver the fit used.
    n_free, n_points : int
        Free parameters the fit determined (not held) and measured points.
    fit_rms : dict of float to float
        RMS error (eq. 13) of the fit to all amplitudes, per amplitude [m] -> [-].
    fit_rms_all : float
        The same over every point [-].
    cv_rms : dict of float to float or None
        Prediction RMS of each left-out amplitude [m] -> [-].
    cv_rms_mean : float or None
        Mean of ``cv_rms`` [-] (the ranking key; None if a fold failed).
    aic, bic : float
        Information criteria (module docstring).
    bound_hits : list of str
        ``key at min|max`` of the parameters the fit left on a bound.
    poorly_determined : list of str
        The fit's non-identifiable or poorly determined combinations.
    held : list of str
        Parameters the fit held, with why.
    warnings : list of str
        Physical warnings of the fitted model at the measured points (the solver's: cavitation,
        friction that never slides, ...), each with how many points show it.
    fit_warnings : list of str
        The fitter's own warnings, its cavitation note (the lowest pressure at the fitted points), and
        non-convergence.
    folds : Folds
        Predictions of the left-out amplitudes (for the figures).
    cv_implementation : str
    elapsed_s : float
        Time of this candidate's tasks [s]: its fit, its folds and this write-up (in a parallel comparison
        they run on any worker, interleaved with the other candidates').
    K0 : float
    success : bool
    """

    model: str
    path: str
    method: str
    n_free: int
    n_points: int
    fit_rms: dict
    fit_rms_all: float
    cv_rms: dict
    cv_rms_mean: float | None
    aic: float
    bic: float
    bound_hits: list
    poorly_determined: list
    held: list
    warnings: list
    fit_warnings: list
    folds: object
    cv_implementation: str
    elapsed_s: float
    K0: float
    success: bool


def information_criteria(residual: np.ndarray, k: int) -> tuple[float, float]:
    """``(AIC, BIC)`` of real residuals ``residual`` (shape (m,)) with ``k`` free parameters.

    ``AIC = m ln(RSS/m) + 2k``, ``BIC = m ln(RSS/m) + k ln m``, ``RSS = sum residual^2``.
    """
    r = np.asarray(residual, dtype=float)
    m = r.size
    rss = float(np.sum(r * r))
    if m == 0 or rss <= 0:
        return -math.inf, -math.inf
    base = m * math.log(rss / m)
    return base + 2 * k, base + k * math.log(m)


def summarise_warnings(per_row, n_rows: int) -> list[str]:
    """Distinct solver warnings of the rows, grouped with their numbers stripped: one example each, with a count.

    ``per_row`` holds one list of warning strings per row.
    """
    groups: dict[str, list[str]] = {}
    for row in per_row:
        for w in (row or []):
            key = re.sub(r"(?<![\w.])-?\d[\d.]*(e[-+]?\d+)?", "#", str(w))  # numbers, not names (wall1)
            groups.setdefault(key, []).append(str(w))
    out = []
    for texts in groups.values():
        out.append(f"{texts[0]} (at {len(texts)} of {n_rows} points)" if len(texts) > 1 else texts[0])
    return out


def _physical_warnings(fit_result, data) -> list[str]:
    """The solver's warnings for the fitted model at the measured amplitudes x frequencies."""
    if fit_result.method == "tf":
        return []
    from ..sweep import run  # noqa: PLC0415

    amps, freqs = data.amplitudes(), np.unique(data.frequency_hz)
    res = run(fit_result.model, amps, freqs, method=fit_result.method)
    rows = res.diagnostics.get("warnings")
    return summarise_warnings(rows if rows is not None else [], len(res.K))


def _fit_summary(res) -> tuple[list, list, list, list]:
    """(bound hits, poorly determined combinations, held parameters, fitter warnings) of a FitResult."""
    bounds = [f"{k} at {p.at_bound}" for k, p in res.parameters.items() if getattr(p, "at_bound", None)]
    poorly = [c.get("text") or str(c.get("combination")) for c in getattr(res, "non_identifiable", []) or []]
    held = [f"{k}: {why}" for k, why in (getattr(res, "held", None) or {}).items()]
    warnings = list(getattr(res, "warnings", None) or [])
    warnings += [n for n in (getattr(res, "notes", None) or []) if str(n).startswith("cavitation")]
    if not res.success:
        warnings.append(f"the fit did not converge: {res.message}")
    if not np.all(res.converged):
        warnings.append(f"{int(np.sum(~res.converged))} of {res.converged.size} model points did not converge "
                        "at the solution")
    return bounds, poorly, held, warnings


def fit_candidate(job: CandidateJob):
    """The candidate's fit to every amplitude (a :class:`~bushframe.fit.FitResult`; runs in a worker or here)."""
    from ..fit import fit  # noqa: PLC0415
    from ..model import load_model  # noqa: PLC0415

    return fit(load_model(job.path), job.data, **job.fit_kwargs)


def fold_jobs_of(job: CandidateJob, full, model=None) -> list:
    """The candidate's cross-validation folds as jobs of :func:`bushframe.fit.crossval.run_fold` (amplitude order),
    each started from the fit to all amplitudes ``full`` (``model``: the candidate's model file, loaded)."""
    from ..fit.crossval import fold_jobs  # noqa: PLC0415
    from ..model import load_model  # noqa: PLC0415

    return fold_jobs(model if model is not None else load_model(job.path), job.data, full, job.fit_kwargs)


def finish_candidate(job: CandidateJob, full, fold_fits: list, fit_seconds: float = 0.0,
                     fold_seconds: float = 0.0) -> CandidateResult:
    """Predict the left-out amplitudes, compute the criteria and warnings, write ``<out>/<model name>/``.

    Parameters
    ----------
    job : CandidateJob
    full : FitResult
        :func:`fit_candidate`'s.
    fold_fits : list
        :func:`bushframe.fit.crossval.run_fold` of every job of :func:`fold_jobs_of`, in their order.
    fit_seconds, fold_seconds : float
        Time the fit and the folds took [s] (the cross-validation's ``elapsed_s`` is ``fold_seconds``; the
        candidate's is their sum plus this step's own time).
    """
    from ..fit import rms_error, write_fit  # noqa: PLC0415
    from ..fit.crossval import assemble  # noqa: PLC0415
    from ..model import load_model  # noqa: PLC0415
    from .folds import folds_of  # noqa: PLC0415

    t0 = time.perf_counter()
    model, data = load_model(job.path), job.data
    cv = assemble(model, data, full, fold_fits, "fit", fold_seconds)
    folds = folds_of(cv)
    ok = full.converged
    d = (full.K_model[ok] - full.K_meas[ok]) / full.K0
    n_free = sum(1 for p in full.parameters.values() if not getattr(p, "held", False))
    aic, bic = information_criteria(np.concatenate([d.real, d.imag]), n_free)
    bounds, poorly, held, fit_warnings = _fit_summary(full)
    warnings = _physical_warnings(full, data)
    out = Path(job.out_dir) / model.name
    out.mkdir(parents=True, exist_ok=True)
    extra = {"comparison": {"cv_implementation": folds.implementation,
                            "prediction_rms": {amplitude_key(a): v for a, v in folds.prediction_rms.items()},
                            "mean_prediction_rms": folds.mean_prediction_rms(), "aic": aic, "bic": bic,
                            "n_free": n_free, "physical_warnings": warnings}}
    write_fit(full, out, plot=job.plot, extra=extra, cross_validation=cv)
    return CandidateResult(
        model=model.name, path=job.path, method=full.method, n_free=n_free, n_points=int(full.K_meas.size),
        fit_rms=dict(full.rms), fit_rms_all=rms_error(full.K_model[ok], full.K_meas[ok], full.K0) if ok.any()
        else math.nan, cv_rms=folds.prediction_rms, cv_rms_mean=folds.mean_prediction_rms(), aic=aic, bic=bic,
        bound_hits=bounds, poorly_determined=poorly, held=held, warnings=warnings, fit_warnings=fit_warnings,
        folds=folds, cv_implementation=folds.implementation,
        elapsed_s=fit_seconds + fold_seconds + time.perf_counter() - t0, K0=full.K0, success=bool(full.success))
