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

Here: the app (with ``--version``) and the commands ``run``, ``elements``,
``solvers``, ``models``, ``validate`` and ``plot``. A model argument is a file
or the bare name of a shipped model (``bushframe run IV-1``), a ``--data``
argument a file or the name of the shipped example data set
(``measured_dynamic_stiffness.csv``); see :mod:`bushframe.resources`.
What the commands share (exit codes, consoles, option parsers, the error
guard, interrupt handling, progress bar) is in :mod:`bushframe.cli_support`,
the steps of ``run`` in :mod:`bushframe.cli_run`, and the ``fit`` and
``study`` commands in :mod:`bushframe.cli_fit`.
"""
from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape

from . import __version__, cli_data, cli_run
from .cli_support import (EXIT_INPUT, EXIT_INTERNAL, EXIT_INTERRUPT, EXIT_NOT_CONVERGED, EXIT_OK, EXIT_PLUGIN,
                          err, guard, out, parse_amplitudes, parse_freqs, parse_size, say_note)
from .errors import InputError, PluginError

__all__ = ["app", "main", "parse_freqs", "parse_amplitudes", "parse_size", "EXIT_OK", "EXIT_INTERNAL",
           "EXIT_INPUT", "EXIT_NOT_CONVERGED", "EXIT_PLUGIN", "EXIT_INTERRUPT"]

EXIT_CODES_HELP = ("Exit codes: 0 ok; 1 internal error (a bug, report it); 2 bad input (model or data "
                   "file, flags, sweep too large); 3 some points did not converge; 4 plugin error; "
                   "130 interrupted (finished points kept in OUT/stiffness.partial.csv).")

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="bushframe: amplitude-dependent dynamic stiffness of hydraulic bushings.\n\n"
                       "\b\nExamples:\n"
                       "  bushframe validate model_defs/IV-1.yaml\n"
                       "  bushframe run model_defs/IV-1.yaml --jobs 2 --data examples/data/measured_dynamic_stiffness.csv\n"
                       "  bushframe plot out/stiffness.csv --data examples/data/measured_dynamic_stiffness.csv\n"
                       "  bushframe run IV-1 --data measured_dynamic_stiffness.csv   (shipped model and data)\n"
                       "  bushframe models\n"
                       "  bushframe elements\n\n" + EXIT_CODES_HELP)

QUIET_HELP = "print nothing but errors"
VERBOSE_HELP = "print settings, chunks, per-point warnings and, on an internal error, the traceback"


def _print_version(value: bool) -> None:
    """``--version``: print ``bushframe X.Y.Z`` (the package's ``__version__``) and exit 0."""
    if value:
        out.print(f"bushframe {__version__}")
        raise typer.Exit(EXIT_OK)


@app.callback()
def _app_options(
    version: bool = typer.Option(False, "--version", is_eager=True, callback=_print_version,
                                 help="print the bushframe version and exit"),
) -> None:
    # options of the bushframe command itself (before the subcommand); the app's help is given to typer.Typer
    return None


def _data_file(data: Optional[Path], quiet: bool) -> Optional[Path]:
    """``--data``: the file, or the shipped example data set of that bare name (said in a note)."""
    if data is None:
        return None
    from .resources import resolve_data  # noqa: PLC0415

    found = resolve_data(data)
    say_note(found.note, quiet)
    return found.path


# ---------------------------------------------------------------------------
# commands
# ---------------------------------------------------------------------------

@app.command(epilog=EXIT_CODES_HELP)
def run(
    model_file: Path = typer.Argument(..., help="model file (YAML), e.g. model_defs/IV-1.yaml, or the name of "
                                                "a shipped model (bushframe models), e.g. IV-1"),
    amplitudes: str = typer.Option("0.1,0.5,1.0,2.0", help="peak-to-peak amplitudes [mm], comma list"),
    freqs: str = typer.Option("1:50:1", help="frequencies [Hz]: start:stop:step (stop included) or comma list"),
    method: Optional[str] = typer.Option(None, help="an installed solver (bushframe solvers): tf (linearised "
                                                     "transfer function), rk4gl (time marching), hb (harmonic "
                                                     "balance), ...; default: tf for linear models, else rk4gl"),
    set_: List[str] = typer.Option([], "--set", help="NAME=VALUE parameter override (SI number, or 'value unit' "
                                                     "with a unit that fits the parameter), repeatable"),
    solver_setting: List[str] = typer.Option([], "--solver-setting",
                                             help="NAME=VALUE setting of the solver (e.g. k_tol=1e-4 for hb; "
                                                  "bushframe solvers lists them), repeatable"),
    out_dir: Path = typer.Option(Path("out"), "--out", help="output folder"),
    fmt: str = typer.Option("csv", "--format", help="stiffness table format: csv (stiffness.csv) or json "
                                                    "(stiffness.json, the same rows as objects)"),
    data: Optional[Path] = typer.Option(None, help="measured data (CSV or .xlsx) to overlay on the plot (or the "
                                                   "shipped example measured_dynamic_stiffness.csv)"),
    columns: Optional[str] = cli_data.columns_option(),
    sheet: Optional[str] = cli_data.sheet_option(),
    data_amplitude: Optional[str] = cli_data.amplitude_option("--data-amplitude"),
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
      bushframe run IV-1 --out out          (the shipped model IV-1, from any folder)
      bushframe run model_defs/IV-1.yaml --jobs 2 --data examples/data/measured_dynamic_stiffness.csv
      bushframe run model_defs/II.yaml --amplitudes 0.1 --freqs 1:50:0.5 --set eta_c=3e4
      bushframe run model_defs/IV-1.yaml --set 'mu_c=8 N' --points-per-period 256 --format json
    """
    from .plot_worker import PlotWorker  # noqa: PLC0415

    # the plot's worker process imports matplotlib while this one loads the model and solves
    with (PlotWorker.take() if not no_plot else contextlib.nullcontext()) as worker:
        from .output import clear_partial  # noqa: PLC0415

        with guard(verbose):
            n_jobs = cli_run.check_run_options(fmt, method, jobs)
            flags = {"--points-per-period": points_per_period, "--tolerance": tolerance,
                     "--max-periods": max_periods, "--history": history}
            data = _data_file(data, quiet)
            data_opts = cli_data.DataOptions(columns, sheet, data_amplitude)
            setup = cli_run.setup_run(model_file, amplitudes, freqs, method, set_, data, flags, solver_setting,
                                      n_jobs, chunk_rows, max_memory, quiet, data_options=data_opts)
            say_note(setup.model.source.note, quiet)
            cli_run.check_out_dir(out_dir)
            cli_run.announce_run(setup, model_file, quiet, verbose)
            extra = cli_run.run_record(setup, amplitudes, freqs, set_, fmt, chunk_rows, no_plot, data)
            clear_partial(out_dir)
            res = cli_run.sweep_keeping_partials(setup, out_dir, fmt, extra, chunk_rows, quiet, verbose)
            paths = cli_run.write_complete_results(res, setup, out_dir, fmt, extra, no_plot,
                                                   plotter=None if worker is None else worker.png)
    cli_run.report_run(res, paths, quiet, verbose)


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
    with guard(verbose):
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
def solvers(
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print only the solver names"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="also print every setting with its default and range"),
):
    """List the installed steady-state solvers (the values of --method), their settings and where they come from.

    Exits with 4 when a solver plugin fails to load (it is listed with its error).

    \b
    Examples:
      bushframe solvers
      bushframe solvers --verbose
    """
    from rich.table import Table  # noqa: PLC0415

    from .registry import solvers as solver_registry  # noqa: PLC0415

    status = 0
    with guard(verbose):
        loaded = solver_registry.load_all()
        if quiet:
            for name, cls in loaded.items():
                out.print(name)
                status = EXIT_PLUGIN if isinstance(cls, PluginError) else status
            raise typer.Exit(status)
        table = Table(title="bushframe solvers")
        for col in ("method", "summary", "settings", "from"):
            table.add_column(col)
        for name, cls in loaded.items():
            info = solver_registry.info(name)
            if isinstance(cls, PluginError):
                table.add_row(name, f"failed: {cls}", "", info.distribution)
                status = EXIT_PLUGIN
                continue
            specs = cls.Settings.specs()
            settings = ", ".join(f"{k}={d!r}" + (f" ({m.get('help', '')})" if verbose else "") for k, d, m in specs)
            table.add_row(name, cls.summary, settings, f"{info.distribution} ({info.target})")
        out.print(table)
    raise typer.Exit(status)


@app.command(epilog=EXIT_CODES_HELP)
def models(
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print only the model names"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="also print each model's file"),
):
    """List the shipped models (found by name: bushframe run IV-1) with the first sentence of their description.

    bushframe's own models and those of installed packages that register a
    folder of model files in the "bushframe.models" entry-point group. A file
    of the same name in the current folder wins over a shipped model. Exits
    with 4 when a package's model folder cannot be read (it is listed with
    its error).

    \b
    Examples:
      bushframe models
      bushframe run IV-1 --out out
      bushframe validate II
    """
    from rich.table import Table  # noqa: PLC0415

    from .resources import example_data_sets, model_collections  # noqa: PLC0415

    status = EXIT_OK
    with guard(verbose):
        collections = model_collections()
        if quiet:
            for coll in collections:
                for m in coll.models:
                    out.print(m.name)
                status = EXIT_PLUGIN if coll.error else status
            raise typer.Exit(status)
        table = Table(title="bushframe models")
        for col in ("name", "description", "from") + (("file",) if verbose else ()):
            table.add_column(col)
        for coll in collections:
            if coll.error:
                table.add_row("-", f"failed: {coll.error}", coll.distribution, *(("",) if verbose else ()))
                status = EXIT_PLUGIN
            for m in coll.models:
                who = coll.distribution if coll.distribution == coll.name else f"{coll.distribution} ({coll.name})"
                table.add_row(m.name, m.description(), who, *((str(m.path),) if verbose else ()))
        out.print(table)
        for data in example_data_sets():
            out.print(f"example data set: {data.name} (give --data {data.name}; "
                      + (f"{data}" if verbose else "bushframe models --verbose shows where") + ")")
    raise typer.Exit(status)


@app.command(epilog=EXIT_CODES_HELP)
def validate(
    model_file: Path = typer.Argument(..., help="model file (YAML), or the name of a shipped model (IV-1)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing; only the exit code tells"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="also list the parameters and elements"),
    resolved: bool = typer.Option(False, "--resolved",
                                  help="print the model written out in full as YAML (a variant's extends: chain "
                                       "applied) on stdout, after checking it; the summary goes to stderr"),
):
    """Check a model file: schema, units, parameter ranges, network assembly.

    Exits with 0 when the model is valid, 2 with one located message
    (file:line:column, the offending value and what is allowed) when not,
    4 when it uses an element plugin that fails to load. A variant (a file
    with extends:) is checked as the model it resolves to.

    \b
    Examples:
      bushframe validate model_defs/IV-1.yaml
      bushframe validate IV-2                (a shipped model)
      bushframe validate my_bushing.yaml --verbose
      bushframe validate examples/variants/IV-2-linear-track.yaml --resolved > full.yaml
    """
    import numpy as np  # noqa: PLC0415

    from .model import load_model  # noqa: PLC0415

    with guard(verbose):
        m = load_model(model_file)
        say_note(m.source.note, quiet)
        model_file = Path(m.path)
        asm = m.assembly()
        prep = asm.prepare(m.parameters.evaluate(np.array([1e-3])), 1)
        y_rest = asm.rest_unknowns(prep)
        notes = []
        if m.pressure_datum == "absolute" and asm.layout.n_hyd_nodes > 1:
            vapour = m.vapour_pressure_pa
            P = asm.layout.pressures(y_rest)[0]
            low = [f"{n} ({P[asm.layout.hyd_column[n]]:.4g} Pa)" for n in asm.layout.hyd_free
                   if P[asm.layout.hyd_column[n]] < vapour]
            if low:
                notes.append(f"pressure_datum is absolute but at rest {', '.join(low)} "
                             f"{'is' if len(low) == 1 else 'are'} below the vapour pressure "
                             f"{vapour / 1e3:g} kPa: every sweep point will warn of cavitation; "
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
    if resolved:
        from .extends import resolve_model_file, resolved_model_text  # noqa: PLC0415

        with guard(verbose):
            text = resolved_model_text(resolve_model_file(model_file))
        sys.stdout.write(text)
        sys.stdout.flush()
    if quiet:
        return
    say = err if resolved else out  # stdout holds only the YAML with --resolved
    say.print(f"{model_file}: model {m.name} is valid; states {', '.join(asm.layout.state_names) or '(none)'}; "
              f"{'linear' if m.is_linear() else 'nonlinear'}, default method {m.default_method()}")
    if verbose:
        for name, p in m.parameters.items():
            val = (", ".join(f"{a * 1e3:g} mm: {v:g}" for a, v in zip(p.table_amplitudes, p.table_values))
                   if p.is_table else f"{p.value:g}")
            say.print(f"  parameter {name} = {val} [SI]" + (" (vary)" if p.vary else ""))
        for el in m.network.elements:
            ports = ", ".join(f"{g}: {a}-{b}" for g, (a, b) in el.ports.items())
            say.print(f"  element {el.name} ({el.type_name}) {ports}")


@app.command(epilog=EXIT_CODES_HELP)
def plot(
    stiffness: Path = typer.Argument(..., help="stiffness.csv or stiffness.json written by 'bushframe run' "
                                               "(or any data file in a format 'run --data' reads)"),
    data: Optional[Path] = typer.Option(None, help="measured data (CSV or .xlsx) to overlay (crosses); the RMS error "
                                                   "of eq. (13) at the common points is printed"),
    columns: Optional[str] = cli_data.columns_option(),
    sheet: Optional[str] = cli_data.sheet_option(),
    data_amplitude: Optional[str] = cli_data.amplitude_option(),
    k0: Optional[str] = cli_data.k0_option("else the RMS error is not printed"),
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
    import numpy as np  # noqa: PLC0415

    from .output import atomic_write  # noqa: PLC0415
    from .plotting import load_curves, stiffness_figure_png  # noqa: PLC0415

    with guard(verbose):
        curves = load_curves(stiffness, model=model)
        measured = None
        data = _data_file(data, quiet)
        data_opts = cli_data.DataOptions(columns, sheet, data_amplitude, k0)
        if data is not None:
            measured = cli_data.load_data(data, data_opts)
        elif any(v is not None for v in (columns, sheet, data_amplitude, k0)):
            raise InputError("--columns, --sheet, --amplitude and --k0 describe the --data file, which is not "
                             "given", file="command line", hint="add --data FILE or drop them")
        target = out_png or stiffness.with_suffix(".png")
        if target.suffix.lower() != ".png":
            raise InputError(f"--out {str(target)!r}: the plot is a PNG file", file="command line",
                             hint="give a name ending in .png")
        atomic_write(target, stiffness_figure_png(curves, data=measured, title=title))
    if not quiet:
        err.print(f"plotted {len(curves.K)} points of model {curves.model} ({len(np.unique(curves.amplitude_pp_m))} "
                  f"amplitude(s)) to {target}")
        if measured is not None:
            _say_plot_rms(curves, measured, data_opts)


def _say_plot_rms(curves, measured, data_opts) -> None:
    """The RMS error of the plotted curves against the data (or why it is not printed)."""
    if measured.K0 is None:
        err.print(f"RMS error not printed: no K0 was given ({cli_data.K0_PLACES})")
        return
    rms = cli_data.rms_against(curves, measured, measured.K0)
    if not rms:
        err.print("RMS error not printed: the curves and the data share no (amplitude, frequency) point")
        return
    parts = ", ".join(f"{a * 1e3:g} mm {100 * e:.2f} % ({n} points)" for a, (e, n) in rms.items())
    err.print(f"RMS error (eq. 13, normalised by {cli_data.k0_origin(measured, data_opts, measured.K0, '')}): "
              f"{parts}")


def _register_extensions() -> None:
    """Commands that live in their own modules (fit, study) add themselves here."""
    import importlib  # noqa: PLC0415

    for mod in ("bushframe.cli_fit", "bushframe.cli_sweep", "bushframe.cli_compare"):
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
    finally:
        # the command has finished and said how (its exit code): a Ctrl-C now, while the interpreter shuts
        # down (worker pools joined at exit), would only turn that code into "killed by SIGINT"
        import signal  # noqa: PLC0415

        signal.signal(signal.SIGINT, signal.SIG_IGN)


if __name__ == "__main__":  # pragma: no cover
    main()
