"""The tasks of a comparison and their order: every candidate's fit, its folds, its write-up.

A candidate is three kinds of task (:mod:`bushframe.compare.candidate`):
its fit to every amplitude (:func:`fit_candidate`), one fit per left-out
amplitude started from that fit (:func:`bushframe.fit.crossval.run_fold`),
and the write-up (:func:`finish_candidate`: predictions, criteria, files).
Scheduling the folds as tasks of their own, rather than a candidate per
worker, keeps every worker busy until the end: a comparison is as long as
its slowest candidate's fit plus its slowest fold, not as the sum of the
candidates one worker happened to get.

At most ``slots`` tasks are out at once (so the order below, not the
executor's queue, decides what runs next): the write-ups first, then folds,
then fits; among folds, those of the candidate whose fit took longest first;
among fits, the candidates with the most free parameters first (the longest
to fit, so they start while the others still queue). The executor is this
process (:class:`SerialExecutor`), a process pool or a Dask client; every
task's numbers are the same in each (the tasks are independent and
deterministic).
"""
from __future__ import annotations

import time
from concurrent.futures import FIRST_COMPLETED, Future, wait

from .candidate import CandidateJob, finish_candidate, fit_candidate, fold_jobs_of

__all__ = ["PoolExecutor", "SerialExecutor", "DaskExecutor", "run_candidates"]

#: task kinds, in the order they are preferred when a slot frees
FINISH, FOLD, FIT = 0, 1, 2


def timed(fn, *args):
    """``(fn(*args), seconds)`` (runs in the worker, so the time is the task's own)."""
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def _fold(job):
    from ..fit.crossval import run_fold  # noqa: PLC0415

    return run_fold(job)


class SerialExecutor:
    """Runs each task when it is submitted, in this process."""

    def submit(self, fn, *args) -> Future:
        fut = Future()
        try:
            fut.set_result(fn(*args))
        except Exception as exc:  # noqa: BLE001 - re-raised by result(), as a pool's future does
            fut.set_exception(exc)
        return fut

    def wait_first(self, futures: list) -> list:
        return [f for f in futures if f.done()]


class PoolExecutor:
    """A :class:`concurrent.futures.ProcessPoolExecutor` (or any executor with ``submit``)."""

    def __init__(self, pool):
        self.pool = pool

    def submit(self, fn, *args) -> Future:
        return self.pool.submit(fn, *args)

    def wait_first(self, futures: list) -> list:
        return list(wait(futures, return_when=FIRST_COMPLETED).done)


class DaskExecutor:
    """A Dask distributed client."""

    def __init__(self, client):
        self.client = client

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def wait_first(self, futures: list) -> list:
        from distributed import wait as dask_wait  # noqa: PLC0415

        return list(dask_wait(futures, return_when="FIRST_COMPLETED").done)


class _Candidate:
    """Where one candidate stands: its model, its fit, its fold fits as they arrive, the time its tasks took."""

    def __init__(self, job: CandidateJob):
        self.job = job
        self.model = _load(job)
        self.n_vary = len(self.model.parameters.free()) if self.model is not None else 0
        self.full = None
        self.fit_s = 0.0
        self.fold_fits: list = []
        self.fold_s = 0.0
        self.folds_left = 0


def _load(job: CandidateJob):
    """The candidate's model (for the order of the fits and its folds' jobs), None if the file does not load."""
    from ..model import load_model  # noqa: PLC0415

    try:
        return load_model(job.path)
    except Exception:  # noqa: BLE001 - the fit task loads it again and reports the bad file
        return None


def run_candidates(jobs_list: list[CandidateJob], executor, slots: int = 1, log=None) -> list:
    """Every candidate's :class:`~bushframe.compare.candidate.CandidateResult`, in the order of ``jobs_list``.

    Parameters
    ----------
    jobs_list : list of CandidateJob
    executor : SerialExecutor, PoolExecutor or DaskExecutor
    slots : int
        Tasks out at once (the workers).
    log : callable, optional
        Called with each finished candidate's result.
    """
    cands = [_Candidate(j) for j in jobs_list]
    ready = [(FIT, -c.n_vary, i, None) for i, c in enumerate(cands)]
    out: dict = {}
    running: dict = {}
    while ready or running:
        while ready and len(running) < max(1, slots):
            ready.sort(key=lambda t: t[:3])
            kind, _, i, payload = ready.pop(0)
            running[_submit(executor, kind, cands[i], payload)] = (kind, i, payload)
        for fut in executor.wait_first(list(running)):
            kind, i, payload = running.pop(fut)
            ready += _on_done(kind, cands[i], i, payload, fut.result(), out, log)
    return [out[i] for i in range(len(cands))]


def _submit(executor, kind: int, cand: _Candidate, payload):
    if kind == FIT:
        return executor.submit(timed, fit_candidate, cand.job)
    if kind == FOLD:
        return executor.submit(timed, _fold, payload[1])
    return executor.submit(finish_candidate, cand.job, cand.full, cand.fold_fits, cand.fit_s, cand.fold_s)


def _on_done(kind: int, cand: _Candidate, i: int, payload, value, out: dict, log) -> list:
    """Record a finished task; the tasks it makes ready."""
    if kind == FINISH:
        out[i] = value
        if log:
            log(value)
        return []
    result, seconds = value
    if kind == FIT:
        cand.full, cand.fit_s = result, seconds
        folds = fold_jobs_of(cand.job, result, cand.model)
        cand.fold_fits = [None] * len(folds)
        cand.folds_left = len(folds)
        return [(FOLD, -seconds, i, (k, job)) for k, job in enumerate(folds)] or [(FINISH, 0.0, i, None)]
    cand.fold_fits[payload[0]] = result
    cand.fold_s += seconds
    cand.folds_left -= 1
    return [(FINISH, 0.0, i, None)] if cand.folds_left == 0 else []
