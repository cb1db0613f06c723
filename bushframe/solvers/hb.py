"""Harmonic balance (HB) for the periodic steady state of any assembled network.

Formulation
-----------
The unknowns of a row are the real Fourier coefficients of every **state**
``z_l(t)`` of the :class:`~bushframe.assembler.Assembly`, harmonics
``0..H``, stored as ``[a_0, a_1..a_H, b_1..b_H]`` with
``z(t) = a_0 + sum_k a_k cos(k w t) + b_k sin(k w t)``, together with the
**algebraic unknowns** ``y`` at ``M`` collocation instants ``t_j = j T / M``
of one period (``M >= 2H + 2``). The equations are

* the algebraic equations ``r(z_j, y_j, x_j, xdot_j, d_j) = 0`` of
  :meth:`Assembly.evaluate <bushframe.assembler.Assembly.evaluate>` at every
  instant (``y`` is not band-limited: it carries what the nonlinear laws make
  of the band-limited states),
* the state equations projected on harmonics ``0..H`` by alternating
  frequency-time evaluation (AFT): ``D P[g(z)] - P[h(z, y, d)] = 0`` with
  ``D`` the spectral time derivative (``i k w``) and ``P`` the DFT of the
  ``M`` instants. ``g = z`` and ``h = dz/dt`` for mechanical displacements,
  inertance flows and internal element states; a compliance state uses the
  conservative form ``g = W(dp) = int_rest^dp C``, the volume taken up since
  rest, with ``h = q``, so that the discretisation conserves volume exactly,
* fractional inputs exact per harmonic: ``D^alpha`` of harmonic ``k`` is
  ``(i k w)^alpha`` applied to the deviation from rest (zero mean term);
  excitation ``x(t) = (x_a/2) sin(w t)`` enters exactly,
* one **invariant** per closed incompressible hydraulic region (hydraulic
  nodes joined by resistances and inertances that do not reach ground): the
  region's volume balance ``sum A (u_a - u_b) + sum W``, which time marching
  from rest keeps at its rest value 0 and which the mean state equations
  leave undetermined, replaces one mean state equation of the region.

Newton's method acts on ``(Z, y_j)`` with the exact Jacobian: the element
partials at the instants (``dF/du``, ``dF/dd`` of mechanical elements,
``dF/dv`` of velocity-dependent ones, ``dpressure_drop`` of resistances,
inertance and compliance laws; finite differences for elements that give
only a time law) are eliminated instant by instant
(``dy_j = -r_y^-1 (r + r_z dz_j + r_d dd_j)``, a forward substitution in the
block-triangular order of :meth:`Assembly.block_plan
<bushframe.assembler.Assembly.block_plan>`, dense LU where that fails), and
the state Jacobian ``D P diag(g') E - P diag(h_z) E - P diag(h_d) E Lambda``
is assembled from the DFT of the partials (Toeplitz-plus-Hankel blocks in the
harmonic index) and solved batched by dense LU over all rows; above
``dense_max`` unknowns it is applied matrix-free inside GMRES, preconditioned
by the exact Jacobian of the lower harmonics. A backtracking line search on a
scaled residual keeps the iteration robust.

Resolution
----------
Two resolutions are adapted per row until ``K`` settles to ``k_tol``
(relative change between consecutive refinements): the harmonic count ``H``
and the number of instants ``M``. A sharp law such as the friction
``mu tanh(sigma v)`` with ``sigma = 1000 s/m`` leaves the states smooth
(``H = 8..16`` resolves IV-1 to about 1e-7 at 2 mm) but makes the DFT
quadrature of the element laws converge slowly until the instants resolve
the ``tanh`` width (about ``4 sigma |v|_max`` instants per period); refining
``M`` at fixed ``H`` costs ``O(M)`` instead of the ``O(H^3)`` of more
harmonics. From ``(H0, M0 = samples_per_harmonic * H0)``, ``M`` is doubled
until ``K`` settles (or ``M >= 16 H``, where aliasing no longer masks the
harmonic check), then ``H`` is doubled (keeping ``M >= samples_per_harmonic *
H``) until ``K`` settles, then ``M`` again until it settles.

All rows start from the linearised network's response
(:meth:`Assembly.transfer_matrix <bushframe.assembler.Assembly.transfer_matrix>`)
and are solved together; rows that fail fall back to continuation in
frequency from converged rows of the same amplitude and parameters, with
sub-steps when needed.

Warm starts
-----------
Every converged row hands back its final state (:attr:`HBResult.state`, an
:class:`HBStart`: the state coefficients ``Z``, the algebraic unknowns ``Y``
at the instants and the ``(H, M)`` they belong to). ``solve_hb(...,
start=state)`` starts those rows' damped Newton iteration from it at the
given ``(H, M)`` instead of from the linear response at ``(H0, M0)``; with
``refine=False`` they stop there (converged iff Newton converges, ``K`` from
that discretisation), which is what finite differences of ``K`` across
nearby parameter sets want: every set on the same discretisation, a few
Newton iterations each. A warm row whose Newton iteration fails restarts
cold (``fallback=True``).

``K = F1 / X1`` is the ratio of the first-harmonic DFT coefficients of
``F_T`` (at the ``M`` instants) and of ``x``; for a linear network it equals
``K(i w)`` of :meth:`Assembly.stiffness <bushframe.assembler.Assembly.stiffness>`.
"""
from __future__ import annotations

import contextlib
import ctypes
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..assembler import Assembly, Prepared
from ..errors import SolverInterrupted

__all__ = ["HBSettings", "HBResult", "HBStart", "solve_hb"]

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(6)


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


# ---------------------------------------------------------------------------
# BLAS threads
# ---------------------------------------------------------------------------

_BLAS_SETTER: list = []


def _blas_thread_setter():
    """``openblas_set_num_threads_local`` of the OpenBLAS numpy uses, or None (cached)."""
    if not _BLAS_SETTER:
        fun = None
        try:
            with open("/proc/self/maps") as fh:
                paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and "/" in ln})
            for path in paths:
                lib = ctypes.CDLL(path)
                fun = getattr(lib, "openblas_set_num_threads_local", None)
                if fun is not None:
                    fun.restype, fun.argtypes = ctypes.c_int, [ctypes.c_int]
                    break
        except (OSError, AttributeError, IndexError):
            fun = None
        _BLAS_SETTER.append(fun)
    return _BLAS_SETTER[0]


@contextlib.contextmanager
def _blas_threads(n: int | None):
    """Set the calling thread's BLAS threads to n for the block (no-op if unsupported)."""
    fun = _blas_thread_setter() if n else None
    old = None
    if fun is not None:
        try:
            old = fun(int(n))
        except (OSError, ValueError):
            old = None
    try:
        yield
    finally:
        if old is not None:
            fun(old)


# ---------------------------------------------------------------------------
# real Fourier basis [a_0, a_1..a_H, b_1..b_H]
# ---------------------------------------------------------------------------

