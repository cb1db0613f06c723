r"""Grünwald-Letnikov (GL) fractional derivatives and their history sums.

Conventions (``shared/spec/conventions.md``, paper eq. 6-7 and 25):

* GL weights ``w_0 = 1``, ``w_j = w_{j-1} (1 - (a + 1) / j)``, that is
  ``w_j = (-1)^j binom(a, j)``.
* The derivative acts on the deviation from rest ``u[n] = z(t_n) - z_rest``;
  samples before ``t_0`` are zero (the system was at rest for ``t < t_0``).
* ``D^a z(t_n) ~= h^-a sum_{j=0}^{J} w_j u[n - j]`` with ``J = n`` (full
  history) or ``J = min(n, N_j)`` (history truncated to ``N_j`` lags).

History sums for the RK4 solver
-------------------------------
With ``L = N_j`` (or unlimited) define the history sum, without the ``j = 0``
term,

    ``T(m) = sum_{j=1}^{min(m, L)} w_j u[m - j]``,   ``T(0) = 0``.

At RK4 step ``n`` (samples ``u[0..n]`` known) eq. (25a-d) need ``T(n)`` and
``T(n + 1)``::

    stage 1:    D = h^-a (u_stage + T(n))
    stages 2,3: D = h^-a (u_stage + (T(n) + T(n+1)) / 2)
    stage 4:    D = h^-a (u_stage + T(n+1))

A history engine (:class:`DirectHistory`, :class:`FastHistory`) holds
``u[0..n-1]`` for ``B`` independent rows; ``engine.t_current`` is ``T(n)``
and ``engine.push(u[n])`` appends a sample and returns ``T(n + 1)``. One step
of the solver is therefore::

    T_n = engine.t_current        # T(n), engine.n == n
    T_n1 = engine.push(u_n)       # T(n+1), engine.n == n + 1
    ... four stages using T_n, T_n1 ...

:class:`FastHistory` evaluates the far history by block FFT convolutions of
doubling size (the lag/source tiling of Hairer, Lubich & Schlichte, 1985) and
the near history (lags ``1 .. near-1``) by a direct dot product; its results
equal :class:`DirectHistory` to rounding (about ``1e-15`` relative to
``sum_j |w_j u[m-j]|``), truncation included, at ``O(log^2 n)`` amortised
cost per step instead of ``O(n)``.

Both engines allocate on demand: their per-row buffers grow with the samples
actually pushed (capacity doubling from a few thousand samples, dropping the
columns no later push can read), so a batch whose rows leave early costs
memory for the samples pushed, not for ``n_max``. (Allocating ``n_max`` up
front is not free even though ``np.zeros`` pages are mapped lazily: numpy
asks for transparent huge pages on large arrays, and with rows shorter than
2 MiB touching the first columns of every row faults in the whole buffer.)
"""
from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import scipy.fft as _fft

from bushframe.errors import BushframeError

__all__ = [
    "gl_weights",
    "gl_derivative",
    "gl_periodic_derivative",
    "gl_symbol",
    "HistoryEngine",
    "DirectHistory",
    "FastHistory",
    "make_history",
    "HistoryMemoryError",
    "HistoryFullError",
    "DEFAULT_MAX_BYTES",
]

#: Default memory ceiling of a history engine [bytes] (4 GiB).
DEFAULT_MAX_BYTES = 4 * 2**30


class HistoryMemoryError(BushframeError, MemoryError, ValueError):
    """A history engine would need more memory than allowed (``max_bytes``)."""


class HistoryFullError(BushframeError, IndexError):
    """More samples were pushed into a history engine than its ``n_max``."""


# ---------------------------------------------------------------------------
# weights, whole-signal derivative, frequency response
# ---------------------------------------------------------------------------

