"""Worker processes of a sweep (``jobs > 1``): chunks solved in a process pool, Ctrl-C keeps finished rows."""
from __future__ import annotations

import os
import pickle
import signal
import time

import numpy as np

from ..errors import BushframeError
from ..solvers import Reason
from .execution import timed
from .result import ChunkInterrupted, failed_part

__all__ = ["run_pool"]

#: Seconds the sweep waits, after Ctrl-C, for worker processes to hand back their finished rows.
INTERRUPT_GRACE_S = 10.0

_WORKER: dict = {}


def _worker_init(payload: bytes, queue) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the workers
    if hasattr(signal, "SIGTERM"):  # the parent stops workers with SIGTERM: die quietly, whatever it installed
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _WORKER["args"] = pickle.loads(payload)
    _WORKER["queue"] = queue


def _worker_chunk(k: int, amp, freq):
    """Solve one chunk in a worker: ``(part, None)``, or ``(part, done)`` when interrupted.

    SIGINT is ignored while the worker waits for work and raises
    KeyboardInterrupt while it solves, so that an interrupt (Ctrl-C in the
    terminal, or the parent's :func:`_interrupt_workers`) returns the rows the
    chunk had finished instead of losing them.
    """
    model, solver = _WORKER["args"]
    queue = _WORKER["queue"]

    def progress(done, total):
        try:
            queue.put_nowait((k, int(done), int(total)))
        except Exception:  # noqa: BLE001 - progress is best effort
            pass

    n = len(amp)
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            return timed(model, solver, amp, freq, progress), None
        finally:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ChunkInterrupted as stop:
        return stop.part, stop.done
    except KeyboardInterrupt:  # before the solver started, or after it had finished everything
        return (failed_part(solver.name, n, "interrupted before this point finished", Reason.INTERRUPTED),
                np.zeros(n, dtype=bool))


def _interrupt_workers(ex) -> None:
    """Send SIGINT to the worker processes (those solving a chunk hand back its finished rows)."""
    for p in list(getattr(ex, "_processes", {}).values()):  # no public API before Python 3.14
        try:
            os.kill(p.pid, signal.SIGINT)
        except Exception:  # noqa: BLE001 - already gone
            pass


def _stop_pool(ex) -> None:
    """Terminate the worker processes of a ProcessPoolExecutor now (their chunks are abandoned)."""
    procs = list(getattr(ex, "_processes", {}).values())  # no public API before Python 3.14
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        try:
            p.terminate()
        except Exception:  # noqa: BLE001
            pass
    for p in procs:
        try:
            p.join(5)
        except Exception:  # noqa: BLE001
            pass




def run_pool(model, solver, amp, freq, plan, progress, absorb, done, n, after_chunk):
    """Solve the chunks of ``plan`` in ``plan.jobs`` worker processes.

    ``absorb(idx, part)`` takes each finished chunk; ``done`` (bool, n) marks the
    rows computed so far; ``after_chunk()`` is called after each chunk while rows
    remain. On Ctrl-C the finished rows of the chunks in flight are collected
    before the workers are stopped, then KeyboardInterrupt propagates.
    """
    import concurrent.futures as cf  # noqa: PLC0415
    import multiprocessing as mp  # noqa: PLC0415
    import queue as _queue  # noqa: PLC0415

    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    q = ctx.Queue()
    payload = pickle.dumps((model, solver))
    ex = cf.ProcessPoolExecutor(max_workers=plan.jobs, mp_context=ctx, initializer=_worker_init,
                                initargs=(payload, q))
    def take(k: int, part, cut) -> None:
        """Absorb chunk ``k``; of an interrupted one (``cut``: its finished rows) only those count as done."""
        absorb(plan.chunks[k], part)
        if cut is not None:
            done[plan.chunks[k][~cut]] = False

    running: dict[int, int] = {}
    futs: dict = {}
    pending: set = set()  # futures whose result has not been absorbed yet
    try:
        for k, idx in enumerate(plan.chunks):
            fut = ex.submit(_worker_chunk, k, amp[idx], freq[idx])
            futs[fut] = k
            pending.add(fut)
        while pending:
            finished, _ = cf.wait(pending, timeout=0.25, return_when=cf.FIRST_COMPLETED)
            while True:
                try:
                    k, d_, _t = q.get_nowait()
                except (_queue.Empty, OSError, EOFError, ValueError):
                    break
                running[k] = d_
            for fut in finished:
                k = futs[fut]
                try:
                    part, cut = fut.result()
                except cf.process.BrokenProcessPool as exc:
                    raise MemoryError(f"a worker process died ({exc}); out of memory?") from None
                except (BushframeError, MemoryError, KeyboardInterrupt):
                    raise
                except Exception as exc:  # noqa: BLE001 - e.g. unpicklable result
                    part, cut = failed_part(solver.name, len(plan.chunks[k]),
                                            f"worker error: {type(exc).__name__}: {exc}"), None
                take(k, part, cut)
                pending.discard(fut)
                running.pop(k, None)
                if cut is not None:  # a worker got SIGINT (Ctrl-C reaches the whole process group)
                    raise KeyboardInterrupt
                if after_chunk is not None and not np.all(done):
                    after_chunk()
            if progress is not None:
                progress(int(done.sum()) + sum(running.values()), n)
    except KeyboardInterrupt:
        # collect the finished rows of the chunks in flight, then stop the workers
        try:
            for fut in pending:
                fut.cancel()  # chunks not handed to a worker yet
            inflight = {f for f in pending if not f.cancelled()}
            deadline = time.monotonic() + INTERRUPT_GRACE_S
            while inflight and time.monotonic() < deadline:
                _interrupt_workers(ex)  # again each round: a worker may have taken up a queued chunk
                left, inflight = cf.wait(inflight, timeout=0.5, return_when=cf.FIRST_COMPLETED)
                for fut in left:
                    try:
                        part, cut = fut.result()
                    except Exception:  # noqa: BLE001 - a chunk that cannot be collected is dropped
                        continue
                    take(futs[fut], part, cut)
        except KeyboardInterrupt:  # a second Ctrl-C: stop now
            pass
        finally:
            _stop_pool(ex)
        raise
    except BaseException:
        _stop_pool(ex)
        raise
    else:
        ex.shutdown(wait=True)
    finally:
        try:
            q.close()
        except Exception:  # noqa: BLE001
            pass
