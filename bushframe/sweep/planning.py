"""Planning a sweep before anything runs: the grid, the memory it needs, the chunks."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..model import Model
from ..solvers import Solver, get_solver

__all__ = ["SweepMemoryError", "ChunkPlan", "plan_chunks", "estimate_memory", "available_memory", "check_grid",
           "solver_for", "MAX_ROWS", "DEFAULT_CHUNK_ROWS", "fmt_bytes"]

#: Largest number of grid rows (amplitudes x frequencies) a sweep accepts.
MAX_ROWS = 1_000_000

#: Default largest chunk [rows]: big enough to amortise the per-step overhead
#: of the batched solvers, small enough that an interrupt keeps most work.
DEFAULT_CHUNK_ROWS = 1024

#: Memory ceiling of one GL history engine (bushframe.gl.DEFAULT_MAX_BYTES) [bytes].
ENGINE_MAX_BYTES = 4 * 2**30


class SweepMemoryError(InputError):
    """A sweep would need more memory than allowed; raised before it starts."""


def solver_for(model: Model, method: str, settings=None) -> Solver:
    """The solver ``method`` with ``settings``, or the model file's settings when none (or another
    solver's) are given."""
    cls = get_solver(method)
    if settings is None or not isinstance(settings, cls.Settings):
        settings = cls.settings_from_model(model.solver_options, origin=model.path)
    return cls(settings)


def fmt_bytes(b: float) -> str:
    """A byte count for messages (``1.9 GiB``)."""
    for unit, f in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if b >= f:
            return f"{b / f:.3g} {unit}"
    return f"{b / 2**10:.3g} KiB"


def estimate_memory(model: Model, n_rows: int, settings=None, method: str = "rk4gl") -> float:
    """Bytes a sweep of ``n_rows`` rows needs in one batch (worst case).

    For RK4/GL this is the Grünwald-Letnikov history: ``rows x steps x
    fractional elements x 16`` bytes with ``steps = max_periods x N_h``, plus
    the per-period work arrays. The history engines grow their buffers as
    samples arrive (:mod:`bushframe.gl`), so a sweep whose rows settle early
    uses far less (the default IV-1 sweep: 34 of 400 periods, about 0.2 GB
    peak instead of this bound of about 1.9 GB); the bound is what a batch needs if
    its slowest row runs to ``max_periods``, and is what chunking and the
    refusal of too-large sweeps use.
    """
    return solver_for(model, method, settings).memory_per_row(model.assembly()).row_bytes * n_rows


