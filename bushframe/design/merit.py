"""Figures of merit of the variants of a study, from their dynamic stiffness on the grid.

Per variant and amplitude (arrays ``(V, A)``, NaN where a point of that
amplitude did not converge):

``loss_peak_deg``, ``loss_peak_hz``
    The largest loss angle ``arg K`` [deg] and its frequency [Hz].
``notch_n_per_mm``, ``notch_hz``
    The smallest ``|K|`` [N/mm] (the notch) and its frequency [Hz].
``k_static_n_per_mm``
    The static stiffness: the linearised transfer function in the limit
    ``s -> 0`` [N/mm].
``ratio_max``
    The largest ``|K| / K_static`` over the frequencies [-].
``p_min_pa``
    The lowest chamber pressure over the period and the frequencies [Pa].
``rms``
    The RMS error against a data set (eq. 13, normalised by ``K0``) [-].

Per variant, amplitude and named frequency (``(V, A, N)``): ``k_n_per_mm``
(``|K|`` [N/mm]) and ``ratio`` (``|K| / K_static`` [-]).

Extrema on the grid are refined by the parabola through the extreme point
and its two neighbours (not at the ends of the grid), so that a figure of
merit moves smoothly with the parameters instead of jumping from one grid
frequency to the next.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["DataMatch", "match_data", "compute_merits", "refine_extremum", "MERIT_UNITS", "static_stiffness",
           "STATIC_S"]

#: Units of the figures of merit (the columns of variants.parquet carry them in their names).
MERIT_UNITS = {"loss_peak_deg": "deg", "loss_peak_hz": "Hz", "notch_n_per_mm": "N/mm", "notch_hz": "Hz",
               "k_static_n_per_mm": "N/mm", "ratio_max": "-", "p_min_pa": "Pa", "rms": "-",
               "k_n_per_mm": "N/mm", "ratio": "-"}

#: The Laplace variables of the static limit [1/s]: K(s) at both must agree to 1e-6 (relative).
STATIC_S = (1e-30, 1e-27)


@dataclass
class DataMatch:
    """Measured points usable at one study amplitude: grid neighbours and weights of their frequencies."""

    left: np.ndarray
    right: np.ndarray
    weight: np.ndarray
    K: np.ndarray


@dataclass
class MeritContext:
    """What the figures of merit need besides the stiffness: the grid, named frequencies, data."""

    freqs: np.ndarray
    named_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    data: list | None = None
    K0: float | None = None


def match_data(data, amplitudes_m: np.ndarray, freqs: np.ndarray) -> list:
    """Per study amplitude, the data points at it within the frequency grid (linear interpolation weights).

    Data points at other amplitudes or outside the grid's frequency range are not used.
    """
    out = []
    for a in amplitudes_m:
        sel = np.abs(data.amplitude_pp_m - a) <= 1e-9 * a
        f, K = data.frequency_hz[sel], data.K[sel]
        inside = (f >= freqs[0] * (1 - 1e-12)) & (f <= freqs[-1] * (1 + 1e-12))
        f, K = f[inside], K[inside]
        right = np.clip(np.searchsorted(freqs, f), 1, len(freqs) - 1) if len(freqs) > 1 else np.zeros(len(f), int)
        left = np.maximum(right - 1, 0)
        span = freqs[right] - freqs[left]
        w = np.where(span > 0, (f - freqs[left]) / np.where(span > 0, span, 1.0), 0.0)
        exact = np.isclose(f, freqs[right], rtol=1e-12, atol=0)
        w = np.where(exact, 1.0, w)
        out.append(DataMatch(left, right, np.clip(w, 0.0, 1.0), K))
    return out


def refine_extremum(f: np.ndarray, y: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertex of the parabola through ``y`` at ``index - 1, index, index + 1`` (per row of ``y``).

    Parameters
    ----------
    f : ndarray (F,)
        Grid [any unit], increasing.
    y : ndarray (R, F)
    index : int ndarray (R,)
        The extreme grid point of each row.

    Returns
    -------
    f_star, y_star : ndarray (R,)
        Location and value of the extremum; the grid point itself at the ends
        of the grid or where the three points are collinear.
    """
    R, F = y.shape
    rows = np.arange(R)
    f_star, y_star = f[index].astype(float), y[rows, index].astype(float)
    if F < 3:
        return f_star, y_star
    i = np.clip(index, 1, F - 2)
    x0, x1, x2 = f[i - 1], f[i], f[i + 1]
    y0, y1, y2 = y[rows, i - 1], y[rows, i], y[rows, i + 1]
    with np.errstate(all="ignore"):
        num = (x1 - x0) ** 2 * (y1 - y2) - (x1 - x2) ** 2 * (y1 - y0)
        den = (x1 - x0) * (y1 - y2) - (x1 - x2) * (y1 - y0)
        xv = x1 - 0.5 * num / den
        # the parabola through the three points, evaluated at its vertex (Lagrange form)
        yv = (y0 * (xv - x1) * (xv - x2) / ((x0 - x1) * (x0 - x2)) + y1 * (xv - x0) * (xv - x2) / ((x1 - x0) * (x1 - x2))
              + y2 * (xv - x0) * (xv - x1) / ((x2 - x0) * (x2 - x1)))
    ok = (index == i) & np.isfinite(xv) & np.isfinite(yv) & (den != 0) & (xv >= x0) & (xv <= x2)
    return np.where(ok, xv, f_star), np.where(ok, yv, y_star)


