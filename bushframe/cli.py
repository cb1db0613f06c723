"""The ``bushframe`` command line, thin over the Python API.

Exit codes (the same for every command):

==== =====================================================================
0    success
1    internal error (a bug: rerun with --verbose for the traceback, report it)
2    bad input: model file, data file, flags, or a sweep too large for memory
3    the run finished but some points did not converge (they are marked in
     the output with converged = false and empty values)
4    an element plugin failed to load or breaks the plugin contract
130  interrupted (Ctrl-C or SIGTERM); finished points are kept in
     OUT/stiffness.partial.csv and OUT/run.partial.json
==== =====================================================================
"""
from __future__ import annotations

import contextlib
import os
import re
import signal
import sys
import traceback
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape

from .schema import SolverModel
from .errors import BushframeError, InputError, PluginError

__all__ = ["app", "main", "parse_freqs", "parse_amplitudes", "parse_size", "EXIT_OK", "EXIT_INTERNAL",
           "EXIT_INPUT", "EXIT_NOT_CONVERGED", "EXIT_PLUGIN", "EXIT_INTERRUPT"]

EXIT_OK, EXIT_INPUT, EXIT_NOT_CONVERGED, EXIT_PLUGIN, EXIT_INTERRUPT = 0, 2, 3, 4, 130
EXIT_INTERNAL = 1

EXIT_CODES_HELP = ("Exit codes: 0 ok; 1 internal error (a bug, report it); 2 bad input (model or data "
                   "file, flags, sweep too large); 3 some points did not converge; 4 plugin error; "
                   "130 interrupted (finished points kept in OUT/stiffness.partial.csv).")

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="bushframe: amplitude-dependent dynamic stiffness of hydraulic bushings.\n\n"
                       "\b\nExamples:\n"
                       "  bushframe validate model_defs/IV-1.yaml\n"
                       "  bushframe run model_defs/IV-1.yaml --jobs 2 --data examples/data/measured_dynamic_stiffness.csv\n"
                       "  bushframe plot out/stiffness.csv --data examples/data/measured_dynamic_stiffness.csv\n"
                       "  bushframe elements\n\n" + EXIT_CODES_HELP)
err = Console(stderr=True, highlight=False, markup=False, soft_wrap=True)
out = Console(highlight=False, markup=False, soft_wrap=True)

QUIET_HELP = "print nothing but errors"
VERBOSE_HELP = "print settings, chunks, per-point warnings and, on an internal error, the traceback"


# ---------------------------------------------------------------------------
# argument parsing
# ---------------------------------------------------------------------------

def parse_freqs(text: str) -> np.ndarray:
    """``"1:50:1"`` (inclusive) or ``"1,2,5"`` -> frequencies [Hz]."""
    hint = "give start:stop:step in Hz (stop included), e.g. 1:50:1, or a comma list 5,10,20"
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) == 2:
                parts.append(1.0)
            if len(parts) != 3:
                raise ValueError
        else:
            vals = np.array([float(p) for p in text.split(",") if p.strip()])
    except ValueError:
        raise InputError(f"--freqs {text!r} is not a frequency list", file="command line", hint=hint) from None
    if ":" in text:
        start, stop, step = parts
        if not all(np.isfinite(parts)):
            raise InputError(f"--freqs {text!r}: start, stop and step must be finite", file="command line", hint=hint)
        if step <= 0:
            raise InputError(f"--freqs {text!r}: the step {step:g} must be positive", file="command line", hint=hint)
        if stop < start:
            raise InputError(f"--freqs {text!r}: stop {stop:g} is below start {start:g}", file="command line",
                             hint=hint)
        n = int(np.floor((stop - start) / step + 1e-9)) + 1
        if n > 1_000_000:
            raise InputError(f"--freqs {text!r} gives {n:,} frequencies, more than 1,000,000",
                             file="command line", hint="use a larger step")
        vals = start + step * np.arange(n)
    if vals.size == 0 or not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        raise InputError(f"--freqs {text!r}: frequencies must be positive and finite", file="command line",
                         hint="e.g. --freqs 1:50:1")
    return vals


