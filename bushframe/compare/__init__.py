"""Which candidate model generalises: fit every candidate, cross-validate it across amplitudes, rank.

``bushframe compare A.yaml B.yaml ... --data CSV --out DIR`` (:func:`compare`
and :func:`write_comparison`): every candidate is fitted with the fitter's
defaults to the same data and ``K0``, cross-validated by leaving one
amplitude out at a time (:mod:`bushframe.compare.folds`), and the candidates
are ranked by the mean prediction RMS of the left-out amplitudes. Beside it:
the fit RMS, the number of free parameters, AIC and BIC from the residuals
(:mod:`bushframe.compare.candidate`), bound hits, poorly determined
combinations and the solver's physical warnings at the measured points.
"""
from .candidate import CandidateJob, CandidateResult, information_criteria, summarise_warnings
from .driver import Comparison, compare, rank
from .folds import Fold, Folds, folds_of
from .report import (cv_gap, predictions_figure_png, ranking_csv_text, ranking_figure_png, ranking_rows, report_markdown,
                     write_comparison)

__all__ = ["CandidateJob", "CandidateResult", "Comparison", "cv_gap", "Fold", "Folds", "compare", "folds_of",
           "information_criteria", "predictions_figure_png", "rank", "ranking_csv_text",
           "ranking_figure_png", "ranking_rows", "report_markdown", "summarise_warnings", "write_comparison"]
