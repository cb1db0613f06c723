"""The work behind ``bushframe run`` (the command and its options are in :mod:`bushframe.cli`).

In order: :func:`check_run_options`, :func:`setup_run` (model, grid, solver
settings, chunk plan), :func:`check_out_dir`, :func:`announce_run`,
:func:`sweep_keeping_partials` (the sweep; on Ctrl-C or SIGTERM the finished
points go to ``OUT/stiffness.partial.csv`` and ``OUT/run.partial.json``),
:func:`write_complete_results` and :func:`report_run`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.markup import escape

from .cli_support import (EXIT_INTERRUPT, EXIT_NOT_CONVERGED, ProgressBar, err, interrupts_deferred,
                          parse_amplitudes, parse_freqs, parse_size, sigterm_as_interrupt)
from .errors import BushframeError, InputError

if TYPE_CHECKING:  # annotations only: numpy loads when a command computes
    import numpy as np

__all__ = ["RunSetup", "check_run_options", "setup_run", "check_out_dir", "announce_run", "run_record",
           "sweep_keeping_partials", "write_complete_results", "report_run"]


def _solver_settings(model, meth, flags: dict, assignments: list[str], quiet: bool):
    """Settings of solver ``meth``: the model file's, then ``--solver-setting`` assignments, then the flags.

    ``flags`` maps CLI flags (``--points-per-period``, ...) to their values
    (None when not given); a flag applies to every solver that declares it
    on one of its settings (:func:`bushframe.solvers.base.setting`), the
    others say it is ignored.
    """
    from .sweep import solver_for  # noqa: PLC0415

    solver = solver_for(model, meth)
    by_flag = {meta.get("flag"): name for name, _, meta in solver.Settings.specs() if meta.get("flag")}
    changes = _assignments(solver.Settings, assignments)
    ignored = []
    for flag, value in flags.items():
        if value is None:
            continue
        if flag in by_flag:
            changes[by_flag[flag]] = value
        else:
            ignored.append(flag)
    if ignored and not quiet:
        err.print(f"[yellow]note:[/] {', '.join(ignored)} only apply to --method {_solvers_with(ignored)}; "
                  f"ignored for {meth}", markup=True)
    return solver.settings.replace(**changes).validate()


def _scalar(raw: str):
    """A command-line value: an int or float when it reads as one (``1e-4`` too), else a YAML scalar."""
    import yaml  # noqa: PLC0415

    text = raw.strip()
    if not text:
        return None
    for convert in (int, float):
        try:
            return convert(text)
        except ValueError:
            pass
    return yaml.safe_load(text)


def _solvers_with(flags: list[str]) -> str:
    """The installed solvers that declare one of the CLI ``flags`` on their settings, as ``a, b``."""
    from .errors import PluginError  # noqa: PLC0415
    from .registry import solvers  # noqa: PLC0415
    from .solvers import available  # noqa: PLC0415

    loaded = solvers.load_all()
    names = [name for name in available() if not isinstance(loaded[name], PluginError)
             and any(m.get("flag") in flags for _, _, m in loaded[name].Settings.specs())]
    return ", ".join(names) or "(none installed)"


def _assignments(settings_type, assignments: list[str]) -> dict:
    """``--solver-setting NAME=VALUE`` as a mapping, values parsed as YAML scalars, names checked."""
    import yaml  # noqa: PLC0415

    from .yamlio import did_you_mean  # noqa: PLC0415

    names = [n for n, _, _ in settings_type.specs()]
    out = {}
    for text in assignments:
        key, sep, raw = text.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError(f"--solver-setting {text!r}: expected NAME=VALUE", file="command line",
                             hint=f"settings of this solver: {', '.join(names)}")
        if key not in names:
            sugg = did_you_mean(key, names)
            raise InputError(f"--solver-setting: unknown setting {key!r}", file="command line",
                             hint=f"settings of this solver: {', '.join(names)}"
                                  + (f"; did you mean {sugg!r}?" if sugg else ""))
        try:
            out[key] = _scalar(raw)
        except yaml.YAMLError:
            raise InputError(f"--solver-setting {text!r}: the value is not a number, word or true/false",
                             file="command line") from None
    return out


def check_out_dir(out_dir: Path) -> None:
    """Fail before computing if the results could not be written."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output folder: {exc.strerror or exc}", file=str(out_dir),
                         hint="choose another folder with --out") from None
    if not out_dir.is_dir():
        raise InputError("the output path is not a folder", file=str(out_dir), hint="give a folder with --out")
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise InputError("the output folder is not writable", file=str(out_dir),
                         hint="choose another folder with --out")


def _format_bytes(b: float) -> str:
    """A memory size in KiB, MiB, GiB or TiB (three digits)."""
    for unit, f in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if b >= f:
            return f"{b / f:.3g} {unit}"
    return f"{b / 2**10:.3g} KiB"