def parse_amplitudes(text: str) -> np.ndarray:
    """``"0.1,0.5,1.0,2.0"`` (peak-to-peak mm) -> amplitudes [m]."""
    try:
        vals = np.array([float(p) for p in text.split(",") if p.strip()])
    except ValueError:
        raise InputError(f"--amplitudes {text!r} is not a list of numbers", file="command line",
                         hint="peak-to-peak amplitudes in mm, e.g. 0.1,0.5,1.0,2.0") from None
    if vals.size == 0 or not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        raise InputError(f"--amplitudes {text!r}: amplitudes must be positive and finite", file="command line",
                         hint="peak-to-peak amplitudes in mm, e.g. 0.1,0.5,1.0,2.0")
    return vals * 1e-3


_SIZE = re.compile(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKMGT]i?B|B)?\s*")
_SIZE_FACTORS = {None: 1, "B": 1, "kB": 1e3, "KB": 1e3, "MB": 1e6, "GB": 1e9, "TB": 1e12,
                 "KiB": 2**10, "kiB": 2**10, "MiB": 2**20, "GiB": 2**30, "TiB": 2**40}


def parse_size(text: str) -> float:
    """``"8GiB"``, ``"500 MB"`` or a number of bytes -> bytes."""
    m = _SIZE.fullmatch(text or "")
    if m is None or m.group(2) not in _SIZE_FACTORS or float(m.group(1)) <= 0:
        raise InputError(f"--max-memory {text!r} is not a memory size", file="command line",
                         hint="e.g. --max-memory 8GiB or --max-memory 500MB")
    return float(m.group(1)) * _SIZE_FACTORS[m.group(2)]


# ---------------------------------------------------------------------------
# error handling shared by the commands
# ---------------------------------------------------------------------------

def _fail(exc: Exception) -> None:
    """Print a user error (no traceback) and exit with its code (4 plugin, else 2)."""
    if isinstance(exc, PluginError):
        err.print(f"[bold red]plugin error:[/] {escape(str(exc))}", markup=True)
        raise typer.Exit(EXIT_PLUGIN)
    text = str(exc)
    if isinstance(exc, KeyError) and exc.args:
        text = str(exc.args[0])
    err.print(f"[bold red]error:[/] {escape(text)}", markup=True)
    raise typer.Exit(EXIT_INPUT)


def _internal(exc: BaseException, verbose: bool) -> None:
    """An exception that is not a user error: a bug. One message, the traceback with --verbose."""
    if verbose:
        err.print("".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    err.print(f"[bold red]internal error:[/] {escape(type(exc).__name__)}: {escape(str(exc))}", markup=True)
    err.print("  this is a bug in bushframe or in an element plugin; rerun with --verbose for the traceback "
              "and report it with the model file")
    raise typer.Exit(EXIT_INTERNAL)


@contextlib.contextmanager
def _guard(verbose: bool = False):
    """User errors -> message and exit 2/4; Ctrl-C -> 130; anything else -> internal error, exit 1."""
    try:
        with np.errstate(all="ignore"):
            yield
    except typer.Exit:
        raise
    except (BushframeError, KeyError) as exc:
        _fail(exc)
    except KeyboardInterrupt:
        err.print("interrupted")
        raise typer.Exit(EXIT_INTERRUPT)
    except MemoryError as exc:
        err.print(f"[bold red]error:[/] out of memory ({escape(str(exc))})", markup=True)
        err.print("  hint: fewer points per chunk (--chunk-rows), fewer --jobs, or smaller "
                  "--points-per-period / --max-periods")
        raise typer.Exit(EXIT_INPUT)
    except Exception as exc:  # noqa: BLE001 - the CLI boundary: never a bare traceback
        _internal(exc, verbose)


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """Turn SIGTERM into KeyboardInterrupt while a sweep runs (partial results are kept the same way)."""
    def handler(signum, frame):
        raise KeyboardInterrupt
    try:
        old = signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def _interrupts_deferred():
    """Hold Ctrl-C / SIGTERM while a set of output files is written; raise KeyboardInterrupt after it.

    Each file is already replaced atomically; this keeps the set consistent
    (no new ``stiffness.csv`` beside an old ``run.json``).
    """
    got: list[int] = []

    def handler(signum, frame):
        got.append(signum)
    sigs = [signal.SIGINT] + ([signal.SIGTERM] if hasattr(signal, "SIGTERM") else [])
    try:
        old = {sg: signal.signal(sg, handler) for sg in sigs}
    except (ValueError, OSError):  # not the main thread
        yield got
        return
    try:
        yield got
    finally:
        for sg, h in old.items():
            signal.signal(sg, h)
    if got:
        raise KeyboardInterrupt


class _Progress:
    """A rich progress bar on stderr when it is a terminal (and not --quiet); otherwise silent."""

    def __init__(self, enabled: bool, total: int, label: str):
        self.bar = None
        if enabled and err.is_terminal:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,  # noqa: PLC0415
                                       TimeElapsedColumn, TimeRemainingColumn)
            self.bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                TextColumn("points"), TimeElapsedColumn(), TimeRemainingColumn(),
                                console=err, transient=True)
            self.task = self.bar.add_task(label, total=total)

    def __enter__(self):
        if self.bar is not None:
            self.bar.start()
        return self

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.stop()
        return False

    def __call__(self, done: int, total: int) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=done, total=total)


