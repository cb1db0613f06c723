"""The sweep: :func:`run` plans the chunks, solves them in this process or in workers, and finishes the rows."""
from __future__ import annotations

import time

import numpy as np

from ..model import Model
from ..solvers import Reason, Solver, SteadyState
from .execution import timed
from .planning import check_grid, plan_chunks, solver_for
from .pool import run_pool
from .result import ChunkInterrupted, Collector, SweepInterrupted, SweepResult, batch_grid

__all__ = ["run", "finish_rows"]


def run(model: Model, amplitudes_m, freqs_hz, method: str | None = None,
        settings=None, progress=None, *, jobs: int = 1, chunk_rows: int | None = None,
        memory_limit: float | None = None, on_chunk=None,
        vapour_pressure_pa: float | None = None) -> SweepResult:
    """Dynamic stiffness of ``model`` over amplitudes [m, peak-to-peak] x frequencies [Hz].

    Parameters
    ----------
    model : Model
        From :func:`bushframe.model.load_model`.
    amplitudes_m, freqs_hz : array_like
        Peak-to-peak amplitudes [m] and frequencies [Hz]; rows are the grid,
        amplitude-major.
    method : str, optional
        An installed solver (``tf`` linearised transfer function, ``rk4gl`` RK4
        with Grünwald-Letnikov time marching, ``hb`` harmonic balance,
        ``reference``, or a third-party one). Default: the model's (tf for
        linear networks, rk4gl otherwise).
    settings : SolverSettings, optional
        Settings of that solver (e.g. ``RK4GLSettings``, ``HBSettings``);
        default (or when they belong to another solver) from the model file's
        ``solver:`` section.
    progress : callable, optional
        ``progress(done_rows, total_rows)``, called as rows finish.
    jobs : int
        Worker processes (:class:`~bushframe.sweep.workers.WorkerPool`); the
        rows are split into about ``jobs`` large chunks. A worker that dies
        costs only its chunk, which a fresh worker solves again (recorded in
        ``settings["worker_losses"]``).
    chunk_rows : int, optional
        Largest chunk [rows] (default: the rows divided among the jobs, at
        most 1024, fewer when memory requires it).
    memory_limit : float, optional
        Memory the sweep may use [bytes] (default 70 % of the available memory).
    on_chunk : callable, optional
        ``on_chunk(partial)`` after each finished chunk, ``partial`` being a
        :class:`SweepResult` whose ``done`` marks the rows computed so far.
    vapour_pressure_pa : float, optional
        Threshold of the cavitation warning for absolute-pressure models [Pa]
        (default: the model's ``vapour_pressure``, 2.3 kPa unless the model file says).

    Returns
    -------
    SweepResult
        ``K`` [N/m] per row (NaN where not converged), ``converged``, per-row
        ``diagnostics`` (``reason``, ``reason_code``, ``warnings``, solver
        statistics) and every setting used.

    Raises
    ------
    InputError
        Bad grid, method or settings; a sweep too large for the memory
        (:class:`SweepMemoryError`, before anything runs).
    SweepInterrupted
        On Ctrl-C, with the finished rows in ``partial``.
    """
    check_grid(amplitudes_m, freqs_hz)
    solver = solver_for(model, method or model.default_method(), settings)
    amp, freq = batch_grid(amplitudes_m, freqs_hz)
    model.assembly()  # topology errors before anything runs
    model.check_rest(np.unique(amp))  # a model not at rest at x = 0 would drift away from its linearisation
    plan = plan_chunks(model, len(amp), solver.name, solver.settings, jobs=jobs, chunk_rows=chunk_rows,
                       memory_limit=memory_limit)
    vapour = model.vapour_pressure_pa if vapour_pressure_pa is None else float(vapour_pressure_pa)
    record = {"method": solver.name, **solver.settings_record(), **plan.as_dict(), "vapour_pressure_pa": vapour,
              "worker_losses": []}
    sweep = _Sweep(model, solver, amp, freq, record, vapour)
    try:
        if plan.jobs <= 1 or len(plan.chunks) <= 1:
            sweep.in_process(plan, progress, on_chunk)
        else:
            run_pool(model, solver, amp, freq, plan, progress, sweep.collector.absorb, sweep.collector.done,
                     len(amp), (lambda: on_chunk(sweep.snapshot())) if on_chunk is not None else None,
                     losses=sweep.record["worker_losses"])
    except KeyboardInterrupt as exc:
        if isinstance(exc, SweepInterrupted):
            raise
        raise SweepInterrupted(sweep.snapshot()) from None
    return sweep.snapshot()


