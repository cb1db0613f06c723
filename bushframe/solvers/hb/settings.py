"""Settings, per-row results and warm-start states of the harmonic-balance solver."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..base import SolverSettings, setting

__all__ = ["HBSettings", "HBStart"]


@dataclass
class HBSettings(SolverSettings):
    """Settings of the harmonic-balance solver.

    Parameters
    ----------
    harmonics : int
        Harmonics ``H`` of the first attempt (default 5; the first
        refinement doubles them: IV-1's default sweep is reported at
        ``H = 10``, ``M = 80`` for most points).
    max_harmonics : int
        Largest ``H``.
    k_tol : float
        Relative change of ``K`` between consecutive refinements (of ``H`` or
        of ``M``) below which a row is resolved [-]: an estimate of K's
        error, not a bound. IV-1's default sweep against a converged
        reference: largest error 3.8e-4 at the default 1e-3 (0.12 s CPU),
        1.2e-4 at 1e-4 (0.40 s), 5.7e-6 at 1e-5 (0.93 s).
    newton_tol : float
        Newton stops when the estimated error of the unknowns, relative to
        each variable's oscillation amplitude, is below this [-].
    max_iterations : int
        Newton iterations per refinement level.
    samples_per_harmonic : int
        Instants of the first level, ``M0 = samples_per_harmonic * H``
        (at least ``2H + 2``), kept as harmonics are refined. 8 resolves the
        quadrature of sharp element laws (the friction ``mu tanh(sigma v)``
        of IV-1) well enough that the first refinement, ``H`` and ``M``
        doubled together, usually settles ``K``.
    max_samples : int
        Largest number of instants ``M`` per period.
    dense_max : int
        Largest Newton system (``n_states * (2H + 1)`` unknowns) solved by
        dense LU; larger ones are solved matrix-free by GMRES, preconditioned
        with the exact Jacobian of the lower harmonics and per-harmonic blocks
        of the period-mean partials above them.
    continuation : bool
        Retry rows that fail from the linear start by continuation in
        frequency from converged rows of the same amplitude and parameters.
    blas_threads : int, optional
        BLAS threads of the calling thread while solving (restored after).
        1 (default) is fastest for the batched dense solves, one matrix per
        call; None leaves the library setting. Applies to OpenBLAS only.
    traces : bool
        Return the periodic time traces of every converged row.
    trace_points : int, optional
        Instants per period of the traces (default 256). Rows solved at a
        multiple of it give their own converged instants; the others solve
        the algebraic equations at the trace instants for their converged
        states.
    batch_rows : int, optional
        Rows solved together; a larger batch is solved in consecutive parts
        of this many rows (None: all at once). Parts of about 50 to 400 rows
        are fastest: IV-1, 2600 rows (13 parameter sets x 200 points,
        ``k_tol = 1e-4``) took 17.3 s and 1.27 GB at once, 9.0 s and 0.19 GB
        in parts of 200, with the same ``K``.
    warm_refine : bool
        With a warm start (:class:`HBStart`), warm-started rows continue the
        refinement ladder from their ``(H, M)`` until ``K`` settles (True), or
        stop as soon as Newton converges there (False: ``K`` of that
        discretisation, what finite differences across nearby parameter sets
        want).
    warm_fallback : bool
        A warm-started row whose Newton iteration fails restarts from the
        linear response with the full ladder (True), else it is reported as
        not converged.

    Notes
    -----
    A row whose ``K`` has not settled when a refinement would exceed
    ``max_harmonics`` or ``max_samples`` is reported as not converged
    (``K`` NaN, reason set; the last value is in ``diagnostics["K_last"]``).
    """

    harmonics: int = setting(5, "harmonics H of the first attempt", ge=1, le=4096)
    max_harmonics: int = setting(128, "largest number of harmonics H", ge=1, le=4096)
    k_tol: float = setting(1e-3, "relative change of K between refinements below which a row is resolved",
                           gt=0.0, lt=1.0)
    newton_tol: float = setting(1e-9, "Newton tolerance on the unknowns, relative to their oscillation", gt=0.0,
                                lt=1.0)
    max_iterations: int = setting(40, "Newton iterations per refinement level", ge=1, le=10000)
    samples_per_harmonic: int = setting(8, "instants per harmonic of the first level", ge=2, le=1024)
    max_samples: int = setting(4096, "largest number of instants M per period", ge=4, le=1 << 20)
    dense_max: int = setting(256, "largest Newton system solved by dense LU (GMRES above)", ge=1)
    continuation: bool = setting(True, "retry failed rows by continuation in frequency")
    blas_threads: int | None = setting(1, "BLAS threads while solving (None: the library's setting)", ge=1,
                                       optional=True)
    traces: bool = setting(False, "return the periodic time traces of every converged row")
    trace_points: int | None = setting(None, "instants per period of the traces (default 256)", ge=8,
                                       optional=True)
    batch_rows: int | None = setting(256, "rows solved together; larger batches in parts of this many", ge=1,
                                     optional=True)
    warm_refine: bool = setting(True, "warm-started rows continue the refinement ladder (else they stop where "
                                      "Newton converges at their given H and M)")
    warm_fallback: bool = setting(True, "a warm-started row whose Newton iteration fails restarts cold")


@dataclass
class HBStart:
    """Per-row solution state of harmonic balance, from which :func:`solve_hb` can restart.

    Rows are aligned with a batch; a row without a state (``None`` in ``Z``
    and ``Y``, 0 in ``harmonics`` and ``samples``) is solved from the linear
    start as usual.

    Attributes
    ----------
    Z : list of ndarray (n_s, 2H+1) or None
        Real Fourier coefficients ``[a_0, a_1..a_H, b_1..b_H]`` of every
        state of the assembly [state units: m, m^3/s, Pa, ...].
    Y : list of ndarray (M, m) or None
        Algebraic unknowns at the ``M`` instants ``t_j = j T / M``
        [unknown units: m/s, Pa, m^3/s, ...].
    harmonics : int ndarray (B,)
        ``H`` of each row's state [-] (0 without a state).
    samples : int ndarray (B,)
        ``M`` of each row's state [-] (0 without a state).

    Notes
    -----
    A state is small (``n_s (2H + 1) + M m`` numbers: IV-1 at ``H = 16``,
    ``M = 512`` about 50 kB). :attr:`SteadyState.state <bushframe.solvers.base.SteadyState.state>`
    of a harmonic-balance solve holds the state of every converged row
    (``None`` for the others).
    """

    Z: list
    Y: list
    harmonics: np.ndarray = None
    samples: np.ndarray = None

    def __post_init__(self):
        self.Z = list(self.Z)
        self.Y = list(self.Y)
        if len(self.Z) != len(self.Y):
            raise ValueError(f"HBStart: {len(self.Z)} Z entries but {len(self.Y)} Y entries")
        H = np.array([0 if z is None else (np.shape(z)[-1] - 1) // 2 for z in self.Z], dtype=int)
        M = np.array([0 if y is None else np.shape(y)[0] for y in self.Y], dtype=int)
        for name, given, derived in (("harmonics", self.harmonics, H), ("samples", self.samples, M)):
            if given is not None and not np.array_equal(np.asarray(given, dtype=int), derived):
                raise ValueError(f"HBStart: {name} do not match the shapes of the coefficients")
        self.harmonics, self.samples = H, M

    def __len__(self) -> int:
        return len(self.Z)

    @property
    def has(self) -> np.ndarray:
        """Bool (B,): rows that carry a state."""
        return np.array([z is not None and y is not None for z, y in zip(self.Z, self.Y)], dtype=bool)

    def take(self, idx) -> "HBStart":
        """The states of rows ``idx`` (int array, repeats allowed; the arrays are shared, not copied)."""
        idx = np.asarray(idx, dtype=int).reshape(-1)
        return HBStart([self.Z[i] for i in idx], [self.Y[i] for i in idx])

    @classmethod
    def empty(cls, n: int) -> "HBStart":
        """``n`` rows without a state."""
        return cls([None] * n, [None] * n)