# ---------------------------------------------------------------------------
# commands
# ---------------------------------------------------------------------------

def _solver_settings(model, meth, points_per_period, max_periods, tolerance, history, quiet):
    from .solvers.rk4gl import RK4GLSettings  # noqa: PLC0415
    from .sweep import check_settings, default_settings  # noqa: PLC0415

    given = {"--points-per-period": points_per_period, "--max-periods": max_periods,
             "--tolerance": tolerance, "--history": history}
    if meth != "rk4gl":
        ignored = [k for k, v in given.items() if v is not None]
        if ignored and not quiet:
            err.print(f"[yellow]note:[/] {', '.join(ignored)} only apply to --method rk4gl; ignored for {meth}",
                      markup=True)
        return default_settings(model, meth) if meth == "hb" else None
    opts = model.solver_options
    st = RK4GLSettings(
        points_per_period=points_per_period if points_per_period is not None else opts.get("points_per_period", SolverModel.model_fields["points_per_period"].default),
        max_periods=max_periods if max_periods is not None else opts.get("max_periods", 400),
        tolerance=tolerance if tolerance is not None else opts.get("tolerance", 1e-3),
        history=history if history is not None else opts.get("history"))
    check_settings("rk4gl", st)
    return st


def _check_out_dir(out_dir: Path) -> None:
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


def _fmt_bytes(b: float) -> str:
    for unit, f in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if b >= f:
            return f"{b / f:.3g} {unit}"
    return f"{b / 2**10:.3g} KiB"