class _Sweep:
    """The rows of one sweep as they are computed."""

    def __init__(self, model: Model, solver: Solver, amp, freq, record: dict, vapour: float):
        self.model, self.solver, self.amp, self.freq = model, solver, amp, freq
        self.record, self.vapour = record, vapour
        self.collector = Collector(solver.name, len(amp))
        self.t0 = time.perf_counter()

    def in_process(self, plan, progress, on_chunk) -> None:
        """Solve the chunks one after the other in this process."""
        col, n = self.collector, len(self.amp)
        for idx in plan.chunks:
            prog = None if progress is None else _offset_progress(progress, int(col.done.sum()), n)
            try:
                part = timed(self.model, self.solver, self.amp[idx], self.freq[idx], prog)
            except ChunkInterrupted as stop:  # the rows this chunk had finished are kept
                col.absorb(idx, stop.part)
                col.done[idx[~stop.done]] = False
                raise SweepInterrupted(self.snapshot()) from None
            col.absorb(idx, part)
            if progress is not None:
                progress(int(col.done.sum()), n)
            if on_chunk is not None and not np.all(col.done):
                on_chunk(self.snapshot())

    def snapshot(self) -> SweepResult:
        """The sweep as far as it got (every row when complete)."""
        col = self.collector
        state = col.steady_state()
        with np.errstate(all="ignore"):
            diag = finish_rows(self.model, state, col.done, self.vapour)
        settings = dict(self.record, **state.stats)
        return SweepResult(self.model.name, self.solver.name, self.amp, self.freq, state.K, state.converged, diag,
                           settings, time.perf_counter() - self.t0, state.traces, col.done.copy())


def finish_rows(model: Model, state: SteadyState, done: np.ndarray, vapour_pa: float) -> dict:
    """Consistency of K/converged and the physical warnings; returns the per-row diagnostics.

    ``state`` is changed in place: a converged row with a non-finite ``K`` is
    marked not converged, rows not computed (``done`` False) are not
    converged, ``K`` is NaN wherever a row did not converge. Warnings are kept
    for converged rows only, with the cavitation check (absolute-pressure
    models) first; element diagnostic values are NaN elsewhere.
    """
    bad = state.converged & ~np.isfinite(state.K)
    for r in np.flatnonzero(bad):
        state.fail([r], Reason.NON_FINITE, state.message[r] or "non-finite stiffness")
    state.converged &= done
    conv = state.converged
    state.K = np.where(conv, state.K, np.nan + 0j)
    pmin = state.diagnostics.get("min_pressure_pa")
    for i in range(len(state)):
        if not conv[i]:
            state.warnings[i] = []
    if model.pressure_datum == "absolute" and pmin is not None:
        pmin = np.asarray(pmin, dtype=float)
        for i in np.flatnonzero(conv & (pmin < vapour_pa)):
            state.warnings[i].insert(0, f"cavitation: chamber absolute pressure falls to {pmin[i] / 1e3:.3g} kPa, "
                                        f"below the vapour pressure {vapour_pa / 1e3:.3g} kPa (cavitation is not "
                                        "modelled)")
    for values in state.element_diagnostics.values():
        for key, v in values.items():
            values[key] = np.where(conv, np.asarray(v, dtype=float), np.nan)
    diag = state.diagnostics_record()
    diag["warnings"] = state.warnings
    return diag


def _offset_progress(progress, offset: int, total: int):
    """A chunk's ``progress(done, chunk_total)`` reported as ``progress(offset + done, total)`` of the sweep."""
    def chunk_progress(done, _chunk_total):
        progress(offset + done, total)
    return chunk_progress