@dataclass
class RunSetup:
    """What ``bushframe run`` computes, resolved from its options.

    Attributes
    ----------
    model : Model
    amplitudes_m, frequencies_hz : ndarray
        The grid [m], [Hz].
    measured : MeasuredData or None
        ``--data`` (overlaid on the plot).
    method : str
    settings
        Solver settings of ``method`` (None for tf).
    memory_limit : float or None
        ``--max-memory`` [bytes].
    n_jobs : int
        Worker processes asked for (``--jobs``, 0 resolved to the cores).
    plan
        The sweep's chunk plan (:func:`bushframe.sweep.plan_chunks`).
    """

    model: object
    amplitudes_m: np.ndarray
    frequencies_hz: np.ndarray
    measured: object
    method: str
    settings: object
    memory_limit: float | None
    n_jobs: int
    plan: object

    @property
    def n_rows(self) -> int:
        """Points of the sweep."""
        return len(self.amplitudes_m) * len(self.frequencies_hz)


def check_run_options(fmt: str, method: str | None, jobs: int) -> int:
    """Refuse an unknown --format or --method and a negative --jobs; the number of worker processes."""
    from .output import FORMATS  # noqa: PLC0415
    from .solvers import available  # noqa: PLC0415
    from .yamlio import did_you_mean  # noqa: PLC0415

    if fmt not in FORMATS:
        raise InputError(f"--format {fmt!r} is unknown", file="command line", hint="choose csv or json")
    if method is not None and method not in available():
        sugg = did_you_mean(method, available())
        raise InputError(f"--method {method!r} is unknown", file="command line",
                         hint=f"choose one of {', '.join(available())} (bushframe solvers lists them)"
                              + (f"; did you mean {sugg!r}?" if sugg else ""))
    if jobs < 0:
        raise InputError(f"--jobs {jobs}: must be 0 (one per core) or more", file="command line")
    return jobs or (os.cpu_count() or 1)


def setup_run(model_file, amplitudes, freqs, method, set_, data, flags: dict, solver_settings: list[str],
              n_jobs, chunk_rows, max_memory, quiet) -> RunSetup:
    """Model, grid, data, method, solver settings and chunk plan of ``bushframe run``, all checked."""
    from .data import load_measured  # noqa: PLC0415
    from .model import load_model, parse_assignment_text  # noqa: PLC0415
    from .sweep import check_grid, plan_chunks  # noqa: PLC0415

    overrides = dict(parse_assignment_text(s) for s in set_)
    model = load_model(model_file, overrides)
    amps = parse_amplitudes(amplitudes)
    fr = parse_freqs(freqs)
    measured = load_measured(data) if data else None
    meth = method or model.default_method()
    settings = _solver_settings(model, meth, flags, solver_settings, quiet)
    limit = parse_size(max_memory) if max_memory is not None else None
    check_grid(amps, fr)
    plan = plan_chunks(model, len(amps) * len(fr), meth, settings, jobs=n_jobs, chunk_rows=chunk_rows,
                       memory_limit=limit)
    return RunSetup(model, amps, fr, measured, meth, settings, limit, n_jobs, plan)


def announce_run(setup: RunSetup, model_file, quiet: bool, verbose: bool) -> None:
    """What is about to run (and, with --verbose, its settings and chunks); RK4 step warnings."""
    plan = setup.plan
    if not quiet:
        err.print(f"model {setup.model.name} ({model_file}), method {setup.method}, {len(setup.amplitudes_m)} "
                  f"amplitude(s) x {len(setup.frequencies_hz)} frequencies = {setup.n_rows} points"
                  + (f", {plan.jobs} jobs" if plan.jobs > 1 else ""))
    if verbose:
        if setup.settings is not None:
            err.print(f"settings: {setup.settings}")
        err.print(f"chunks: {len(plan.chunks)} ({plan.reason}); memory estimate "
                  f"{_format_bytes(plan.peak_bytes)} of {_format_bytes(plan.limit_bytes)} allowed")
    if not quiet:
        from .sweep import solver_for  # noqa: PLC0415

        for text in solver_for(setup.model, setup.method, setup.settings).advise(
                setup.model, setup.amplitudes_m, setup.frequencies_hz):
            err.print(f"[yellow]warning:[/] {escape(text)}", markup=True)


def run_record(setup: RunSetup, amplitudes, freqs, set_, fmt, chunk_rows, no_plot, data) -> dict:
    """The command's settings and data file, recorded in run.json (and run.partial.json)."""
    return {"command_settings": {"amplitudes": amplitudes, "freqs": freqs, "n_amplitudes": len(setup.amplitudes_m),
                                 "n_frequencies": len(setup.frequencies_hz), "method": setup.method,
                                 "set": list(set_), "format": fmt, "jobs": setup.plan.jobs, "chunk_rows": chunk_rows,
                                 "max_memory_bytes": setup.memory_limit, "plot": not no_plot},
            "data": None if data is None else {"file": os.path.abspath(data), "n_points": len(setup.measured)}}


def _say_nothing_finished(out_dir: Path) -> None:
    """The message of an interrupt before any point had finished."""
    err.print(f"interrupted before any point had finished; nothing written, "
              f"complete results in {out_dir} (if any) are unchanged")


