"""Fixed-step RK4 with Grünwald-Letnikov fractional derivatives (paper section 5.2).

Modules: :mod:`~bushframe.solvers.rk4gl.settings` (:class:`RK4GLSettings`),
:mod:`~bushframe.solvers.rk4gl.march` (the batched march, :func:`solve_rk4gl`),
:mod:`~bushframe.solvers.rk4gl.history` (GL history engines and the
truncation estimate), :mod:`~bushframe.solvers.rk4gl.stability` (the RK4
step for the linearised network) and :mod:`~bushframe.solvers.rk4gl.solver`
(:class:`RK4GLSolver`, the solver contract).
"""
from __future__ import annotations

from .history import history_tail_weight, truncation_estimate
from .march import dft_first_harmonic, solve_rk4gl
from .settings import RK4GLSettings
from .solver import RK4GLSolver

__all__ = ["RK4GLSettings", "RK4GLSolver", "solve_rk4gl", "dft_first_harmonic", "history_tail_weight",
           "truncation_estimate"]
