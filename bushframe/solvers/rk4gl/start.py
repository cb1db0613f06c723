"""The periodic start of RK4/GL: every row from its periodic state estimate, the GL history from its past.

Marching from rest, a row has to outlive the start-up transient, and the
Grünwald-Letnikov sums remember the rest for long (the memory of the mean
decays as ``t^-alpha``): IV-1 needs 2 to 34 periods. Started instead from a
periodic estimate ``z_p(t)`` of its steady state, with the GL history filled
with the *periodic past* of that estimate, the march only has to confirm the
steady state.

The periodic past is infinite: for ``u[m] = u_p[m mod N]`` (``m < 0``) the
history sum at step ``n`` splits exactly into the periodic sum of the
estimate and a from-rest sum of the deviation from it,

``T(n) = sum_{j=1}^{L} w_j u[n-j] = T_p(n mod N) + sum_{j=1}^{min(n, L)} w_j (u - u_p)[n-j]``,

with ``L`` the history length (``N_j`` or unlimited) and ``T_p`` the history
sum of the periodic sequence ``u_p`` itself: per harmonic ``k`` of the DFT,
``(1 - exp(-i theta_k))^alpha - 1`` (:func:`bushframe.gl.gl_symbol`) for the
unlimited history, the DFT of the weights folded modulo ``N`` for a
truncated one. The history engines carry the second sum; the march adds
``T_p``. With ``u = u_p`` the march therefore starts exactly on the
periodic GL sums of the estimate, and whatever the estimate misses decays
as the system's own transient does.

The estimate comes from harmonic balance (:func:`bushframe.solvers.hb.solve_hb`,
default settings) and, for rows where it does not converge, from the
linearised network's response (the transfer function). The RK4/GL result
stays its own: only the initial state changes, and the march stops when
two consecutive periods agree to the tolerance, as from rest.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...gl import gl_symbol, gl_weights

__all__ = ["PeriodicStart", "periodic_start", "periodic_history", "SOURCE_REST", "SOURCE_LINEAR", "SOURCE_HB"]

#: where a row's initial state came from (the ``start`` diagnostic)
SOURCE_REST, SOURCE_LINEAR, SOURCE_HB = 0, 1, 2


@dataclass
class PeriodicStart:
    """Initial states and periodic GL past of a batch (row-last layout, see :mod:`.start`).

    Attributes
    ----------
    z0 : ndarray (n_states, B)
        States at ``t = 0`` [state units].
    u : ndarray (n_frac, B, N)
        Displacements of the fractional elements at the step instants of one
        period, ``t_n = n h`` [m] (the GL input ``u_p``, a deviation from rest).
    T : ndarray (n_frac, B, N)
        History sums of the periodic past at every step of the period, ``T_p(n)``
        [m] (times ``h^-alpha`` they are the GL derivatives without the ``j = 0`` term).
    source : int ndarray (B,)
        ``SOURCE_HB`` or ``SOURCE_LINEAR`` per row.
    """

    z0: np.ndarray
    u: np.ndarray
    T: np.ndarray
    source: np.ndarray

    def take(self, keep: np.ndarray) -> "PeriodicStart":
        """The rows where the bool mask ``keep`` is true."""
        return PeriodicStart(self.z0[:, keep], self.u[:, keep], self.T[:, keep], self.source[keep])


def periodic_history(u: np.ndarray, alpha: np.ndarray, n_j: int | None = None) -> np.ndarray:
    """History sums ``T(n) = sum_{j=1}^{L} w_j u[(n - j) mod N]`` of periodic sequences.

    Parameters
    ----------
    u : ndarray (..., N)
        One period of each sequence (step units) [any unit].
    alpha : ndarray (...)
        GL order of each sequence [-].
    n_j : int, optional
        History length ``L`` in steps (None: unlimited, the sum over the whole
        periodic past, evaluated exactly per harmonic).

    Returns
    -------
    ndarray (..., N)
        ``T`` [unit of u]; ``h^-alpha (u + T)`` is the GL derivative of the periodic sequence.
    """
    u = np.asarray(u, dtype=float)
    N = u.shape[-1]
    a = np.broadcast_to(np.asarray(alpha, dtype=float), u.shape[:-1])
    theta = 2.0 * np.pi * np.arange(N // 2 + 1) / N
    if n_j is None:
        sym = gl_symbol(a[..., None], theta)                    # sum_{j >= 0} w_j exp(-i theta j)
    else:
        uniq, inv = np.unique(a.reshape(-1), return_inverse=True)
        w = gl_weights(uniq, int(n_j) + 1)                      # (U, L + 1)
        pad = (-w.shape[1]) % N
        folded = np.concatenate([w, np.zeros((len(uniq), pad))], axis=1).reshape(len(uniq), -1, N).sum(axis=1)
        sym = np.fft.rfft(folded, axis=-1)[inv].reshape(a.shape + (N // 2 + 1,))
    return np.fft.irfft(np.fft.rfft(u, axis=-1) * (sym - 1.0), n=N, axis=-1)


def _samples(Z: np.ndarray, N: int) -> np.ndarray:
    """Values (..., N) at ``t_n = n T / N`` of real Fourier series Z (..., 2H+1), for any N."""
    H = (Z.shape[-1] - 1) // 2
    th = 2.0 * np.pi * np.arange(N) / N
    k = np.arange(1, H + 1)
    E = np.concatenate([np.ones((1, N)), np.cos(np.outer(k, th)), np.sin(np.outer(k, th))], axis=0)
    return Z @ E


def _estimates(asm, prep, freq, amp):
    """Periodic state estimates: per row a list of real Fourier coefficients (n_states, 2H+1), and the source."""
    from ..hb import HBSettings, solve_hb  # noqa: PLC0415 - harmonic balance only when a periodic start is wanted
    from ..hb.machinery import _HB  # noqa: PLC0415
    from ..hb.structure import _Rows  # noqa: PLC0415

    B = prep.B
    Z: list = [None] * B
    source = np.full(B, SOURCE_LINEAR)
    try:
        with np.errstate(all="ignore"):
            res = solve_hb(asm, prep, freq, amp, HBSettings())
        for b in np.flatnonzero(res.converged):
            Z[b] = res.state.Z[b]
            source[b] = SOURCE_HB
    except (ArithmeticError, ValueError, np.linalg.LinAlgError):
        pass                                   # the linear response for every row
    miss = np.flatnonzero(source != SOURCE_HB)
    if len(miss):
        hb = _HB(asm, HBSettings())
        sub = prep.take(miss)
        m = asm.layout.m
        rows = _Rows(hb.structure, sub, 2 * np.pi * freq[miss], amp[miss], asm.rest_state(sub),
                     asm.rest_unknowns(sub) if m else np.zeros((len(miss), 0)))
        Z1, _ = hb.linear_start(rows, 1, 4)
        for q, b in enumerate(miss):
            Z[b] = Z1[q]
    return Z, source


def periodic_start(asm, prep, freq_hz, amp_pp_m, N: int, n_j: int | None = None) -> PeriodicStart:
    """The periodic start of every row of a batch (see :mod:`.start`).

    Parameters
    ----------
    asm : Assembly
    prep : Prepared
        Batch of ``B`` rows.
    freq_hz, amp_pp_m : ndarray (B,)
        Excitation frequency [Hz] and peak-to-peak amplitude [m].
    N : int
        Steps per period ``N_h``.
    n_j : int, optional
        GL history length of the march (None: unlimited).
    """
    lay, els = asm.layout, asm.network.elements
    B = prep.B
    freq = np.asarray(freq_hz, dtype=float) * np.ones(B)
    amp = np.asarray(amp_pp_m, dtype=float) * np.ones(B)
    Zs, source = _estimates(asm, prep, freq, amp)
    z = np.stack([_samples(np.asarray(Zs[b], dtype=float), N) for b in range(B)], axis=1)   # (n_s, B, N)
    x = 0.5 * amp[:, None] * np.sin(2.0 * np.pi * np.arange(N) / N)                          # (B, N)
    fpos = [lay.frac_position[i] for i in lay.frac]
    u = (np.tensordot(lay.displacement[fpos], z, axes=(1, 0)) + lay.displacement_x[fpos][:, None, None] * x
         if fpos else np.zeros((0, B, N)))
    alphas = np.array([np.asarray(prep.eparams[i][type(els[i].element).fractional], dtype=float) * np.ones(B)
                       for i in lay.frac]).reshape(len(fpos), B)
    T = periodic_history(u, alphas, n_j) if fpos else np.zeros((0, B, N))
    return PeriodicStart(np.ascontiguousarray(z[:, :, 0]), u, T, source)