def _extremum(freqs: np.ndarray, y: np.ndarray, complete: np.ndarray, largest: bool):
    """Refined extremum over the last axis of ``y`` (V, A, F); NaN where ``complete`` (V, A) is False."""
    V, A, F = y.shape
    flat = y.reshape(V * A, F)
    filled = np.where(np.isfinite(flat), flat, -np.inf if largest else np.inf)
    idx = np.argmax(filled, axis=1) if largest else np.argmin(filled, axis=1)
    fs, ys = refine_extremum(freqs, np.where(np.isfinite(flat), flat, 0.0), idx)
    ok = complete.reshape(-1)
    return np.where(ok, fs, np.nan).reshape(V, A), np.where(ok, ys, np.nan).reshape(V, A)


def compute_merits(K: np.ndarray, converged: np.ndarray, p_min: np.ndarray, K_static: np.ndarray,
                   ctx: MeritContext) -> dict[str, np.ndarray]:
    """The figures of merit (see the module docstring) of ``V`` variants.

    Parameters
    ----------
    K : complex ndarray (V, A, F)
        Dynamic stiffness [N/m] (NaN where not converged).
    converged : bool ndarray (V, A, F)
    p_min : ndarray (V, A, F)
        Lowest chamber pressure of each point [Pa] (NaN if unknown).
    K_static : ndarray (V, A)
        Static stiffness [N/m] (NaN if not determined).
    ctx : MeritContext

    Returns
    -------
    dict of str to ndarray
        ``(V, A)`` arrays, and ``(V, A, N)`` for the named frequencies.
    """
    complete = np.all(converged, axis=2)
    with np.errstate(all="ignore"):
        mag = np.where(converged, np.abs(K), np.nan) / 1e3
        loss = np.where(converged, np.degrees(np.angle(K)), np.nan)
        out: dict[str, np.ndarray] = {}
        out["loss_peak_hz"], out["loss_peak_deg"] = _extremum(ctx.freqs, loss, complete, largest=True)
        out["notch_hz"], out["notch_n_per_mm"] = _extremum(ctx.freqs, mag, complete, largest=False)
        _, peak = _extremum(ctx.freqs, mag, complete, largest=True)
        kst = K_static / 1e3
        out["k_static_n_per_mm"] = kst
        out["ratio_max"] = peak / kst
        pm = np.where(converged, p_min, np.nan)
        has_p = complete & np.all(np.isfinite(pm), axis=2)
        out["p_min_pa"] = np.where(has_p, np.min(np.where(np.isfinite(pm), pm, np.inf), axis=2), np.nan)
        named = mag[:, :, ctx.named_index] if ctx.named_index.size else np.zeros(mag.shape[:2] + (0,))
        out["k_n_per_mm"] = named
        out["ratio"] = named / kst[:, :, None]
        if ctx.data is not None:
            out["rms"] = _rms(K, converged, ctx)
    return out


def _rms(K: np.ndarray, converged: np.ndarray, ctx: MeritContext) -> np.ndarray:
    """Eq. (13) per variant and amplitude; NaN where a grid point it needs did not converge."""
    V, A, _ = K.shape
    out = np.full((V, A), np.nan)
    for a, m in enumerate(ctx.data):
        if m.K.size == 0:
            continue
        Km = (1 - m.weight) * K[:, a, m.left] + m.weight * K[:, a, m.right]
        need = converged[:, a, m.left] & converged[:, a, m.right]
        d = np.abs(Km - m.K[None, :]) ** 2
        val = np.sqrt(np.mean(d, axis=1)) / ctx.K0
        out[:, a] = np.where(np.all(need, axis=1), val, np.nan)
    return out


def static_stiffness(asm, values: dict, B: int) -> np.ndarray:
    """Static stiffness [N/m] of ``B`` rows: the real part of ``K(s)`` in the limit ``s -> 0``.

    ``K(0)`` itself is not defined in floating point (compliance impedances
    ``1 / (C s)`` are infinite there), so ``K`` is evaluated at the two
    :data:`STATIC_S`; rows where they differ by more than 1e-6 (a fractional
    term ``s^alpha`` that has not vanished) or that are not finite give NaN.
    """
    prep = asm.prepare(values, B)
    with np.errstate(all="ignore"):
        try:
            k1 = asm.stiffness(prep, np.full(B, STATIC_S[0], dtype=complex))
            k2 = asm.stiffness(prep, np.full(B, STATIC_S[1], dtype=complex))
        except np.linalg.LinAlgError:
            return np.full(B, np.nan)
        ok = np.isfinite(k1) & np.isfinite(k2) & (np.abs(k1 - k2) <= 1e-6 * np.abs(k1))
    return np.where(ok, k1.real, np.nan)
