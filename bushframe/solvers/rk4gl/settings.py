"""Settings of the RK4/GL steady-state solver."""
from __future__ import annotations

from dataclasses import dataclass

from ..base import SolverSettings, setting

__all__ = ["RK4GLSettings"]


@dataclass
class RK4GLSettings(SolverSettings):
    """Settings of the RK4/GL steady-state solver.

    Parameters
    ----------
    points_per_period : int
        ``N_h``, steps per excitation period (``h = 1/(f N_h)``). 256 keeps
        RK4/GL within 0.1 % in ``|K|`` and 0.05 deg in loss angle of the
        transfer function of the linear models II and I at 1..50 Hz
        (tolerance 1e-3; the GL error falls as ``1/N_h``), see
        ``benchmarks/README.md``. Default 512.
    max_periods : int
        Periods integrated at most before a row is reported as not converged.
    tolerance : float
        Steady-state test: RMS of the change of ``F_T`` between consecutive
        periods divided by its peak-to-peak value [-].
    history : int, optional
        GL history length ``N_j`` in steps; None keeps the whole history from rest.
    engine : {"auto", "fast", "direct"}
        ``"fast"`` (block-FFT history sums), ``"direct"`` (O(n) sum per step) or
        ``"auto"`` (:func:`~bushframe.gl.make_history`: fast when 2048 lags or
        more can be used, which is the case for the full history).
    traces : bool
        Return the last period's time traces.
    algebraic : {"block", "newton"}
        ``"block"`` (default): the algebraic equations are solved in
        block-triangular order (:class:`~bushframe.assembler.Stepper`), one pass
        for blocks linear in their unknowns; ``"newton"``: batched Newton on the
        full Jacobian at every stage (:meth:`Assembly.solve`), the slower
        original path, kept for cross-checks and benchmarks. Both give the same
        result to the Newton tolerance.
    start : {"periodic", "rest"}
        ``"periodic"`` (default): every row starts from its periodic state
        estimate (harmonic balance; the linearised response where it does
        not converge) with the Grünwald-Letnikov history filled by the
        periodic past of that estimate (:mod:`~bushframe.solvers.rk4gl.start`),
        so the march only confirms the steady state (2 to 3 periods for
        IV-1). ``"rest"``: the paper's start at rest, exactly as before (the
        golden RK4/GL records of earlier versions were made so); both stop
        at the same steady-state test and agree to its tolerance.
    """

    points_per_period: int = setting(512, "RK4/GL steps per period N_h", ge=16, le=1 << 16,
                                     flag="--points-per-period")
    max_periods: int = setting(400, "RK4/GL periods at most", ge=2, le=100000, flag="--max-periods")
    tolerance: float = setting(1e-3, "steady state: RMS change / peak-to-peak F_T", gt=0.0, lt=1.0,
                               flag="--tolerance")
    history: int | None = setting(None, "GL history length N_j in steps", ge=1, optional=True, flag="--history")
    engine: str = setting("auto", "GL history engine", choices=("auto", "fast", "direct"))
    traces: bool = setting(False, "return the last period's time traces")
    algebraic: str = setting("block", "algebraic solve of the stages", choices=("block", "newton"))
    start: str = setting("periodic", "initial state: the periodic estimate (harmonic balance, the linear response "
                                     "where it fails) with its periodic GL past, or rest", choices=("periodic", "rest"))
