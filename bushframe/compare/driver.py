"""``bushframe compare``: fit and cross-validate candidate models, rank them by prediction error.

Every candidate is fitted to the same data with the same ``K0`` and the
fitter's defaults and starts, then cross-validated across amplitudes (leave
one amplitude out). The ranking key is the mean over the left-out amplitudes
of the prediction RMS (eq. 13 at an amplitude the fold never saw): the error
to expect at an amplitude that was not measured. Fit error alone always
rewards the bigger model; the prediction error does not.

Candidates run in this process (``jobs=1``), in ``jobs`` worker processes,
or on a Dask cluster (``scheduler``: ``local`` or an address, the cluster of
:class:`bushframe.design.backends.DaskBackend`); in parallel, every
candidate's fit and each of its folds is a task of its own
(:mod:`bushframe.compare.schedule`).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

from ..errors import InputError
from .candidate import CandidateJob, CandidateResult
from .schedule import DaskExecutor, PoolExecutor, SerialExecutor, run_candidates

__all__ = ["Comparison", "compare", "rank"]


@dataclass
class Comparison:
    """The ranked candidates of one comparison.

    Attributes
    ----------
    ranking : list of CandidateResult
        Best first (lowest mean cross-validated RMS; a candidate whose cross-validation failed last).
    data_source : str
    K0 : float
        Normalising static stiffness [N/m] (the same for every candidate).
    amplitudes : list of float
        The data set's amplitudes [m].
    backend : dict
        How the candidates ran (``serial``, ``processes`` with ``jobs``, ``dask`` with its scheduler).
    elapsed_s : float
        Wall time of the comparison [s].
    notes : list of str
    """

    ranking: list
    data_source: str
    K0: float
    amplitudes: list
    backend: dict
    elapsed_s: float
    notes: list = field(default_factory=list)


def rank(results: list[CandidateResult]) -> list[CandidateResult]:
    """``results`` best first: mean cross-validated RMS, then AIC; failed cross-validations last."""
    def key(r: CandidateResult):
        cv = r.cv_rms_mean
        return (cv is None or not math.isfinite(cv), cv if cv is not None else math.inf, r.aic)

    return sorted(results, key=key)


def _check_candidates(paths: list[str]) -> list[str]:
    """The model names of ``paths`` (each loads); refuses fewer than two or two of one name."""
    from ..model import load_model  # noqa: PLC0415

    if len(paths) < 2:
        raise InputError("compare needs at least two candidate models", file="command line",
                         hint="give two or more model files (variants with extends: too)")
    names: dict[str, str] = {}
    for p in paths:
        name = load_model(p).name
        if name in names:
            raise InputError(f"two candidates are named {name!r}: {names[name]} and {p}", file=str(p),
                             hint="give each candidate its own name: (results are written to DIR/<name>/)")
        names[name] = p
    return list(names)


def compare(paths: list, data, out_dir, *, jobs: int = 1, scheduler: str | None = None,
            method: str | None = None, K0: float | None = None, plot: bool = True, log=None) -> Comparison:
    """Fit, cross-validate and rank candidate models on one data set.

    Parameters
    ----------
    paths : list of str or path-like
        Model files (or shipped model names); at least two, of distinct model names.
    data : MeasuredData
        At least two amplitudes.
    out_dir : str or path-like
        Each candidate writes ``out_dir/<model name>/`` (fitted.yaml, fit.json, fit.png).
    jobs : int
        Worker processes (or Dask workers of a local cluster): tasks (a candidate's fit, one of its folds,
        its write-up) run at once.
    scheduler : str, optional
        ``local`` or a Dask scheduler address: run the candidates on Dask.
    method : str, optional
        One solver for every candidate (default: each model's fitting default).
    K0 : float, optional
        Static stiffness [N/m] (default the data set's).
    plot : bool
        Each candidate's fit figure.
    log : callable, optional
        Called with one line per finished candidate.

    Returns
    -------
    Comparison
    """
    from ..resources import resolve_model  # noqa: PLC0415

    t0 = time.perf_counter()
    log = log or (lambda msg: None)
    files = [str(resolve_model(p).path) for p in paths]
    _check_candidates(files)
    if len(data.amplitudes()) < 2:
        raise InputError("cross-validation across amplitudes needs data at two amplitudes or more",
                         file=getattr(data, "source", None) or None, hint="give a data set with several amplitudes")
    fit_kwargs = {k: v for k, v in (("method", method), ("K0", K0)) if v is not None}
    os.makedirs(out_dir, exist_ok=True)
    jobs_list = [CandidateJob(f, data, str(out_dir), fit_kwargs, plot) for f in files]
    results, backend = _run(jobs_list, jobs, scheduler, log)
    ranking = rank(results)
    return Comparison(ranking, getattr(data, "source", ""), ranking[0].K0, [float(a) for a in data.amplitudes()],
                      backend, time.perf_counter() - t0)


def _log_line(r: CandidateResult) -> str:
    cv = "-" if r.cv_rms_mean is None else f"{100 * r.cv_rms_mean:.2f} %"
    return (f"  {r.model}: fit RMS {100 * r.fit_rms_all:.2f} %, cross-validated RMS {cv}, {r.n_free} free, "
            f"{r.elapsed_s:.1f} s in its tasks")


def _run(jobs_list: list[CandidateJob], jobs: int, scheduler: str | None, log) -> tuple[list, dict]:
    """Evaluate every job (:func:`~bushframe.compare.schedule.run_candidates`); (results in the order given,
    backend record)."""
    def done(result):
        log(_log_line(result))

    if scheduler:
        from ..design.backends import DaskBackend  # noqa: PLC0415

        backend = DaskBackend(scheduler, max(1, jobs), retries=1, key_prefix="bushframe-compare")
        try:
            client = backend.start()
            slots = max(1, sum(client.nthreads().values()) or jobs)          # every worker thread busy
            return run_candidates(jobs_list, DaskExecutor(client), slots, done), backend.describe()
        finally:
            backend.close()
    if jobs > 1 and len(jobs_list) > 1:
        import multiprocessing as mp  # noqa: PLC0415
        from concurrent.futures import ProcessPoolExecutor  # noqa: PLC0415

        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            results = run_candidates(jobs_list, PoolExecutor(pool), jobs, done)
        return results, {"backend": "processes", "jobs": jobs}
    return run_candidates(jobs_list, SerialExecutor(), 1, done), {"backend": "serial", "jobs": 1}
