"""The block-FFT history engine (:class:`FastHistory`) and :func:`make_history`, which picks an engine."""
from __future__ import annotations

import numpy as np

from .buffers import _INITIAL_COLUMNS, _fit_columns, _keep_rows
from .engines import DEFAULT_MAX_BYTES, DirectHistory, HistoryEngine
from .weights import gl_weights

__all__ = ["FastHistory", "make_history"]


def _scipy_fft():
    """``scipy.fft``, imported on first use (it takes a noticeable part of a command's start-up)."""
    import scipy.fft  # noqa: PLC0415

    return scipy.fft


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
                spec = _scipy_fft().rfft(self._w_u[:, s:2 * s], 2 * s, axis=-1)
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
            X = _scipy_fft().rfft(self._u[b0:b1, c0:c0 + s], n2, axis=-1, workers=self._workers)
            if self._shared:
                W = spec[0] if spec is not None else _scipy_fft().rfft(self._w_u[0, s:n2], n2)
            else:
                sel = self._idx[b0:b1]
                W = (spec[sel] if spec is not None
                     else _scipy_fft().rfft(self._w_u[sel, s:n2], n2, axis=-1, workers=self._workers))
            X *= W
            y = _scipy_fft().irfft(X, n2, axis=-1, workers=self._workers, overwrite_x=True)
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
