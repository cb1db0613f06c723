"""Leave-one-amplitude-out cross-validation of one candidate, as the comparison needs it.

:func:`cross_validate_candidate` uses the fitter's own cross-validation
(:func:`bushframe.fit.crossval.cross_validate`) when this bushframe has it,
and otherwise a small loop over :func:`bushframe.fit.fit` with the same
definition: for each amplitude, a fit to the other amplitudes started from the
fit to all of them (the same free parameters), then the prediction of the
left-out amplitude by that fit's model. A table entry at the left-out
amplitude (IV-2's ``A_x@2mm``) is not seen by the fold; it is predicted by
linear interpolation in amplitude of the fold's fitted entries (linear
extrapolation beyond the ends). Either way the result is a :class:`Folds`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..parameters import amplitude_key

__all__ = ["Fold", "Folds", "cross_validate_candidate"]


@dataclass
class Fold:
    """The prediction of one left-out amplitude.

    Attributes
    ----------
    left_out : float
        The amplitude left out [m].
    prediction_rms : float or None
        Eq. (13) of the prediction at ``left_out`` [-] (None when no point could be evaluated).
    frequency_hz : ndarray
        The left-out points [Hz].
    K_meas, K_pred : complex ndarray
        Measured and predicted K there [N/m] (``K_pred`` NaN where not evaluated).
    fold_rms : dict of float to float
        The fold's own fit RMS per fitted amplitude [-].
    notes : list of str
    """

    left_out: float
    prediction_rms: float | None
    frequency_hz: np.ndarray
    K_meas: np.ndarray
    K_pred: np.ndarray
    fold_rms: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


@dataclass
class Folds:
    """Every fold of one candidate, and which implementation computed them.

    Attributes
    ----------
    folds : dict of float to Fold
        Left-out amplitude [m] -> fold, in amplitude order.
    implementation : str
        ``bushframe.fit.crossval`` or ``bushframe.compare.folds`` (the loop here).
    record : dict, optional
        The fitter's JSON record of the cross-validation (fit.json ``cross_validation``).
    """

    folds: dict
    implementation: str
    record: dict | None = None

    @property
    def prediction_rms(self) -> dict:
        """Left-out amplitude [m] -> prediction RMS [-] (None where not evaluated)."""
        return {a: f.prediction_rms for a, f in self.folds.items()}

    def mean_prediction_rms(self) -> float | None:
        """Mean over the left-out amplitudes of the prediction RMS [-]; None if any fold failed."""
        vals = list(self.prediction_rms.values())
        if not vals or any(v is None for v in vals):
            return None
        return float(np.mean(vals))


def cross_validate_candidate(model, data, full_fit, fit_kwargs: dict) -> Folds:
    """Leave-one-amplitude-out cross-validation of ``model`` on ``data``, starting from ``full_fit``.

    Parameters
    ----------
    model : Model
        The candidate as given (start values, bounds, ``vary`` flags).
    data : MeasuredData
        At least two amplitudes.
    full_fit : FitResult
        The fit to all amplitudes (every fold starts from it).
    fit_kwargs : dict
        What the full fit was given (``method``, ``K0``, ...).

    Returns
    -------
    Folds
    """
    try:
        from ..fit.crossval import cross_validate  # noqa: PLC0415
    except ImportError:
        return _own_loop(data, full_fit, fit_kwargs)
    cv = cross_validate(model, data, full_fit=full_fit, start="fit", workers=1, **fit_kwargs)
    folds = {float(a): Fold(float(a), f.prediction_rms, np.asarray(f.frequency_hz), np.asarray(f.K_meas),
                            np.asarray(f.K_pred), dict(f.fit.rms), list(f.notes))
             for a, f in cv.folds.items()}
    return Folds(folds, "bushframe.fit.crossval", cv.record())


def _own_loop(data, full_fit, fit_kwargs: dict) -> Folds:
    """The fallback: one :func:`~bushframe.fit.fit` per left-out amplitude, from the full fit's optimum."""
    from ..fit import fit  # noqa: PLC0415

    folds = {}
    for a in (float(x) for x in data.amplitudes()):
        keep = ~np.isclose(data.amplitude_pp_m, a, rtol=1e-9, atol=0)
        fold_data = replace(data, amplitude_pp_m=data.amplitude_pp_m[keep], frequency_hz=data.frequency_hz[keep],
                            K=data.K[keep])
        unseen = f"@{amplitude_key(a)}"
        free = [k for k, p in full_fit.parameters.items() if not getattr(p, "held", False) and not k.endswith(unseen)]
        kwargs = dict(fit_kwargs, vary=free, method=full_fit.method, K0=full_fit.K0)
        fold_fit = fit(full_fit.model, fold_data, **kwargs)
        folds[a] = _predict(fold_fit, data, a)
    return Folds(folds, "bushframe.compare.folds")


def _predict(fold_fit, data, a: float) -> Fold:
    """The fold's model at the left-out amplitude ``a`` (its table entries there interpolated)."""
    from ..fit import Evaluator, default_settings, rms_error  # noqa: PLC0415

    notes: list[str] = []
    model = fold_fit.model
    values = _interpolated_entries(model, fold_fit, a, notes)
    if values:
        model = model.with_values(values, origin="cross-validation: interpolated table entries")
    d = data.at_amplitude(a)
    settings = None if fold_fit.method == "tf" else default_settings(model, fold_fit.method)
    batch = Evaluator(model, d.amplitude_pp_m, d.frequency_hz, fold_fit.method, settings).evaluate([{}])
    ok = batch.ok[0]
    K = np.where(ok, batch.K[0], np.nan + 0j)
    rms = rms_error(K[ok], d.K[ok], fold_fit.K0) if ok.any() else None
    return Fold(a, rms, d.frequency_hz.copy(), d.K.copy(), K, dict(fold_fit.rms), notes)


def _interpolated_entries(model, fold_fit, a: float, notes: list) -> dict:
    """Entry key -> value of every table entry at ``a`` the fold did not fit, interpolated in amplitude."""
    out = {}
    for name, p in model.parameters.items():
        if not p.is_table:
            continue
        ta = np.asarray(p.table_amplitudes, dtype=float)
        key = f"{name}@{amplitude_key(a)}"
        if not np.isclose(ta, a, rtol=1e-9, atol=0).any() or key in fold_fit.parameters:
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
            i, j = np.argsort(np.abs(xs - a))[:2]
            v = float(ys[i] + (ys[j] - ys[i]) * (a - xs[i]) / (xs[j] - xs[i]))
        lo = -np.inf if p.min is None else p.min
        hi = np.inf if p.max is None else p.max
        out[key] = float(np.clip(v, lo, hi))
        notes.append(f"{key} = {out[key]:.6g}: not seen by the fold; interpolated in amplitude from its fitted entries")
    return out
