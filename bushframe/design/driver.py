"""Running a study: variants -> tasks -> a backend -> part files -> merged tables, sensitivity, figures."""
from __future__ import annotations

import csv
import io
import math
import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import InputError
from ..output import atomic_write
from .backends import Backend, SerialBackend
from .merit import MERIT_UNITS, MeritContext, match_data
from .plots import envelope_png, sensitivity_png
from .result import StudyResult, result_from_tables
from .sampling import Variants, make_variants
from .sensitivity import SENSITIVITY_COLUMNS, resolve_method, sensitivity_rows
from .spec import MAX_STUDY_POINTS, Study
from .store import StudyStore, points_table, variants_table
from .tasks import TaskContext

__all__ = ["run_study", "plan_tasks", "task_context", "ROWS_PER_TASK", "StudyInterrupted"]

#: Grid rows (variants x amplitudes x frequencies) of a task when the study file says ``auto``.
ROWS_PER_TASK = 1600


class StudyInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_study`; ``done`` tasks of ``total`` are on disk (resume with ``resume=True``)."""

    def __init__(self, done: int, total: int, out_dir: str):
        super().__init__("study interrupted")
        self.done, self.total, self.out_dir = done, total, out_dir


def task_context(study: Study, model, task_log: str | None = None) -> TaskContext:
    """The solver, grid and figure-of-merit data every task needs."""
    from ..data import load_measured  # noqa: PLC0415
    from ..solvers import get_solver  # noqa: PLC0415

    cls = get_solver(study.solver)
    settings = cls.Settings.from_mapping(study.solver_settings, origin=study.path)
    freqs = study.frequencies_hz
    named = np.searchsorted(freqs, study.merit_frequencies_hz) if study.merit_frequencies_hz.size else \
        np.zeros(0, dtype=int)
    data, K0 = None, study.K0
    if study.data_path is not None:
        measured = load_measured(study.data_path)
        K0 = K0 if K0 is not None else measured.K0
        if K0 is None:
            raise study.locator.error(("merit", "data"), "the RMS error (eq. 13) needs the static stiffness K0",
                                      "give merit: {K0: 1200 N/mm}, or a data set with K0 (its .meta.yaml)")
        data = match_data(measured, study.amplitudes_m, freqs)
    model.check_rest(study.amplitudes_m)
    return TaskContext(model, cls(settings), study.keys, study.amplitudes_m, freqs,
                       MeritContext(freqs, named, data, K0), task_log)


def plan_tasks(study: Study, variants: Variants) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Consecutive blocks of variants ``(task, variant ids, values)``: the same for every backend."""
    grid = len(study.amplitudes_m) * len(study.frequencies_hz)
    n = len(variants)
    if n * grid > MAX_STUDY_POINTS:
        raise InputError(f"the study has {n:,} variants x {grid:,} grid points = {n * grid:,} points, more than "
                         f"the {MAX_STUDY_POINTS:,} bushframe runs at once", file=study.path,
                         hint="split the study or use fewer samples")
    per = study.variants_per_task or max(1, int(round(ROWS_PER_TASK / grid)))
    ids = np.arange(n)
    return [(k, ids[s:s + per], variants.values[s:s + per]) for k, s in enumerate(range(0, n, per))]


def _record(study: Study, model, backend: Backend, n_var: int, n_tasks: int, per: int) -> dict:
    return {"bushframe_version": __version__, "study": study.name, "study_file": str(study.path),
            "study_sha256": study.text_sha256, "model_file": study.model_path, "model_sha256": model.sha256,
            "solver": study.solver, "solver_settings": study.solver_settings, "parameters": study.keys,
            "sampling": study.sampling.model_dump(), "n_variants": n_var, "variants_per_task": per,
            "amplitudes_m": study.amplitudes_m.tolist(), "frequencies_hz": study.frequencies_hz.tolist(),
            **backend.describe()}


def _lost_result(ctx: TaskContext, task, ids, values, status: str, why: str) -> dict:
    """The result of a task that could not be computed: every variant failed with ``why``."""
    from .merit import compute_merits  # noqa: PLC0415

    n, A, F = len(ids), len(ctx.amplitudes_m), len(ctx.frequencies_hz)
    K = np.full((n, A, F), np.nan + 0j)
    conv = np.zeros((n, A, F), dtype=bool)
    nan = np.full((n, A, F), np.nan)
    return {"task": task, "variant": np.asarray(ids), "K": K, "converged": conv,
            "reason_code": np.full((n, A, F), 7, dtype=np.int16), "reason": np.full((n, A, F), why, dtype=object),
            "p_min_pa": nan, "K_static": np.full((n, A), np.nan), "status": np.full(n, status, dtype=object),
            "status_reason": np.full(n, why, dtype=object),
            "merits": compute_merits(K, conv, nan, np.full((n, A), np.nan), ctx.merit)}


def run_study(study: Study, model, out_dir: str | Path, *, backend: Backend | None = None, resume: bool = False,
              progress=None, on_task=None, task_log: str | None = None) -> StudyResult:
    """Run ``study`` and write its outputs to ``out_dir``.

    Parameters
    ----------
    study, model
        From :func:`bushframe.design.load_study`.
    out_dir : str or Path
        Output folder: points.parquet, variants.parquet, sensitivity.csv,
        envelope.png, sensitivity.png, study.json and parts/ (one part file
        per finished task, what ``resume`` reads).
    backend : Backend, optional
        Where the tasks run (default: this process).
    resume : bool
        Keep the tasks already finished in ``out_dir`` (same study) and
        compute only the others.
    progress : callable, optional
        ``progress(done_variants, total_variants)``.
    on_task : callable, optional
        ``on_task(result, backend)`` in this process after each finished task
        has been written.
    task_log : str, optional
        A file every task appends ``task pid time`` to when it starts.

    Returns
    -------
    StudyResult

    Raises
    ------
    StudyInterrupted
        On Ctrl-C, after the finished tasks are on disk.
    """
    backend = backend or SerialBackend()
    t0 = time.perf_counter()
    variants = make_variants(study)
    ctx = task_context(study, model, task_log)
    tasks = plan_tasks(study, variants)
    per = len(tasks[0][1]) if tasks else 0
    store = StudyStore(out_dir, study.digest(), len(tasks))
    record = _record(study, model, backend, len(variants), len(tasks), per)
    done = set(store.begin(resume, record))
    todo = [t for t in tasks if t[0] not in done]
    by_task = {t[0]: t for t in tasks}
    n_done = [sum(len(by_task[k][1]) for k in done)]
    failed: dict[int, dict] = {}
    if progress is not None:
        progress(n_done[0], len(variants))

    def on_result(res):
        ids, values = by_task[res["task"]][1], by_task[res["task"]][2]
        store.write_task(res["task"], points_table(res, ctx.amplitudes_m, ctx.frequencies_hz),
                         variants_table(res, ctx.keys, values, ctx.amplitudes_m, study.merit_frequencies_hz,
                                        np.full(len(ids), res["task"])))
        n_done[0] += len(ids)
        if progress is not None:
            progress(n_done[0], len(variants))
        if on_task is not None:
            on_task(res, backend)

    def on_failed(task, status, why):
        t = by_task[task]
        failed[task] = _lost_result(ctx, task, t[1], t[2], status, why)
        n_done[0] += len(t[1])
        if progress is not None:
            progress(n_done[0], len(variants))

    try:
        backend.run(ctx, todo, on_result, on_failed)
    except KeyboardInterrupt:
        raise StudyInterrupted(len(store.finished()), len(tasks), str(out_dir)) from None
    finally:
        backend.close()
    record.update({"tasks_run": len(todo) - len(failed), "tasks_resumed": len(done), "tasks_failed": len(failed),
                   "worker_losses": backend.losses, "elapsed_s": round(time.perf_counter() - t0, 3)})
    return _finish(study, store, ctx, variants, failed, record)


def _finish(study: Study, store: StudyStore, ctx: TaskContext, variants: Variants, failed: dict,
            record: dict) -> StudyResult:
    """Merge the parts (and the failed tasks), analyse, plot, write everything."""
    import pyarrow as pa  # noqa: PLC0415

    pts, var = store.read_parts("points"), store.read_parts("variants")
    extra_p = [points_table(r, ctx.amplitudes_m, ctx.frequencies_hz) for r in failed.values()]
    extra_v = [variants_table(r, ctx.keys, variants.values[r["variant"]], ctx.amplitudes_m,
                              study.merit_frequencies_hz, np.full(len(r["variant"]), r["task"]))
               for r in failed.values()]
    pts = pa.concat_tables([t for t in [pts, *extra_p] if t is not None])
    var = pa.concat_tables([t for t in [var, *extra_v] if t is not None])
    pts = pts.sort_by([("variant", "ascending"), ("amplitude_pp_mm", "ascending"), ("frequency_hz", "ascending")])
    var = var.sort_by([("variant", "ascending")])
    merit_names = list(MERIT_UNITS) if ctx.merit.data is not None else [m for m in MERIT_UNITS if m != "rms"]
    res = result_from_tables(study.name, study.keys, variants, ctx.amplitudes_m, ctx.frequencies_hz,
                             study.merit_frequencies_hz, pts, var, merit_names)
    method = resolve_method(study.sensitivity.method, study.sampling.method)
    res.sensitivity = sensitivity_rows(method, study.keys, variants.unit,
                                       [(c, v) for c, _, v in res.merit_table()], study.sensitivity, study.sampling)
    record["sensitivity_method"] = method
    record["failed_variants"] = len(res.failed())
    res.record = record
    meta = {"study": study.name, "digest": store.digest, "units": {"parameters": {p.key: p.unit
                                                                                 for p in study.parameters},
                                                                  "merits": MERIT_UNITS}}
    store.finish(pts, var, meta, record)
    atomic_write(store.dir / "sensitivity.csv", sensitivity_csv(res.sensitivity))
    atomic_write(store.dir / "envelope.png", envelope_png(res))
    png = sensitivity_png(res)
    if png is not None:
        atomic_write(store.dir / "sensitivity.png", png)
    return res


def sensitivity_csv(rows: list) -> str:
    """sensitivity.csv: one row per figure of merit, parameter and index; empty fields where no number."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SENSITIVITY_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else
                        (format(v, ".6g") if isinstance(v, float) else v)) for k, v in r.items()})
    return buf.getvalue()
