"""Worker processes that survive the loss of one of them (``run --jobs``, ``sweep --jobs``).

:class:`WorkerPool` starts ``jobs`` processes, each with its own pipe to
the parent, and hands each one task at a time. A worker that dies (killed,
out of memory, a crash in a plugin) costs only the task it was solving: the
parent sees its pipe close, starts a fresh worker process in its place and
gives it that task again, while the other workers go on. A task whose
worker dies ``max_attempts`` times is given up (event ``dead``) so that a
task that always kills its worker cannot loop forever.

Tasks are module-level functions ``fn(key, *args)`` (picklable by
reference); inside a worker :func:`worker_context` returns the unpickled
payload shared by every task and :func:`worker_progress` reports progress.
SIGINT is ignored while a worker waits and raises KeyboardInterrupt while it
runs a task (a task that catches it can hand back what it had finished).
"""
from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import signal
import time
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import wait as wait_connections

__all__ = ["WorkerPool", "PoolEvent", "worker_context", "worker_progress", "DEFAULT_MAX_ATTEMPTS"]

#: Times a task may lose its worker before it is given up.
DEFAULT_MAX_ATTEMPTS = 3

_WORKER: dict = {}


def worker_context():
    """The payload of the pool, inside a worker process (None elsewhere)."""
    return _WORKER.get("context")


def worker_progress(key, done: int, total: int) -> None:
    """Report progress of task ``key`` to the parent (inside a worker; a no-op elsewhere)."""
    conn = _WORKER.get("conn")
    if conn is not None:
        try:
            conn.send(("progress", key, (int(done), int(total))))
        except Exception:  # noqa: BLE001 - progress is best effort
            pass


