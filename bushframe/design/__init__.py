"""Design and tolerance studies: many variants of a model, their figures of merit and sensitivities.

``bushframe sweep STUDY.yaml --out DIR`` (:mod:`bushframe.cli_sweep`) is a thin
layer over :func:`load_study` and :func:`run_study`:

* :mod:`~bushframe.design.spec`: the study file (``sweep: 1``), checked with
  file and line;
* :mod:`~bushframe.design.sampling`: the variants (grid, Latin hypercube,
  Sobol, Monte Carlo, Saltelli, Morris) and the distributions;
* :mod:`~bushframe.design.tasks`: one task = a block of variants x the grid
  in one batched solver call (the solver contract);
* :mod:`~bushframe.design.merit`: the figures of merit per variant;
* :mod:`~bushframe.design.backends`: this process, local worker processes,
  Dask distributed;
* :mod:`~bushframe.design.store`: the output folder, part files, resume;
* :mod:`~bushframe.design.sensitivity`: SALib indices;
* :mod:`~bushframe.design.plots`, :mod:`~bushframe.design.result`
  (:class:`StudyResult`, :meth:`StudyResult.to_xarray`).

Examples
--------
>>> from bushframe.design import load_study, run_study, make_backend
>>> study, model = load_study("examples/sweeps/tolerance-IV-1.yaml")
>>> res = run_study(study, model, "out/tolerance", backend=make_backend(None, jobs=2, retries=3))
>>> ds = res.to_xarray()
"""
from __future__ import annotations

from .backends import Backend, DaskBackend, ProcessBackend, SerialBackend, make_backend
from .driver import StudyInterrupted, plan_tasks, run_study, task_context
from .result import StudyResult
from .sampling import Variants, make_variants
from .spec import Study, load_study

__all__ = ["load_study", "run_study", "make_backend", "make_variants", "plan_tasks", "task_context", "Study",
           "StudyResult", "StudyInterrupted", "Variants", "Backend", "SerialBackend", "ProcessBackend",
           "DaskBackend"]
