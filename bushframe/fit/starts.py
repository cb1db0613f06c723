"""Starts that do not depend on luck: the least-squares runs, quasi-random starts and thinned data.

:func:`run_lm` is one ``scipy.optimize.least_squares`` run over a subset of
the free parameters (the others held); :func:`quasi_random_starts` spreads a
handful of scrambled Sobol points (``scipy.stats.qmc``) around a centre in the
scaled parameter space, inside the bounds; :func:`multistart` runs a short fit
from each and returns them best first; :func:`thin` keeps every k-th
frequency of each amplitude for those short fits.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

__all__ = ["run_lm", "quasi_random_starts", "multistart", "thin", "StartOutcome", "SPREAD_LOG", "SPREAD_LINEAR"]

#: Half-width of the quasi-random starts around the centre: log-scaled parameters (a factor 2 either way) [ln].
SPREAD_LOG = math.log(2.0)
#: ... and linearly scaled parameters (in units of their start value) [-].
SPREAD_LINEAR = 0.5


@dataclass
class StartOutcome:
    """One short fit of a multi-start: where it started, where it ended, its cost."""

    u_start: np.ndarray
    u: np.ndarray
    cost: float
    nfev: int
    label: str


def run_lm(prob, u0: np.ndarray, free: np.ndarray, max_nfev: int, xtol: float, ftol: float):
    """``least_squares`` on ``prob`` over the entries ``free`` (bool mask) of ``u``, the others held at ``u0``.

    Returns the optimiser's result with ``x`` expanded to the full ``u``.
    """
    from scipy.optimize import least_squares  # noqa: PLC0415

    free = np.asarray(free, dtype=bool)
    u0 = np.asarray(u0, dtype=float)
    lo, hi = prob.lo[free], prob.hi[free]
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    v0 = np.clip(u0[free], lo + 1e-9 * span, hi - 1e-9 * span)

    def full(v):
        u = u0.copy()
        u[free] = v
        return u

    def fun(v):
        return prob.fun(full(v))

    def jac(v):
        return prob.jac(full(v))[:, free]

    r0 = fun(v0)
    bounded = np.isfinite(lo).any() or np.isfinite(hi).any()
    method = "trf" if bounded or r0.size < v0.size else "lm"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        opt = least_squares(fun, v0, jac=jac, bounds=(lo, hi) if method == "trf" else (-np.inf, np.inf),
                            method=method, x_scale=1.0, max_nfev=max(1, int(max_nfev)), xtol=xtol, ftol=ftol,
                            gtol=1e-12)
    opt.x = full(opt.x)
    opt.solver = method
    return opt


def quasi_random_starts(center: np.ndarray, lo: np.ndarray, hi: np.ndarray, log: np.ndarray, n: int,
                        seed: int = 0, spread_log: float = SPREAD_LOG,
                        spread_linear: float = SPREAD_LINEAR) -> list[np.ndarray]:
    """``n`` scrambled Sobol points in the box ``center +- spread`` (scaled units), pulled inside the bounds.

    Parameters
    ----------
    center, lo, hi : ndarray (d,)
        Centre and bounds in scaled units.
    log : bool ndarray (d,)
        Log-scaled parameters (spread ``spread_log`` in ``ln x``), else ``spread_linear``.
    n : int
        Number of points (0 gives none).
    seed : int
        Seed of the scrambling (the starts are reproducible).
    """
    if n <= 0:
        return []
    from scipy.stats import qmc  # noqa: PLC0415

    d = center.size
    half = np.where(log, spread_log, spread_linear)
    sampler = qmc.Sobol(d=d, scramble=True, seed=seed)
    pts = sampler.random(int(2 ** math.ceil(math.log2(max(n, 2)))))[:n]
    out = []
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    for p in pts:
        u = center + half * (2.0 * p - 1.0)
        out.append(np.clip(u, lo + 1e-6 * span, hi - 1e-6 * span))
    return out


def multistart(prob, starts: list, labels: list, free: np.ndarray, max_nfev: int, log=None,
               agree: int = 3, rtol: float = 1e-3) -> list[StartOutcome]:
    """A short fit of ``prob`` from each start (fresh discretisation each); outcomes best first.

    Stops early once ``agree`` starts have ended within ``rtol`` of the best
    cost (one basin: more starts would find it again). A start whose fit
    raises (a model the solver cannot evaluate there) is skipped; ``log``
    receives one line per start.
    """
    from ..errors import BushframeError  # noqa: PLC0415

    out = []
    for u_s, label in zip(starts, labels):
        if getattr(prob, "fixed", False):
            prob.reset_discretisation()
        nfev0 = prob.nfev
        try:
            opt = run_lm(prob, u_s, free, max_nfev, 1e-6, 1e-6)
        except (BushframeError, np.linalg.LinAlgError) as exc:   # pragma: no cover - defensive
            if log:
                log(f"start {label}: skipped ({exc})")
            continue
        cost = float(opt.cost) if np.isfinite(opt.cost) else math.inf
        out.append(StartOutcome(np.asarray(u_s, dtype=float), opt.x, cost, prob.nfev - nfev0, label))
        if log:
            log(f"start {label}: cost {cost:.6g} after {prob.nfev - nfev0} evaluations")
        best = min(o.cost for o in out)
        if agree and sum(o.cost <= best * (1 + rtol) for o in out) >= agree and len(out) < len(starts):
            if log:
                log(f"{agree} starts agree on the best cost: the other starts are skipped")
            break
    return sorted(out, key=lambda o: o.cost)


def thin(data, per_amplitude: int):
    """About ``per_amplitude`` evenly spread frequencies of each amplitude of ``data``."""
    keep = np.zeros(len(data), dtype=bool)
    for a in data.amplitudes():
        idx = np.flatnonzero(np.isclose(data.amplitude_pp_m, a, rtol=1e-9, atol=0))
        idx = idx[np.argsort(data.frequency_hz[idx])]
        stride = max(1, int(round(idx.size / max(per_amplitude, 1))))
        keep[idx[::stride]] = True
    return replace(data, amplitude_pp_m=data.amplitude_pp_m[keep], frequency_hz=data.frequency_hz[keep],
                   K=data.K[keep])
