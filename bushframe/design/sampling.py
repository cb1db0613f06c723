"""The variants of a study: points of the unit hypercube mapped to parameter values.

Every sampling method gives points ``u`` in ``[0, 1]^D`` (D varied
parameters): a full-factorial grid, a Latin hypercube or a scrambled Sobol
sequence (:mod:`scipy.stats.qmc`), plain Monte Carlo (``numpy.random``),
Saltelli's scheme for Sobol indices or Morris trajectories (both from SALib).
Each coordinate is then mapped through the quantile function of its
parameter's distribution, truncated at the parameter's bounds:

* ``uniform``: ``lo + u (hi - lo)``;
* ``normal``: mean at the nominal value (the middle of min/max), standard
  deviation = half the range / ``sigmas`` (a tolerance of +-10 % is +-3
  sigma by default), truncated at the bounds (parts outside the tolerance
  are scrapped);
* ``lognormal``: ``ln(value)`` normal about ``ln(nominal)`` with the bounds
  ``nominal / (1 + t)`` and ``nominal (1 + t)`` at +-``sigmas``.

The sensitivity analysis works on ``u`` (indices do not change under these
monotone maps), the solver on the values.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy import stats
from scipy.stats import qmc

from .spec import Study, VariedParameter

__all__ = ["Variants", "make_variants", "to_values", "salib_problem"]


@dataclass
class Variants:
    """The variants of a study.

    Attributes
    ----------
    keys : list of str
        Varied parameters (columns).
    unit : ndarray (V, D)
        Points of the unit hypercube [-] (what SALib analyses).
    values : ndarray (V, D)
        Parameter values [SI].
    """

    keys: list
    unit: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return self.values.shape[0]


def salib_problem(keys: list[str]) -> dict:
    """The SALib problem of a study: its parameters on the unit interval."""
    return {"num_vars": len(keys), "names": list(keys), "bounds": [[0.0, 1.0]] * len(keys)}


def to_values(par: VariedParameter, u: np.ndarray) -> np.ndarray:
    """Quantiles ``u`` in [0, 1] of a parameter's truncated distribution -> values [SI]."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    if par.distribution == "uniform":
        return par.lo + u * (par.hi - par.lo)
    if par.distribution == "normal":
        centre = par.nominal
        half = max(par.hi - centre, centre - par.lo)
        scale = half / par.sigmas
        a, b = (par.lo - centre) / scale, (par.hi - centre) / scale
        return np.clip(stats.truncnorm.ppf(u, a, b, loc=centre, scale=scale), par.lo, par.hi)
    centre = np.log(par.nominal)
    lo, hi = np.log(par.lo), np.log(par.hi)
    scale = max(hi - centre, centre - lo) / par.sigmas
    a, b = (lo - centre) / scale, (hi - centre) / scale
    return np.clip(np.exp(stats.truncnorm.ppf(u, a, b, loc=centre, scale=scale)), par.lo, par.hi)


def _grid(study: Study) -> tuple[np.ndarray, np.ndarray | None]:
    """Full factorial: unit coordinates (levels at equal quantiles) and explicit values where given."""
    axes_u, axes_v = [], []
    for p in study.parameters:
        if p.values is not None:
            v = np.asarray(p.values, dtype=float)
            span = (p.hi - p.lo) or 1.0
            axes_u.append((v - p.lo) / span)
            axes_v.append(v)
        else:
            n = p.levels or study.sampling.levels
            u = np.linspace(0.0, 1.0, n) if n > 1 else np.array([0.5])
            axes_u.append(u)
            axes_v.append(to_values(p, u))
    unit = np.array(list(itertools.product(*axes_u)), dtype=float)
    values = np.array(list(itertools.product(*axes_v)), dtype=float)
    return unit, values


def _unit_points(study: Study) -> np.ndarray:
    """Points of the unit hypercube of a random or quasi-random method."""
    s, D = study.sampling, len(study.parameters)
    n, seed = s.samples, s.seed
    if s.method == "lhs":
        return qmc.LatinHypercube(d=D, seed=seed).random(n)
    if s.method == "sobol":
        return qmc.Sobol(d=D, scramble=True, seed=seed).random_base2(int(np.log2(n)))
    if s.method == "monte-carlo":
        return np.random.default_rng(seed).random((n, D))
    problem = salib_problem(study.keys)
    if s.method == "saltelli":
        from SALib.sample import sobol as salib_sobol  # noqa: PLC0415

        return salib_sobol.sample(problem, n, calc_second_order=s.second_order, seed=seed)
    from SALib.sample import morris as salib_morris  # noqa: PLC0415

    return salib_morris.sample(problem, n, num_levels=s.levels, seed=seed)


def make_variants(study: Study) -> Variants:
    """The variants of ``study`` (deterministic: the same file gives the same variants)."""
    if study.sampling.method == "grid":
        unit, values = _grid(study)
    else:
        unit = np.asarray(_unit_points(study), dtype=float)
        values = np.column_stack([to_values(p, unit[:, j]) for j, p in enumerate(study.parameters)])
    return Variants(study.keys, unit, values)
