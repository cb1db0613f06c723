"""Fitting model parameters to measured dynamic stiffness (Levenberg-Marquardt, eq. 13).

The objective is the complex residual of eq. (13) of the paper,

    r_k = (K_model(f_k, x_a,k) - K_meas(f_k, x_a,k)) / K0,

real and imaginary parts stacked, over every measured point (joint fit) or
over the points of one amplitude (``per_amplitude=True``, the quasi-linear
approach of the paper's section 4), plus

* the **static stiffness** as a datum at 0 Hz (:class:`StaticTerm`): the
  measured ``K0`` (data set or ``K0=``) against the model's ``K(0)`` from its
  transfer function (:func:`static_stiffness_of`), ``sqrt(w) (K(0) - K0) / K0``
  with a weight ``w`` of the points of one amplitude (``static_weight``);
  joint fits by default, ``static=False`` (``--no-static``) to leave it out.
  Without a measured K0 the start model's ``K(0)`` normalises, and a note says so;
* **priors** ``NAME=VALUE+-SD`` (:class:`Prior`), when the user regularises a
  combination instead of holding it.

Free parameters are the entries marked ``vary: true`` in the model file, or
the names given by ``vary=[...]``. A name may be a scalar parameter
(``eta_c``), an amplitude table (``A_x`` of model IV-2: all its entries) or
one table entry (``A_x@0.1mm``).

Scaling. LM works in scaled units ``u``: ``u = ln(x / x0)`` for a strictly
positive parameter, else ``u = (x - x0) / |x0|``. Bounds are the model file's
``min``/``max`` intersected with the admissible range of every element
parameter the model parameter feeds.

Jacobian. ``dK/dtheta`` from the solver (:attr:`Capability.SENSITIVITIES
<bushframe.solvers.Capability>`): the transfer function by exact linear
algebra, harmonic balance by the implicit function theorem at the converged
balance (:mod:`bushframe.solvers.hb.sensitivity`), one solve per LM step. A
solver without them (rk4gl) gets batched finite differences of ``K`` (all
perturbed sets in one solver call), as does ``jacobian="fd"``. With hb the LM
iterations keep each point's harmonics and instants (every evaluation starts
from the previous one's state: a smooth objective) at a coarser resolution
(``FitOptions.iterate_k_tol``), and the solution is re-resolved at the end.

Starts (:class:`FitOptions`). A nonlinear model is first fitted by its
transfer function (its small-signal limit) at the smallest amplitude; a
handful of quasi-random starts around that (``scipy.stats.qmc``), the file
values and ``extra_starts`` get short fits on thinned data; the best is
polished on all points.

Identifiability. At the solution a Jacobian ``J`` (scaled units) gives the
covariance ``s^2 (J^T J)^-1``, mapped to SI. Its singular value
decomposition reveals combinations the data cannot determine (relative
singular value below ``rcond``: only ``k_c/A_c^2`` is identifiable, and in
the linear models the scaling ``A_x^2 -> l A_x^2``, ``k_c, eta_c, I_i, R_i
-> /l``), or determine only to more than a factor ``e`` (``max_sd``). By
default one parameter of each is held at its value and the others refitted
(:attr:`FitResult.held` says which, along which combination and why);
``identifiability="report"`` only reports them. A parameter that stops on
a bound is a warning with the fix (:attr:`FitResult.warnings`).

Cross-validation across amplitudes: :func:`cross_validate` (fit on all
amplitudes but one, predict the one left out).

:meth:`FitOptions.legacy` is the fitter before these (finite differences,
every evaluation refined from scratch, the file's start, no static datum,
weak combinations only reported), kept for comparisons and benchmarks.
"""

from .driver import _DIFF_STEPS, fit  # noqa: F401 - _DIFF_STEPS for tests
from .evaluator import FIT_METHODS, EvalBatch, Evaluator, default_method, default_settings, hb_available
from .crossval import CrossValidation, CrossValidationFold, cross_validate
from .options import FitOptions
from .priors import Prior, parse_prior
from .static import StaticTerm, static_stiffness_of
from .problem import PENALTY, _Problem, _scaling, resolve_vary  # noqa: F401 - private names for tests, benchmarks
from .report import fit_figure, fit_figure_png, fitted_model_text, write_fit
from .result import FitParameter, FitResult, PerAmplitudeFit, rms_by_amplitude, rms_error, static_stiffness


__all__ = [
    "cross_validate",
    "CrossValidation",
    "CrossValidationFold",
    "FitOptions",
    "Prior",
    "parse_prior",
    "StaticTerm",
    "static_stiffness_of",
    "FitParameter",
    "FitResult",
    "PerAmplitudeFit",
    "EvalBatch",
    "Evaluator",
    "fit",
    "rms_error",
    "rms_by_amplitude",
    "hb_available",
    "default_method",
    "default_settings",
    "resolve_vary",
    "static_stiffness",
    "fitted_model_text",
    "write_fit",
    "fit_figure",
    "fit_figure_png",
    "FIT_METHODS",
]
