"""Where the tasks of a study run: this process, local worker processes, or a Dask cluster.

Every backend runs the same :func:`~bushframe.design.tasks.solve_task` on
the same tasks, so a study gives the same numbers on each. A backend calls
``on_result(result)`` in this process for every finished task (the driver
writes its part files at once) and ``on_failed(task, status, reason)`` for a
task it gives up.

* :class:`SerialBackend` (``--jobs 1``): one task after the other.
* :class:`ProcessBackend` (``--jobs N``): a
  :class:`~bushframe.sweep.workers.WorkerPool`; a worker that dies costs only
  its task, which a fresh worker process solves again (at most ``retries``
  times).
* :class:`DaskBackend` (``--scheduler local`` or ``--scheduler ADDRESS``):
  Dask distributed. ``local`` starts a :class:`distributed.LocalCluster`
  (one single-threaded worker process per job); an address connects to a
  running scheduler, whose workers need the same bushframe installed. The
  scheduler recomputes the tasks of a worker that dies on another worker
  (for a local cluster at most ``retries`` times, the scheduler's
  ``allowed-failures``; a remote cluster uses its own setting); task
  exceptions are retried ``retries`` times.
"""
from __future__ import annotations

import pickle

from .tasks import STATUS_ERROR, STATUS_LOST, solve_task, task_from_payload

__all__ = ["Backend", "SerialBackend", "ProcessBackend", "DaskBackend", "make_backend"]

_CACHE: dict = {}


class Backend:
    """Runs tasks ``(task, variant_ids, values)``; see the module docstring."""

    name = "backend"

    def __init__(self, jobs: int = 1, retries: int = 3):
        self.jobs, self.retries = int(jobs), int(retries)
        #: worker deaths seen: dicts with task, pid/worker, attempt, outcome
        self.losses: list = []

    def run(self, ctx, tasks: list, on_result, on_failed) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def worker_pids(self) -> dict:
        """Worker pid -> task it is solving (None when idle or unknown)."""
        return {}

    def describe(self) -> dict:
        """What ran the study (run record)."""
        return {"backend": self.name, "jobs": self.jobs}

    def close(self) -> None:
        """Release what the backend holds (nothing by default)."""


class SerialBackend(Backend):
    """Every task in this process, one after the other."""

    name = "serial"

    def run(self, ctx, tasks, on_result, on_failed) -> None:
        for task, ids, values in tasks:
            on_result(solve_task(ctx, task, ids, values))


def _pool_task(task, ids, values):
    """A task in a worker process of :class:`ProcessBackend` (the context is the pool's payload)."""
    from ..sweep.workers import worker_context  # noqa: PLC0415

    return solve_task(worker_context(), task, ids, values)


class ProcessBackend(Backend):
    """``jobs`` local worker processes; a dead worker's task is solved again by a fresh one."""

    name = "processes"

    def __init__(self, jobs: int, retries: int = 3):
        super().__init__(jobs, retries)
        self.pool = None

    def run(self, ctx, tasks, on_result, on_failed) -> None:
        from ..sweep.workers import WorkerPool  # noqa: PLC0415

        self.pool = pool = WorkerPool(self.jobs, pickle.dumps(ctx), max_attempts=self.retries + 1)
        for task, ids, values in tasks:
            pool.submit(task, _pool_task, ids, values)
        try:
            while pool.pending:
                for ev in pool.poll(0.25):
                    if ev.kind == "done":
                        on_result(ev.value)
                    elif ev.kind in ("lost", "dead"):
                        self.losses.append({"task": int(ev.key), "pid": ev.pid, "exitcode": ev.exitcode,
                                            "attempt": int(ev.value),
                                            "outcome": "recomputed by a fresh worker process" if ev.kind == "lost"
                                            else "given up"})
                        if ev.kind == "dead":
                            on_failed(ev.key, STATUS_LOST, f"the worker process solving this variant died "
                                                           f"{ev.value} times (exit code {ev.exitcode}; out of memory?)")
                    elif ev.kind == "error":
                        on_failed(ev.key, STATUS_ERROR, f"task error: {ev.value}"[:400])
                    elif ev.kind == "interrupted":
                        raise KeyboardInterrupt
        except BaseException:
            pool.stop()
            raise
        pool.close()

    def worker_pids(self) -> dict:
        return self.pool.pids() if self.pool is not None else {}


