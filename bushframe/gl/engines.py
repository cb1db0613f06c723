"""The GL history engine contract (:class:`HistoryEngine`) and the direct-sum engine (:class:`DirectHistory`)."""
from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ..errors import BushframeError
from .buffers import _INITIAL_COLUMNS, _fit_columns, _fmt_bytes, _keep_rows
from .weights import _check_nj, gl_weights

__all__ = ["HistoryEngine", "DirectHistory", "HistoryMemoryError", "HistoryFullError", "DEFAULT_MAX_BYTES"]

#: Default memory ceiling of a history engine [bytes] (4 GiB).
DEFAULT_MAX_BYTES = 4 * 2**30


class HistoryMemoryError(BushframeError, MemoryError, ValueError):
    """A history engine would need more memory than allowed (``max_bytes``)."""


class HistoryFullError(BushframeError, IndexError):
    """More samples were pushed into a history engine than its ``n_max``."""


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
