"""Harmonic distortion of the transmitted force F_T: the ratios |F_k|/|F_1| and the THD.

``F_k`` is the complex amplitude of harmonic ``k`` of ``F_T`` over one
steady-state period, taken with the same DFT as the dynamic stiffness
(``K = F_1 / X_1``). Solvers that resolve harmonics (``hb``, ``rk4gl``)
report ``r_k = |F_k| / |F_1|`` for k = 2..5 (the common diagnostic
``harmonic_ratio_2_5`` of the solver contract); from it

``THD = sqrt(r_2^2 + r_3^2 + r_4^2 + r_5^2) * 100 %``,

the total harmonic distortion of ``F_T`` over the harmonics 2 to 5 (higher
harmonics are not part of the contract and are left out). A method without
harmonics (``tf``: the linearised transfer function) gives none: the values
are NaN in memory and empty in stiffness.csv (``null`` in stiffness.json).
"""
from __future__ import annotations

import numpy as np

__all__ = ["HARMONICS", "harmonic_ratios", "thd_percent", "distortion"]

#: The harmonics the ratios cover (the solver contract's ``harmonic_ratio_2_5``).
HARMONICS = (2, 3, 4, 5)


def harmonic_ratios(period: np.ndarray, harmonics=HARMONICS) -> np.ndarray:
    """``|F_k| / |F_1|`` of signals sampled at equal steps over exactly one period.

    Parameters
    ----------
    period : ndarray, shape (..., N)
        Samples over one period (the last axis; the end point not repeated) [any unit].
    harmonics : sequence of int
        The harmonics k [-]; each must be below N/2.

    Returns
    -------
    ndarray, shape (..., len(harmonics))
        The ratios [-].
    """
    period = np.asarray(period, dtype=float)
    n = period.shape[-1]
    if max(harmonics) >= n / 2:
        raise ValueError(f"{n} samples per period resolve harmonics below {n / 2:g} only")
    spectrum = np.abs(np.fft.rfft(period, axis=-1))
    return spectrum[..., list(harmonics)] / spectrum[..., 1:2]


def thd_percent(ratios: np.ndarray) -> np.ndarray:
    """Total harmonic distortion ``100 sqrt(sum_k r_k^2)`` [%] of ratios ``r_k = |F_k|/|F_1|`` (last axis).

    NaN where any ratio of the row is NaN (a method or a point without harmonics).
    """
    ratios = np.asarray(ratios, dtype=float)
    return 100.0 * np.sqrt(np.sum(ratios ** 2, axis=-1))


def distortion(res) -> dict[str, np.ndarray] | None:
    """``thd_percent``, ``harmonic_ratio_2`` and ``harmonic_ratio_3`` per row of a sweep result.

    Parameters
    ----------
    res : SweepResult
        Its ``diagnostics["harmonic_ratio_2_5"]`` (rows x 4), when the solver reports it.

    Returns
    -------
    dict or None
        The three columns [%], [-], [-] (NaN where a row has no harmonics or
        did not converge); None when the method reports no harmonics at all.
    """
    ratios = (getattr(res, "diagnostics", None) or {}).get("harmonic_ratio_2_5")
    if ratios is None:
        return None
    ratios = np.array(ratios, dtype=float).reshape(len(res.K), len(HARMONICS))
    bad = ~np.asarray(res.converged, dtype=bool) | ~np.isfinite(np.asarray(res.K))
    ratios[bad] = np.nan
    if not np.isfinite(ratios).any():
        return None
    return {"thd_percent": thd_percent(ratios), "harmonic_ratio_2": ratios[:, 0], "harmonic_ratio_3": ratios[:, 1]}