def _worker_main(conn, payload: bytes) -> None:
    """Loop of a worker process: receive ``(key, fn, args)``, send back ``('done', key, result)``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and interrupts busy workers
    if hasattr(signal, "SIGTERM"):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _WORKER["context"] = pickle.loads(payload)
    _WORKER["conn"] = conn
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if msg is None:
            return
        key, fn, args = msg
        try:
            signal.signal(signal.SIGINT, signal.default_int_handler)
            try:
                result = fn(key, *args)
            finally:
                signal.signal(signal.SIGINT, signal.SIG_IGN)
            reply = ("done", key, result)
        except KeyboardInterrupt:
            reply = ("interrupted", key, None)
        except BaseException as exc:  # noqa: BLE001 - reported to the parent, the worker goes on
            reply = ("error", key, exc)
        try:
            conn.send(reply)
        except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result or exception
            what = reply[2] if reply[0] == "error" else exc
            conn.send(("error", key, f"{type(what).__name__}: {what}"))


@dataclass
class PoolEvent:
    """What happened to a task.

    ``kind`` is ``progress`` (``value`` = (done, total)), ``done`` (``value`` =
    the result), ``interrupted``, ``error`` (``value`` = the exception the task
    raised, or its text when it cannot be pickled), ``lost`` (its worker died, ``value`` = the
    attempt that was lost; the task is queued again) or ``dead`` (its worker
    died ``max_attempts`` times; given up). ``pid`` is the worker's and
    ``exitcode`` that of a dead worker.
    """

    kind: str
    key: object
    value: object = None
    pid: int | None = None
    exitcode: int | None = None


class _Worker:
    def __init__(self, ctx, payload: bytes):
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child, payload), daemon=True)
        self.proc.start()
        child.close()
        self.task = None  # (key, fn, args) in flight

    def stop(self) -> None:
        try:
            self.proc.terminate()
        except Exception:  # noqa: BLE001 - already gone
            pass


class WorkerPool:
    """``jobs`` worker processes; a dead worker is replaced and its task given again (module docstring).

    Parameters
    ----------
    jobs : int
        Worker processes.
    payload : bytes
        Pickled context every task reads through :func:`worker_context`.
    max_attempts : int
        Lost attempts after which a task is given up.
    """

    def __init__(self, jobs: int, payload: bytes, max_attempts: int = DEFAULT_MAX_ATTEMPTS):
        self.ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        self.payload, self.max_attempts = payload, int(max_attempts)
        self.queue: deque = deque()
        self.attempts: dict = {}
        self.workers = [_Worker(self.ctx, payload) for _ in range(max(1, int(jobs)))]
        #: every lost attempt: (key, pid, exitcode)
        self.losses: list = []

    # ------------------------------------------------------------------ tasks
    def submit(self, key, fn, *args) -> None:
        """Queue task ``key``: ``fn(key, *args)`` in a worker."""
        self.queue.append((key, fn, args))

    @property
    def busy(self) -> int:
        """Tasks in flight."""
        return sum(w.task is not None for w in self.workers)

    @property
    def pending(self) -> int:
        """Tasks queued or in flight."""
        return len(self.queue) + self.busy

    def pids(self) -> dict:
        """Worker pid -> key of the task it is solving (None when idle)."""
        return {w.proc.pid: (w.task[0] if w.task else None) for w in self.workers}

    def cancel_queued(self) -> list:
        """Drop the tasks not handed to a worker yet; their keys."""
        keys = [t[0] for t in self.queue]
        self.queue.clear()
        return keys

    def _dispatch(self) -> None:
        for w in self.workers:
            if w.task is None and self.queue:
                task = self.queue.popleft()
                try:
                    w.conn.send(task)
                    w.task = task
                except (OSError, EOFError, BrokenPipeError):
                    self.queue.appendleft(task)  # the worker is gone: found and replaced by poll()

    def poll(self, timeout: float = 0.25) -> list[PoolEvent]:
        """Hand queued tasks to idle workers, wait up to ``timeout`` s, return what happened."""
        self._dispatch()
        conns = {w.conn: w for w in self.workers}
        sentinels = {w.proc.sentinel: w for w in self.workers}
        ready = wait_connections(list(conns) + list(sentinels), timeout=timeout)
        events: list[PoolEvent] = []
        dead = set()
        touched = {conns[r] if r in conns else sentinels[r] for r in ready}
        for w in touched:
            if w.proc.sentinel in ready or not w.proc.is_alive():
                dead.add(w)
            while True:  # what it sent before it stopped counts
                try:
                    if not w.conn.poll():
                        break
                    kind, key, value = w.conn.recv()
                except (EOFError, OSError):
                    dead.add(w)
                    break
                if kind != "progress":
                    w.task = None
                events.append(PoolEvent(kind, key, value, w.proc.pid))
        for w in dead:
            events.extend(self._replace(w))
        self._dispatch()
        return events

    def _replace(self, w: _Worker) -> list[PoolEvent]:
        """A worker died: start a fresh one in its place and queue its task again (or give it up)."""
        w.proc.join(5)
        code, pid = w.proc.exitcode, w.proc.pid
        try:
            w.conn.close()
        except OSError:
            pass
        self.workers[self.workers.index(w)] = _Worker(self.ctx, self.payload)
        if w.task is None:
            return []
        key = w.task[0]
        self.attempts[key] = self.attempts.get(key, 0) + 1
        self.losses.append((key, pid, code))
        if self.attempts[key] >= self.max_attempts:
            return [PoolEvent("dead", key, self.attempts[key], pid, code)]
        self.queue.appendleft(w.task)
        return [PoolEvent("lost", key, self.attempts[key], pid, code)]

    # ------------------------------------------------------------------ stopping
    def interrupt(self) -> None:
        """SIGINT to the busy workers (their tasks may hand back what they had finished)."""
        for w in self.workers:
            if w.task is not None:
                try:
                    os.kill(w.proc.pid, signal.SIGINT)
                except OSError:
                    pass

    def close(self) -> None:
        """Stop the idle workers after their current task (normal end)."""
        for w in self.workers:
            try:
                w.conn.send(None)
            except (OSError, EOFError):
                pass
        deadline = time.monotonic() + 5
        for w in self.workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            if w.proc.is_alive():
                w.stop()
        self._close_pipes()

    def stop(self) -> None:
        """Terminate every worker now (their tasks are abandoned)."""
        for w in self.workers:
            w.stop()
        for w in self.workers:
            w.proc.join(5)
        self._close_pipes()

    def _close_pipes(self) -> None:
        for w in self.workers:
            try:
                w.conn.close()
            except OSError:
                pass
