"""Cross-validation across amplitudes: fit on all amplitudes but one, predict the one left out.

The prediction RMS per amplitude (eq. 13 at the left-out amplitude, by a
model that never saw it) says whether a nonlinear model's amplitude
sensitivity is physics or curve fitting: a model that only interpolates its
fitted amplitudes predicts a new one badly.

A fold starts from the fit to all amplitudes (``start="fit"``, fast: each
fold converges in a few iterations; parameters that fit held stay held at its
values) or from the model file with the fitter's own starts (``start="model"``,
independent of the left-out data, slower). A table entry at the left-out
amplitude (IV-2's ``A_x@2mm``) is not seen by the fold's data; it is
predicted by linear interpolation in amplitude of the fold's fitted entries
(linear extrapolation from the two nearest beyond the ends), never taken from
the full fit.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..output import jsonable
from ..parameters import amplitude_key
from .evaluator import Evaluator
from .result import FitResult, rms_error

__all__ = ["CrossValidation", "CrossValidationFold", "assemble", "cross_validate", "cv_figure_png", "fold_jobs", "run_fold"]


@dataclass
class CrossValidationFold:
    """One fold: the fit without amplitude ``left_out`` and its prediction there.

    Attributes
    ----------
    left_out : float
        The amplitude left out [m].
    fit : FitResult
        The fit to the other amplitudes.
    prediction_rms : float or None
        Eq. (13) at ``left_out`` of the fold's model [-] (None if no point converged).
    frequency_hz, K_meas, K_pred : ndarray
        The left-out points: frequency [Hz], measured and predicted K [N/m] (NaN where not converged).
    converged : bool ndarray
    notes : list of str
    """

    left_out: float
    fit: FitResult
    prediction_rms: float | None
    frequency_hz: np.ndarray
    K_meas: np.ndarray
    K_pred: np.ndarray
    converged: np.ndarray
    notes: list = field(default_factory=list)

    def prediction_result(self) -> FitResult:
        """The prediction as a :class:`FitResult` over the left-out points (for figures)."""
        n = self.frequency_hz.size
        return replace(self.fit, amplitude_m=np.full(n, self.left_out), frequency_hz=self.frequency_hz,
                       K_meas=self.K_meas, K_model=np.where(self.converged, self.K_pred, 0),
                       converged=self.converged, reason=np.array([""] * n, dtype=object),
                       rms={self.left_out: self.prediction_rms})


@dataclass
class CrossValidation:
    """Leave-one-amplitude-out cross-validation of a model on a data set.

    Attributes
    ----------
    model_name, method : str
    K0 : float
        Normalising static stiffness [N/m].
    folds : dict of float to CrossValidationFold
        Left-out amplitude [m] -> its fold.
    in_sample_rms : dict of float to float, optional
        The fit to all amplitudes: its RMS per amplitude [-] (the same amplitudes, seen by the fit).
    start : str
        ``fit`` or ``model`` (see the module docstring).
    elapsed_s : float
    """

    model_name: str
    method: str
    K0: float
    folds: dict
    in_sample_rms: dict | None
    start: str
    elapsed_s: float

    @property
    def amplitudes(self) -> list[float]:
        """The left-out amplitudes [m], in order."""
        return list(self.folds)

    @property
    def prediction_rms(self) -> dict:
        """Left-out amplitude [m] -> prediction RMS (eq. 13) [-]."""
        return {a: f.prediction_rms for a, f in self.folds.items()}

    def table(self) -> list[str]:
        """Console lines: per amplitude the prediction RMS beside the in-sample RMS."""
        lines = [f"cross-validation of {self.model_name} ({self.method}, each amplitude predicted by a fit "
                 f"to the others, start from the {'fit to all amplitudes' if self.start == 'fit' else 'model'}):"]
        for a, f in self.folds.items():
            ins = (self.in_sample_rms or {}).get(a)
            lines.append(f"  {amplitude_key(a)}: prediction RMS {_pct(f.prediction_rms)}"
                         + (f" (fitted with it: {_pct(ins)})" if ins is not None else ""))
        return lines

    def record(self) -> dict:
        """JSON-ready record (fit.json ``cross_validation``)."""
        folds = {}
        for a, f in self.folds.items():
            folds[amplitude_key(a)] = {
                "fitted_amplitudes_pp_mm": [x * 1e3 for x in f.fit.rms],
                "rms_fitted": {amplitude_key(k): v for k, v in f.fit.rms.items()},
                "prediction_rms": f.prediction_rms, "success": f.fit.success, "message": f.fit.message,
                "elapsed_s": f.fit.elapsed_s, "parameters": f.fit.values, "held": list(f.fit.held),
                "notes": f.notes,
                "points": [{"frequency_hz": fr, "k_meas_real_n_per_m": km.real, "k_meas_imag_n_per_m": km.imag,
                            **({"k_pred_real_n_per_m": kp.real, "k_pred_imag_n_per_m": kp.imag} if ok else
                               {"error": "not converged"})}
                           for fr, km, kp, ok in zip(f.frequency_hz, f.K_meas, f.K_pred, f.converged)],
            }
        return jsonable({"model": self.model_name, "method": self.method, "K0_n_per_m": self.K0,
                         "start": self.start, "elapsed_s": self.elapsed_s,
                         "amplitudes_pp_mm": [a * 1e3 for a in self.folds],
                         "prediction_rms": {amplitude_key(a): v for a, v in self.prediction_rms.items()},
                         "in_sample_rms": ({amplitude_key(a): v for a, v in self.in_sample_rms.items()}
                                           if self.in_sample_rms else None),
                         "folds": folds})


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.2f} %"


def cross_validate(model, data, *, full_fit: FitResult | None = None, start: str = "fit", workers: int = 1,
                   log=None, **fit_kwargs) -> CrossValidation:
    """Leave-one-amplitude-out cross-validation of ``model`` on ``data``.

    Parameters
    ----------
    model : Model
        The model (start values, bounds, ``vary`` flags).
    data : MeasuredData
        At least two amplitudes.
    full_fit : FitResult, optional
        The fit to all amplitudes (``start="fit"`` starts every fold from it; it is computed
        here when not given).
    start : {"fit", "model"}
        Where each fold starts (see the module docstring).
    workers : int
        Folds fitted in parallel worker processes (1: in this process).
    log : callable, optional
    **fit_kwargs
        Passed to :func:`~bushframe.fit.fit` (``vary``, ``method``, ``settings``, options ...).

    Returns
    -------
    CrossValidation
    """
    from ..errors import InputError  # noqa: PLC0415
    from .driver import fit  # noqa: PLC0415

    t0 = time.perf_counter()
    log = log or (lambda msg: None)
    if start not in ("fit", "model"):
        raise ValueError(f"start must be 'fit' or 'model', got {start!r}")
    amps = [float(a) for a in data.amplitudes()]
    if len(amps) < 2:
        raise InputError("cross-validation across amplitudes needs at least two amplitudes",
                         file=getattr(data, "source", None) or None)
    if start == "fit" and full_fit is None:
        full_fit = fit(model, data, log=log, **fit_kwargs)
    jobs = fold_jobs(model, data, full_fit if start == "fit" else None, fit_kwargs)
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor  # noqa: PLC0415

        with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
            fits = list(pool.map(run_fold, jobs))
    else:
        fits = [run_fold(j) for j in jobs]
    return assemble(model, data, full_fit, fits, start, time.perf_counter() - t0, log)


def fold_jobs(model, data, full_fit: FitResult | None, fit_kwargs: dict) -> list[tuple]:
    """One picklable job per amplitude of ``data`` (in amplitude order) for :func:`run_fold`.

    ``full_fit`` given: every fold starts from it (``start="fit"``); None: from the model file.
    """
    return [_fold_job(model, data, float(a), full_fit, fit_kwargs) for a in data.amplitudes()]


def assemble(model, data, full_fit: FitResult | None, fits: list, start: str, elapsed_s: float,
             log=None) -> CrossValidation:
    """The :class:`CrossValidation` of the fold fits ``fits`` (:func:`run_fold`'s, in amplitude order).

    Predicts every left-out amplitude by its fold's model.
    """
    log = log or (lambda msg: None)
    folds = {}
    for a, (fold_fit, notes) in zip([float(a) for a in data.amplitudes()], fits):
        folds[a] = _predict(fold_fit, data, a, notes)
        log(f"  cross-validation: without {amplitude_key(a)} -> prediction RMS {_pct(folds[a].prediction_rms)}")
    method = full_fit.method if full_fit is not None else next(iter(folds.values())).fit.method
    K0 = full_fit.K0 if full_fit is not None else next(iter(folds.values())).fit.K0
    return CrossValidation(model.name, method, K0, folds, dict(full_fit.rms) if full_fit is not None else None,
                           start, elapsed_s)


def _fold_job(model, data, a: float, full_fit, fit_kwargs) -> tuple:
    """What one fold needs (picklable): start model, the data without ``a``, fit arguments."""
    keep = ~np.isclose(data.amplitude_pp_m, a, rtol=1e-9, atol=0)
    fold_data = replace(data, amplitude_pp_m=data.amplitude_pp_m[keep], frequency_hz=data.frequency_hz[keep],
                        K=data.K[keep])
    kwargs = dict(fit_kwargs)
    kwargs.pop("log", None)
    kwargs.pop("progress", None)
    if full_fit is None:
        return model, fold_data, kwargs
    start = full_fit.model
    free = [k for k, p in full_fit.parameters.items() if not p.held]
    # from the full fit's optimum: a short polish, its held parameters held, no repolish at the final
    # resolution (the prediction is evaluated there)
    kwargs.update(vary=free, start="file", extra_starts=[], identifiability="report", final_resolution=False)
    kwargs.setdefault("method", full_fit.method)
    return start, fold_data, kwargs


def run_fold(job) -> tuple:
    """Fit one fold (a job of :func:`fold_jobs`): ``(FitResult, notes)``; runs in a worker process or here."""
    from .driver import fit  # noqa: PLC0415

    start, fold_data, kwargs = job
    res = fit(start, fold_data, **kwargs)
    return res, []


def _predict(fold_fit: FitResult, data, a: float, notes: list) -> CrossValidationFold:
    """The fold's model at the left-out amplitude ``a`` (table entries there interpolated)."""
    model = fold_fit.model
    values = _interpolated_entries(model, fold_fit, a, notes)
    if values:
        model = model.with_values(values, origin="cross-validation: interpolated table entries")
    d = data.at_amplitude(a)
    settings = None
    if fold_fit.method != "tf":
        from ..solvers import get_solver  # noqa: PLC0415

        rec = fold_fit.settings.get(f"{fold_fit.method}_settings")
        settings = get_solver(fold_fit.method).Settings(**rec) if rec else None
    b = Evaluator(model, d.amplitude_pp_m, d.frequency_hz, fold_fit.method, settings).evaluate([{}])
    ok = b.ok[0]
    K = np.where(ok, b.K[0], np.nan + 0j)
    rms = rms_error(K[ok], d.K[ok], fold_fit.K0) if ok.any() else None
    return CrossValidationFold(a, replace(fold_fit, model=model) if values else fold_fit, rms, d.frequency_hz.copy(),
                               d.K.copy(), K, ok, notes)


def _interpolated_entries(model, fold_fit: FitResult, a: float, notes: list) -> dict:
    """Entry key -> value of every table entry at amplitude ``a`` the fold could not fit, by interpolation."""
    out = {}
    for name, p in model.parameters.items():
        if not p.is_table:
            continue
        ta = np.asarray(p.table_amplitudes, dtype=float)
        hit = np.flatnonzero(np.isclose(ta, a, rtol=1e-9, atol=0))
        key = f"{name}@{amplitude_key(a)}"
        if not hit.size or key in fold_fit.parameters:
            continue
        known = [i for i in range(ta.size) if f"{name}@{amplitude_key(ta[i])}" in fold_fit.parameters]
        if not known:
            continue
        xs, ys = ta[known], np.asarray(p.table_values, dtype=float)[known]
        if len(known) == 1:
            v = float(ys[0])
        elif xs[0] <= a <= xs[-1]:
            v = float(np.interp(a, xs, ys))
        else:
            two = np.argsort(np.abs(xs - a))[:2]
            x1, x2, y1, y2 = xs[two[0]], xs[two[1]], ys[two[0]], ys[two[1]]
            v = float(y1 + (y2 - y1) * (a - x1) / (x2 - x1))
        lo = p.min if p.min is not None else -np.inf
        hi = p.max if p.max is not None else np.inf
        out[key] = float(np.clip(v, lo, hi))
        notes.append(f"{key} = {out[key]:.6g}: not seen without that amplitude; interpolated in amplitude from "
                     f"the fold's fitted entries")
    return out


def cv_figure_png(cv: CrossValidation, full_fit: FitResult | None = None) -> bytes:
    """|K| and loss angle per left-out amplitude: data, the fold's prediction, the fit to all amplitudes."""
    from .report import _merge, fit_figure_png  # noqa: PLC0415

    preds = _merge([f.prediction_result() for f in cv.folds.values()])
    curves, labels, styles = [preds], ["prediction (fitted without this amplitude)"], ["-"]
    if full_fit is not None:
        curves.append(full_fit)
        labels.append("fit to all amplitudes")
        styles.append("--")
    return fit_figure_png(curves, title=f"Model {cv.model_name}: cross-validation across amplitudes ({cv.method})",
                          labels=labels, styles=styles)
