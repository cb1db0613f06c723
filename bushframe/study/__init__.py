"""``bushframe study``: the paper's model comparison (sections 4-7) on a measured data set.

Steps (each reuses :mod:`bushframe.fit`):

1. Quasi-linear models I and II fitted per amplitude (tf): Table 2 (model II
   parameters normalised by their 0.1 mm values), Table 3 (RMS error, eq. 13)
   and Figs. 3-4.
2. Nonlinear models fitted jointly to all amplitudes: III; IV-0 evaluated with
   III's parameters (verification of the equivalent spring, Figs. 11-12);
   IV-1 started from III's values (Figs. 13-14); IV-2 started from IV-1's
   values with a free ``A_x(x_a)`` table (Figs. 15-16); Table 4.
3. Model IV-1 (fitted): time traces at 8 Hz, 2.0 mm (Fig. 5), sensitivity of
   ``|K|`` and the loss angle to ``eta_c``, ``alpha_c``, ``mu_c`` (x1/2, x2) and
   ``sigma_c`` (x1/10, x10) at 0.1 and 2.0 mm (Figs. 6-9, one batched
   evaluation per figure), and the chamber damping force ``g_c`` of wall 1
   against its displacement at 8, 16, 32 Hz, 0.1 and 1.0 mm (Fig. 10).

Everything goes to ``OUT/report.md`` with PNG figures next to it and the
individual fits (``fit.json``, fitted model files, ``fit.png``) in
``OUT/fits/<model>/``.

Gauge. The dynamic stiffness of the linear models I and II does not change
under ``A_x^2 -> l A_x^2`` with ``C -> l C`` (I) or ``k_c, eta_c -> k_c/l,
eta_c/l`` (II) and ``I_i, R_i -> I_i/l, R_i/l``: one combination is not
identifiable from K alone (the fitter reports it). The study therefore holds
``I_i`` at its model-file value in the per-amplitude fits of I and II (as
``A_c`` is held), so that Table 2 shows identifiable quantities.

Modules: :mod:`~bushframe.study.options` (options, the running study's state,
the result, the model files), :mod:`~bushframe.study.fits` (the fits of steps
1 and 2 and the IV-0 check), :mod:`~bushframe.study.figures` (every figure,
with IV-1's time traces and sensitivity of step 3),
:mod:`~bushframe.study.report` (``report.md`` section by section) and
:mod:`~bushframe.study.driver` (:func:`run_study`, the steps in order).
"""
from __future__ import annotations

from .driver import run_study
from .options import MODEL_NAMES, StudyOptions, StudyResult, find_models_dir

__all__ = ["StudyOptions", "StudyResult", "run_study", "find_models_dir", "MODEL_NAMES"]