@app.command(epilog=EXIT_CODES_HELP)
def run(
    model_file: Path = typer.Argument(..., help="model file (YAML), e.g. model_defs/IV-1.yaml"),
    amplitudes: str = typer.Option("0.1,0.5,1.0,2.0", help="peak-to-peak amplitudes [mm], comma list"),
    freqs: str = typer.Option("1:50:1", help="frequencies [Hz]: start:stop:step (stop included) or comma list"),
    method: Optional[str] = typer.Option(None, help="tf (linearised transfer function), rk4gl (time marching), "
                                                     "hb (harmonic balance); default: tf for linear models, else rk4gl"),
    set_: List[str] = typer.Option([], "--set", help="NAME=VALUE parameter override (SI number, or 'value unit' "
                                                     "with a unit that fits the parameter), repeatable"),
    out_dir: Path = typer.Option(Path("out"), "--out", help="output folder"),
    fmt: str = typer.Option("csv", "--format", help="stiffness table format: csv (stiffness.csv) or json "
                                                    "(stiffness.json, the same rows as objects)"),
    data: Optional[Path] = typer.Option(None, help="measured data CSV to overlay on the plot"),
    points_per_period: Optional[int] = typer.Option(None, "--points-per-period",
                                                    help="RK4/GL steps per period N_h (16 to 65536)"),
    tolerance: Optional[float] = typer.Option(None, help="steady-state tolerance, 0 < tol < 1 "
                                                         "(RMS change / peak-to-peak F_T)"),
    max_periods: Optional[int] = typer.Option(None, "--max-periods", help="RK4/GL periods at most (2 to 100000)"),
    history: Optional[int] = typer.Option(None, help="GL history length N_j in steps (default: all)"),
    jobs: int = typer.Option(1, "--jobs", "-j", help="worker processes; 0 = one per core"),
    chunk_rows: Optional[int] = typer.Option(None, "--chunk-rows",
                                             help="largest number of points solved in one batch (default: the "
                                                  "points divided among the jobs, at most 1024)"),
    max_memory: Optional[str] = typer.Option(None, "--max-memory",
                                             help="memory the sweep may use, e.g. 8GiB (default: 70% of the "
                                                  "available memory)"),
    no_plot: bool = typer.Option(False, "--no-plot", help="skip stiffness.png"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help=QUIET_HELP),
    verbose: bool = typer.Option(False, "--verbose", "-v", help=VERBOSE_HELP),
):
    """Compute dynamic stiffness spectra of a model.

    Writes OUT/stiffness.csv (or stiffness.json with --format json), OUT/run.json
    (bushframe version, model file hash, every setting, per-point diagnostics and
    warnings) and OUT/stiffness.png. Every file is replaced atomically. Ctrl-C
    (or SIGTERM) stops cleanly: every point that had finished, also inside a
    chunk still solving, is kept in OUT/stiffness.partial.csv and
    OUT/run.partial.json; the previous complete results are left untouched.

    \b
    Examples:
      bushframe run model_defs/IV-1.yaml
      bushframe run model_defs/IV-1.yaml --jobs 2 --data examples/data/measured_dynamic_stiffness.csv
      bushframe run model_defs/II.yaml --amplitudes 0.1 --freqs 1:50:0.5 --set eta_c=3e4
      bushframe run model_defs/IV-1.yaml --set 'mu_c=8 N' --points-per-period 256 --format json
    """
    from .data import load_measured  # noqa: PLC0415
    from .model import load_model, parse_assignment_text  # noqa: PLC0415
    from .output import FORMATS, clear_partial, write_partial, write_results  # noqa: PLC0415
    from .sweep import METHODS, SweepInterrupted, plan_chunks  # noqa: PLC0415
    from .sweep import run as run_sweep  # noqa: PLC0415

    res = None
    with _guard(verbose):
        if fmt not in FORMATS:
            raise InputError(f"--format {fmt!r} is unknown", file="command line", hint="choose csv or json")
        if method is not None and method not in METHODS:
            raise InputError(f"--method {method!r} is unknown", file="command line",
                             hint=f"choose one of {', '.join(METHODS)}")
        if jobs < 0:
            raise InputError(f"--jobs {jobs}: must be 0 (one per core) or more", file="command line")
        n_jobs = jobs or (os.cpu_count() or 1)
        overrides = dict(parse_assignment_text(s) for s in set_)
        model = load_model(model_file, overrides)
        amps = parse_amplitudes(amplitudes)
        fr = parse_freqs(freqs)
        measured = load_measured(data) if data else None
        meth = method or model.default_method()
        settings = _solver_settings(model, meth, points_per_period, max_periods, tolerance, history, quiet)
        limit = parse_size(max_memory) if max_memory is not None else None
        n_rows = len(amps) * len(fr)
        from .sweep import _check_grid  # noqa: PLC0415
        _check_grid(amps, fr)
        plan = plan_chunks(model, n_rows, meth, settings, jobs=n_jobs, chunk_rows=chunk_rows, memory_limit=limit)
        _check_out_dir(out_dir)
        if not quiet:
            err.print(f"model {model.name} ({model_file}), method {meth}, {len(amps)} amplitude(s) x "
                      f"{len(fr)} frequencies = {n_rows} points"
                      + (f", {plan.jobs} jobs" if plan.jobs > 1 else ""))
        if verbose:
            if settings is not None:
                err.print(f"settings: {settings}")
            err.print(f"chunks: {len(plan.chunks)} ({plan.reason}); memory estimate "
                      f"{_fmt_bytes(plan.peak_bytes)} of {_fmt_bytes(plan.limit_bytes)} allowed")
        if meth == "rk4gl" and not quiet:
            _warn_stability(model, amps, fr, settings)
        extra = {"command_settings": {"amplitudes": amplitudes, "freqs": freqs, "n_amplitudes": len(amps),
                                      "n_frequencies": len(fr), "method": meth, "set": list(set_),
                                      "format": fmt, "jobs": plan.jobs, "chunk_rows": chunk_rows,
                                      "max_memory_bytes": limit, "plot": not no_plot},
                 "data": None if data is None else {"file": os.path.abspath(data), "n_points": len(measured)}}
        clear_partial(out_dir)
        partial_written = []

        def on_chunk(partial):
            write_partial(partial, model, out_dir, fmt=fmt, extra=extra)
            partial_written.append(int(len(partial.done_rows)))
            if verbose:
                err.print(f"  {len(partial.done_rows)}/{n_rows} points done; partial results updated")

        try:
            with _sigterm_as_interrupt(), _Progress(not quiet, n_rows, f"{model.name} {meth}") as bar:
                res = run_sweep(model, amps, fr, meth, settings, progress=bar, jobs=n_jobs, chunk_rows=chunk_rows,
                                memory_limit=limit, on_chunk=on_chunk)
        except SweepInterrupted as exc:
            p = exc.partial
            k = len(p.done_rows)
            if k and not (partial_written and partial_written[-1] == k):
                try:  # the points finished since the last chunk; a second Ctrl-C waits for the files
                    with _interrupts_deferred():
                        write_partial(p, model, out_dir, fmt=fmt, extra=extra)
                        partial_written.append(k)
                except KeyboardInterrupt:
                    pass
                except (BushframeError, OSError) as why:
                    err.print(f"could not write the partial results: {why}")
            if k and partial_written and partial_written[-1] == k:
                err.print(f"interrupted: {k} of {n_rows} points had finished; kept in "
                          f"{out_dir / f'stiffness.partial.{fmt}'} and {out_dir / 'run.partial.json'}; "
                          f"complete results in {out_dir} (if any) are unchanged")
            else:
                err.print(f"interrupted before any point had finished; nothing written, "
                          f"complete results in {out_dir} (if any) are unchanged")
            raise typer.Exit(EXIT_INTERRUPT)
        except KeyboardInterrupt:  # before the sweep had started solving
            err.print(f"interrupted before any point had finished; nothing written, "
                      f"complete results in {out_dir} (if any) are unchanged")
            raise typer.Exit(EXIT_INTERRUPT) from None
        try:
            with _interrupts_deferred():
                paths = write_results(res, model, out_dir, data=measured, plot=not no_plot, extra=extra, fmt=fmt)
        except KeyboardInterrupt:
            err.print(f"interrupted; the sweep had finished and its complete results were written to {out_dir}")
            raise typer.Exit(EXIT_INTERRUPT) from None
    n_bad = int(np.sum(~res.converged))
    if not quiet:
        err.print(f"{len(res.K) - n_bad}/{len(res.K)} points converged in {res.elapsed_s:.2f} s; wrote "
                  + ", ".join(str(p) for p in paths.values()))
    _report_warnings(res, quiet, verbose)
    if n_bad:
        err.print(f"[yellow]warning:[/] {n_bad} point(s) did not converge: {escape('; '.join(res.reasons()))}",
                  markup=True)
        raise typer.Exit(EXIT_NOT_CONVERGED)


