"""Solving one chunk of a sweep: one batched solver call, with solver failures contained per row."""
from __future__ import annotations

import time

import numpy as np

from ..errors import BushframeError, SolverInterrupted
from ..model import Model
from ..solvers import Reason, Solver, SteadyState
from .result import ChunkInterrupted, Collector, failed_part

__all__ = ["solve_chunk", "solve_robust", "timed"]


def solve_chunk(model: Model, solver: Solver, amp, freq, progress=None) -> SteadyState:
    """One batched solver call over the rows ``(amp, freq)`` of a chunk.

    Raises
    ------
    ChunkInterrupted
        On Ctrl-C inside the solver, with its partial result and finished rows.
    """
    asm = model.assembly()
    prep = asm.prepare(model.parameters.evaluate(amp), len(amp))
    try:
        return solver.solve(asm, prep, freq, amp, progress=progress)
    except SolverInterrupted as stop:
        raise ChunkInterrupted(stop.partial, stop.done) from None


def timed(model: Model, solver: Solver, amp, freq, progress=None) -> SteadyState:
    """:func:`solve_robust` recording the chunk's CPU and wall time in its stats."""
    c0, w0 = time.process_time(), time.perf_counter()
    part = solve_robust(model, solver, amp, freq, progress)
    part.stats["chunk_cpu_s"] = [round(time.process_time() - c0, 3)]
    part.stats["chunk_wall_s"] = [round(time.perf_counter() - w0, 3)]
    return part


def solve_robust(model: Model, solver: Solver, amp, freq, progress=None, budget=None) -> SteadyState:
    """:func:`solve_chunk`, turning a solver exception into failed points (bisecting to find them).

    Errors the user caused (BushframeError), interrupts and MemoryError pass
    through. Any other exception of a solver is a bug or a numerical breakdown
    of some rows: the chunk is split in halves and retried (at most ``budget``
    extra solves) so that the other rows still get their results; rows that
    fail alone are reported with the exception as reason.
    """
    budget = [16] if budget is None else budget
    try:
        return solve_chunk(model, solver, amp, freq, progress)
    except (BushframeError, KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - the sweep boundary: contain solver failures per point
        why = f"solver error: {type(exc).__name__}: {exc}"[:300]
        n = len(amp)
        if n == 1 or budget[0] <= 0:
            return failed_part(solver.name, n, why, Reason.SOLVER_ERROR)
        budget[0] -= 2
        return _halves(model, solver, amp, freq, budget)


def _halves(model: Model, solver: Solver, amp, freq, budget) -> SteadyState:
    """Solve the two halves of a chunk separately; an interrupt keeps what had finished."""
    n = len(amp)
    halves = [np.arange(n // 2), np.arange(n // 2, n)]
    merged = Collector(solver.name, n)
    for j, ix in enumerate(halves):
        try:
            merged.absorb(ix, solve_robust(model, solver, amp[ix], freq[ix], None, budget))
        except KeyboardInterrupt as stop:  # keep the half (and the rows of this half) already finished
            done = merged.done.copy()
            if isinstance(stop, ChunkInterrupted):
                merged.absorb(ix, stop.part)
                done[ix] = stop.done
            elif j == 0:
                raise
            raise ChunkInterrupted(merged.steady_state(), done) from None
    return merged.steady_state()
