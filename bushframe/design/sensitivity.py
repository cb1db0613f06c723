"""Global sensitivity of every figure of merit to every varied parameter, with SALib.

* ``sobol`` (Saltelli sampling): first-order ``S1`` and total ``ST`` Sobol
  indices (and ``S2`` with ``second_order``), :func:`SALib.analyze.sobol.analyze`;
* ``morris`` (Morris trajectories): ``mu_star`` (mean absolute elementary
  effect, in the unit of the figure of merit per unit of the parameter's
  range), ``mu`` and ``sigma``, :func:`SALib.analyze.morris.analyze`;
* ``rbd-fast`` (any Latin hypercube, Sobol or Monte Carlo sample): ``S1``,
  :func:`SALib.analyze.rbd_fast.analyze`.

The analysis runs on the points of the unit hypercube the variants were
drawn from (indices are unchanged by the monotone maps to the parameter
values; Morris effects are per unit of each parameter's range). Confidence
intervals are SALib's bootstrap half-widths at ``conf_level``. A figure of
merit that some variant lacks (it failed) or that does not vary is not
analysed: its rows carry the reason instead of numbers.
"""
from __future__ import annotations

import numpy as np

from .sampling import salib_problem

__all__ = ["SENSITIVITY_COLUMNS", "sensitivity_rows", "resolve_method"]

#: Harmonics of the RBD-FAST estimate (SALib's M).
RBD_HARMONICS = 10

#: Columns of sensitivity.csv.
SENSITIVITY_COLUMNS = ("merit", "parameter", "method", "index", "value", "conf", "conf_level", "n_variants", "note")


def resolve_method(method: str, sampling: str) -> str:
    """The analysis of ``auto``: sobol for saltelli, morris for morris, rbd-fast for random samples, else none."""
    if method != "auto":
        return method
    return {"saltelli": "sobol", "morris": "morris", "lhs": "rbd-fast", "sobol": "rbd-fast",
            "monte-carlo": "rbd-fast"}.get(sampling, "none")


def _analyse(method: str, problem: dict, X: np.ndarray, y: np.ndarray, spec, sampling) -> dict:
    import warnings  # noqa: PLC0415

    kw = {"num_resamples": spec.resamples, "conf_level": spec.conf_level, "seed": sampling.seed}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if method == "sobol":
            from SALib.analyze import sobol  # noqa: PLC0415

            r = sobol.analyze(problem, y, calc_second_order=sampling.second_order, **kw)
            out = {"S1": (r["S1"], r["S1_conf"]), "ST": (r["ST"], r["ST_conf"])}
            if sampling.second_order:
                out["S2"] = (r["S2"], r["S2_conf"])
            return out
        if method == "morris":
            from SALib.analyze import morris  # noqa: PLC0415

            r = morris.analyze(problem, X, y, num_levels=sampling.levels, **kw)
            nan = np.full(len(problem["names"]), np.nan)
            return {"mu_star": (np.asarray(r["mu_star"]), np.asarray(r["mu_star_conf"])),
                    "mu": (np.asarray(r["mu"]), nan), "sigma": (np.asarray(r["sigma"]), nan)}
        from SALib.analyze import rbd_fast  # noqa: PLC0415

        r = rbd_fast.analyze(problem, X, y, M=RBD_HARMONICS, **kw)
        return {"S1": (np.asarray(r["S1"]), np.asarray(r["S1_conf"]))}


def sensitivity_rows(method: str, keys: list, unit_points: np.ndarray, merits: list, spec, sampling) -> list[dict]:
    """Rows of sensitivity.csv (columns :data:`SENSITIVITY_COLUMNS`).

    Parameters
    ----------
    method : str
        ``sobol``, ``morris``, ``rbd-fast`` or ``none`` (no rows).
    keys : list of str
        Varied parameters.
    unit_points : ndarray (V, D)
        The variants' points of the unit hypercube.
    merits : list of (column, values (V,))
        Figures of merit (NaN where a variant has none).
    spec : SensitivitySpec
    sampling : SamplingModel
    """
    if method == "none":
        return []
    problem = salib_problem(keys)
    rows: list[dict] = []
    V = unit_points.shape[0]
    for col, y in merits:
        y = np.asarray(y, dtype=float)
        note = ""
        finite = np.isfinite(y)
        if not finite.all():
            note = f"not analysed: {int((~finite).sum())} of {V} variants have no value (see variants.parquet)"
        elif np.ptp(y) <= 1e-12 * max(1.0, float(np.max(np.abs(y)))):
            note = "not analysed: the figure of merit does not vary"
        elif method == "rbd-fast" and V <= 2 * RBD_HARMONICS:
            note = f"not analysed: RBD-FAST needs more than {2 * RBD_HARMONICS} variants, the study has {V}"
        if note:
            rows += [_row(col, k, method, "-", np.nan, np.nan, spec, int(finite.sum()), note) for k in keys]
            continue
        for index, (vals, conf) in _analyse(method, problem, unit_points, y, spec, sampling).items():
            vals, conf = np.asarray(vals, dtype=float), np.asarray(conf, dtype=float)
            if vals.ndim == 2:   # S2: pairs i < j
                for i in range(len(keys)):
                    for j in range(i + 1, len(keys)):
                        rows.append(_row(col, f"{keys[i]}*{keys[j]}", method, index, vals[i, j], conf[i, j], spec,
                                         V, ""))
                continue
            rows += [_row(col, k, method, index, vals[j], conf[j], spec, V, "") for j, k in enumerate(keys)]
    return rows


def _row(merit, parameter, method, index, value, conf, spec, n, note) -> dict:
    return {"merit": merit, "parameter": parameter, "method": method, "index": index, "value": float(value),
            "conf": float(conf), "conf_level": spec.conf_level, "n_variants": n, "note": note}
