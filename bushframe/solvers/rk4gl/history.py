"""Grünwald-Letnikov history of the RK4/GL march: shared engines and the truncation estimate."""
from __future__ import annotations

import numpy as np

from ...gl import HistoryMemoryError, gl_weights, make_history

__all__ = ["history_tail_weight", "truncation_estimate", "Histories"]


def history_tail_weight(alpha, n_j: int | None, n: int) -> np.ndarray:
    """``sum_{j = n_j + 1}^{n} |w_j|``: weight of the lags a truncated GL history drops.

    Parameters
    ----------
    alpha : array_like (B,)
        Orders [-].
    n_j : int or None
        History length (None: full history, the tail is 0).
    n : int
        Number of samples in the history.
    """
    a = np.atleast_1d(np.asarray(alpha, dtype=float))
    if n_j is None or n <= n_j:
        return np.zeros(a.shape)
    uniq, inv = np.unique(a, return_inverse=True)
    w = np.abs(gl_weights(uniq, n + 1))            # (U, n+1)
    tail = w[:, n_j + 1:].sum(axis=1)
    return tail[inv.reshape(a.shape)]


def truncation_estimate(alpha, n_j: int | None, n: int, N: int, u_mean, u_amp, d_peak) -> np.ndarray:
    """Relative error of a GL derivative from dropping the lags beyond ``n_j``.

    Over the last period the deviation ``u`` is split into its mean ``u_mean``
    and a periodic part of amplitude ``u_amp``. The dropped lags contribute
    ``sum_{n_j < j <= n} w_j u[m - j]``: the mean exactly ``u_mean`` times the
    tail weight (:func:`history_tail_weight`), the periodic part at most
    ``|w_{n_j+1}| u_amp / sin(pi / N)`` (summation by parts: the weights decrease
    monotonically in magnitude, the partial sums of one period's samples are
    bounded by ``1/sin(pi/N)``). The estimate is their sum over the peak of
    ``|D^alpha u| h^alpha`` in the period. It is an estimate of the error of the
    fractional derivative, not of ``K`` (the fractional force is one part of
    ``F_T``, so the relative error of ``K`` is usually smaller); the slow
    transient still present when the steady-state test passes is not included.

    Parameters
    ----------
    alpha : array_like (R,)
    n_j : int or None
    n : int
        Samples in the history.
    N : int
        Steps per period.
    u_mean, u_amp, d_peak : array_like (R,)
        Mean and half peak-to-peak of ``u`` and peak of ``|u + T|`` over the last period.
    """
    a = np.atleast_1d(np.asarray(alpha, dtype=float))
    if n_j is None or n <= n_j:
        return np.zeros(a.shape)
    tail = history_tail_weight(a, n_j, n)
    uniq, inv = np.unique(a, return_inverse=True)
    w_next = np.abs(gl_weights(uniq, n_j + 2)[:, n_j + 1])[inv.reshape(a.shape)]
    err = tail * np.abs(u_mean) + w_next * np.asarray(u_amp) / np.sin(np.pi / N)
    d = np.asarray(d_peak, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(d > 0, err / d, 0.0)


class Histories:
    """GL history engines of the fractional elements; elements whose orders are
    equal in every row share one engine (rows stacked element-major)."""

    def __init__(self, alphas: np.ndarray, n_max: int, n_j, kind: str):
        self.nf, self.B = alphas.shape
        groups: list[list[int]] = []
        for j in range(self.nf):
            for g in groups:
                if np.array_equal(alphas[g[0]], alphas[j]):
                    g.append(j)
                    break
            else:
                groups.append([j])
        self.groups, self.engines = [], []
        for g in groups:
            try:
                self.engines.append(make_history(alphas[g].reshape(-1), n_max, n_j, kind=kind))
                self.groups.append(np.array(g))
            except HistoryMemoryError:
                if len(g) == 1:
                    raise
                for j in g:  # stacked rows over the memory ceiling: one engine per element
                    self.engines.append(make_history(alphas[j], n_max, n_j, kind=kind))
                    self.groups.append(np.array([j]))
        self.single = [int(g[0]) if len(g) == 1 else None for g in self.groups]
        self.kind = type(self.engines[0]).__name__ if self.engines else ""

    def push(self, u: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Push ``u`` (nf, B) and write ``T(n+1)`` into ``out`` (nf, B)."""
        B = self.B
        for g, s, e in zip(self.groups, self.single, self.engines):
            if s is not None:
                out[s] = e.push(u[s])
            else:
                out[g] = e.push(u[g].reshape(-1)).reshape(len(g), B)
        return out

    def keep(self, mask: np.ndarray) -> None:
        self.B = int(mask.sum())
        for g, e in zip(self.groups, self.engines):
            e.keep(np.tile(mask, len(g)))