def _keep_partial_and_exit(partial, setup: RunSetup, out_dir: Path, fmt: str, extra: dict,
                           partial_points: list[int]) -> None:
    """After an interrupted sweep: write the points finished since the last chunk, say where they are, exit 130.

    ``partial_points``: number of finished points in the partial files after each write so far.
    """
    from .output import write_partial  # noqa: PLC0415

    n_done = len(partial.done_rows)
    if n_done and not (partial_points and partial_points[-1] == n_done):
        try:  # the points finished since the last chunk; a second Ctrl-C waits for the files
            with interrupts_deferred():
                write_partial(partial, setup.model, out_dir, fmt=fmt, extra=extra)
                partial_points.append(n_done)
        except KeyboardInterrupt:
            pass
        except (BushframeError, OSError) as why:
            err.print(f"could not write the partial results: {why}")
    if n_done and partial_points and partial_points[-1] == n_done:
        err.print(f"interrupted: {n_done} of {setup.n_rows} points had finished; kept in "
                  f"{out_dir / f'stiffness.partial.{fmt}'} and {out_dir / 'run.partial.json'}; "
                  f"complete results in {out_dir} (if any) are unchanged")
    else:
        _say_nothing_finished(out_dir)
    raise typer.Exit(EXIT_INTERRUPT)


def sweep_keeping_partials(setup: RunSetup, out_dir: Path, fmt: str, extra: dict, chunk_rows, quiet: bool,
                            verbose: bool):
    """The sweep, with its finished points in the partial files after every chunk and on an interrupt."""
    from .output import write_partial  # noqa: PLC0415
    from .sweep import SweepInterrupted  # noqa: PLC0415
    from .sweep import run as run_sweep  # noqa: PLC0415

    partial_points: list[int] = []

    def on_chunk(partial):
        write_partial(partial, setup.model, out_dir, fmt=fmt, extra=extra)
        partial_points.append(int(len(partial.done_rows)))
        if verbose:
            err.print(f"  {len(partial.done_rows)}/{setup.n_rows} points done; partial results updated")

    try:
        with sigterm_as_interrupt(), ProgressBar(not quiet, setup.n_rows, f"{setup.model.name} {setup.method}") as bar:
            return run_sweep(setup.model, setup.amplitudes_m, setup.frequencies_hz, setup.method, setup.settings,
                             progress=bar, jobs=setup.n_jobs, chunk_rows=chunk_rows, memory_limit=setup.memory_limit,
                             on_chunk=on_chunk)
    except SweepInterrupted as exc:
        _keep_partial_and_exit(exc.partial, setup, out_dir, fmt, extra, partial_points)
    except KeyboardInterrupt:  # before the sweep had started solving
        _say_nothing_finished(out_dir)
        raise typer.Exit(EXIT_INTERRUPT) from None


def write_complete_results(res, setup: RunSetup, out_dir: Path, fmt: str, extra: dict, no_plot: bool,
                           plotter=None) -> dict:
    """stiffness.csv/json, run.json and the plot, as one set (an interrupt waits for all of them).

    ``plotter`` draws the PNG (a :class:`~bushframe.plot_worker.PlotWorker`'s ``png``; default in-process).
    """
    from .output import write_results  # noqa: PLC0415

    try:
        with interrupts_deferred():
            return write_results(res, setup.model, out_dir, data=setup.measured, plot=not no_plot, extra=extra,
                                 fmt=fmt, plotter=plotter)
    except KeyboardInterrupt:
        err.print(f"interrupted; the sweep had finished and its complete results were written to {out_dir}")
        raise typer.Exit(EXIT_INTERRUPT) from None


def report_run(res, paths: dict, quiet: bool, verbose: bool) -> None:
    """Points converged and files written, the warnings; exit 3 when some points did not converge."""
    n_bad = int((~res.converged).sum())
    if not quiet:
        err.print(f"{len(res.K) - n_bad}/{len(res.K)} points converged in {res.elapsed_s:.2f} s; wrote "
                  + ", ".join(str(p) for p in paths.values()))
    _report_warnings(res, quiet, verbose)
    for loss in res.settings.get("worker_losses") or ():
        err.print(f"[yellow]warning:[/] worker process {loss['pid']} died (exit code {loss['exitcode']}) while "
                  f"solving chunk {loss['chunk']} (attempt {loss['attempt']}); {loss['outcome']}", markup=True)
    if n_bad:
        err.print(f"[yellow]warning:[/] {n_bad} point(s) did not converge: {escape('; '.join(res.reasons()))}",
                  markup=True)
        raise typer.Exit(EXIT_NOT_CONVERGED)


def _report_warnings(res, quiet: bool, verbose: bool) -> None:
    """Summary of the per-point physical warnings on stderr (the details are in run.json)."""
    if quiet:
        return
    for kind, n, example in res.warning_summary():
        err.print(f"[yellow]warning:[/] {n} point(s) {escape(kind)}; e.g. {escape(example.split(':', 1)[1].strip())} "
                  "(details per point in run.json)", markup=True)
    if verbose:
        w = res.diagnostics.get("warnings")
        for i in res.done_rows:
            for msg in (w[i] if w is not None else None) or ():
                err.print(f"  {res.amplitude_pp_m[i] * 1e3:g} mm, {res.frequency_hz[i]:g} Hz: {escape(msg)}")
