"""The real Fourier basis ``[a_0, a_1..a_H, b_1..b_H]`` of HB: synthesis, analysis, derivatives, products.

A series of ``H`` harmonics ``z(t) = a_0 + sum_k a_k cos(k w t) + b_k sin(k w t)``
is stored as its ``2H + 1`` real coefficients on the last axis. Also here:
products with time-varying samples as matrices in the harmonic index
(Toeplitz plus Hankel) and the fractional derivative ``(i k w)^alpha`` per
harmonic.
"""
from __future__ import annotations

import numpy as np


# ---------------------------------------------------------------------------
# synthesis, analysis, time derivative, change of resolution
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

# ---------------------------------------------------------------------------
# products with time-varying samples (Toeplitz plus Hankel in the harmonic index)
# ---------------------------------------------------------------------------

def _windows(a: np.ndarray, n: int) -> np.ndarray:
    """Read-only view (..., L - n + 1, n) of the length-n windows of the last axis of ``a`` (length L)."""
    st = a.strides
    return np.lib.stride_tricks.as_strided(a, shape=a.shape[:-1] + (a.shape[-1] - n + 1, n),
                                           strides=st + (st[-1],), writeable=False)


def _product_matrix(g: np.ndarray, H: int, out: np.ndarray | None = None, sign: float = 1.0) -> np.ndarray:
    """Matrix (..., N1, N1) of ``Z -> P[g(t) * E Z]`` for samples g (..., M).

    Built from the DFT ``gamma`` of g as Toeplitz plus Hankel blocks in the
    harmonic index (``gamma_{i-j} +- gamma_{i+j}``, read through strided
    windows of ``gamma``), discrete-exact for any ``M >= 2H + 1``. With
    ``out`` the matrix times ``sign`` is added to it (any strides) instead.
    """
    M = g.shape[-1]
    n = np.arange(-H, 2 * H + 1)
    if M >= 4 * H + 1:                                             # gamma_n for |n| <= 2H from the real FFT
        half = np.fft.rfft(g, axis=-1) * (1.0 / M)
        ext = half[..., np.abs(n)]
        ext[..., :H] = ext[..., :H].conj()
    else:
        ext = (np.fft.fft(g, axis=-1) * (1.0 / M))[..., n % M]
    hank = _windows(ext[..., H:], H + 1)                           # gamma_{i+j}
    toep = _windows(ext[..., ::-1], H + 1)[..., 2 * H:H - 1 if H else None:-1, :]   # gamma_{i-j}
    plus = toep + hank
    minus = toep - hank
    plus[..., 0, :] *= 0.5                                          # the mean row
    N1 = 2 * H + 1
    if out is None:
        out = np.empty(g.shape[:-1] + (N1, N1))
        out[..., :H + 1, :H + 1] = plus.real                        # a <- a
        out[..., :H + 1, H + 1:] = minus.imag[..., :, 1:]           # a <- b
        out[..., H + 1:, :H + 1] = -plus.imag[..., 1:, :]           # b <- a
        out[..., H + 1:, H + 1:] = minus.real[..., 1:, 1:]          # b <- b
        out[..., 0, H + 1:] *= 0.5
        return out
    minus[..., 0, :] *= 0.5
    add, sub = (np.add, np.subtract) if sign > 0 else (np.subtract, np.add)
    parts = ((out[..., :H + 1, :H + 1], plus.real, add), (out[..., :H + 1, H + 1:], minus.imag[..., :, 1:], add),
             (out[..., H + 1:, :H + 1], plus.imag[..., 1:, :], sub), (out[..., H + 1:, H + 1:], minus.real[..., 1:, 1:], add))
    for view, part, op in parts:                                    # out += sign * T, without temporaries
        op(view, part if abs(sign) == 1.0 else abs(sign) * part, out=view)
    return out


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
# fractional derivative (i k w)^alpha per harmonic
# ---------------------------------------------------------------------------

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
