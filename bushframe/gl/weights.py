"""Grünwald-Letnikov weights, the GL derivative of whole signals and its periodic steady state."""
from __future__ import annotations

import numpy as np

__all__ = ["gl_weights", "gl_derivative", "gl_symbol", "gl_periodic_derivative"]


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
        import scipy.fft as _fft  # noqa: PLC0415 - scipy.fft only for long signals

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
