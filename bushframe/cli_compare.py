"""The ``bushframe compare`` command (added to the CLI by :func:`register`).

Exit codes as in :mod:`bushframe.cli`: 0 success; 2 bad input (a model file,
the data file, flags); 3 the comparison finished but a candidate's fit or
cross-validation did not converge (the outputs are written and say so); 130
interrupted.
"""
from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import List, Optional

import typer

from .cli_support import EXIT_NOT_CONVERGED, err, guard, out, say_note

__all__ = ["register", "compare_command"]


def compare_command(
    model_files: List[str] = typer.Argument(..., help="candidate model files (variants with extends: too) or "
                                                      "shipped model names; two or more"),
    data: Path = typer.Option(..., "--data", help="measured dynamic stiffness CSV at two amplitudes or more (or "
                                                  "the shipped example measured_dynamic_stiffness.csv)"),
    out_dir: Path = typer.Option(Path("compare-out"), "--out", help="output folder"),
    jobs: int = typer.Option(1, "--jobs", "-j", help="worker processes: the candidates' fits and "
                                                     "cross-validation folds run as separate tasks, this "
                                                     "many at once (0 = one per core)"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="run the tasks on Dask: 'local' "
                                                                      "(a local cluster of --jobs workers) or a "
                                                                      "scheduler address tcp://host:8786"),
    method: Optional[str] = typer.Option(None, help="one solver for every candidate (default: each model's "
                                                    "fitting default: tf for linear models, else hb)"),
    k0: Optional[str] = typer.Option(None, "--k0", help="static stiffness K0 for the error norm, e.g. '1.2e6' "
                                                        "or '1200 N/mm' (default: the data set's)"),
    no_plot: bool = typer.Option(False, "--no-plot", help="skip the figures"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="on an internal error, print the traceback"),
):
    """Rank candidate models by how well they predict an amplitude they were not fitted to.

    Every candidate is fitted to the data (the fitter's defaults, the same K0)
    and cross-validated across amplitudes: fitted to all amplitudes but one,
    it predicts the one left out. The candidates are ranked by the mean of
    these prediction RMS errors (eq. 13); the fit RMS, free parameters, AIC,
    bound hits, weak combinations and physical warnings stand beside it.

    Writes OUT/ranking.csv (best first), OUT/report.md, OUT/report.html (one
    self-contained page), OUT/comparison.json,
    OUT/ranking.png, OUT/predictions.png and OUT/<model name>/ (fitted.yaml,
    fit.json, fit.png) for every candidate.

    \b
    Examples:
      bushframe compare IV-1 IV-2 examples/variants/IV-2-linear-track.yaml --data measured_dynamic_stiffness.csv
      bushframe compare a.yaml b.yaml c.yaml --data rig.csv --out cmp --jobs 2
    """
    import os  # noqa: PLC0415

    from .compare import compare, write_comparison  # noqa: PLC0415
    from .data import load_measured  # noqa: PLC0415
    from .errors import InputError  # noqa: PLC0415
    from .resources import resolve_data, resolve_model  # noqa: PLC0415
    from .units import parse_quantity  # noqa: PLC0415

    def log(msg: str) -> None:
        if not quiet:
            err.print(msg)

    with guard(verbose):
        if jobs < 0:
            raise InputError(f"--jobs {jobs}: must be 0 (one per core) or more", file="command line")
        jobs = jobs or (os.cpu_count() or 1)
        found = resolve_data(data)
        say_note(found.note, quiet)
        for m in model_files:
            say_note(resolve_model(m).note, quiet)
        measured = load_measured(found.path)
        K0 = parse_quantity(k0, expected="N/m", file="command line") if k0 else None
        log(f"comparing {len(model_files)} candidates on {found.path} ({len(measured)} points, "
            f"{len(measured.amplitudes())} amplitudes)"
            + (f", {jobs} at once" if jobs > 1 and not scheduler else "")
            + (f", on Dask ({scheduler})" if scheduler else ""))
        cmp = compare(model_files, measured, out_dir, jobs=jobs, scheduler=scheduler, method=method, K0=K0,
                      plot=not no_plot, log=log)
        command = "bushframe " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        paths = write_comparison(cmp, out_dir, plot=not no_plot, command=command)
    if not quiet:
        out.print(f"{'rank':>4}  {'model':<32} {'cv RMS':>8} {'fit RMS':>8} {'free':>4} {'AIC':>10}")
        for i, r in enumerate(cmp.ranking, 1):
            cv = "-" if r.cv_rms_mean is None else f"{100 * r.cv_rms_mean:.2f} %"
            out.print(f"{i:>4}  {r.model:<32} {cv:>8} {100 * r.fit_rms_all:>6.2f} % {r.n_free:>4} {r.aic:>10.1f}")
        out.print(f"wrote {paths['csv']}, {paths['md']} and {len(cmp.ranking)} candidate folders in "
                  f"{cmp.elapsed_s:.1f} s")
    failed = [r.model for r in cmp.ranking if r.cv_rms_mean is None or not r.success]
    if failed:
        err.print(f"warning: the fit or cross-validation of {', '.join(failed)} did not converge (see report.md)")
        raise typer.Exit(EXIT_NOT_CONVERGED)


def register(app: typer.Typer) -> None:
    """Add the ``compare`` command to the bushframe CLI ``app``."""
    from .cli import EXIT_CODES_HELP  # noqa: PLC0415

    app.command("compare", epilog=EXIT_CODES_HELP)(compare_command)
