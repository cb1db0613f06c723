"""Levenberg-Marquardt fitting of model parameters to measured dynamic stiffness.

The objective is the complex residual of eq. (13) of the paper,

    r_k = (K_model(f_k, x_a,k) - K_meas(f_k, x_a,k)) / K0,

real and imaginary parts stacked, over every measured point (joint fit) or
over the points of one amplitude (``per_amplitude=True``, the quasi-linear
approach of the paper's section 4). ``K0`` is the data set's static stiffness,
else the model's ``k_r``.

Free parameters are the entries marked ``vary: true`` in the model file, or
the names given by ``vary=[...]`` (which override the file). A name may be a
scalar parameter (``eta_c``), an amplitude table (``A_x`` of model IV-2: all
its entries) or one table entry (``A_x@0.1mm``).

Scaling. Parameter values span 1e-23 .. 1e12, so LM works in scaled units
``u``: ``u = ln(x / x0)`` for a strictly positive parameter (a positive lower
bound, or an element range open at 0 such as an area), else ``u = (x - x0) /
|x0|`` (a relative change too, and a parameter with ``min: 0`` such as a
damping or friction coefficient can reach 0, where it is flagged on its bound). Bounds are the model
file's ``min``/``max`` intersected with the admissible range of every
element parameter the model parameter feeds.

Jacobian. Finite differences in ``u``; all perturbed parameter sets are
evaluated in ONE batched model evaluation whose rows are (parameter set x
measured point): :meth:`Assembly.stiffness` for ``tf``, ``solve_rk4gl`` for
``rk4gl``, ``solve_hb`` for ``hb``. With ``hb`` the residual evaluation at
the current parameters resolves ``K`` to ``k_tol`` (full refinement) and
keeps each point's final harmonic-balance state; the perturbed sets are
warm-started from it and solved by Newton at the base point's harmonics and
instants, without refinement (a point whose warm Newton iteration fails is
solved cold). Base and perturbed ``K`` then share one discretisation, so
their difference carries no jump from a change of ``(H, M)``, and each
perturbed row costs a few Newton iterations instead of the refinement
ladder.

Uncertainty. At the solution a central-difference Jacobian ``J`` (scaled
units) gives the covariance ``s^2 (J^T J)^-1`` with the residual variance
``s^2 = sum r^2 / (m - n)``, mapped to SI. Its singular value decomposition
reveals non-identifiable combinations (relative singular value below
``rcond``: for example only ``k_c/A_c^2`` is identifiable, and in the
linear models I and II the scaling ``A_x^2 -> l A_x^2``, ``k_c, eta_c, I_i,
R_i -> /l`` leaves ``K`` unchanged), which are reported as weighted sums of
``ln x``; their parameters get no standard error. Parameters on a bound are
held there for the covariance and flagged.
"""

from .driver import _DIFF_STEPS, fit  # noqa: F401 - _DIFF_STEPS for tests
from .evaluator import FIT_METHODS, EvalBatch, Evaluator, default_method, default_settings, hb_available
from .problem import PENALTY, _Problem, _scaling, resolve_vary  # noqa: F401 - private names for tests, benchmarks
from .report import fit_figure, fit_figure_png, fitted_model_text, write_fit
from .result import FitParameter, FitResult, PerAmplitudeFit, rms_by_amplitude, rms_error, static_stiffness


__all__ = [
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