def _warn_stability(model, amps, fr, settings) -> None:
    """Say before a long run which points explicit RK4 cannot integrate well at this N_h."""
    from .sweep import RK4_REFUSE_AMPLIFICATION, _rk4_stability, batch_grid  # noqa: PLC0415

    try:
        amp, freq = batch_grid(amps, fr)
        asm = model.assembly()
        prep = asm.prepare(model.parameters.evaluate(amp), len(amp))
        with np.errstate(all="ignore"):
            lh, am = _rk4_stability(asm, prep, 1.0 / (freq * int(settings.points_per_period)))
    except (BushframeError, ArithmeticError, ValueError, np.linalg.LinAlgError):
        return
    from .sweep import RK4_ACCURACY_LIMIT  # noqa: PLC0415
    coarse = (am > 1 + 1e-6) | (lh > RK4_ACCURACY_LIMIT)
    if np.any(coarse):
        worst = int(np.nanargmax(lh))
        need = int(np.ceil(settings.points_per_period * lh[worst] / (0.9 * RK4_ACCURACY_LIMIT)))
        refused = int(np.sum(am > RK4_REFUSE_AMPLIFICATION))
        err.print(f"[yellow]warning:[/] {int(coarse.sum())} of {len(lh)} points have a time step too coarse for "
                  f"the fastest mode of the linearised network at --points-per-period {settings.points_per_period} "
                  f"(worst at {freq[worst]:g} Hz)"
                  + (f"; {refused} of them will be reported as not converged" if refused else "")
                  + f"; use --points-per-period {need} or more", markup=True)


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