def available_memory() -> float:
    """Memory a sweep may use by default [bytes]: 70 % of MemAvailable (8 GiB if unknown)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return 0.7 * float(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 8.0 * 2**30


@dataclass
class ChunkPlan:
    """How :func:`run` splits a sweep.

    Attributes
    ----------
    chunks : list of ndarray
        Row indices of each chunk (strided: chunk ``k`` holds rows ``k, k + n, ...``,
        so every chunk spans all amplitudes and frequencies and the chunks take
        about equally long).
    jobs : int
        Worker processes used (1: in this process).
    row_bytes : float
        Memory estimate of one row [bytes].
    peak_bytes : float
        Memory estimate of the chunks running at the same time [bytes].
    limit_bytes : float
        Memory the sweep may use [bytes].
    reason : str
        Why the sweep was split as it was.
    """

    chunks: list
    jobs: int
    row_bytes: float
    peak_bytes: float
    limit_bytes: float
    reason: str = ""

    def as_dict(self) -> dict:
        """The plan as plain data for run.json."""
        return {"chunks": len(self.chunks), "chunk_rows": [int(len(c)) for c in self.chunks],
                "jobs": self.jobs, "memory_estimate_bytes": float(self.peak_bytes),
                "memory_limit_bytes": float(self.limit_bytes), "chunking": self.reason}


def plan_chunks(model: Model, n_rows: int, method: str, settings=None, *, jobs: int = 1,
                chunk_rows: int | None = None, memory_limit: float | None = None) -> ChunkPlan:
    """Split ``n_rows`` rows into chunks that fit in memory; refuse a sweep that cannot.

    Raises
    ------
    SweepMemoryError
        When a single row would need more than ``memory_limit`` bytes, with
        the estimate and what to change.
    """
    if isinstance(jobs, bool) or int(jobs) != jobs or jobs < 1:
        raise InputError(f"--jobs {jobs!r}: must be a positive integer", file="command line",
                         hint=f"e.g. --jobs {os.cpu_count() or 2} to use every core")
    if chunk_rows is not None and (isinstance(chunk_rows, bool) or int(chunk_rows) != chunk_rows
                                   or chunk_rows < 1):
        raise InputError(f"--chunk-rows {chunk_rows!r}: must be a positive integer", file="command line")
    limit = float(memory_limit) if memory_limit is not None else available_memory()
    if not (limit > 0):
        raise InputError(f"--max-memory {memory_limit!r}: must be positive", file="command line")
    solver = solver_for(model, method, settings)
    est = solver.memory_per_row(model.assembly())
    row_bytes, engine_bytes = est.row_bytes, est.engine_bytes
    jobs = int(min(jobs, max(1, n_rows)))
    if not solver.parallel:
        jobs = 1  # microseconds per row: processes would only add overhead
    if row_bytes > limit or (engine_bytes and engine_bytes > ENGINE_MAX_BYTES):
        cap = min(limit, ENGINE_MAX_BYTES if engine_bytes else limit)
        raise SweepMemoryError(f"one sweep point alone would need about {fmt_bytes(row_bytes)} "
                               f"({est.detail}), more than the {fmt_bytes(cap)} allowed; nothing was run",
                               file="command line", hint=est.hint)
    per_job = limit / jobs
    cap_rows = max(1, int(per_job // row_bytes))
    if engine_bytes:
        cap_rows = min(cap_rows, max(1, int(0.95 * ENGINE_MAX_BYTES // engine_bytes)))
    if chunk_rows is not None:
        size = int(chunk_rows)
        reason = f"--chunk-rows {size}"
    elif solver.default_chunk_rows is not None:
        size = int(solver.default_chunk_rows)
        reason = f"one batch ({solver.name})"
    else:
        size = min(DEFAULT_CHUNK_ROWS, math.ceil(n_rows / jobs))
        reason = f"{jobs} job(s)" + (f", at most {DEFAULT_CHUNK_ROWS} rows per chunk"
                                     if n_rows > DEFAULT_CHUNK_ROWS * jobs else "")
    if size > cap_rows:
        size = cap_rows
        reason += (f"; memory: at most {cap_rows} rows of {fmt_bytes(row_bytes)} per chunk "
                   f"within {fmt_bytes(limit)}")
    n_chunks = max(1, math.ceil(n_rows / size))
    rows = np.arange(n_rows)
    chunks = [rows[k::n_chunks] for k in range(n_chunks)] if n_rows else []
    peak = row_bytes * sum(sorted((len(c) for c in chunks), reverse=True)[:jobs])
    return ChunkPlan(chunks, jobs, row_bytes, peak, limit, reason)



def check_grid(amplitudes_m, freqs_hz) -> None:
    """Refuse an empty grid, non-positive or non-finite amplitudes or frequencies, or too many rows.

    Raises
    ------
    InputError
        With the offending values and what is allowed.
    """
    a = np.asarray(amplitudes_m, dtype=float)
    f = np.asarray(freqs_hz, dtype=float)
    if a.size == 0 or f.size == 0:
        raise InputError("empty sweep: give at least one amplitude and one frequency", file="command line")
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise InputError(f"amplitudes must be positive and finite, got {a.tolist()[:10]}", file="command line",
                         hint="peak-to-peak amplitudes in mm, e.g. --amplitudes 0.1,0.5,1.0,2.0")
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise InputError(f"frequencies must be positive and finite, got {f.tolist()[:10]}", file="command line",
                         hint="frequencies in Hz, e.g. --freqs 1:50:1")
    if a.size * f.size > MAX_ROWS:
        raise InputError(f"the sweep has {a.size} amplitudes x {f.size} frequencies = {a.size * f.size:,} points, "
                         f"more than the {MAX_ROWS:,} bushframe runs at once", file="command line",
                         hint="split the sweep into several runs")


