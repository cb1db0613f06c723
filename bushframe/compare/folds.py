"""Leave-one-amplitude-out cross-validation of one candidate, as the comparison needs it.

:func:`folds_of` keeps what the ranking and the figures need of the fitter's
cross-validation (:mod:`bushframe.fit.crossval`, folds started from the fit
to all amplitudes): for each amplitude, the prediction of the left-out
amplitude by a fit to the others (a table entry at the left-out amplitude,
such as IV-2's ``A_x@2mm``, interpolated in amplitude from the fold's fitted
entries), as a :class:`Folds`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Fold", "Folds", "folds_of"]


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
        What computed them (``bushframe.fit.crossval``).
    """

    folds: dict
    implementation: str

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


def folds_of(cv) -> Folds:
    """What the ranking and the figures keep of a :class:`~bushframe.fit.crossval.CrossValidation`."""
    folds = {float(a): Fold(float(a), f.prediction_rms, np.asarray(f.frequency_hz), np.asarray(f.K_meas),
                            np.asarray(f.K_pred), dict(f.fit.rms), list(f.notes))
             for a, f in cv.folds.items()}
    return Folds(folds, "bushframe.fit.crossval")