@app.command(epilog=EXIT_CODES_HELP)
def elements(
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print only the element type names"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="also print each element's summary and law"),
):
    """List the installed element types, their parameters and where they come from.

    Exits with 4 when a plugin fails to load (it is listed with its error;
    the other elements are unaffected).

    \b
    Examples:
      bushframe elements
      bushframe elements --quiet
    """
    from rich.table import Table  # noqa: PLC0415

    from .registry import registry  # noqa: PLC0415

    status = 0
    with _guard(verbose):
        loaded = registry.load_all()
        if quiet:
            for name, cls in loaded.items():
                out.print(name)
                if isinstance(cls, PluginError):
                    status = EXIT_PLUGIN
            raise typer.Exit(status)
        table = Table(title="bushframe elements")
        for col in ("type", "role", "parameters [SI unit]", "from") + (("summary",) if verbose else ()):
            table.add_column(col)
        for name, cls in loaded.items():
            info = registry.info(name)
            if isinstance(cls, PluginError):
                table.add_row(name, "-", f"failed: {cls}", info.distribution, *(("",) if verbose else ()))
                status = EXIT_PLUGIN
                continue
            params = ", ".join(f"{p.name} [{p.unit}]" for p in cls.parameters)
            row = [name, cls.role, params, f"{info.distribution} ({info.target})"]
            if verbose:
                row.append(f"{cls.summary} {cls.law}".strip())
            table.add_row(*row)
        out.print(table)
    raise typer.Exit(status)


