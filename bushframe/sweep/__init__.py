"""Frequency x amplitude sweeps of a model with any solver (through the solver contract).

:func:`run` is the one entry point (the ``bushframe run`` command is a thin
layer over it). It

* checks the grid and the solver settings (one :class:`~bushframe.errors.InputError`
  naming the setting, the value and what is allowed),
* estimates the memory the sweep needs and splits the rows into **chunks**
  that fit (:func:`plan_chunks`); a sweep whose single point does not fit is
  refused before anything runs, with the estimate,
* solves the chunks one after the other, or in ``jobs`` worker processes;
  every chunk is one batched solver call, so the per-step Python overhead
  stays amortised over many rows,
* turns solver failures into per-point results: a point that does not
  converge, diverges or whose solver raised has ``converged = False``, an
  empty value and a ``reason``; the rest of the sweep completes,
* flags physically suspect points in the per-point ``warnings``: absolute
  chamber pressure below the model's vapour pressure here, and whatever the
  solver (a coarse time step, a steady state that needed the maximum number
  of periods) and the elements (friction that never slides, through
  :meth:`Element.diagnose <bushframe.element.Element.diagnose>`) report,
* on Ctrl-C raises :class:`SweepInterrupted` carrying the rows that had
  finished (whole chunks), after calling ``on_chunk`` once per finished chunk
  so that a caller can keep a partial file up to date.

Modules: :mod:`~bushframe.sweep.orchestration` (:func:`run`),
:mod:`~bushframe.sweep.planning` (grid, memory, chunks),
:mod:`~bushframe.sweep.execution` (one chunk, failures contained),
:mod:`~bushframe.sweep.pool` (worker processes) and
:mod:`~bushframe.sweep.result` (:class:`SweepResult`).
"""
from __future__ import annotations

from ..model import DEFAULT_VAPOUR_PRESSURE_PA as VAPOUR_PRESSURE_PA
from ..solvers.rk4gl.stability import (RK4_ACCURACY_LIMIT, RK4_REFUSE_AMPLIFICATION, RK4_STABILITY_LIMIT,
                                       rk4_refusal, rk4_stability)
from .orchestration import run
from .planning import (MAX_ROWS, ChunkPlan, SweepMemoryError, available_memory, check_grid, estimate_memory,
                       plan_chunks, solver_for)
from .result import ChunkInterrupted, SweepInterrupted, SweepResult, batch_grid

__all__ = ["rk4_refusal", "SweepResult", "SweepInterrupted", "SweepMemoryError", "ChunkPlan", "ChunkInterrupted",
           "run", "batch_grid", "methods", "estimate_memory", "plan_chunks", "check_settings", "default_settings",
           "VAPOUR_PRESSURE_PA", "MAX_ROWS", "available_memory", "rk4_stability", "RK4_STABILITY_LIMIT",
           "RK4_REFUSE_AMPLIFICATION", "RK4_ACCURACY_LIMIT", "check_grid", "solver_for"]


def methods() -> list[str]:
    """Names of the installed solvers (the values of ``method``)."""
    from ..solvers import available  # noqa: PLC0415

    return available()


def default_settings(model, method: str):
    """Settings of solver ``method`` from the model file's ``solver:`` section."""
    return solver_for(model, method).settings


def check_settings(method: str, settings) -> None:
    """Refuse solver settings outside their admissible ranges (InputError naming value and range)."""
    if settings is not None:
        settings.validate()
