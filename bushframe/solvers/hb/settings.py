"""Settings, per-row results and warm-start states of the harmonic-balance solver."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class HBSettings:
    """Settings of the harmonic-balance solver.

    Parameters
    ----------
    harmonics : int
        Harmonics ``H`` of the first attempt.
    max_harmonics : int
        Largest ``H``.
    k_tol : float
        Relative change of ``K`` between consecutive refinements (of ``H`` or
        of ``M``) below which a row is resolved [-]. The default 1e-3 gives
        K to about 5e-4 (IV-1 sweep: 0.4 s); 1e-5 gives about 6e-6 (1.7 s).
    newton_tol : float
        Newton stops when the estimated error of the unknowns, relative to
        each variable's oscillation amplitude, is below this [-].
    max_iterations : int
        Newton iterations per refinement level.
    samples_per_harmonic : int
        Instants of the first level, ``M0 = samples_per_harmonic * H``
        (at least ``2H + 2``); 4 controls aliasing.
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

    Notes
    -----
    A row whose ``K`` has not settled when a refinement would exceed
    ``max_harmonics`` or ``max_samples`` is reported as not converged
    (``K`` NaN, reason set; the last value is in ``diagnostics["K_last"]``).
    """

    harmonics: int = 8
    max_harmonics: int = 128
    k_tol: float = 1e-3
    newton_tol: float = 1e-9
    max_iterations: int = 40
    samples_per_harmonic: int = 4
    max_samples: int = 4096
    dense_max: int = 256
    continuation: bool = True
    blas_threads: int | None = 1
    traces: bool = False
    trace_points: int | None = None
    batch_rows: int | None = 256


@dataclass
class HBResult:
    """Per-row outcome of a harmonic-balance solve (rows in batch order).

    Attributes
    ----------
    K : complex ndarray (B,)
        Dynamic stiffness ``F1/X1`` [N/m]; NaN where not converged.
    converged : bool ndarray (B,)
    diagnostics : dict of str to ndarray
        ``harmonics`` (int, ``H`` of the reported solution), ``samples``
        (int, ``M``), ``residual`` (scaled residual RMS after the last Newton
        step [-]), ``reason`` (object array of str, ``''`` when fine),
        ``harmonic_ratio_2_5`` ((B, 4) ``|F_k|/|F_1|`` of ``F_T``,
        k = 2..5 [-]), ``k_change`` (relative change of ``K`` at the last
        refinement [-]), ``iterations`` (Newton iterations over all levels),
        ``min_pressure_pa`` (lowest node pressure over the period [Pa]; NaN
        without hydraulic nodes), ``K_last`` (last computed ``K`` [N/m],
        also for rows that did not settle).
    settings : dict
        The settings used and ``elapsed_s`` [s].
    traces : dict, optional
        With ``settings.traces``: ``t`` [s], ``x`` [m], ``F_T`` [N],
        ``force[<element>]`` [N], ``p[<node>]`` [Pa] and every state name,
        each (B, N) over one period (NaN rows where not converged);
        ``excitation_contribution`` maps the elements at the excitation node
        to the sign of their force in ``F_T``.
    state : HBStart, optional
        Final state of every converged row (``None`` entries elsewhere): the
        warm start of :func:`solve_hb` for nearby parameter sets.

    Notes
    -----
    With a warm start, ``diagnostics`` also holds ``warm_start`` (bool,
    rows whose reported solution came from the given state; a row with a
    state but ``False`` fell back to a cold solve).
    """

    K: np.ndarray
    converged: np.ndarray
    diagnostics: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    traces: dict | None = None
    state: "HBStart | None" = None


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
    ``M = 512`` about 50 kB). :attr:`HBResult.state` holds the state of every
    converged row (``None`` for the others).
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