@app.command(epilog=EXIT_CODES_HELP)
def validate(
    model_file: Path = typer.Argument(..., help="model file (YAML)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing; only the exit code tells"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="also list the parameters and elements"),
):
    """Check a model file: schema, units, parameter ranges, network assembly.

    Exits with 0 when the model is valid, 2 with one located message
    (file:line:column, the offending value and what is allowed) when not,
    4 when it uses an element plugin that fails to load.

    \b
    Examples:
      bushframe validate model_defs/IV-1.yaml
      bushframe validate my_bushing.yaml --verbose
    """
    from .model import load_model  # noqa: PLC0415

    with _guard(verbose):
        m = load_model(model_file)
        asm = m.assembly()
        prep = asm.prepare(m.parameters.evaluate(np.array([1e-3])), 1)
        y_rest = asm.rest_unknowns(prep)
        notes = []
        if m.pressure_datum == "absolute" and asm.nh_all > 1:
            from .sweep import VAPOUR_PRESSURE_PA  # noqa: PLC0415
            P = asm.pressures(y_rest)[0]
            low = [f"{n} ({P[asm.hcol[n]]:.4g} Pa)" for n in asm.hyd_free if P[asm.hcol[n]] < VAPOUR_PRESSURE_PA]
            if low:
                notes.append(f"pressure_datum is absolute but at rest {', '.join(low)} "
                             f"{'is' if len(low) == 1 else 'are'} below the vapour pressure "
                             f"{VAPOUR_PRESSURE_PA / 1e3:g} kPa: every sweep point will warn of cavitation; "
                             "give the chambers their rest pressure p0, or use pressure_datum: gauge")
        try:
            K = asm.stiffness(asm.prepare(m.parameters.evaluate(np.full(2, 1e-3)), 2),
                              2j * np.pi * np.array([1.0, 50.0]))
        except np.linalg.LinAlgError:
            K = np.array([np.nan])
        if not np.all(np.isfinite(K)):
            raise InputError("the linearised network is singular: its transfer function is not finite",
                             file=str(model_file), hint="check the node names and that every chamber has a wall, "
                                                        "compliance or track")
    if not quiet:
        for note in notes:
            err.print(f"[yellow]warning:[/] {escape(note)}", markup=True)
    if quiet:
        return
    out.print(f"{model_file}: model {m.name} is valid; states {', '.join(asm.state_names) or '(none)'}; "
              f"{'linear' if m.is_linear() else 'nonlinear'}, default method {m.default_method()}")
    if verbose:
        for name, p in m.parameters.items():
            val = (", ".join(f"{a * 1e3:g} mm: {v:g}" for a, v in zip(p.table_amplitudes, p.table_values))
                   if p.is_table else f"{p.value:g}")
            out.print(f"  parameter {name} = {val} [SI]" + (" (vary)" if p.vary else ""))
        for el in m.network.elements:
            ports = ", ".join(f"{g}: {a}-{b}" for g, (a, b) in el.ports.items())
            out.print(f"  element {el.name} ({el.type_name}) {ports}")


@app.command(epilog=EXIT_CODES_HELP)
def plot(
    stiffness: Path = typer.Argument(..., help="stiffness.csv or stiffness.json written by 'bushframe run' "
                                               "(or any data file in a format 'run --data' reads)"),
    data: Optional[Path] = typer.Option(None, help="measured data CSV to overlay (crosses)"),
    out_png: Optional[Path] = typer.Option(None, "--out", help="PNG file to write (default: next to STIFFNESS, "
                                                               "same name with .png)"),
    model: Optional[str] = typer.Option(None, help="model to plot when the file holds several"),
    title: Optional[str] = typer.Option(None, help="plot title"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help=QUIET_HELP),
    verbose: bool = typer.Option(False, "--verbose", "-v", help=VERBOSE_HELP),
):
    """Plot |K| and the loss angle against frequency, one curve per amplitude.

    Points that did not converge are left out. The PNG is written atomically.

    \b
    Examples:
      bushframe plot out/stiffness.csv
      bushframe plot out/stiffness.csv --data examples/data/measured_dynamic_stiffness.csv --out fig.png
    """
    from .output import atomic_write  # noqa: PLC0415
    from .plotting import load_curves, stiffness_figure_png  # noqa: PLC0415

    with _guard(verbose):
        curves = load_curves(stiffness, model=model)
        measured = None
        if data is not None:
            from .data import load_measured  # noqa: PLC0415
            measured = load_measured(data)
        target = out_png or stiffness.with_suffix(".png")
        if target.suffix.lower() != ".png":
            raise InputError(f"--out {str(target)!r}: the plot is a PNG file", file="command line",
                             hint="give a name ending in .png")
        atomic_write(target, stiffness_figure_png(curves, data=measured, title=title))
    if not quiet:
        err.print(f"plotted {len(curves.K)} points of model {curves.model} ({len(np.unique(curves.amplitude_pp_m))} "
                  f"amplitude(s)) to {target}")


def _register_extensions() -> None:
    """Commands that live in their own modules (fit, study) add themselves here."""
    import importlib  # noqa: PLC0415

    for mod in ("bushframe.cli_fit",):
        try:
            module = importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise
            continue
        module.register(app)


_register_extensions()


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(EXIT_INTERRUPT)


if __name__ == "__main__":  # pragma: no cover
    main()
