"""The ``bushframe sweep`` command: a design or tolerance study (:mod:`bushframe.design`).

Exit codes: 0 every variant computed; 2 bad input (study file, model file,
data file, flags; the message names the file and line); 3 the study finished
but some variants failed (listed with their reason; in variants.parquet with
their status); 130 interrupted (the finished tasks are kept in DIR/parts:
run again with ``--resume``).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape

from .cli_support import EXIT_INTERRUPT, EXIT_NOT_CONVERGED, ProgressBar, err, guard, sigterm_as_interrupt

__all__ = ["register", "sweep_command"]

SWEEP_EXIT_CODES = ("Exit codes: 0 every variant computed; 1 internal error; 2 bad input (study, model or data file, "
                    "flags); 3 some variants failed (listed, status and reason in variants.parquet); 130 interrupted "
                    "(finished tasks kept in OUT/parts: rerun with --resume).")


def _report(res, out_dir: Path, quiet: bool, verbose: bool) -> None:
    """What was computed and written; the failed variants; exit 3 when there are any."""
    rec = res.record
    failed = res.failed()
    if not quiet:
        err.print(f"{res.n_variants - len(failed)}/{res.n_variants} variants ok in {rec['elapsed_s']:.1f} s "
                  f"({rec['tasks_run']} task(s) run, {rec['tasks_resumed']} resumed from {out_dir / 'parts'}); "
                  f"sensitivity: {rec['sensitivity_method']}; wrote {out_dir}/points.parquet, variants.parquet, "
                  "sensitivity.csv, envelope.png" + (", sensitivity.png" if (out_dir / "sensitivity.png").exists()
                                                     else ""))
        for loss in rec.get("worker_losses") or ():
            err.print(f"[yellow]warning:[/] a worker process died while solving task {loss['task']} "
                      f"(attempt {loss['attempt']}); {loss['outcome']}", markup=True)
    if failed:
        err.print(f"[yellow]warning:[/] {len(failed)} variant(s) failed:", markup=True)
        for v, status, why in failed[: (len(failed) if verbose else 20)]:
            err.print(f"  variant {v}: {status}: {escape(why)}")
        if len(failed) > 20 and not verbose:
            err.print(f"  ... and {len(failed) - 20} more (--verbose lists all; all are in variants.parquet)")
        raise typer.Exit(EXIT_NOT_CONVERGED)


def sweep_command(
    study_file: Path = typer.Argument(..., help="study file (YAML, 'sweep: 1'), e.g. examples/sweeps/tolerance-IV-1.yaml"),
    out_dir: Path = typer.Option(Path("out/sweep"), "--out", help="output folder"),
    jobs: int = typer.Option(1, "--jobs", "-j", help="local worker processes (0 = one per core); with --scheduler "
                                                     "local: the workers of the local Dask cluster"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask distributed: 'local' (a local cluster "
                                                                      "of --jobs workers) or a running scheduler's "
                                                                      "address, e.g. tcp://10.0.0.5:8786"),
    resume: bool = typer.Option(False, "--resume", help="keep the variants already finished in OUT (same study) "
                                                        "and compute only the others"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors and failed variants"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="list every failed variant; tracebacks of internal "
                                                                "errors"),
):
    """Run a design or tolerance study: many variants of a model, their figures of merit and sensitivities.

    Writes OUT/points.parquet (variant x amplitude x frequency), OUT/variants.parquet
    (parameters, figures of merit, status and reason per variant), OUT/sensitivity.csv
    (SALib indices with confidence intervals), OUT/envelope.png, OUT/sensitivity.png and
    OUT/study.json. Finished tasks are written to OUT/parts as they arrive: after Ctrl-C,
    --resume computes only the rest.

    \b
    Examples:
      bushframe sweep examples/sweeps/tolerance-IV-1.yaml --out out/tol --jobs 2
      bushframe sweep examples/sweeps/tolerance-IV-1.yaml --out out/tol --scheduler local --jobs 2
      bushframe sweep study.yaml --out out/big --scheduler tcp://10.0.0.5:8786
      bushframe sweep study.yaml --out out/big --resume
    """
    from .design import StudyInterrupted, load_study, make_backend, run_study  # noqa: PLC0415
    from .design.driver import plan_tasks  # noqa: PLC0415
    from .design.sampling import make_variants  # noqa: PLC0415
    from .errors import InputError  # noqa: PLC0415

    with guard(verbose):
        if jobs < 0:
            raise InputError(f"--jobs {jobs}: must be 0 (one per core) or more", file="command line")
        n_jobs = jobs or (os.cpu_count() or 1)
        study, model = load_study(study_file)
        n_var = len(make_variants(study))
        n_tasks = len(plan_tasks(study, make_variants(study)))
        backend = make_backend(scheduler, n_jobs, study.retries, key_prefix=f"bushframe-{study.digest()[:12]}")
        if not quiet:
            where = (f"Dask scheduler {scheduler}" if scheduler and scheduler != "local" else
                     f"a local Dask cluster of {n_jobs} worker(s)" if scheduler else
                     f"{n_jobs} worker processes" if n_jobs > 1 else "this process")
            err.print(f"study {study.name} ({study_file}): {n_var} variants of {model.name} x "
                      f"{len(study.amplitudes_m)} amplitude(s) x {len(study.frequencies_hz)} frequencies, "
                      f"solver {study.solver}, {n_tasks} task(s) on {where}")
        try:
            with sigterm_as_interrupt(), ProgressBar(not quiet, n_var, study.name, unit="variants", left="left") as bar:
                res = run_study(study, model, out_dir, backend=backend, resume=resume, progress=bar)
        except StudyInterrupted as stop:
            err.print(f"interrupted: {stop.done} of {stop.total} task(s) finished and kept in {out_dir / 'parts'}; "
                      f"rerun with --resume to compute the rest")
            raise typer.Exit(EXIT_INTERRUPT) from None
    _report(res, out_dir, quiet, verbose)


def register(app: typer.Typer) -> None:
    """Add the ``sweep`` command to the bushframe CLI ``app``."""
    app.command("sweep", epilog=SWEEP_EXIT_CODES)(sweep_command)