def gl_weights(alpha, n: int) -> np.ndarray:
    """First ``n`` Grünwald-Letnikov weights ``w_0 .. w_{n-1}``.

    ``w_0 = 1``, ``w_j = w_{j-1} (1 - (alpha + 1) / j)``, evaluated with the
    exact recurrence as a cumulative product (``w_j = (-1)^j binom(alpha, j)``).

    Parameters
    ----------
    alpha : float or array_like, shape (B,)
        Fractional order(s) [-].
    n : int
        Number of weights (``n >= 0``).

    Returns
    -------
    ndarray, shape (n,) or (B, n)
        The weights [-]; one row per order when ``alpha`` is an array.
    """
    n = int(n)
    if n < 0:
        raise ValueError(f"gl_weights: n must be >= 0, got {n}")
    a = np.asarray(alpha, dtype=float)
    if a.ndim > 1:
        raise ValueError(f"gl_weights: alpha must be a scalar or 1-D, got shape {a.shape}")
    if n == 0:
        return np.zeros(a.shape + (0,))
    j = np.arange(1, n, dtype=float)
    factors = np.empty(a.shape + (n,))
    factors[..., 0] = 1.0
    # 1 - (a + 1)/j written as ((j - 1) - a)/j: same recurrence, no rounding of a + 1
    factors[..., 1:] = ((j - 1.0) - a[..., None]) / j
    return np.cumprod(factors, axis=-1)


def _broadcast_rows(values, lead_shape, name):
    v = np.asarray(values, dtype=float)
    try:
        return np.broadcast_to(v, lead_shape)
    except ValueError:
        raise ValueError(f"{name} of shape {v.shape} does not broadcast to the "
                         f"signal's leading shape {lead_shape}") from None


def gl_derivative(u, alpha, h, n_j: int | None = None, method: str = "auto") -> np.ndarray:
    """Grünwald-Letnikov derivative of whole sampled signals.

    ``D[..., n] = h^-alpha sum_{j=0}^{J} w_j u[..., n - j]``, ``J = n`` or
    ``min(n, n_j)``; samples before index 0 are zero (rest).

    Parameters
    ----------
    u : array_like, shape (..., N)
        Deviation from rest, time along the last axis [unit of z].
    alpha : float or array_like
        Order(s) [-]; a scalar, or broadcastable to ``u.shape[:-1]``.
    h : float or array_like
        Time step [s]; a scalar, or broadcastable to ``u.shape[:-1]``.
    n_j : int, optional
        Number of history lags kept (``None``: full history).
    method : {"auto", "direct", "fft"}
        ``"direct"`` sums lag by lag, ``"fft"`` uses one FFT convolution,
        ``"auto"`` takes the direct sum for at most 64 lags and FFT otherwise.

    Returns
    -------
    ndarray, shape (..., N)
        The derivative [unit of z * s^-alpha].
    """
    u = np.asarray(u, dtype=float)
    if u.ndim == 0:
        raise ValueError("gl_derivative: u must have a time axis")
    N = u.shape[-1]
    lead = u.shape[:-1]
    a = _broadcast_rows(alpha, lead, "alpha")
    hh = _broadcast_rows(h, lead, "h")
    if np.any(hh <= 0):
        raise ValueError("gl_derivative: h must be > 0")
    L = N if n_j is None else min(N, _check_nj(n_j) + 1)  # number of weights used
    if method not in ("auto", "direct", "fft"):
        raise ValueError(f"gl_derivative: unknown method {method!r}")
    if N == 0:
        return np.zeros_like(u)
    a_flat = a.reshape(-1)
    shared = a_flat.size == 0 or bool(np.all(a_flat == a_flat[0]))
    if shared:
        w = gl_weights(a_flat[0] if a_flat.size else 0.0, L)  # (L,)
    else:
        w = gl_weights(a_flat, L).reshape(lead + (L,))
    if method == "direct" or (method == "auto" and L <= 64):
        out = np.zeros_like(u)
        for j in range(L):
            out[..., j:] += w[..., j, None] * u[..., : N - j]
    else:
        nfft = _fft.next_fast_len(N + L - 1, real=True)
        spec = _fft.rfft(u, nfft, axis=-1) * _fft.rfft(w, nfft, axis=-1)
        out = _fft.irfft(spec, nfft, axis=-1)[..., :N]
    return out * (hh ** -a)[..., None]


