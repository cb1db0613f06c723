"""Worker processes of a sweep (``jobs > 1``): chunks solved in worker processes, Ctrl-C keeps finished rows.

A worker process that dies while solving a chunk (killed, out of memory)
costs only that chunk: a fresh worker process takes its place and solves the
chunk again (:class:`~bushframe.sweep.workers.WorkerPool`); the chunks that
had finished are kept and the other workers go on. A chunk whose worker dies
:data:`~bushframe.sweep.workers.DEFAULT_MAX_ATTEMPTS` times is given up: its
points are reported as not converged with the reason. Every lost attempt is
recorded in the sweep's settings (``worker_losses``, in run.json).
"""
from __future__ import annotations

import pickle
import time

import numpy as np

from ..errors import BushframeError
from ..solvers import Reason
from .execution import timed
from .result import ChunkInterrupted, failed_part
from .workers import WorkerPool, worker_context, worker_progress

__all__ = ["run_pool"]

#: Seconds the sweep waits, after Ctrl-C, for worker processes to hand back their finished rows.
INTERRUPT_GRACE_S = 10.0


def _worker_chunk(k: int, amp, freq):
    """Solve one chunk in a worker: ``(part, None)``, or ``(part, done)`` when interrupted.

    SIGINT is ignored while the worker waits for work and raises
    KeyboardInterrupt while it solves, so that an interrupt (Ctrl-C in the
    terminal, or the parent's :meth:`WorkerPool.interrupt`) returns the rows
    the chunk had finished instead of losing them.
    """
    model, solver = worker_context()

    def progress(done, total):
        worker_progress(k, done, total)

    n = len(amp)
    try:
        return timed(model, solver, amp, freq, progress), None
    except ChunkInterrupted as stop:
        return stop.part, stop.done
    except KeyboardInterrupt:  # before the solver started, or after it had finished everything
        return (failed_part(solver.name, n, "interrupted before this point finished", Reason.INTERRUPTED),
                np.zeros(n, dtype=bool))


def _lost_part(solver, n: int, attempts: int, code) -> object:
    """The points of a chunk given up after its worker died ``attempts`` times."""
    return failed_part(solver.name, n, f"the worker process solving this point died {attempts} times (exit code "
                                       f"{code}; out of memory, or a crash in a solver or element plugin?)",
                       Reason.SOLVER_ERROR)


def run_pool(model, solver, amp, freq, plan, progress, absorb, done, n, after_chunk, losses=None):
    """Solve the chunks of ``plan`` in ``plan.jobs`` worker processes.

    ``absorb(idx, part)`` takes each finished chunk; ``done`` (bool, n) marks the
    rows computed so far; ``after_chunk()`` is called after each chunk while rows
    remain; ``losses`` (a list, optional) receives one record per worker that
    died while solving a chunk (the chunk is solved again by a fresh worker).
    On Ctrl-C the finished rows of the chunks in flight are collected before
    the workers are stopped, then KeyboardInterrupt propagates.
    """
    pool = WorkerPool(plan.jobs, pickle.dumps((model, solver)))
    losses = [] if losses is None else losses

    def take(k: int, part, cut) -> None:
        """Absorb chunk ``k``; of an interrupted one (``cut``: its finished rows) only those count as done."""
        absorb(plan.chunks[k], part)
        if cut is not None:
            done[plan.chunks[k][~cut]] = False

    running: dict[int, int] = {}
    for k, idx in enumerate(plan.chunks):
        pool.submit(k, _worker_chunk, amp[idx], freq[idx])
    try:
        while pool.pending:
            for ev in pool.poll(0.25):
                k = ev.key
                if ev.kind == "progress":
                    running[k] = ev.value[0]
                    continue
                running.pop(k, None)
                if ev.kind == "lost":
                    losses.append({"chunk": int(k), "attempt": int(ev.value), "pid": ev.pid, "exitcode": ev.exitcode,
                                   "outcome": "rerun in a fresh worker process"})
                    continue
                if ev.kind == "done":
                    part, cut = ev.value
                elif ev.kind == "dead":
                    losses.append({"chunk": int(k), "attempt": int(ev.value), "pid": ev.pid, "exitcode": ev.exitcode,
                                   "outcome": "given up"})
                    part, cut = _lost_part(solver, len(plan.chunks[k]), ev.value, ev.exitcode), None
                elif ev.kind == "interrupted":
                    raise KeyboardInterrupt
                elif isinstance(ev.value, (BushframeError, MemoryError)):
                    raise ev.value
                else:
                    why = ev.value if isinstance(ev.value, str) else f"{type(ev.value).__name__}: {ev.value}"
                    part, cut = failed_part(solver.name, len(plan.chunks[k]), f"worker error: {why}"[:300]), None
                take(k, part, cut)
                if cut is not None:  # a worker got SIGINT (Ctrl-C reaches the whole process group)
                    raise KeyboardInterrupt
                if after_chunk is not None and not np.all(done):
                    after_chunk()
            if progress is not None:
                progress(int(done.sum()) + sum(running.values()), n)
    except KeyboardInterrupt:
        _collect_in_flight(pool, take)
        raise
    except BaseException:
        pool.stop()
        raise
    else:
        pool.close()


def _collect_in_flight(pool: WorkerPool, take) -> None:
    """After Ctrl-C: ask the busy workers for their finished rows (a few seconds at most), then stop them."""
    try:
        pool.cancel_queued()
        deadline = time.monotonic() + INTERRUPT_GRACE_S
        while pool.busy and time.monotonic() < deadline:
            pool.interrupt()  # again each round: a worker may have taken up a task meanwhile
            for ev in pool.poll(0.5):
                if ev.kind == "done":
                    part, cut = ev.value
                    take(ev.key, part, cut)
    except KeyboardInterrupt:  # a second Ctrl-C: stop now
        pass
    finally:
        pool.stop()