def _synth(C: np.ndarray, M: int) -> np.ndarray:
    """Samples (..., M) of the real Fourier series C (..., 2H+1)."""
    H = (C.shape[-1] - 1) // 2
    spec = np.zeros(C.shape[:-1] + (M // 2 + 1,), dtype=complex)
    spec[..., 0] = C[..., 0] * M
    spec[..., 1:H + 1] = (C[..., 1:H + 1] - 1j * C[..., H + 1:]) * (0.5 * M)
    return np.fft.irfft(spec, n=M, axis=-1)


def _analyse(s: np.ndarray, H: int) -> np.ndarray:
    """Real Fourier coefficients (..., 2H+1) of samples s (..., M) (DFT projection)."""
    M = s.shape[-1]
    w = np.fft.rfft(s, axis=-1)[..., :H + 1] * (1.0 / M)
    out = np.empty(s.shape[:-1] + (2 * H + 1,))
    out[..., 0] = w[..., 0].real
    out[..., 1:H + 1] = 2.0 * w[..., 1:].real
    out[..., H + 1:] = -2.0 * w[..., 1:].imag
    return out


def _ddt(C: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Spectral time derivative of C (R, ..., 2H+1); omega (R,)."""
    H = (C.shape[-1] - 1) // 2
    kw = omega.reshape((-1,) + (1,) * (C.ndim - 1)) * np.arange(1, H + 1)
    out = np.zeros_like(C)
    out[..., 1:H + 1] = kw * C[..., H + 1:]
    out[..., H + 1:] = -kw * C[..., 1:H + 1]
    return out


def _ddt_rows(T: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``D @ T`` for matrices T (R, ..., 2H+1, n)."""
    H = (T.shape[-2] - 1) // 2
    kw = (omega.reshape((-1,) + (1,) * (T.ndim - 1)) * np.arange(1, H + 1)[:, None])
    out = np.zeros_like(T)
    out[..., 1:H + 1, :] = kw * T[..., H + 1:, :]
    out[..., H + 1:, :] = -kw * T[..., 1:H + 1, :]
    return out


def _frac_coeffs(omega: np.ndarray, alpha: np.ndarray, H: int):
    """``(k w)^alpha cos(alpha pi/2)`` and ``sin`` (R, nf, H) of ``(i k w)^alpha``."""
    kw = omega[:, None, None] * np.arange(1, H + 1)
    mag = kw ** alpha[:, :, None]
    th = 0.5 * np.pi * alpha[:, :, None]
    return mag * np.cos(th), mag * np.sin(th)


def _frac_apply(U: np.ndarray, mc: np.ndarray, ms: np.ndarray) -> np.ndarray:
    """``(i k w)^alpha`` applied to real coefficients U (R, nf, 2H+1); mean term 0."""
    H = (U.shape[-1] - 1) // 2
    a, b = U[..., 1:H + 1], U[..., H + 1:]
    out = np.zeros_like(U)
    out[..., 1:H + 1] = mc * a + ms * b
    out[..., H + 1:] = mc * b - ms * a
    return out


def _frac_cols(T: np.ndarray, mc: np.ndarray, ms: np.ndarray) -> np.ndarray:
    """``T @ Lambda`` for T (R, n_s, nf, N1, N1), Lambda of (R, nf) orders."""
    H = (T.shape[-1] - 1) // 2
    mc = mc[:, None, :, None, :]
    ms = ms[:, None, :, None, :]
    a, b = T[..., 1:H + 1], T[..., H + 1:]
    out = np.zeros_like(T)
    out[..., 1:H + 1] = mc * a - ms * b
    out[..., H + 1:] = ms * a + mc * b
    return out


_PRODUCT_MAPS: dict = {}


def _product_map(H: int, M: int):
    """Gather indices and signs of :func:`_product_matrix` for (H, M), cached."""
    key = (H, M)
    if key not in _PRODUCT_MAPS:
        k = np.arange(H + 1)
        km = (k[:, None] - k[None, :]) % M
        kp = (k[:, None] + k[None, :]) % M
        N1 = 2 * H + 1
        i1 = np.empty((N1, N1), dtype=np.intp)
        i2 = np.empty((N1, N1), dtype=np.intp)
        s1 = np.empty((N1, N1))
        s2 = np.empty((N1, N1))
        # v = [Re gamma (M), Im gamma (M)]; entry = s1 v[i1] + s2 v[i2]
        i1[:H + 1, :H + 1], i2[:H + 1, :H + 1] = km, kp                         # a <- a: Re(g_- + g_+)
        s1[:H + 1, :H + 1], s2[:H + 1, :H + 1] = 1.0, 1.0
        i1[:H + 1, H + 1:], i2[:H + 1, H + 1:] = M + km[:, 1:], M + kp[:, 1:]   # a <- b: Im(g_- - g_+)
        s1[:H + 1, H + 1:], s2[:H + 1, H + 1:] = 1.0, -1.0
        i1[H + 1:, :H + 1], i2[H + 1:, :H + 1] = M + km[1:, :], M + kp[1:, :]   # b <- a: -Im(g_- + g_+)
        s1[H + 1:, :H + 1], s2[H + 1:, :H + 1] = -1.0, -1.0
        i1[H + 1:, H + 1:], i2[H + 1:, H + 1:] = km[1:, 1:], kp[1:, 1:]         # b <- b: Re(g_- - g_+)
        s1[H + 1:, H + 1:], s2[H + 1:, H + 1:] = 1.0, -1.0
        s1[0] *= 0.5                                                           # the mean row
        s2[0] *= 0.5
        _PRODUCT_MAPS[key] = (i1.reshape(-1), i2.reshape(-1), s1.reshape(-1), s2.reshape(-1))
    return _PRODUCT_MAPS[key]


def _product_matrix(g: np.ndarray, H: int) -> np.ndarray:
    """Matrix (..., N1, N1) of ``Z -> P[g(t) * E Z]`` for samples g (..., M).

    Built from the DFT of g (Toeplitz plus Hankel in the harmonic index),
    discrete-exact for any ``M >= 2H + 1``.
    """
    M = g.shape[-1]
    gam = np.fft.fft(g, axis=-1) * (1.0 / M)
    v = np.concatenate([gam.real, gam.imag], axis=-1)
    i1, i2, s1, s2 = _product_map(H, M)
    N1 = 2 * H + 1
    out = v[..., i1] * s1
    out += v[..., i2] * s2
    return out.reshape(g.shape[:-1] + (N1, N1))


class _TriSolve:
    """Batched solve of the algebraic Jacobian by its block-triangular order.

    Uses :meth:`Assembly.block_plan`: equations are matched to unknowns and
    grouped into levels whose blocks only read unknowns of earlier levels, so
    ``J x = b`` is a forward substitution (divisions for 1 x 1 blocks, small
    dense solves otherwise). Instants with a negligible pivot fall back to a
    dense LU.
    """

    def __init__(self, plan, m: int, pattern: np.ndarray | None = None):
        self.m = m
        self.steps = []
        done: list = []
        for lv in plan.levels:
            for br, bc in lv.blocks:
                br = np.asarray(br, dtype=np.intp)
                bc = np.asarray(bc, dtype=np.intp)
                prev = [c for c in done if pattern is None or np.any(pattern[br, c])]
                prev = np.asarray(prev, dtype=np.intp)
                # flat indices into J.reshape(N, m*m) of the coupling to earlier unknowns
                cpl = (br[:, None] * m + prev[None, :]) if len(prev) else None
                self.steps.append((br, bc, prev, cpl))
            done += [int(c) for c in lv.cols]

    def solve(self, J: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``J^-1 b`` for J (N, m, m), b (N, m, q)."""
        Jt = np.ascontiguousarray(J.transpose(1, 2, 0))          # (m, m, N): instants last
        bt = np.ascontiguousarray(b.transpose(1, 2, 0))          # (m, q, N)
        return self.solve_t(Jt, bt).transpose(2, 0, 1)

    def solve_t(self, Jt: np.ndarray, bt: np.ndarray) -> np.ndarray:
        """``J^-1 b`` in instants-last layout: Jt (m, m, N), bt (m, q, N) -> (m, q, N)."""
        m, q, N = bt.shape
        Xt = np.empty_like(bt)
        bad = np.zeros(N, dtype=bool)
        rowmax = np.max(np.abs(Jt), axis=1)                      # (m, N)
        for br, bc, prev, _ in self.steps:
            if len(bc) == 1:
                r, c = br[0], bc[0]
                rhs = bt[r].copy()
                for c2 in prev:
                    rhs -= Jt[r, c2] * Xt[c2]
                piv = Jt[r, c]
                bad |= np.abs(piv) <= 1e-13 * rowmax[r]
                with np.errstate(divide="ignore", invalid="ignore"):
                    Xt[c] = rhs / piv
            else:
                rhs = bt[br].copy()                               # (nb, q, N)
                for c2 in prev:
                    rhs -= Jt[br, c2][:, None, :] * Xt[c2][None]
                A = Jt[br[:, None], bc[None, :]].transpose(2, 0, 1)   # (N, nb, nb)
                Xt[bc] = _solve_small(A, rhs.transpose(2, 0, 1)).transpose(1, 2, 0)
        if np.any(bad):
            idx = np.flatnonzero(bad)
            Xt[:, :, idx] = _solve_small(Jt[:, :, idx].transpose(2, 0, 1),
                                         bt[:, :, idx].transpose(2, 0, 1)).transpose(1, 2, 0)
        return Xt


def _solve_small(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``A^-1 b``; rows with a singular A get a least-squares answer (NaN if hopeless)."""
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        out = np.empty(np.broadcast_shapes(A.shape[:-2], b.shape[:-2]) + b.shape[-2:])
        for i in range(A.shape[0]):
            try:
                out[i] = np.linalg.solve(A[i], b[i])
            except np.linalg.LinAlgError:
                out[i] = np.linalg.lstsq(A[i], b[i], rcond=None)[0]
        return out


def _fd(fun, x: np.ndarray) -> np.ndarray:
    h = 1e-6 * np.maximum(np.abs(x), 1e-9) + 1e-12
    return (fun(x + h) - fun(x - h)) / (2 * h)


def _product_blocks(g: np.ndarray, H: int) -> np.ndarray:
    """:func:`_product_matrix` of g (R, nb, M), with time-constant blocks as scaled identities."""
    R, nb, M = g.shape
    N1 = 2 * H + 1
    scale = np.max(np.abs(g)) if g.size else 0.0
    const = np.all(np.abs(g - g[..., :1]) <= 1e-14 * scale, axis=(0, 2))
    out = np.zeros((R, nb, N1, N1))
    ci = np.flatnonzero(const)
    if len(ci):
        d = np.arange(N1)
        out[:, ci[:, None], d, d] = g[:, ci, :1]
    vi = np.flatnonzero(~const)
    if len(vi):
        out[:, vi] = _product_matrix(g[:, vi], H)
    return out


# ---------------------------------------------------------------------------
# network structure seen by HB
# ---------------------------------------------------------------------------

class _Structure:
    """Index maps from an :class:`Assembly` that HB needs (independent of the batch)."""

    def __init__(self, asm: Assembly):
        self.asm = asm
        els = asm.network.elements
        self.els = els
        self.n_s, self.m = asm.n_states, asm.m
        self.nmf, self.nhf = len(asm.mech_free), len(asm.hyd_free)
        self.nr, self.ni, self.nc = len(asm.res), len(asm.ine), len(asm.com)
        self.nmech = len(asm.mech)
        n_s = self.n_s
        # element displacement u_k = sum_l Cu[k, l] z_l + cx[k] x
        self.Cu = np.zeros((self.nmech, n_s))
        self.cx = np.zeros(self.nmech)
        for k in range(self.nmech):
            for col, sg in ((asm.mech_a[k], 1.0), (asm.mech_b[k], -1.0)):
                if col >= 2:
                    self.Cu[k, asm.zu[col - 2]] += sg
                elif col == 1:
                    self.cx[k] += sg
        # force-balance rows: r[n] gets Dm[k, 2+n] F_k
        self.Dmf = asm.Dm[:, 2:]                                   # (nmech, nmf)
        self.Su = self.Dmf[:, :, None] * self.Cu[:, None, :]       # (nmech, nmf, n_s)
        self.frac = list(asm.frac)
        self.fpos = [asm.frac_pos[i] for i in self.frac]
        self.nf = len(self.frac)
        self.Cf = self.Cu[self.fpos] if self.nf else np.zeros((0, n_s))
        self.cxf = self.cx[self.fpos] if self.nf else np.zeros(0)
        self.fparam = [type(els[i].element).fractional for i in self.frac]
        # fractional elements whose displacement involves states (the others depend on x only)
        self.fe = [f for f in range(self.nf) if np.any(self.Cf[f] != 0.0)]
        self.fe_elem = {self.frac[f]: j for j, f in enumerate(self.fe)}
        # constant state couplings of the algebraic residual
        self.rz_const = np.zeros((self.m, n_s))
        for k in range(self.ni):
            for h in range(1, asm.nh_all):
                self.rz_const[self.nmf + h - 1, asm.zq[k]] += asm.Dbr[self.nr + k, h]
        for k in range(self.nc):
            self.rz_const[self.nmf + self.nhf + self.nr + k, asm.zs[k]] = -1.0
        # state rates h: u' = v, (conservative) compliance volume rate q
        self.hy_const = np.zeros((n_s, self.m))
        for i in range(self.nmf):
            self.hy_const[asm.zu[i], asm.iv[i]] = 1.0
        for k in range(self.nc):
            self.hy_const[asm.zs[k], asm.iqc[k]] = 1.0
        # inertance pressure columns in y (None for ground)
        self.ine_p = []
        for k in range(self.ni):
            a, b = asm.br_a[self.nr + k], asm.br_b[self.nr + k]
            self.ine_p.append((asm.ip[a - 1] if a >= 1 else None, asm.ip[b - 1] if b >= 1 else None))
        self.is_com = np.zeros(n_s, dtype=bool)
        self.is_com[asm.zs] = True
        self.zint = dict(asm.zint)
        self.invariants = self._find_invariants()

    def _find_invariants(self) -> list[dict]:
        """Volume balances of closed incompressible hydraulic regions.

        Returns one dict per region: ``pivot`` (state whose mean equation it
        replaces), ``u`` list of ``(state, transformer, sign)``, ``x`` list of
        ``(transformer, sign)``, ``c`` list of ``(compliance k, sign)``.
        """
        asm = self.asm
        nh = asm.nh_all
        parent = list(range(nh))

        def find(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for k in range(self.nr + self.ni):
            a, b = find(asm.br_a[k]), find(asm.br_b[k])
            if a != b:
                parent[max(a, b)] = min(a, b)
        comps: dict[int, set] = {}
        for n in range(1, nh):
            comps.setdefault(find(n), set()).add(n)
        g0 = find(0)
        out, used = [], set()
        for root, S in comps.items():
            if root == g0:
                continue
            inv = {"u": [], "x": [], "c": []}
            for t in range(len(asm.tr)):
                s = float((asm.tr_ha[t] in S) - (asm.tr_hb[t] in S))
                if s == 0.0:
                    continue
                for col, sg in ((asm.tr_ma[t], 1.0), (asm.tr_mb[t], -1.0)):
                    if col >= 2:
                        inv["u"].append((int(asm.zu[col - 2]), t, s * sg))
                    elif col == 1:
                        inv["x"].append((t, s * sg))
            for k in range(self.nc):
                kk = self.nr + self.ni + k
                s = float((asm.br_b[kk] in S) - (asm.br_a[kk] in S))
                if s != 0.0:
                    inv["c"].append((k, s))
            # net structural coefficient per state
            coef: dict[int, float] = {}
            for l, t, s in inv["u"]:
                coef[l] = coef.get(l, 0.0) + s
            for k, s in inv["c"]:
                coef[int(asm.zs[k])] = coef.get(int(asm.zs[k]), 0.0) + s
            cands = [l for l, c in coef.items() if c != 0.0 and l not in used]
            if not cands:
                continue
            inv["pivot"] = min(cands)
            used.add(inv["pivot"])
            out.append(inv)
        return out


class _Rows:
    """Batch rows solved together: parameters, excitation, rest values, scales."""

    def __init__(self, st: _Structure, prep: Prepared, omega, amp, zrest, yrest):
        self.prep = prep
        self.R = prep.B
        self.omega = np.asarray(omega, dtype=float)
        self.amp = np.asarray(amp, dtype=float)
        self.zrest, self.yrest = zrest, yrest
        self.alpha = (np.stack([prep.eparams[i][p] for i, p in zip(st.frac, st.fparam)], axis=1)
                      if st.nf else np.zeros((self.R, 0)))
        self.zscale = np.ones((self.R, st.n_s))
        self.yscale = np.ones((self.R, st.m))
        self.gscale = np.ones((self.R, st.n_s))
        self.rscale = None
        self._flat: dict = {}

    _ARRAYS = ("omega", "amp", "zrest", "yrest", "alpha", "zscale", "yscale", "gscale")

    def take(self, idx) -> "_Rows":
        """The rows ``idx`` (scales and residual scales included)."""
        idx = np.asarray(idx, dtype=int)
        new = object.__new__(_Rows)
        new.prep = self.prep.take(idx)
        new.R = len(idx)
        for a in self._ARRAYS:
            setattr(new, a, getattr(self, a)[idx])
        new.rscale = None if self.rscale is None else self.rscale[idx]
        new._flat = {}
        return new

    def flat(self, M: int, k0: bool = True) -> Prepared:
        """The rows' Prepared repeated over M instants (row-major: row, instant).

        With ``k0=False`` the constant Jacobian ``K0`` is left out (a
        placeholder), for evaluations that do not ask the assembler for its
        Jacobian.
        """
        key = (M, k0)
        if key not in self._flat:
            idx = np.repeat(np.arange(self.R), M)
            p = self.prep
            if k0:
                self._flat = {key: p.take(idx)}
            else:
                m = p.K0.shape[1]
                self._flat = {key: replace(p, B=len(idx), K0=np.zeros((0, m, m)), areas=p.areas[idx],
                                           eparams=[{k: v[idx] for k, v in ep.items()} for ep in p.eparams])}
        return self._flat[key]


# ---------------------------------------------------------------------------
# the solver
# ---------------------------------------------------------------------------

_ROW_KEYS = ("Rs", "Reff", "r", "FT", "J", "phi", "Pmin", "hz", "hd", "gp")
_FLAT_KEYS = ("Gt",)  #: instants-last arrays (..., R*M)


def _ev_take(ev: dict, idx: np.ndarray, M: int) -> dict:
    """The rows ``idx`` of an evaluation."""
    flat = (idx[:, None] * M + np.arange(M)).reshape(-1)
    out = {}
    for k, v in ev.items():
        if k in _ROW_KEYS:
            out[k] = v[idx]
        elif k in _FLAT_KEYS:
            out[k] = v[..., flat]
    return out


class _HB:
    """Harmonic-balance machinery for one assembly (see the module docstring)."""

    def __init__(self, asm: Assembly, settings: HBSettings):
        self.asm = asm
        self.st = _Structure(asm)
        self.set = settings
        self.tri = None

    # ---------------------------------------------------------------- instants
    def excitation(self, rows: _Rows, M: int):
        """``x`` [m] and ``xdot`` [m/s] at the M instants, (R, M) each."""
        th = 2 * np.pi * np.arange(M) / M
        half = 0.5 * rows.amp[:, None]
        return half * np.sin(th), half * rows.omega[:, None] * np.cos(th)

    def frac_inputs(self, rows: _Rows, Z: np.ndarray, H: int, M: int, sel=None, with_x: bool = True):
        """Samples (R, n, M) of ``D^alpha u`` of fractional elements ``sel`` (default all)."""
        st = self.st
        sel = np.arange(st.nf) if sel is None else np.asarray(sel, dtype=int)
        U = np.einsum("fl,rln->rfn", st.Cf[sel], Z)
        if with_x:
            U[:, :, H + 1] += st.cxf[sel][None, :] * (0.5 * rows.amp[:, None])
        mc, ms = _frac_coeffs(rows.omega, rows.alpha[:, sel], H)
        return _synth(_frac_apply(U, mc, ms), M)

    def compliance_volume(self, P: Prepared, k: int, s: np.ndarray, s0: np.ndarray):
        """``W = int_{s0}^{s} C`` [m^3] and ``C(s)`` [m^5/N] of compliance k (Gauss-Legendre)."""
        i = self.asm.com[k]
        el, ep = self.st.els[i].element, P.eparams[i]
        half = 0.5 * (s - s0)
        mid = 0.5 * (s + s0)
        W = np.zeros_like(s)
        for xq, wq in zip(_GAUSS_X, _GAUSS_W):
            W += wq * el.compliance(ep, mid + half * xq)
        return W * half, el.compliance(ep, s)

    # ---------------------------------------------------------------- evaluation
    def evaluate(self, rows: _Rows, Z: np.ndarray, Y: np.ndarray, H: int, jac: bool, full: bool = False) -> dict:
        """Residuals, merit and (with ``jac``) the Newton system at the M instants.

        Returns a dict: ``Rs`` (R, n_s, N1) state residual with the invariants
        in place, ``r`` (R, M, m) algebraic residual, ``FT`` (R, M) [N],
        ``Pmin`` (R,) lowest node pressure [Pa], ``phi`` (R,) merit and, with
        ``jac``, ``Reff`` (state residual after the elimination of y), ``J``
        (R, n_s N1, n_s N1) and ``G`` (R*M, m, 1 + n_s + nfe) =
        ``r_y^-1 [r, r_z, r_d]``.
        """
        asm, st = self.asm, self.st
        els = st.els
        R, M = rows.R, Y.shape[1]
        fast = self.tri is not None and not st.zint
        P = rows.flat(M, k0=not fast)
        n_s, m = st.n_s, st.m
        RM = R * M
        zt = _synth(Z, M)                                     # (R, n_s, M)
        z = zt.transpose(0, 2, 1).reshape(RM, n_s)
        xs, vs = self.excitation(rows, M)
        x, xdot = xs.reshape(-1), vs.reshape(-1)
        d = {}
        if st.nf:
            dsm = self.frac_inputs(rows, Z, H, M)
            d = {i: dsm[:, f, :].reshape(-1) for f, i in enumerate(st.frac)}
        y = Y.reshape(RM, m)
        fz = asm.frozen(P, z, x, xdot, d)
        need_jac = jac or rows.rscale is None
        r, Jy, F, Rm = asm.evaluate(P, fz, y, jac=need_jac and not fast)
        Pn = np.zeros((RM, asm.nh_all))
        Pn[:, 1:] = y[:, asm.ip]
        # state rates h and conserved quantities g
        h = np.empty((RM, n_s))
        g = z.copy()
        gp = np.ones((RM, n_s))
        h[:, asm.zu] = y[:, asm.iv]
        dpb = Pn[:, asm.br_a] - Pn[:, asm.br_b]
        dq_dp, dq_dq = [], []
        for k, i in enumerate(asm.ine):
            el, ep = els[i].element, P.eparams[i]
            dp, q = dpb[:, st.nr + k], z[:, asm.zq[k]]
            h[:, asm.zq[k]] = el.flow_derivative(ep, dp, q)
            if need_jac:
                fp = getattr(el, "flow_partials", None)
                if fp is not None:
                    a, b = fp(ep, dp, q)
                else:
                    a = _fd(lambda t: el.flow_derivative(ep, t, q), dp)
                    b = _fd(lambda t: el.flow_derivative(ep, dp, t), q)
                dq_dp.append(a)
                dq_dq.append(b)
        for k in range(st.nc):
            l = asm.zs[k]
            h[:, l] = y[:, asm.iqc[k]]
            g[:, l], gp[:, l] = self.compliance_volume(P, k, z[:, l], np.repeat(rows.zrest[:, l], M))
        V = np.zeros((RM, asm.nm_all))
        V[:, 1] = xdot
        V[:, 2:] = y[:, asm.iv]
        vrel = V[:, asm.mech_a] - V[:, asm.mech_b]
        for i, idx in st.zint.items():
            k = asm.frac_pos[i]
            h[:, idx] = np.asarray(els[i].element.state_rhs(P.eparams[i], fz["u"][:, k], vrel[:, k], d.get(i),
                                                             z[:, idx].T)).T
        gt = g.reshape(R, M, n_s).transpose(0, 2, 1)
        Rg = _ddt(_analyse(gt, H), rows.omega)
        Phi = self.invariant_values(rows, zt, gt, xs)
        Rs = Rg - _analyse(h.reshape(R, M, n_s).transpose(0, 2, 1), H)
        self.put_invariants(Rs, Phi)
        out = {"Rs": Rs, "r": r.reshape(R, M, m), "FT": Rm[:, 1].reshape(R, M),
               "Pmin": (Pn[:, 1:].reshape(R, -1).min(axis=1) if asm.nh_all > 1 else np.full(R, np.nan))}
        if full:
            out.update(F=F, Rm=Rm, P=Pn, z=z)
        if not need_jac:
            out["phi"] = self.merit(rows, out)
            return out
        # ---- partials at the instants
        if self.tri is not None and not st.zint:
            G_t, hz_t, hd_t, h_lin = self._partials_fast(rows, P, fz, z, y, vrel, d, r, h, dq_dp, dq_dq, M)
            if G_t is None:
                out["phi"] = self.merit(rows, out)
                return out
        else:
            res = self._partials_generic(rows, P, fz, z, y, vrel, d, r, Jy, h, dq_dp, dq_dq, M, jac)
            if res is None:
                out["phi"] = self.merit(rows, out)
                return out
            G_t, hz_t, hd_t, h_lin = res
        out["phi"] = self.merit(rows, out)
        if not jac:
            return out
        Reff = Rg - _analyse(h_lin.reshape(R, M, n_s).transpose(0, 2, 1), H)
        self.put_invariants(Reff, Phi)
        nfe = len(st.fe)
        hz = hz_t.reshape(n_s, n_s, R, M).transpose(2, 0, 1, 3)
        hd = hd_t.reshape(n_s, nfe, R, M).transpose(2, 0, 1, 3)
        out.update(Reff=Reff, Gt=G_t)
        if n_s * (2 * H + 1) <= self.set.dense_max:
            out["J"] = self.jacobian(rows, H, M, hz, hd, gp)
        else:
            out.update(hz=hz, hd=hd, gp=gp.reshape(R, M, n_s))
        return out

    def _partials_fast(self, rows, P, fz, z, y, vrel, d, r, h, dq_dp, dq_dq, M):
        """Eliminated partials in instants-last layout via the block-triangular solve.

        Returns ``G_t`` (m, 1 + n_s + nfe, N) = ``r_y^-1 [r, r_z, r_d]``,
        ``hz_t`` (n_s, n_s, N), ``hd_t`` (n_s, nfe, N) and ``h_lin`` (N, n_s);
        only sets the residual scales (and returns Nones) when the rows have
        none yet and no Jacobian is wanted.
        """
        asm, st = self.asm, self.st
        els = st.els
        N = z.shape[0]
        m, n_s = st.m, st.n_s
        fe = st.fe
        nfe = len(fe)
        u = fz["u"]
        FUt = np.empty((st.nmech, N))
        FDt = np.empty((nfe, N))
        vdep = set(P.vdep)
        Jt = np.empty((m, m, rows.R, M))                                      # (m, m, N)
        Jt[...] = rows.prep.K0.transpose(1, 2, 0)[..., None]
        Jt = Jt.reshape(m, m, N)
        for k, i in enumerate(asm.mech):
            el, ep = els[i].element, P.eparams[i]
            fu, fv, fdd = el.partials(ep, u[:, k], vrel[:, k], d.get(i), None)
            FUt[k] = fu
            if i in st.fe_elem:
                FDt[st.fe_elem[i]] = fdd
            if k in vdep:
                a, b = asm.mech_a[k] - 2, asm.mech_b[k] - 2
                if a >= 0:
                    Jt[a, a] += fv
                if b >= 0:
                    Jt[b, b] += fv
                if a >= 0 and b >= 0:
                    Jt[a, b] -= fv
                    Jt[b, a] -= fv
        for k, i in enumerate(asm.res):
            Jt[st.nmf + st.nhf + k, asm.iqr[k]] -= els[i].element.dpressure_drop(P.eparams[i], y[:, asm.iqr[k]])
        q = 1 + n_s + nfe
        bt = np.empty((m, q, N))
        bt[:, 0, :] = r.T
        bt[:, 1:1 + n_s, :] = st.rz_const[:, :, None]
        if st.nmf:
            bt[:st.nmf, 1:1 + n_s, :] += np.tensordot(st.Su, FUt, axes=(0, 0))
        bt[:, 1 + n_s:, :] = 0.0
        for j, f in enumerate(fe):
            bt[:st.nmf, 1 + n_s + j, :] = st.Dmf[st.fpos[f]][:, None] * FDt[j][None, :]
        if rows.rscale is None:
            R = rows.R
            Jm = np.abs(Jt).reshape(m, m, R, M).max(axis=3).transpose(2, 0, 1)
            rzm = np.abs(bt[:, 1:1 + n_s, :]).reshape(m, n_s, R, M).max(axis=3).transpose(2, 0, 1)
            rows.rscale = self._scale_from(rows, Jm, rzm)
        Gt = self.tri.solve_t(Jt, bt)
        # h_y @ G from the structure of h_y: u' = v, compliance volume rate q, inertance dp
        hyG = np.zeros((n_s, q, N))
        hyG[asm.zu] = Gt[asm.iv]
        hyG[asm.zs] = Gt[asm.iqc]
        for k in range(st.ni):
            pa, pb = st.ine_p[k]
            acc = np.zeros((q, N))
            if pa is not None:
                acc += Gt[pa]
            if pb is not None:
                acc -= Gt[pb]
            hyG[asm.zq[k]] = acc * dq_dp[k]
        h_lin = h - hyG[:, 0, :].T
        hz_t = -hyG[:, 1:1 + n_s, :]
        for k in range(st.ni):
            hz_t[asm.zq[k], asm.zq[k]] += dq_dq[k]
        hd_t = -hyG[:, 1 + n_s:, :]
        return Gt, hz_t, hd_t, h_lin

    def _partials_generic(self, rows, P, fz, z, y, vrel, d, r, Jy, h, dq_dp, dq_dq, M, jac):
        """As :meth:`_partials_fast` with dense LU solves and internal element states."""
        asm, st = self.asm, self.st
        els = st.els
        RM = z.shape[0]
        m, n_s = st.m, st.n_s
        u = fz["u"]
        fe = st.fe
        nfe = len(fe)
        FU = np.zeros((RM, st.nmech))
        FD = np.zeros((RM, nfe))
        for k, i in enumerate(asm.mech):
            el, ep = els[i].element, P.eparams[i]
            zi = z[:, st.zint[i]].T if i in st.zint else None
            fu, _, fdd = el.partials(ep, u[:, k], vrel[:, k], d.get(i), zi)
            FU[:, k] = fu
            if i in st.fe_elem:
                FD[:, st.fe_elem[i]] = fdd
        r_z = np.broadcast_to(st.rz_const, (RM, m, n_s)).copy()
        if st.nmf:
            r_z[:, :st.nmf, :] += (FU @ st.Su.reshape(st.nmech, -1)).reshape(RM, st.nmf, n_s)
        h_y = np.broadcast_to(st.hy_const, (RM, n_s, m)).copy()
        h_z = np.zeros((RM, n_s, n_s))
        h_d = np.zeros((RM, n_s, nfe))
        if st.zint:
            self._internal_partials(P, fz, z, vrel, d, r_z, h_y, h_z, h_d)
        if rows.rscale is None:
            R = rows.R
            Jm = np.abs(Jy).reshape(R, M, m, m).max(axis=1) if m else np.zeros((R, 0, 0))
            rzm = np.abs(r_z).reshape(R, M, m, n_s).max(axis=1)
            rows.rscale = self._scale_from(rows, Jm, rzm)
        if not jac:
            return None
        r_d = np.zeros((RM, m, nfe))
        for j, f in enumerate(fe):
            r_d[:, :st.nmf, j] = FD[:, j, None] * st.Dmf[st.fpos[f]][None, :]
        for k in range(st.ni):
            l = asm.zq[k]
            pa, pb = st.ine_p[k]
            if pa is not None:
                h_y[:, l, pa] += dq_dp[k]
            if pb is not None:
                h_y[:, l, pb] -= dq_dp[k]
            h_z[:, l, l] += dq_dq[k]
        rhs = np.concatenate([r[:, :, None], r_z, r_d], axis=2)
        G = (self.tri.solve(Jy, rhs) if self.tri is not None else _solve_small(Jy, rhs)) if m else rhs
        hyG = np.einsum("qlm,qmc->qlc", h_y, G) if m else np.zeros((RM, n_s, rhs.shape[2]))
        h_lin = h - hyG[:, :, 0]
        hz_t = (h_z - hyG[:, :, 1:1 + n_s]).transpose(1, 2, 0)
        hd_t = (h_d - hyG[:, :, 1 + n_s:]).transpose(1, 2, 0)
        return G.transpose(1, 2, 0), hz_t, hd_t, h_lin

    def _internal_partials(self, P, fz, z, vrel, d, r_z, h_y, h_z, h_d):
        """Finite-difference partials of mechanical elements with internal states."""
        asm, st = self.asm, self.st
        els = st.els
        u = fz["u"]
        for i, idx in st.zint.items():
            k = asm.frac_pos[i]
            el, ep = els[i].element, P.eparams[i]
            zi = z[:, idx].T.copy()
            v = vrel[:, k] if k in P.vdep else None
            di = d.get(i)

            def rhs(uu, vv, dd, zz):
                return np.asarray(el.state_rhs(ep, uu, vv, dd, zz)).T

            for j in range(len(idx)):
                def with_j(t, j=j):
                    zz = zi.copy()
                    zz[j] = t
                    return zz

                dF = _fd(lambda t: el.force(ep, u[:, k], v, di, with_j(t)), zi[j])
                r_z[:, :st.nmf, idx[j]] += dF[:, None] * st.Dmf[k][None, :]
                h_z[:, idx, idx[j]] += _fd_vec(lambda t: rhs(u[:, k], vrel[:, k], di, with_j(t)), zi[j])
            du = _fd_vec(lambda t: rhs(t, vrel[:, k], di, zi), u[:, k])
            h_z[:, idx, :] += du[:, :, None] * st.Cu[k][None, None, :]
            dv = _fd_vec(lambda t: rhs(u[:, k], t, di, zi), vrel[:, k])
            for col, sg in ((asm.mech_a[k], 1.0), (asm.mech_b[k], -1.0)):
                if col >= 2:
                    h_y[:, idx, asm.iv[col - 2]] += sg * dv
            if di is not None and i in st.fe_elem:
                h_d[:, idx, st.fe_elem[i]] += _fd_vec(lambda t: rhs(u[:, k], vrel[:, k], t, zi), di)

    def algebraic(self, rows: _Rows, Z: np.ndarray, Y0: np.ndarray, H: int, tol: float = 1e-13,
                  maxiter: int = 30) -> np.ndarray:
        """Solve the algebraic equations at the M instants of Y0 (R, M, m) for given states Z."""
        asm, st = self.asm, self.st
        R, M = rows.R, Y0.shape[1]
        if st.m == 0:
            return Y0.copy()
        P = rows.flat(M)
        z = _synth(Z, M).transpose(0, 2, 1).reshape(R * M, st.n_s)
        xs, vs = self.excitation(rows, M)
        d = {}
        if st.nf:
            dsm = self.frac_inputs(rows, Z, H, M)
            d = {i: dsm[:, f, :].reshape(-1) for f, i in enumerate(st.frac)}
        fz = asm.frozen(P, z, xs.reshape(-1), vs.reshape(-1), d)
        y = Y0.reshape(R * M, st.m).copy()
        ysc = np.repeat(rows.yscale, M, axis=0)
        for _ in range(maxiter):
            r, J, _, _ = asm.evaluate(P, fz, y)
            rhs = r[:, :, None]
            dy = (self.tri.solve(J, rhs) if self.tri is not None else _solve_small(J, rhs))[:, :, 0]
            y = y - dy
            if not np.all(np.abs(dy) <= tol * np.maximum(np.abs(y), ysc)):
                continue
            break
        return y.reshape(R, M, st.m)

    # ---------------------------------------------------------------- invariants
    def invariant_values(self, rows: _Rows, zt, gt, xs) -> list:
        """Mean over the period of each region's volume balance [m^3], (R,) each."""
        out = []
        for inv in self.st.invariants:
            phi = np.zeros(rows.R)
            for l, t, s in inv["u"]:
                phi += s * rows.prep.areas[:, t] * zt[:, l].mean(axis=1)
            for t, s in inv["x"]:
                phi += s * rows.prep.areas[:, t] * xs.mean(axis=1)
            for k, s in inv["c"]:
                phi += s * gt[:, self.asm.zs[k]].mean(axis=1)
            out.append(phi)
        return out

    def put_invariants(self, Rs, Phi) -> None:
        for inv, phi in zip(self.st.invariants, Phi):
            Rs[:, inv["pivot"], 0] = phi

    def invariant_scale(self, rows: _Rows, inv) -> np.ndarray:
        sc = np.zeros(rows.R)
        for l, t, s in inv["u"]:
            sc += np.abs(rows.prep.areas[:, t]) * rows.zscale[:, l]
        for k, s in inv["c"]:
            sc += rows.gscale[:, self.asm.zs[k]]
        return np.maximum(sc, 1e-300)

    # ---------------------------------------------------------------- Jacobian
    def jacobian(self, rows: _Rows, H: int, M: int, hz4, hd4, gp) -> np.ndarray:
        """State Jacobian (R, n_s N1, n_s N1) after the elimination of y.

        ``hz4`` (R, n_s, n_s, M), ``hd4`` (R, n_s, nfe, M): eliminated partials
        of the state rates at the instants; ``gp`` (R*M, n_s): ``dg/dz``.
        """
        st = self.st
        R, n_s = rows.R, st.n_s
        N1 = 2 * H + 1
        J = np.zeros((R, n_s, n_s, N1, N1))
        if n_s == 0:
            return J.reshape(R, 0, 0)
        hz = hz4.reshape(R, n_s * n_s, M)
        nz = np.flatnonzero(np.any(hz != 0.0, axis=(0, 2)))
        if len(nz):
            J.reshape(R, n_s * n_s, N1, N1)[:, nz] = -_product_blocks(hz[:, nz], H)
        Dm = _ddt_rows(np.broadcast_to(np.eye(N1), (R, N1, N1)), rows.omega)
        Tc = {}
        gpr = gp.reshape(R, M, n_s)
        for l in range(n_s):
            if st.is_com[l]:
                Tc[l] = _product_blocks(gpr[:, None, :, l], H)[:, 0]
                J[:, l, l] += _ddt_rows(Tc[l], rows.omega)
            else:
                J[:, l, l] += Dm
        if len(st.fe):
            hd = hd4
            fidx = np.asarray(st.fe)
            mc, ms = _frac_coeffs(rows.omega, rows.alpha[:, fidx], H)
            for j, f in enumerate(st.fe):
                ls = np.flatnonzero(np.any(hd[:, :, j] != 0.0, axis=(0, 2)))
                if not len(ls):
                    continue
                T = _product_blocks(hd[:, ls, j], H)                     # (R, nl, N1, N1)
                TL = _frac_cols(T[:, :, None], mc[:, j:j + 1], ms[:, j:j + 1])[:, :, 0]
                for lp in np.flatnonzero(st.Cf[f]):
                    J[:, ls, lp] -= st.Cf[f, lp] * TL
        for inv in st.invariants:
            p = inv["pivot"]
            J[:, p, :, 0, :] = 0.0
            for l, t, s in inv["u"]:
                J[:, p, l, 0, 0] += s * rows.prep.areas[:, t]
            for k, s in inv["c"]:
                l = self.asm.zs[k]
                J[:, p, l, 0, :] += s * Tc[l][:, 0, :]
        return J.transpose(0, 1, 3, 2, 4).reshape(R, n_s * N1, n_s * N1)

    # ---------------------------------------------------------------- merit
    def merit(self, rows: _Rows, ev: dict) -> np.ndarray:
        """Mean square of the scaled state and algebraic residuals, (R,) [-]."""
        Rs = ev["Rs"] / (rows.omega[:, None, None] * rows.gscale[:, :, None])
        for inv in self.st.invariants:
            Rs[:, inv["pivot"], 0] = ev["Rs"][:, inv["pivot"], 0] / self.invariant_scale(rows, inv)
        phi = np.mean(Rs ** 2, axis=(1, 2)) if Rs.size else np.zeros(rows.R)
        if ev["r"].size:
            phi = phi + np.mean((ev["r"] / rows.rscale[:, None, :]) ** 2, axis=(1, 2))
        return np.where(np.isfinite(phi), phi, np.inf)

    def _scale_from(self, rows: _Rows, Jm, rzm) -> np.ndarray:
        """Scale (R, m) of each algebraic equation from the largest partials over the instants.

        ``Jm`` (R, m, m) and ``rzm`` (R, m, n_s) are ``max_j |dr/dy|`` and
        ``max_j |dr/dz|``; the scale is ``sum |d r/d var| * scale(var)``.
        """
        if self.st.m == 0:
            return np.ones((rows.R, 0))
        sc = np.einsum("ric,rc->ri", Jm, rows.yscale) + np.einsum("ril,rl->ri", rzm, rows.zscale)
        return np.maximum(sc, 1e-300 + 1e-12 * sc.max(axis=1, keepdims=True))

    # ---------------------------------------------------------------- Newton
    def step(self, rows: _Rows, ev: dict, H: int, M: int):
        """Newton update (dZ, dY) and a finiteness flag per row."""
        st = self.st
        R = rows.R
        N = st.n_s * (2 * H + 1)
        Gt = ev["Gt"]                                            # (m, q, R*M)
        good = np.all(np.isfinite(ev["Reff"].reshape(R, -1)), axis=1)
        if st.m:
            good &= np.all(np.isfinite(Gt.reshape(st.m, Gt.shape[1], R, M)), axis=(0, 1, 3))
        if N and "J" in ev:
            J = ev["J"]
            good &= np.all(np.isfinite(J), axis=(1, 2))
            J = np.where(good[:, None, None], J, np.eye(N))
            rhs = np.where(good[:, None], -ev["Reff"].reshape(R, N), 0.0)
            dZ = _solve_small(J, rhs[..., None])[..., 0].reshape(R, st.n_s, 2 * H + 1)
        elif N:
            good &= (np.all(np.isfinite(ev["hz"]), axis=(1, 2, 3)) & np.all(np.isfinite(ev["hd"]), axis=(1, 2, 3))
                     & np.all(np.isfinite(ev["gp"]), axis=(1, 2)))
            dZ = self.krylov_step(rows, ev, H, M, good)
        else:
            dZ = np.zeros((R, 0, 2 * H + 1))
        if st.m:
            corr = Gt[:, 0, :].copy()                                # (m, R*M)
            if st.n_s:
                dz = _synth(dZ, M).transpose(1, 0, 2).reshape(st.n_s, -1)
                for l in range(st.n_s):
                    corr += Gt[:, 1 + l, :] * dz[l]
            if len(st.fe):
                dd = self.frac_inputs(rows, dZ, H, M, sel=st.fe, with_x=False).transpose(1, 0, 2).reshape(
                    len(st.fe), -1)
                for j in range(len(st.fe)):
                    corr += Gt[:, 1 + st.n_s + j, :] * dd[j]
            dY = -corr.T.reshape(R, M, st.m)
        else:
            dY = np.zeros((R, M, 0))
        good &= np.all(np.isfinite(dZ), axis=(1, 2)) & np.all(np.isfinite(dY), axis=(1, 2))
        return dZ, dY, good

    # ---------------------------------------------------------------- matrix-free Newton system
    def matvec(self, rows: _Rows, lin: dict, H: int, M: int, dZ: np.ndarray) -> np.ndarray:
        """State Jacobian (after the elimination of y) times dZ (R, n_s, 2H+1), without forming it."""
        st = self.st
        R, n_s = rows.R, st.n_s
        dz = _synth(dZ, M)                                                   # (R, n_s, M)
        dh = np.einsum("rlkm,rkm->rlm", lin["hz"], dz)
        if len(st.fe):
            dd = self.frac_inputs(rows, dZ, H, M, sel=st.fe, with_x=False)
            dh += np.einsum("rljm,rjm->rlm", lin["hd"], dd)
        dg = dz
        if st.nc:
            dg = dz.copy()
            dg[:, st.is_com] *= lin["gp"].transpose(0, 2, 1)[:, st.is_com]
        out = _ddt(_analyse(dg, H), rows.omega) - _analyse(dh, H)
        for inv in st.invariants:
            val = np.zeros(R)
            for l, t, s in inv["u"]:
                val += s * rows.prep.areas[:, t] * dZ[:, l, 0]
            for k, s in inv["c"]:
                val += s * dg[:, self.asm.zs[k]].mean(axis=1)
            out[:, inv["pivot"], 0] = val
        return out

    def preconditioner(self, rows: _Rows, lin: dict, H: int, M: int):
        """Inverse of the exact Jacobian block of harmonics <= Hc and of the mean-partial blocks above."""
        st = self.st
        R, n_s = rows.R, st.n_s
        Hc = H // 2
        while Hc > 1 and n_s * (2 * Hc + 1) > self.set.dense_max:
            Hc //= 2
        Jc = self.jacobian(rows, Hc, M, lin["hz"], lin["hd"], lin["gp"])
        try:
            Jc_inv = np.linalg.inv(Jc)
        except np.linalg.LinAlgError:
            Jc_inv = np.linalg.pinv(Jc)
        k = np.arange(Hc + 1, H + 1)
        sk = 1j * rows.omega[:, None] * k                                     # (R, K)
        gm = np.ones((R, n_s))
        if st.nc:
            gm[:, st.is_com] = lin["gp"].mean(axis=1)[:, st.is_com]
        A = sk[:, :, None, None] * (np.eye(n_s) * gm[:, None, :])[:, None] - lin["hz"].mean(axis=3)[:, None]
        if len(st.fe):
            hdm = lin["hd"].mean(axis=3)                                      # (R, n_s, nfe)
            for j, f in enumerate(st.fe):
                fr = sk ** rows.alpha[:, f, None]                             # (R, K)
                A -= (hdm[:, None, :, j, None] * fr[:, :, None, None]) * st.Cf[f][None, None, None, :]
        try:
            A_inv = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            A_inv = np.linalg.pinv(A)
        return Hc, Jc_inv, A_inv

    def apply_preconditioner(self, pre, v: np.ndarray, H: int) -> np.ndarray:
        """Preconditioner times v (R, n_s, 2H+1)."""
        Hc, Jc_inv, A_inv = pre
        R, n_s = v.shape[:2]
        out = np.empty_like(v)
        low = np.concatenate([np.arange(Hc + 1), H + 1 + np.arange(Hc)])
        vl = v[:, :, low].reshape(R, -1)
        out[:, :, low] = np.einsum("rij,rj->ri", Jc_inv, vl).reshape(R, n_s, len(low))
        if Hc < H:
            a = v[:, :, Hc + 1:H + 1]
            b = v[:, :, H + 1 + Hc:]
            c = (a - 1j * b).transpose(0, 2, 1)                               # (R, K, n_s)
            x = np.einsum("rkij,rkj->rki", A_inv, c).transpose(0, 2, 1)
            out[:, :, Hc + 1:H + 1] = x.real
            out[:, :, H + 1 + Hc:] = -x.imag
        return out

    def krylov_step(self, rows: _Rows, ev: dict, H: int, M: int, good: np.ndarray) -> np.ndarray:
        """Newton update by preconditioned GMRES (dense LU for rows where GMRES stalls)."""
        st = self.st
        R, n_s, N1 = rows.R, st.n_s, 2 * H + 1
        lin = {k: ev[k] for k in ("hz", "hd", "gp")}
        for k in lin:
            lin[k] = np.where(good.reshape((-1,) + (1,) * (lin[k].ndim - 1)), lin[k], 0.0)
        rhs = np.where(good[:, None, None], -ev["Reff"], 0.0)
        pre = self.preconditioner(rows, lin, H, M)
        x, conv = _gmres(lambda u: self.matvec(rows, lin, H, M, u.reshape(R, n_s, N1)).reshape(R, -1),
                         lambda u: self.apply_preconditioner(pre, u.reshape(R, n_s, N1), H).reshape(R, -1),
                         rhs.reshape(R, -1), tol=1e-11, restart=min(40, n_s * N1), max_restarts=4)
        bad = np.flatnonzero(~conv & good)
        if len(bad):
            sr = rows.take(bad)
            J = self.jacobian(sr, H, M, lin["hz"][bad], lin["hd"][bad], lin["gp"][bad])
            x[bad] = _solve_small(J, rhs.reshape(R, -1)[bad][..., None])[..., 0]
        return x.reshape(R, n_s, N1)

    def newton(self, rows: _Rows, Z: np.ndarray, Y: np.ndarray, H: int, maxit: int):
        """Damped Newton on ``(Z, y_j)`` for all rows.

        Returns
        -------
        Z, Y : solution arrays
        ok : bool (R,)
        its : int (R,)
        res : float (R,)  scaled residual RMS
        reason : object (R,)
        FT : (R, M) transmitted force at the solution [N] (NaN where not ok)
        pmin : (R,) lowest node pressure [Pa]
        """
        st = self.st
        R, M = rows.R, Y.shape[1]
        tol = self.set.newton_tol
        Z, Y = Z.copy(), Y.copy()
        ok = np.zeros(R, dtype=bool)
        its = np.zeros(R, dtype=int)
        res = np.full(R, np.inf)
        reason = np.array([""] * R, dtype=object)
        FT = np.full((R, M), np.nan)
        pmin = np.full(R, np.nan)
        prev = np.full(R, np.inf)
        active = np.arange(R)
        sub = rows
        self.update_scales(rows, Z, Y)
        ev = self.evaluate(sub, Z, Y, H, jac=True)
        for _ in range(maxit):
            if not len(active):
                break
            Za, Ya = Z[active], Y[active]
            dZ, dY, good = self.step(sub, ev, H, M)
            step = np.max(np.abs(dZ) / sub.zscale[:, :, None], axis=(1, 2), initial=0.0)
            if st.m:
                step = np.maximum(step, np.max(np.abs(dY) / sub.yscale[:, None, :], axis=(1, 2)))
            step = np.where(good, step, np.inf)
            dZ = np.where(good[:, None, None], dZ, 0.0)
            dY = np.where(good[:, None, None], dY, 0.0)
            phi0 = ev["phi"]
            n = len(active)
            # trial at the full step: rows about to converge need no Jacobian there
            small = good & (step * step * 1e3 < tol)
            big = np.flatnonzero(good & ~small)
            phi_t = np.full(n, np.inf)
            FT_t = np.full((n, M), np.nan)
            pm_t = np.full(n, np.nan)
            evj = None
            for sel, jj in ((np.flatnonzero(small), False), (big, True)):
                if not len(sel):
                    continue
                sr = sub if len(sel) == n else sub.take(sel)
                e = self.evaluate(sr, Za[sel] + dZ[sel], Ya[sel] + dY[sel], H, jac=jj)
                phi_t[sel], FT_t[sel], pm_t[sel] = e["phi"], e["FT"], e["Pmin"]
                if jj:
                    evj = e
            acc = good & ((phi_t <= (1.0 - 1e-4) * phi0) | (step < 10 * tol) | (phi_t < 1e-28))
            lam = np.where(acc, 1.0, 0.0)
            phi_new = np.where(acc, phi_t, phi0)
            back = np.flatnonzero(good & ~acc)
            if len(back):
                lam_b, phi_b = self.backtrack(sub.take(back), Za[back], Ya[back], dZ[back], dY[back], H,
                                              phi0[back], phi_t[back])
                lam[back], phi_new[back] = lam_b, phi_b
            Z[active] = Za + lam[:, None, None] * dZ
            Y[active] = Ya + lam[:, None, None] * dY
            its[active] += 1
            res[active] = np.sqrt(phi_new)
            pa = prev[active]
            with np.errstate(invalid="ignore", divide="ignore"):
                theta = np.where((lam == 1.0) & np.isfinite(pa) & (pa > 0), step / pa, np.inf)
                est = np.where(theta < 0.5, step * theta / (1.0 - theta), np.inf)
            prev[active] = np.where(lam == 1.0, step, np.inf)
            done = acc & (small | (est < tol))
            for q in np.flatnonzero(~good):
                reason[active[q]] = "singular or non-finite Newton system"
            fin = np.flatnonzero(done)
            ok[active[fin]] = True
            FT[active[fin]] = FT_t[fin]
            pmin[active[fin]] = pm_t[fin]
            keep = np.flatnonzero(~done & good)
            if not len(keep):
                active = active[keep]
                break
            # scales grow with states the linear start did not see (internal element states)
            self.update_scales(sub, Z[active], Y[active], into=(rows, active))
            # Jacobian at the new point: reuse the trial evaluation where the full step was taken
            reuse = np.isin(keep, big) & acc[keep]
            if np.all(reuse):
                pos = np.searchsorted(big, keep)
                ev = _ev_take(evj, pos, M) if len(pos) < len(big) else evj
                active = active[keep]
                sub = rows.take(active)
            else:
                active = active[keep]
                sub = rows.take(active)
                ev = self.evaluate(sub, Z[active], Y[active], H, jac=True)
        for q in active:
            if not reason[q]:
                reason[q] = f"Newton did not converge in {maxit} iterations (H = {H}, M = {M})"
        return Z, Y, ok, its, res, reason, FT, pmin

    def backtrack(self, rows: _Rows, Z, Y, dZ, dY, H, phi0, phi1, halvings: int = 7):
        """Step length per row by halving until the scaled residual decreases (else the best one tried)."""
        n = rows.R
        lam = np.full(n, 0.5)
        best_lam = np.zeros(n)
        best_phi = phi0.copy()
        one = phi1 < best_phi
        best_phi[one], best_lam[one] = phi1[one], 1.0
        todo = np.arange(n)
        for _ in range(halvings):
            sr = rows.take(todo) if len(todo) < n else rows
            l_ = lam[todo][:, None, None]
            pt = self.evaluate(sr, Z[todo] + l_ * dZ[todo], Y[todo] + l_ * dY[todo], H, jac=False)["phi"]
            better = pt < best_phi[todo]
            best_phi[todo[better]] = pt[better]
            best_lam[todo[better]] = lam[todo][better]
            accept = pt <= (1.0 - 1e-4 * lam[todo]) * phi0[todo]
            todo = todo[~accept]
            if not len(todo):
                break
            lam[todo] *= 0.5
        # no decrease at all: take a small step anyway to leave a stagnation point
        stuck = best_lam == 0.0
        best_lam[stuck] = lam[stuck]
        return best_lam, np.where(stuck, phi0, best_phi)

    @staticmethod
    def update_scales(rows: _Rows, Z: np.ndarray, Y: np.ndarray, into=None) -> None:
        """Raise the variable scales to 1e-3 of the oscillation amplitudes of the iterate.

        Keeps step and residual tests meaningful for variables whose linear
        response is zero (internal element states, symmetric variables).
        """
        H = (Z.shape[-1] - 1) // 2
        za = np.sqrt(np.sum(Z[:, :, 1:] ** 2, axis=2)) if H else np.zeros(Z.shape[:2])
        zs = np.maximum(rows.zscale, 1e-3 * za)
        ya = 0.5 * (Y.max(axis=1) - Y.min(axis=1)) if Y.size else np.zeros((Y.shape[0], Y.shape[2]))
        ys = np.maximum(rows.yscale, 1e-3 * ya)
        grow = zs / rows.zscale
        rows.gscale = rows.gscale * grow
        rows.zscale, rows.yscale = zs, ys
        if into is not None:
            parent, idx = into
            parent.zscale[idx], parent.yscale[idx], parent.gscale[idx] = zs, ys, rows.gscale

    # ---------------------------------------------------------------- start
    def linear_start(self, rows: _Rows, H: int, M: int):
        """Rest plus the linearised first-harmonic response; sets the rows' scales.

        Returns Z (R, n_s, 2H+1) and Y (R, M, m).
        """
        asm, st = self.asm, self.st
        R, N1 = rows.R, 2 * H + 1
        s = 1j * rows.omega
        Mt, rhs, _, _ = asm.transfer_matrix(rows.prep, s)
        nmf, nhf = st.nmf, st.nhf
        Xc = -0.25j * rows.amp                      # complex amplitude of x at exp(i w t)
        if Mt.shape[1]:
            w = _solve_small(Mt, rhs[..., None])[..., 0]
            w = np.where(np.isfinite(w), w, 0.0) * Xc[:, None]
        else:
            w = np.zeros((R, 0), dtype=complex)
        Uf = w[:, :nmf]
        Pf = np.zeros((R, asm.nh_all), dtype=complex)
        Pf[:, 1:] = w[:, nmf:nmf + nhf]
        Qb = w[:, nmf + nhf:]
        zc = np.zeros((R, st.n_s), dtype=complex)
        zc[:, asm.zu] = Uf
        zc[:, asm.zq] = Qb[:, st.nr:st.nr + st.ni]
        kk = st.nr + st.ni + np.arange(st.nc)
        zc[:, asm.zs] = Pf[:, asm.br_a[kk]] - Pf[:, asm.br_b[kk]]
        yc = np.zeros((R, st.m), dtype=complex)
        yc[:, asm.iv] = s[:, None] * Uf
        yc[:, asm.ip] = Pf[:, 1:]
        yc[:, asm.iqr] = Qb[:, :st.nr]
        yc[:, asm.iqc] = Qb[:, st.nr + st.ni:]
        Z = np.zeros((R, st.n_s, N1))
        Z[:, :, 0] = rows.zrest
        Z[:, :, 1] = 2 * zc.real
        Z[:, :, H + 1] = -2 * zc.imag
        th = 2 * np.pi * np.arange(M) / M
        Y = (rows.yrest[:, None, :] + 2 * yc.real[:, None, :] * np.cos(th)[None, :, None]
             - 2 * yc.imag[:, None, :] * np.sin(th)[None, :, None])
        rows.zscale = _floor_scale(2 * np.abs(zc), rows.zrest)
        rows.yscale = _floor_scale(2 * np.abs(yc), rows.yrest)
        rows.gscale = rows.zscale.copy()
        for k in range(st.nc):
            l, i = asm.zs[k], asm.com[k]
            c0 = st.els[i].element.compliance(rows.prep.eparams[i], rows.zrest[:, l])
            rows.gscale[:, l] = rows.zscale[:, l] * np.abs(c0)
        rows.rscale = None
        return Z, Y


def _gmres(A, Minv, b: np.ndarray, tol: float, restart: int, max_restarts: int):
    """Right-preconditioned restarted GMRES for a batch of systems ``A x = b`` (b: (R, N)).

    ``A`` and ``Minv`` act on (R, N) arrays row by row. Returns ``x`` and a
    per-row flag of ``|b - A x| <= tol |b|``.
    """
    R, N = b.shape
    x = np.zeros_like(b)
    bn = np.linalg.norm(b, axis=1)
    bn = np.where(bn > 0, bn, 1.0)
    conv = np.zeros(R, dtype=bool)
    for _ in range(max_restarts):
        r = b - A(x)
        beta = np.linalg.norm(r, axis=1)
        conv = beta <= tol * bn
        if np.all(conv):
            break
        V = np.zeros((restart + 1, R, N))
        W = np.zeros((restart, R, N))
        Hh = np.zeros((R, restart + 1, restart))
        cs = np.zeros((R, restart))
        sn = np.zeros((R, restart))
        g = np.zeros((R, restart + 1))
        g[:, 0] = beta
        V[0] = r / np.where(beta > 0, beta, 1.0)[:, None]
        n = 0
        for j in range(restart):
            W[j] = Minv(V[j])
            w = A(W[j])
            for i in range(j + 1):
                hij = np.einsum("rn,rn->r", w, V[i])
                Hh[:, i, j] = hij
                w -= hij[:, None] * V[i]
            hn = np.linalg.norm(w, axis=1)
            Hh[:, j + 1, j] = hn
            V[j + 1] = w / np.where(hn > 0, hn, 1.0)[:, None]
            for i in range(j):
                t = cs[:, i] * Hh[:, i, j] + sn[:, i] * Hh[:, i + 1, j]
                Hh[:, i + 1, j] = -sn[:, i] * Hh[:, i, j] + cs[:, i] * Hh[:, i + 1, j]
                Hh[:, i, j] = t
            den = np.hypot(Hh[:, j, j], Hh[:, j + 1, j])
            ok = den > 0
            cs[:, j] = np.where(ok, Hh[:, j, j] / np.where(ok, den, 1.0), 1.0)
            sn[:, j] = np.where(ok, Hh[:, j + 1, j] / np.where(ok, den, 1.0), 0.0)
            Hh[:, j, j] = np.where(ok, den, Hh[:, j, j])
            Hh[:, j + 1, j] = 0.0
            g[:, j + 1] = -sn[:, j] * g[:, j]
            g[:, j] = cs[:, j] * g[:, j]
            n = j + 1
            if np.all((np.abs(g[:, j + 1]) <= tol * bn) | conv):
                break
        # y from the triangular system, then x += W y
        y = np.zeros((R, n))
        for i in range(n - 1, -1, -1):
            acc = g[:, i] - np.einsum("rk,rk->r", Hh[:, i, i + 1:n], y[:, i + 1:n])
            d = Hh[:, i, i]
            y[:, i] = np.where(d != 0, acc / np.where(d != 0, d, 1.0), 0.0)
        y = np.where(conv[:, None], 0.0, y)
        x += np.einsum("krn,rk->rn", W[:n], y)
    r = b - A(x)
    conv = np.linalg.norm(r, axis=1) <= tol * bn
    return x, conv


def _fd_vec(fun, x):
    h = 1e-6 * np.maximum(np.abs(x), 1e-9) + 1e-12
    return (fun(x + h) - fun(x - h)) / (2 * h)[:, None]


def _floor_scale(a: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Oscillation amplitudes with a per-variable floor (1e-6 of the batch's largest)."""
    top = np.max(a, axis=0, keepdims=True) if a.size else a
    floor = np.where(top > 0, 1e-6 * top,
                     np.maximum(1e-9 * np.max(np.abs(rest), axis=0, keepdims=True, initial=0.0), 1e-12))
    return np.maximum(a, floor)


def _pad(Z: np.ndarray, H2: int) -> np.ndarray:
    """Coefficients of H harmonics embedded in H2 >= H harmonics."""
    H = (Z.shape[-1] - 1) // 2
    out = np.zeros(Z.shape[:-1] + (2 * H2 + 1,))
    out[..., :H + 1] = Z[..., :H + 1]
    out[..., H2 + 1:H2 + 1 + H] = Z[..., H + 1:]
    return out


def _resample(Y: np.ndarray, M2: int) -> np.ndarray:
    """Values at M2 instants from Y (R, M, m) at M instants (exact copy of shared instants)."""
    M = Y.shape[1]
    if M2 == M:
        return Y.copy()
    if M2 % M == 0:
        f = M2 // M
        spec = np.fft.rfft(Y, axis=1)
        s2 = np.zeros((Y.shape[0], M2 // 2 + 1, Y.shape[2]), dtype=complex)
        n = M // 2 + 1
        s2[:, :n] = spec
        if M % 2 == 0:
            s2[:, n - 1] *= 0.5
        out = np.fft.irfft(s2, n=M2, axis=1) * f
        out[:, ::f] = Y
        return out
    idx = (np.arange(M2) * M) // M2
    return Y[:, idx].copy()


def _stiffness(FT: np.ndarray, amp: np.ndarray):
    """``K = F1/X1`` [N/m] and ``|F_k|/|F_1|``, k = 2..5, of samples FT (R, M)."""
    spec = np.fft.rfft(FT, axis=1)
    M = FT.shape[1]
    F1 = spec[:, 1]                       # sum_n F[n] exp(-2 pi i n / M)
    X1 = -0.25j * amp * M                 # the same DFT of x = (amp/2) sin(2 pi n / M)
    ratio = np.full((FT.shape[0], 4), np.nan)
    nk = min(6, spec.shape[1])
    if nk > 2:
        ratio[:, :nk - 2] = np.abs(spec[:, 2:nk]) / np.maximum(np.abs(F1)[:, None], 1e-300)
    return F1 / X1, ratio


# ---------------------------------------------------------------------------
# driver
# ---------------------------------------------------------------------------

def solve_hb(asm: Assembly, prep: Prepared, freq_hz, amp_pp_m, settings: HBSettings | None = None,
             progress=None, start: HBStart | None = None, refine: bool = True,
             fallback: bool = True) -> HBResult:
    """Periodic steady state and dynamic stiffness of every row by harmonic balance.

    Parameters
    ----------
    asm : Assembly
        The assembled network (any network the assembler accepts).
    prep : Prepared
        Batch of ``B`` rows (:meth:`Assembly.prepare`).
    freq_hz : array_like (B,)
        Excitation frequency of each row [Hz].
    amp_pp_m : array_like (B,)
        Peak-to-peak excitation amplitude of each row [m];
        ``x(t) = (x_a/2) sin(2 pi f t)``.
    settings : HBSettings, optional
    progress : callable, optional
        Called as ``progress(done_rows, total_rows)`` after each refinement round.
    start : HBStart, optional
        Warm start, aligned with the rows (``len(start) == B``): a row with a
        state runs damped Newton from its ``Z``, ``Y`` at its ``(H, M)``
        (typically :attr:`HBResult.state` of the same points at nearby
        parameters); rows without one start from the linear response.
    refine : bool
        Warm-started rows continue the refinement ladder from their
        ``(H, M)`` until ``K`` settles to ``k_tol`` (True), or stop as soon as
        Newton converges there (False: converged iff Newton converges,
        ``K`` of that discretisation, ``k_change`` NaN). Cold rows always refine.
    fallback : bool
        A warm-started row whose Newton iteration fails restarts from the
        linear response with the full refinement ladder (True), else it is
        reported as not converged.

    Returns
    -------
    HBResult
        ``K`` [N/m] (NaN where not converged), ``converged``, per-row
        ``diagnostics``, ``settings``, the final ``state`` of the converged
        rows and, on request, ``traces``.

    Raises
    ------
    SolverInterrupted
        On Ctrl-C (KeyboardInterrupt, also from ``progress``), carrying the
        partial :class:`HBResult` (no traces) and the mask of the rows that
        had finished.
    ValueError
        A ``start`` whose length or array shapes do not fit the batch.
    """
    st_ = settings or HBSettings()
    B = prep.B
    part = int(st_.batch_rows) if st_.batch_rows else B
    if part < 1:
        raise ValueError(f"HBSettings.batch_rows must be a positive integer or None, got {st_.batch_rows!r}")
    with _blas_threads(st_.blas_threads):
        if B <= part:
            return _solve(asm, prep, freq_hz, amp_pp_m, st_, progress, start, refine, fallback)
        freq = np.broadcast_to(np.asarray(freq_hz, dtype=float), (B,))
        amp = np.broadcast_to(np.asarray(amp_pp_m, dtype=float), (B,))
        if start is not None and len(start) != B:
            raise ValueError(f"start has {len(start)} rows, the batch {B}")
        t0 = time.perf_counter()
        parts: list[HBResult] = []
        spans = [np.arange(a, min(B, a + part)) for a in range(0, B, part)]
        for k, idx in enumerate(spans):
            off = int(idx[0])
            prog = None if progress is None else (lambda d, t, off=off: progress(off + d, B))
            try:
                parts.append(_solve(asm, prep.take(idx), freq[idx], amp[idx], st_, prog,
                                    None if start is None else start.take(idx), refine, fallback))
            except SolverInterrupted as stop:  # the finished parts and the finished rows of this one
                done = np.zeros(B, dtype=bool)
                done[:off] = True
                done[idx] = stop.done
                rest = [_unsolved_like(stop.partial, len(j)) for j in spans[k + 1:]]
                res = _join_results(parts + [stop.partial] + rest, t0)
                raise SolverInterrupted(res, done) from None
        return _join_results(parts, t0)


def _unsolved_like(template: HBResult, n: int) -> HBResult:
    """``n`` rows not solved (interrupted before their part started), with the fields of ``template``."""
    diag = {}
    for k, v in template.diagnostics.items():
        v = np.asarray(v)
        fill = ("interrupted before this point finished" if k == "reason" else
                np.nan if v.dtype.kind in "fc" else False if v.dtype.kind == "b" else 0)
        diag[k] = np.full((n,) + v.shape[1:], fill, dtype=v.dtype)
    return HBResult(np.full(n, np.nan + 0j), np.zeros(n, dtype=bool), diag, dict(template.settings), None,
                    HBStart.empty(n))


def _join_results(parts: list, t0: float) -> HBResult:
    """The results of consecutive parts of a batch as one (rows in order)."""
    K = np.concatenate([r.K for r in parts])
    conv = np.concatenate([r.converged for r in parts])
    keys = [k for k in parts[0].diagnostics if all(k in r.diagnostics for r in parts)]
    diag = {k: np.concatenate([np.asarray(r.diagnostics[k]) for r in parts]) for k in keys}
    sdict = dict(parts[0].settings)
    sdict["elapsed_s"] = time.perf_counter() - t0
    traces = None
    if any(r.traces is not None for r in parts):
        traces = {}
        with_tr = [r for r in parts if r.traces is not None]
        for name, v in with_tr[0].traces.items():
            if isinstance(v, np.ndarray) and v.ndim >= 1:
                chunks = []
                for r in parts:
                    if r.traces is not None and name in r.traces:
                        chunks.append(np.asarray(r.traces[name]))
                    else:
                        chunks.append(np.full((len(r.K),) + v.shape[1:], np.nan))
                traces[name] = np.concatenate(chunks)
            else:
                traces[name] = v
    state = None
    if any(r.state is not None for r in parts):
        Z: list = []
        Y: list = []
        for r in parts:
            st = r.state if r.state is not None else HBStart.empty(len(r.K))
            Z += st.Z
            Y += st.Y
        state = HBStart(Z, Y)
    return HBResult(K, conv, diag, sdict, traces, state)


def _check_start(start: HBStart, B: int, S: _Structure) -> HBStart:
    """``start`` validated against a batch of B rows (shapes of Z and Y, M >= 2H + 1)."""
    if not isinstance(start, HBStart):
        raise ValueError(f"start must be an HBStart, got {type(start).__name__}")
    if len(start) != B:
        raise ValueError(f"start has {len(start)} rows, the batch {B}")
    for b in np.flatnonzero(start.has):
        H, M = int(start.harmonics[b]), int(start.samples[b])
        zs, ys = np.shape(start.Z[b]), np.shape(start.Y[b])
        if H < 1 or zs != (S.n_s, 2 * H + 1) or ys != (M, S.m) or M < 2 * H + 1:
            raise ValueError(f"start row {b}: Z {zs} and Y {ys} do not fit {S.n_s} states, {S.m} unknowns "
                             f"(Z (n_s, 2H+1), Y (M, m), M >= 2H+1)")
    return start


def _state_of(final: dict, B: int) -> HBStart:
    """The :class:`HBStart` of the converged rows in ``final`` (row -> (Z, Y)); None elsewhere."""
    Z: list = [None] * B
    Y: list = [None] * B
    for b, (Zb, Yb) in final.items():
        Z[b], Y[b] = Zb, Yb
    return HBStart(Z, Y)


def _solve(asm: Assembly, prep: Prepared, freq_hz, amp_pp_m, st_: HBSettings, progress,
           start: HBStart | None = None, refine: bool = True, fallback: bool = True) -> HBResult:
    """:func:`solve_hb` with the settings resolved."""
    t_start = time.perf_counter()
    B = prep.B
    freq = np.broadcast_to(np.asarray(freq_hz, dtype=float), (B,)).copy()
    amp = np.broadcast_to(np.asarray(amp_pp_m, dtype=float), (B,)).copy()
    hb = _HB(asm, st_)
    S = hb.st
    if S.m:
        try:
            plan = asm.block_plan(prep)
        except Exception:  # noqa: BLE001 - the plan is an optimisation only
            plan = None
        if plan is not None and plan.levels:
            hb.tri = _TriSolve(plan, S.m, asm.incidence_pattern(prep.vdep))
    H0 = max(1, int(st_.harmonics))
    Hmax = max(H0, int(st_.max_harmonics))
    M0 = max(int(st_.samples_per_harmonic) * H0, 2 * H0 + 2)
    Mmax = max(M0, int(st_.max_samples))

    zrest = asm.rest_state(prep)
    yrest = asm.rest_unknowns(prep) if S.m else np.zeros((B, 0))
    if start is not None:
        start = _check_start(start, B, S)
    rows_all = _Rows(S, prep, 2 * np.pi * freq, amp, zrest, yrest)
    Z0, Y0 = hb.linear_start(rows_all, H0, M0)   # also the variable scales of every row, warm or not
    rows_all.rscale = None
    Zr = list(Z0)
    Yr = list(Y0)

    K_out = np.full(B, np.nan + 0j)
    K_last = np.full(B, np.nan + 0j)
    conv = np.zeros(B, dtype=bool)
    Hused = np.full(B, H0)
    Mused = np.full(B, M0)
    resid = np.full(B, np.nan)
    reason = np.array([""] * B, dtype=object)
    ratio = np.full((B, 4), np.nan)
    kchange = np.full(B, np.nan)
    iters = np.zeros(B, dtype=int)
    pmin = np.full(B, np.nan)
    final: dict[int, tuple] = {}

    lvH = np.full(B, H0)
    lvM = np.full(B, M0)
    first = np.ones(B, dtype=bool)
    mres = np.zeros(B, dtype=bool)
    hres = np.zeros(B, dtype=bool)
    kind = np.array([""] * B, dtype=object)
    dk_of = {"H": np.full(B, np.nan), "M": np.full(B, np.nan)}
    finished = np.zeros(B, dtype=bool)
    # warm-started rows: Newton from the given state at the given (H, M)
    warm = np.zeros(B, dtype=bool)
    if start is not None:
        for b in np.flatnonzero(start.has):
            warm[b] = True
            lvH[b], lvM[b] = int(start.harmonics[b]), int(start.samples[b])
            Zr[b] = np.array(start.Z[b], dtype=float)
            Yr[b] = np.array(start.Y[b], dtype=float)
    warm_given = warm.copy()

    def result(traces, states: dict) -> HBResult:
        diagnostics = {"harmonics": Hused, "samples": Mused, "residual": resid, "reason": reason,
                       "harmonic_ratio_2_5": ratio, "k_change": kchange, "iterations": iters,
                       "min_pressure_pa": pmin, "K_last": K_last}
        if start is not None:
            diagnostics["warm_start"] = warm & warm_given & conv
        sdict = dict(asdict(st_))
        sdict["elapsed_s"] = time.perf_counter() - t_start
        return HBResult(K_out, conv, diagnostics, sdict, traces, _state_of(states, B))

    try:
        while not np.all(finished):
            pend = np.flatnonzero(~finished)
            for H, M, w in sorted(set(zip(lvH[pend].tolist(), lvM[pend].tolist(), warm[pend].tolist()))):
                g = pend[(lvH[pend] == H) & (lvM[pend] == M) & (warm[pend] == w)]
                rows = rows_all.take(g)
                Z = np.stack([Zr[b] for b in g])
                Y = np.stack([Yr[b] for b in g])
                Z, Y, ok, its, res, why, FT, pm = hb.newton(rows, Z, Y, H, st_.max_iterations)
                iters[g] += its
                if st_.continuation and not w and np.all(first[g]) and np.any(ok) and not np.all(ok):
                    Z, Y, ok, its2, res, why, FT, pm = _continuation(hb, rows, Z, Y, ok, res, why, FT, pm, H, freq[g])
                    iters[g] += its2
                K, rt = _stiffness(np.where(ok[:, None], FT, 0.0), rows.amp)
                for q, b in enumerate(g):
                    Hused[b], Mused[b], resid[b] = H, M, res[q]
                    if not ok[q]:
                        if warm[b] and fallback:
                            # the warm start did not hold: solve this row cold, with the full ladder
                            warm[b] = False
                            lvH[b], lvM[b], Zr[b], Yr[b] = H0, M0, Z0[b], Y0[b]
                            first[b], mres[b], hres[b], kind[b] = True, False, False, ""
                            K_last[b], kchange[b] = np.nan, np.nan
                            dk_of["H"][b] = dk_of["M"][b] = np.nan
                            continue
                        reason[b] = why[q] or "Newton failed"
                        if warm[b]:
                            reason[b] = f"warm start: {reason[b]}"
                        finished[b] = True
                        continue
                    Zr[b], Yr[b] = Z[q], Y[q]
                    ratio[b], pmin[b] = rt[q], pm[q]
                    if warm[b] and not refine:
                        # no ladder: K of the given discretisation
                        K_last[b] = K_out[b] = K[q]
                        conv[b] = finished[b] = True
                        final[b] = (Z[q].copy(), Y[q].copy())
                        continue
                    dk = np.abs(K[q] - K_last[b]) / max(abs(K[q]), 1e-300)
                    K_last[b] = K[q]
                    if not first[b]:
                        kchange[b] = dk
                        if kind[b] == "M":
                            mres[b] = dk < st_.k_tol
                            dk_of["M"][b] = dk
                        else:
                            hres[b] = dk < st_.k_tol
                            dk_of["H"][b] = dk
                    first[b] = False
                    nxt = _next_level(mres[b], hres[b], H, M)
                    if nxt == "done":
                        K_out[b], conv[b], finished[b] = K[q], True, True
                        final[b] = (Z[q].copy(), Y[q].copy())
                        continue
                    if nxt == "H":
                        H2, M2 = 2 * H, M
                        while M2 < max(int(st_.samples_per_harmonic) * H2, 2 * H2 + 2):
                            M2 *= 2
                    else:
                        H2, M2 = H, 2 * M
                    if H2 > Hmax or M2 > Mmax:
                        if nxt == "H":
                            what = (f"harmonics: K changed by {dk_of['H'][b]:.2g} (relative) between H = {H // 2} and "
                                    f"{H}" if np.isfinite(dk_of["H"][b]) else "harmonics: no check possible")
                        else:
                            what = f"instants: K changed by {dk_of['M'][b]:.2g} (relative) between M = {M // 2} and {M}"
                        lim = f"max_harmonics = {Hmax}" if H2 > Hmax else f"max_samples = {Mmax}"
                        reason[b] = f"K not resolved to k_tol = {st_.k_tol:g} within {lim} ({what})"
                        finished[b] = True
                        continue
                    kind[b] = nxt
                    lvH[b], lvM[b] = H2, M2
                    Zr[b] = _pad(Z[q], H2)
                    Yr[b] = _resample(Y[q][None], M2)[0]
            if progress is not None:
                progress(int(np.count_nonzero(finished)), B)
    except KeyboardInterrupt:
        # Ctrl-C: hand back the rows that had finished (their K, converged and reason are final)
        done = finished.copy()
        K_out[~done] = np.nan
        conv[~done] = False
        reason[~done] = "interrupted before this point finished"
        kept = {b: v for b, v in final.items() if done[b]}
        raise SolverInterrupted(result(None, kept), done) from None
    return result(_traces(hb, rows_all, final, freq, st_) if st_.traces else None, final)


#: default instants per period of the traces
_TRACE_POINTS = 256

#: instants per harmonic from which the harmonic check is made even if M has not settled
_H_CHECK_RATIO = 16


def _next_level(mres: bool, hres: bool, H: int, M: int) -> str:
    """Next refinement: ``"M"`` (double the instants), ``"H"`` (double H) or ``"done"``.

    ``mres``/``hres``: whether the last refinement of M / of H changed ``K``
    by less than ``k_tol``. Instants are doubled first (the quadrature error
    of sharp element laws dominates); the harmonic check is made once M has
    settled or is large enough (``M >= 32 H``) for the harmonic change not to
    be masked by aliasing; the row is done when both have settled.
    """
    if not mres and (hres or M < _H_CHECK_RATIO * H):
        return "M"
    if not hres:
        return "H"
    return "done"


def _group_keys(rows: _Rows) -> np.ndarray:
    """Integer label per row: rows with equal amplitude and parameters share it."""
    cols = [rows.amp]
    for ep in rows.prep.eparams:
        cols += [np.asarray(v, dtype=float) for v in ep.values()]
    _, lab = np.unique(np.stack(cols, axis=1), axis=0, return_inverse=True)
    return lab.reshape(-1)


def _continuation(hb: _HB, rows: _Rows, Z, Y, ok, res, why, FT, pm, H, freq):
    """Retry failed rows from converged rows of the same group, nearest in frequency first.

    A failed row starts from its converged neighbour's solution at the
    neighbour's frequency and marches to its own in 1, 2, 4 or 8 steps.
    """
    lab = _group_keys(rows)
    its = np.zeros(rows.R, dtype=int)
    maxit = hb.set.max_iterations
    while not np.all(ok):
        fail = np.flatnonzero(~ok)
        src = np.full(rows.R, -1)
        for q in fail:
            cand = np.flatnonzero(ok & (lab == lab[q]))
            if len(cand):
                src[q] = cand[np.argmin(np.abs(freq[cand] - freq[q]))]
        tried = fail[src[fail] >= 0]
        if not len(tried):
            break
        om_t = rows.omega[tried]
        om_s = rows.omega[src[tried]]
        done = np.zeros(len(tried), dtype=bool)
        for nsub in (1, 2, 4, 8):
            rem = np.flatnonzero(~done)
            if not len(rem):
                break
            s2 = rows.take(tried[rem])
            Zc, Yc = Z[src[tried[rem]]].copy(), Y[src[tried[rem]]].copy()
            okc = np.ones(len(rem), dtype=bool)
            for j in range(1, nsub + 1):
                s2.omega = om_s[rem] + (om_t[rem] - om_s[rem]) * (j / nsub)
                s2.rscale = None
                Zc, Yc, okj, itj, rj, wj, FTj, pj = hb.newton(s2, Zc, Yc, H, maxit)
                its[tried[rem]] += itj
                okc &= okj
            for n_, q in enumerate(rem):
                if okc[n_]:
                    t = tried[q]
                    done[q] = True
                    Z[t], Y[t], res[t], FT[t], pm[t], why[t] = Zc[n_], Yc[n_], rj[n_], FTj[n_], pj[n_], ""
        ok[tried[done]] = True
        if not np.any(done):
            break
    return Z, Y, ok, its, res, why, FT, pm


def _traces(hb: _HB, rows_all: _Rows, final: dict, freq, st_: HBSettings) -> dict:
    """Periodic traces of every converged row at N instants (NaN rows elsewhere).

    A row whose solution has a multiple of N instants gives its own
    converged values at every (M/N)-th instant; other rows solve the
    algebraic equations at the N instants for their converged states.
    """
    asm, S = hb.asm, hb.st
    els = S.els
    B = rows_all.R
    N = int(st_.trace_points or _TRACE_POINTS)
    names = (["t", "x", "F_T"] + [f"force[{els[i].name}]" for i in asm.mech + asm.tr]
             + [f"p[{n}]" for n in asm.hyd_free] + list(asm.state_names))
    tr = {n: np.full((B, N), np.nan) for n in names}
    groups: dict = {}
    for b, (Zb, Yb) in final.items():
        groups.setdefault((Zb.shape[-1], Yb.shape[0]), []).append(b)
    for (N1, M), bs in groups.items():
        bs = np.array(sorted(bs))
        H = (N1 - 1) // 2
        rows = rows_all.take(bs)
        Z = np.stack([final[b][0] for b in bs])
        Y = np.stack([final[b][1] for b in bs])
        if M % N == 0:
            Yn = Y[:, ::M // N]
        else:
            Yn = hb.algebraic(rows, Z, _resample(Y, N), H)
        ev = hb.evaluate(rows, Z, Yn, H, jac=False, full=True)
        n = len(bs)
        F = ev["F"].reshape(n, N, -1)
        Pn = ev["P"].reshape(n, N, -1)
        zt = ev["z"].reshape(n, N, -1)
        xs, _ = hb.excitation(rows, N)
        tr["t"][bs] = np.arange(N)[None, :] / (freq[bs][:, None] * N)
        tr["x"][bs] = xs
        tr["F_T"][bs] = ev["FT"]
        for k, i in enumerate(asm.mech):
            tr[f"force[{els[i].name}]"][bs] = F[:, :, k]
        for t, i in enumerate(asm.tr):
            tr[f"force[{els[i].name}]"][bs] = rows.prep.areas[:, t, None] * (Pn[:, :, asm.tr_ha[t]]
                                                                             - Pn[:, :, asm.tr_hb[t]])
        for k, nm in enumerate(asm.hyd_free):
            tr[f"p[{nm}]"][bs] = Pn[:, :, 1 + k]
        for k, nm in enumerate(asm.state_names):
            tr[nm][bs] = zt[:, :, k]
    sign = {}
    for k, i in enumerate(asm.mech):
        if asm.Dm[k, 1]:
            sign[els[i].name] = float(asm.Dm[k, 1])
    for t, i in enumerate(asm.tr):
        if asm.Dtm[t, 1]:
            sign[els[i].name] = float(asm.Dtm[t, 1])
    tr["excitation_contribution"] = sign
    return tr