def gl_symbol(alpha, theta) -> np.ndarray:
    """Frequency response of the GL difference operator per unit ``h^-alpha``.

    ``(1 - exp(-i theta))^alpha`` on the principal branch: the periodic
    (infinite-history) GL derivative of ``exp(i omega t)`` sampled with step
    ``h`` is ``h^-alpha (1 - exp(-i omega h))^alpha exp(i omega t)``; for
    ``theta -> 0`` it tends to ``(i theta)^alpha``, the exact symbol.

    Parameters
    ----------
    alpha : float or array_like
        Order(s) [-], broadcast against ``theta``.
    theta : float or array_like
        Normalised angular frequency ``omega h`` [rad].

    Returns
    -------
    ndarray of complex
        The symbol [-].
    """
    a = np.asarray(alpha, dtype=float)
    th = np.mod(np.asarray(theta, dtype=float), 2.0 * np.pi)  # [0, 2 pi)
    # 1 - exp(-i th) = 2 sin(th/2) exp(i (pi - th)/2), sin(th/2) >= 0 on [0, 2 pi)
    mag = 2.0 * np.sin(0.5 * th)
    arg = 0.5 * (np.pi - th)
    zero = mag == 0.0
    res = np.exp(a * np.log(np.where(zero, 1.0, mag))) * np.exp(1j * a * arg)
    # th == 0: 0**alpha = 0 for alpha > 0 and 1 for alpha == 0
    zero = np.broadcast_to(zero, res.shape)
    if np.any(zero):
        res = np.where(zero, np.where(np.broadcast_to(a, res.shape) == 0.0, 1.0, 0.0), res)
    return res