def _dask_task(payload: bytes, task, ids, values):
    """A task on a Dask worker (the context is unpickled once per worker process)."""
    return solve_task(task_from_payload(payload, _CACHE), task, ids, values)


class DaskBackend(Backend):
    """Dask distributed: a local cluster of ``jobs`` worker processes, or a running scheduler at ``address``."""

    name = "dask"

    def __init__(self, address: str = "local", jobs: int = 2, retries: int = 3, key_prefix: str = "bushframe",
                 timeout: float = 20.0):
        super().__init__(jobs, retries)
        self.address, self.key_prefix, self.timeout = address, key_prefix, float(timeout)
        self.client = self.cluster = None

    def describe(self) -> dict:
        return {"backend": self.name, "scheduler": self.address, "jobs": self.jobs,
                "workers": len(self.client.scheduler_info().get("workers", {})) if self.client else None}

    def start(self):
        """Connect to (or start) the cluster; the client."""
        import dask  # noqa: PLC0415
        from distributed import Client, LocalCluster  # noqa: PLC0415

        from ..errors import InputError  # noqa: PLC0415

        if self.client is not None:
            return self.client
        if self.address == "local":
            with dask.config.set({"distributed.scheduler.allowed-failures": self.retries}):
                self.cluster = LocalCluster(n_workers=self.jobs, threads_per_worker=1, processes=True,
                                            dashboard_address=":0", silence_logs=40)
                self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(self.address, timeout=self.timeout)
            except (OSError, TimeoutError) as exc:
                raise InputError(f"--scheduler {self.address}: cannot reach the Dask scheduler ({exc})",
                                 file="command line", hint="give a running scheduler's address, e.g. "
                                                           "tcp://host:8786, or --scheduler local") from None
        return self.client

    def run(self, ctx, tasks, on_result, on_failed) -> None:
        from distributed import as_completed  # noqa: PLC0415

        client = self.start()
        payload = pickle.dumps(ctx)
        futures = {}
        for task, ids, values in tasks:
            fut = client.submit(_dask_task, payload, task, ids, values, key=f"{self.key_prefix}-{task:06d}",
                                pure=False, retries=self.retries)
            futures[fut] = task
        try:
            for fut in as_completed(list(futures)):
                task = futures.pop(fut)
                try:
                    res = fut.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker, or a task that raised every retry
                    status = STATUS_LOST if type(exc).__name__ == "KilledWorker" else STATUS_ERROR
                    on_failed(task, status, f"{type(exc).__name__}: {exc}"[:400])
                    continue
                finally:
                    fut.release()   # the scheduler forgets it: a later worker death cannot make it recompute
                on_result(res)
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise

    def worker_pids(self) -> dict:
        import os  # noqa: PLC0415

        if self.client is None:
            return {}
        pids = self.client.run(os.getpid)
        busy = self.client.processing()
        return {pid: (busy.get(addr) or [None])[0] for addr, pid in pids.items()}

    def close(self) -> None:
        """Close the client (and the local cluster)."""
        for obj in (self.client, self.cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - closing is best effort
                    pass
        self.client = self.cluster = None


def make_backend(scheduler: str | None, jobs: int, retries: int, key_prefix: str = "bushframe") -> Backend:
    """The backend of ``--scheduler`` / ``--jobs``: Dask when a scheduler is given, else processes or serial."""
    if scheduler:
        return DaskBackend(scheduler, max(1, jobs), retries, key_prefix)
    if jobs > 1:
        return ProcessBackend(jobs, retries)
    return SerialBackend(1, retries)