def gl_periodic_derivative(u, alpha, h) -> np.ndarray:
    """Periodic steady-state GL derivative of one sampled period.

    The infinite-history GL sum of a periodic signal, evaluated exactly by
    multiplying harmonic ``k`` of the DFT by ``h^-alpha gl_symbol(alpha, 2 pi k / N)``.
    The mean (harmonic 0) has a zero derivative for ``alpha > 0``.

    Parameters
    ----------
    u : array_like, shape (..., N)
        One period, ``N`` samples with step ``h``, along the last axis [unit of z].
    alpha : float or array_like
        Order(s) [-]; scalar or broadcastable to ``u.shape[:-1]``.
    h : float or array_like
        Time step [s]; scalar or broadcastable to ``u.shape[:-1]``.

    Returns
    -------
    ndarray, shape (..., N)
        The derivative [unit of z * s^-alpha].
    """
    u = np.asarray(u, dtype=float)
    N = u.shape[-1]
    lead = u.shape[:-1]
    a = _broadcast_rows(alpha, lead, "alpha")[..., None]
    hh = _broadcast_rows(h, lead, "h")[..., None]
    theta = 2.0 * np.pi * np.arange(N // 2 + 1) / N
    spec = np.fft.rfft(u, axis=-1) * gl_symbol(a, theta) * hh ** -a
    return np.fft.irfft(spec, N, axis=-1)


def _check_nj(n_j) -> int:
    if isinstance(n_j, (bool, np.bool_)) or int(n_j) != n_j or n_j < 0:
        raise ValueError(f"n_j must be a non-negative integer or None, got {n_j!r}")
    return int(n_j)


# ---------------------------------------------------------------------------
# history engines
# ---------------------------------------------------------------------------

def _fmt_bytes(b: float) -> str:
    return f"{b / 2**30:.2f} GiB" if b >= 2**28 else f"{b / 2**20:.1f} MiB"


#: Initial length of the growable per-row buffers of the history engines [samples].
_INITIAL_COLUMNS = 4096


def _compact_rows(a: np.ndarray, mask: np.ndarray, c0: int, c1: int) -> np.ndarray:
    """Move the kept rows of ``a`` to its top, in place, and return the view.

    Only columns ``c0:c1`` are moved (the others are dead or not yet
    written). Working in place avoids touching fresh memory (page faults).
    """
    rows = np.flatnonzero(mask)
    for i, src in enumerate(rows):      # src >= i: never overwrites an unread row
        if src != i:
            a[i, c0:c1] = a[src, c0:c1]
    return a[:rows.size]


def _allocated_rows(a: np.ndarray) -> int:
    """Rows of the memory behind ``a``, which may be a leading-rows view."""
    return (a if a.base is None else a.base).shape[0]


def _keep_rows(a: np.ndarray, mask: np.ndarray, c0: int, c1: int) -> np.ndarray:
    """Rows of ``a`` where ``mask`` is true, columns ``c0:c1`` carried over.

    The rows are compacted in place (:func:`_compact_rows`) unless at most
    half of the allocated rows are kept: then they move to a new, smaller
    buffer (the other columns zero) so that the memory of the rows that left
    is released.
    """
    rows = np.flatnonzero(mask)
    c1 = max(c0, c1)
    if 2 * rows.size > _allocated_rows(a):
        return _compact_rows(a, mask, c0, c1)
    out = np.zeros((rows.size, a.shape[1]))
    out[:, c0:c1] = a[rows, c0:c1]
    return out


def _fit_columns(a: np.ndarray, off: int, lo: int, hi: int, valid_hi: int, limit: int,
                 zero_tail: bool) -> tuple[np.ndarray, int]:
    """Make the columns ``lo .. hi-1`` of a growable per-row buffer addressable.

    Column ``c`` of the (virtual) full-length buffer is stored in
    ``a[:, c - off]``. When ``hi`` lies past the end of ``a``, the columns
    before ``lo`` (no longer needed) are dropped and the data in columns
    ``lo .. valid_hi-1`` moves to the front: in place when ``hi - lo`` is at
    most half the length of ``a``, else into a new zeroed buffer of at least
    twice the length, but never longer than ``limit - lo`` columns (and of
    that length when twice would come within 3/4 of it).

    Parameters
    ----------
    a : ndarray, shape (B, C)
        The buffer.
    off : int
        Column stored in ``a[:, 0]`` [samples].
    lo, hi : int
        Oldest column still needed and one past the newest one to address,
        ``off <= lo < hi <= limit`` [samples].
    valid_hi : int
        One past the last column holding data; later columns are zero
        (``zero_tail``) or are written before they are read [samples].
    limit : int
        Length of the virtual full buffer [samples].
    zero_tail : bool
        Zero the columns behind the moved data when moving in place (for
        buffers that are accumulated into).

    Returns
    -------
    a : ndarray, shape (B, C')
        The buffer, ``a`` itself or a new one.
    off : int
        Column stored in its first column (``lo`` when anything moved) [samples].
    """
    cap = a.shape[1]
    if hi - off <= cap:
        return a, off
    src0 = lo - off
    src1 = max(lo, min(valid_hi, off + cap)) - off
    live = src1 - src0
    if 2 * (hi - lo) <= cap:
        a[:, :live] = a[:, src0:src1]   # overlapping ranges: numpy copies via a buffer
        if zero_tail:
            a[:, live:] = 0.0
        return a, lo
    new_cap = max(2 * cap, 2 * (hi - lo))
    if 4 * new_cap >= 3 * (limit - lo):  # close to the limit: take all, skip a last small step
        new_cap = limit - lo
    out = np.zeros((a.shape[0], new_cap))
    out[:, :live] = a[:, src0:src1]
    return out, lo


class HistoryEngine(ABC):
    """Batched GL history sums ``T(m)`` for ``B`` independent rows.

    Parameters
    ----------
    alpha : float or array_like, shape (B,)
        Fractional order per row [-]. Rows sharing one order take a faster
        path; a scalar means one row unless ``batch`` is given.
    n_max : int
        Maximum number of samples that can be pushed (a hard ceiling: the
        per-row buffers grow with the samples pushed, up to ``n_max``).
    n_j : int, optional
        Number of history lags kept (eq. 7's ``N_j``); ``None``: full history.
    batch : int, optional
        Number of rows ``B`` when ``alpha`` is a scalar.
    max_bytes : int, optional
        Memory ceiling [bytes]; construction raises :class:`HistoryMemoryError`
        with the worst-case estimate (:meth:`memory_estimate`, ``n_max``
        samples) when the engine could need more.

    Attributes
    ----------
    n : int
        Number of samples pushed so far.
    n_max : int
        Capacity in samples.
    n_j : int or None
        History truncation [lags].
    alpha : ndarray, shape (B,)
        Order of each row still in the batch [-].
    """

    def __init__(self, alpha, n_max: int, n_j: int | None = None, *,
                 batch: int | None = None, max_bytes: int = DEFAULT_MAX_BYTES):
        a = np.asarray(alpha, dtype=float)
        if a.ndim == 0:
            B = 1 if batch is None else int(batch)
            a = np.full(B, float(a))
        elif a.ndim == 1:
            if batch is not None and int(batch) != a.size:
                raise ValueError(f"batch={batch} does not match alpha of shape {a.shape}")
        else:
            raise ValueError(f"alpha must be a scalar or shape (B,), got shape {a.shape}")
        if a.size and not np.all(np.isfinite(a)):
            raise ValueError("alpha must be finite")
        if int(n_max) != n_max or n_max < 0:
            raise ValueError(f"n_max must be a non-negative integer, got {n_max!r}")
        self.n_max = int(n_max)
        self.n_j = None if n_j is None else _check_nj(n_j)
        self.alpha = a.copy()
        self.n = 0
        #: largest lag that can ever be used [samples]
        self._L = self.n_max if self.n_j is None else min(self.n_max, self.n_j)
        # unique orders: rows map to weight sets through self._idx
        uniq, idx = np.unique(a, return_inverse=True)
        self._uniq = uniq
        self._idx = idx.reshape(-1)
        est = self.memory_estimate()
        if est > max_bytes:
            raise HistoryMemoryError(
                f"{type(self).__name__} would need about {_fmt_bytes(est)} "
                f"(B={a.size} rows x n_max={self.n_max} samples, {len(uniq)} distinct "
                f"alpha, n_j={self.n_j}) which exceeds max_bytes={_fmt_bytes(max_bytes)}; "
                f"split the batch, shorten n_max, truncate the history (n_j) or raise max_bytes")
        self._t = np.zeros(a.size)

    # -- public API ---------------------------------------------------------
    @property
    def batch(self) -> int:
        """Number of rows ``B`` currently in the batch."""
        return self.alpha.size

    @property
    def t_current(self) -> np.ndarray:
        """``T(n)`` for ``n = self.n`` (``T(0) = 0``), shape (B,) [unit of u]."""
        return self._t.copy()

    def push(self, u_n) -> np.ndarray:
        """Append sample ``u[n]`` (``n = self.n``) and return ``T(n + 1)``.

        Parameters
        ----------
        u_n : array_like, shape (B,)
            Deviation from rest of every row at ``t_n`` [unit of z]
            (a scalar is accepted when ``B == 1``).

        Returns
        -------
        ndarray, shape (B,)
            ``T(n + 1) = sum_{j=1}^{min(n+1, n_j)} w_j u[n + 1 - j]`` [unit of z].

        Raises
        ------
        HistoryFullError
            When ``n_max`` samples were already pushed.
        """
        if self.n >= self.n_max:
            raise HistoryFullError(
                f"{type(self).__name__}: cannot push sample {self.n + 1}, the engine "
                f"holds at most n_max={self.n_max} samples")
        u = np.asarray(u_n, dtype=float)
        if u.shape != self._t.shape:
            if u.size == self._t.size and u.ndim <= 1:
                u = u.reshape(self._t.shape)
            else:
                raise ValueError(f"push: expected shape ({self._t.size},), got {u.shape}")
        t = self._push(u)
        self.n += 1
        self._t = t
        return t.copy()

    def keep(self, mask) -> None:
        """Keep only the rows where ``mask`` is true (converged rows leave).

        Parameters
        ----------
        mask : array_like of bool, shape (B,)
            Rows to keep, in their current order.
        """
        m = np.asarray(mask)
        if m.dtype != bool or m.shape != self.alpha.shape:
            raise ValueError(f"keep: mask must be boolean of shape {self.alpha.shape}, "
                             f"got {m.dtype} {m.shape}")
        if m.all():
            return
        self.alpha = self.alpha[m]
        self._t = self._t[m]
        idx = self._idx[m]
        used, new_idx = np.unique(idx, return_inverse=True)
        self._idx = new_idx.reshape(-1)
        self._uniq = self._uniq[used]
        self._keep(m, used)

    def memory_estimate(self) -> int:
        """Estimated memory the engine needs at most, with ``n_max`` samples pushed [bytes].

        The worst case, which the sweep planner relies on; an engine holds
        less while fewer samples have been pushed.
        """
        return int(self._memory_estimate(self.alpha.size, len(self._uniq)))

    # -- implementation hooks -------------------------------------------------
    @abstractmethod
    def _push(self, u: np.ndarray) -> np.ndarray:
        """Store ``u`` as sample ``self.n`` and return ``T(self.n + 1)``."""

    @abstractmethod
    def _keep(self, mask: np.ndarray, used: np.ndarray) -> None:
        """Drop rows; ``used`` are the unique-order indices still referenced."""

    @abstractmethod
    def _memory_estimate(self, B: int, U: int) -> float:
        """Bytes needed for ``B`` rows with ``U`` distinct orders."""


class DirectHistory(HistoryEngine):
    """Reference history engine: the plain ``O(n)`` GL sum at every push.

    Each push is one matrix-vector product of the stored history ``(B, J)``
    with the reversed weights (an ``einsum`` over rows when the rows' orders
    differ). The sample buffer and the weights grow with the samples pushed
    (capacity doubling, at most ``n_max`` samples); a truncated history keeps
    only its last ``n_j`` samples. See :class:`HistoryEngine` for the
    parameters.
    """

    def __init__(self, alpha, n_max: int, n_j: int | None = None, *,
                 batch: int | None = None, max_bytes: int = DEFAULT_MAX_BYTES):
        super().__init__(alpha, n_max, n_j, batch=batch, max_bytes=max_bytes)
        B = self.alpha.size
        # samples: u[k] in column k - self._u_off (older columns were dropped)
        self._u = np.zeros((B, min(self.n_max, _INITIAL_COLUMNS)))
        self._u_off = 0
        # reversed weights for the first self._nw lags: wrev[..., i] = w_{nw-i},
        # i = 0..nw-1, so that w_J .. w_1 = wrev[..., nw-J:nw] lines up with u[m-J .. m-1]
        self._grow_weights(min(self._L, _INITIAL_COLUMNS))

    def _grow_weights(self, nw):
        w = gl_weights(self._uniq, nw + 1)
        self._wrev_u = np.ascontiguousarray(w[:, :0:-1])   # (U, nw)
        self._nw = nw
        self._set_rows()

    def _set_rows(self):
        if len(self._uniq) <= 1:
            self._wrev_rows = None
            self._wrev = self._wrev_u[0] if len(self._uniq) else np.zeros(self._nw)
        else:
            self._wrev_rows = self._wrev_u[self._idx]     # (B, nw)

    def _memory_estimate(self, B, U):
        # worst case: the buffers at their full n_max / L length
        L = self._L
        per_row = B * L if U > 1 else 0
        return 8.0 * (B * self.n_max + U * L + per_row + 2 * B)

    def _push(self, u):
        n = self.n
        L = self._L
        if n - self._u_off >= self._u.shape[1]:
            self._u, self._u_off = _fit_columns(self._u, self._u_off,
                                                max(self._u_off, n + 1 - max(L, 1)), n + 1, n,
                                                self.n_max, False)
        off = self._u_off
        self._u[:, n - off] = u
        m = n + 1
        J = min(m, L)
        if J == 0:
            return np.zeros_like(u)
        if J > self._nw:
            self._grow_weights(min(L, max(2 * self._nw, J)))
        nw = self._nw
        hist = self._u[:, m - J - off:m - off]
        if self._wrev_rows is None:
            return hist @ self._wrev[nw - J:nw]
        return np.einsum("bj,bj->b", hist, self._wrev_rows[:, nw - J:nw])

    def _keep(self, mask, used):
        # the next push reads the samples from n + 1 - L on
        off = self._u_off
        self._u = _keep_rows(self._u, mask, max(0, self.n + 1 - self._L - off), self.n - off)
        self._wrev_u = self._wrev_u[used]
        self._set_rows()


class FastHistory(HistoryEngine):
    """History engine with block-FFT far history (Hairer-Lubich-Schlichte tiling).

    The lag range is split into the near lags ``1 .. near-1``, summed directly
    at every push, and levels ``[s, 2s)`` for ``s = near, 2 near, 4 near, ...``.
    When the aligned source block ``u[m-s .. m-1]`` (``m`` a multiple of
    ``s``) is complete, its contribution through the lags ``[s, 2s)`` to the
    outputs ``T(m) .. T(m + 2s - 2)`` is computed with one FFT convolution of
    size ``2s`` and added to a pending-output buffer. Every pair (source,
    lag) is counted exactly once and before it is needed, so the result is
    the GL sum itself (rounding only); a truncation ``n_j`` zeroes the weights
    beyond ``n_j``, which keeps it exact. Cost: ``O(log^2 n)`` amortised per
    push; per push only a length-``near`` dot product and one buffer read,
    the FFT work happens every ``near`` pushes.

    Memory follows the samples pushed, not ``n_max``: the sample and
    pending-sum buffers grow by capacity doubling and drop the columns no
    level can read any more (a level ``s`` reads only its last ``s``
    samples), the weights and the weight spectrum of a level are computed
    when the level is first used. :meth:`memory_estimate` stays the worst
    case (``n_max`` samples).

    Parameters
    ----------
    alpha, n_max, n_j, batch, max_bytes
        See :class:`HistoryEngine`.
    near : int, optional
        Power of two: lags below it are summed directly (default 128).
    cache_bytes : int, optional
        Budget for cached weight spectra [bytes]; levels over budget
        transform their weights at each use instead (default 512 MiB).
    chunk_bytes : int, optional
        Size of the FFT work buffers [bytes]; rows are processed in chunks
        so that one chunk's padded block stays under it (default 8 MiB).
    workers : int, optional
        Threads for ``scipy.fft`` (default 1).
    """

    def __init__(self, alpha, n_max: int, n_j: int | None = None, *,
                 batch: int | None = None, max_bytes: int = DEFAULT_MAX_BYTES,
                 near: int = 128, cache_bytes: int = 512 * 2**20,
                 chunk_bytes: int = 8 * 2**20, workers: int = 1):
        near = int(near)
        if near < 2 or near & (near - 1):
            raise ValueError(f"near must be a power of two >= 2, got {near}")
        self._r = near
        self._cache_bytes = int(cache_bytes)
        self._chunk_bytes = int(chunk_bytes)
        self._workers = int(workers)
        super().__init__(alpha, n_max, n_j, batch=batch, max_bytes=max_bytes)
        B, r = self.alpha.size, self._r
        self._levels = self._level_sizes()
        #: weights (lags 0 .. top-1, zeros past the truncation) the levels can use
        self._top = max([2 * s for s in self._levels] + [r])
        # samples: u[k] in virtual column k + (r - 1), the first r - 1 zero;
        # virtual column c is stored in self._u[:, c - self._u_off]
        self._u_end = self.n_max + r - 1
        self._u = np.zeros((B, min(self._u_end, max(_INITIAL_COLUMNS, 2 * r))))
        self._u_off = 0
        #: columns before the newest sample still read: a level s reads its
        #: last s samples, the near sum the last r - 1 [samples]
        self._u_window = self._levels[-1] if self._levels else r - 1
        # pending far-history sums: virtual column m accumulates T_far(m),
        # stored in self._acc[:, m - self._acc_off]; columns from self._acc_hi on are zero
        self._acc = np.zeros((B, min(self.n_max + 1, max(_INITIAL_COLUMNS, 4 * r))))
        self._acc_off = 0
        self._acc_hi = 0
        self._grow_weights(r)
        # near weights reversed: wnear[..., i] = w_{r-1-i}, i = 0..r-2
        self._wnear_u = np.ascontiguousarray(self._w_u[:, r - 1:0:-1])
        self._spec = {}
        self._set_rows()

    # -- set-up ---------------------------------------------------------------
    def _level_sizes(self):
        sizes, s = [], self._r
        while s <= self._L:
            sizes.append(s)
            s *= 2
        return sizes

    def _grow_weights(self, k):
        """Weights of lags ``0 .. k-1`` (at most ``top``; zero past the truncation)."""
        k = min(self._top, k)
        w = np.zeros((len(self._uniq), k))
        nw = min(k, self._L + 1)
        w[:, :nw] = gl_weights(self._uniq, nw)
        self._w_u = w

    def _spectrum(self, s):
        """Cached weight spectrum of level ``s``, built on first use; None over budget."""
        spec = self._spec.get(s)
        if spec is None:
            held = sum(v.nbytes for v in self._spec.values())
            if held + 16 * len(self._uniq) * (s + 1) <= self._cache_bytes:
                spec = _fft.rfft(self._w_u[:, s:2 * s], 2 * s, axis=-1)
                self._spec[s] = spec
        return spec

    def _set_rows(self):
        self._shared = len(self._uniq) <= 1
        if self._shared:
            self._wnear = (self._wnear_u[0] if len(self._uniq)
                           else np.zeros(self._r - 1))
        else:
            self._wnear_rows = self._wnear_u[self._idx]

    def _memory_estimate(self, B, U):
        # worst case: every buffer and cached spectrum at its n_max size
        r, n = self._r, self.n_max
        levels = self._level_sizes()
        top = max([2 * s for s in levels] + [r])
        spectra = min(self._cache_bytes, 16 * U * sum(s + 1 for s in levels))
        work = 0
        if levels:
            s = levels[-1]
            rows = max(1, min(B, self._chunk_bytes // (16 * s)))
            work = 4 * 16 * rows * (s + 1)      # padded block, spectrum, product, result
        return 8.0 * (B * (n + r - 1) + B * (n + 1) + U * top + B * r) + spectra + work

    # -- per push -------------------------------------------------------------
    def _push(self, u):
        n = self.n
        r = self._r
        c = n + r - 1                           # virtual column of u[n]
        if c - self._u_off >= self._u.shape[1]:
            self._u, self._u_off = _fit_columns(self._u, self._u_off,
                                                max(self._u_off, c - self._u_window), c + 1, c,
                                                self._u_end, False)
        self._u[:, c - self._u_off] = u
        m = n + 1
        if m % r == 0 and self._levels:
            s = r
            L = self._L
            while s <= L and m % s == 0:
                self._level(s, m)
                s *= 2
        if m - self._acc_off >= self._acc.shape[1]:
            self._acc, self._acc_off = _fit_columns(self._acc, self._acc_off, m, m + 1,
                                                    self._acc_hi, self.n_max + 1, True)
        uo = m - self._u_off
        hist = self._u[:, uo:uo + r - 1]        # u[m-r+1 .. m-1]
        if self._shared:
            near = hist @ self._wnear
        else:
            near = np.einsum("bj,bj->b", hist, self._wnear_rows)
        return near + self._acc[:, m - self._acc_off]

    def _level(self, s, m):
        """Add the contribution of block ``u[m-s .. m-1]`` through lags [s, 2s)."""
        B = self.alpha.size
        if B == 0:
            return
        r = self._r
        n2 = 2 * s
        c0 = m - s + r - 1 - self._u_off       # column of u[m-s]
        end = min(m + n2 - 1, self.n_max + 1)  # outputs m .. end-1
        width = end - m
        if end - self._acc_off > self._acc.shape[1]:
            self._acc, self._acc_off = _fit_columns(self._acc, self._acc_off, m, end,
                                                    self._acc_hi, self.n_max + 1, True)
        self._acc_hi = max(self._acc_hi, end)
        a0 = m - self._acc_off
        if self._w_u.shape[1] < n2:
            self._grow_weights(max(n2, 2 * self._w_u.shape[1]))
        spec = self._spectrum(s)
        rows = max(1, min(B, self._chunk_bytes // (16 * s)))
        for b0 in range(0, B, rows):
            b1 = min(B, b0 + rows)
            X = _fft.rfft(self._u[b0:b1, c0:c0 + s], n2, axis=-1, workers=self._workers)
            if self._shared:
                W = spec[0] if spec is not None else _fft.rfft(self._w_u[0, s:n2], n2)
            else:
                sel = self._idx[b0:b1]
                W = (spec[sel] if spec is not None
                     else _fft.rfft(self._w_u[sel, s:n2], n2, axis=-1, workers=self._workers))
            X *= W
            y = _fft.irfft(X, n2, axis=-1, workers=self._workers, overwrite_x=True)
            self._acc[b0:b1, a0:a0 + width] += y[:, :width]

    def _keep(self, mask, used):
        # copy only the live parts: the samples the next push and levels read,
        # the pending far sums in columns n+1 .. acc_hi-1
        n, r = self.n, self._r
        uoff, aoff = self._u_off, self._acc_off
        self._u = _keep_rows(self._u, mask, max(0, n + r - 1 - self._u_window - uoff),
                             n + r - 1 - uoff)
        self._acc = _keep_rows(self._acc, mask, n + 1 - aoff, self._acc_hi - aoff)
        if len(used) != self._w_u.shape[0]:
            self._w_u = self._w_u[used]
            self._wnear_u = self._wnear_u[used]
            self._spec = {s: v[used] for s, v in self._spec.items()}
        self._set_rows()


def make_history(alpha, n_max: int, n_j: int | None = None, *, kind: str = "auto",
                 **kwargs) -> HistoryEngine:
    """Build a history engine.

    Parameters
    ----------
    alpha, n_max, n_j
        See :class:`HistoryEngine`.
    kind : {"auto", "direct", "fast"}
        ``"auto"`` picks :class:`DirectHistory` when at most 2048 lags can be
        used (``min(n_max, n_j) < 2048``) and :class:`FastHistory` otherwise.
    **kwargs
        Passed to the engine (``batch``, ``max_bytes``, ...; ``near`` etc.
        only for the fast engine).

    Returns
    -------
    HistoryEngine
    """
    if kind not in ("auto", "direct", "fast"):
        raise ValueError(f"make_history: unknown kind {kind!r}")
    L = n_max if n_j is None else min(n_max, n_j)
    if kind == "direct" or (kind == "auto" and L < 2048):
        for key in ("near", "cache_bytes", "chunk_bytes", "workers"):
            kwargs.pop(key, None)
        return DirectHistory(alpha, n_max, n_j, **kwargs)
    return FastHistory(alpha, n_max, n_j, **kwargs)
