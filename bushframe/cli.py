"""The ``bushframe`` command line, thin over the Python API.

Exit codes: 0 success; 2 bad input (model file, data file, flags); 3 the
run finished but some points did not converge (they are marked in the
output); 4 a plugin failed; 130 interrupted.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape

from .errors import BushframeError, InputError, PluginError

__all__ = ["app", "main", "parse_freqs", "parse_amplitudes"]

EXIT_OK, EXIT_INPUT, EXIT_NOT_CONVERGED, EXIT_PLUGIN, EXIT_INTERRUPT = 0, 2, 3, 4, 130

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="bushframe: amplitude-dependent dynamic stiffness of hydraulic bushings.")
err = Console(stderr=True, highlight=False, markup=False)
out = Console(highlight=False, markup=False)


def parse_freqs(text: str) -> np.ndarray:
    """``"1:50:1"`` (inclusive) or ``"1,2,5"`` -> frequencies [Hz]."""
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) == 2:
                parts.append(1.0)
            if len(parts) != 3 or parts[2] <= 0:
                raise ValueError
            start, stop, step = parts
            n = int(np.floor((stop - start) / step + 1e-9)) + 1
            if n < 1 or n > 1_000_000:
                raise ValueError
            vals = start + step * np.arange(n)
        else:
            vals = np.array([float(p) for p in text.split(",") if p.strip()])
    except ValueError:
        raise InputError(f"--freqs {text!r} is not a frequency list", file="command line",
                         hint="give start:stop:step in Hz (stop included), e.g. 1:50:1, or a comma list 5,10,20") from None
    if vals.size == 0 or not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        raise InputError(f"--freqs {text!r}: frequencies must be positive", file="command line",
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
        raise InputError(f"--amplitudes {text!r}: amplitudes must be positive", file="command line",
                         hint="peak-to-peak amplitudes in mm, e.g. 0.1,0.5,1.0,2.0")
    return vals * 1e-3


def _fail(exc: Exception) -> None:
    if isinstance(exc, PluginError):
        err.print(f"[bold red]plugin error:[/] {escape(str(exc))}", markup=True)
        raise typer.Exit(EXIT_PLUGIN)
    err.print(f"[bold red]error:[/] {escape(str(exc))}", markup=True)
    raise typer.Exit(EXIT_INPUT)


@app.command()
def run(
    model_file: Path = typer.Argument(..., help="model file (YAML), e.g. model_defs/IV-1.yaml"),
    amplitudes: str = typer.Option("0.1,0.5,1.0,2.0", help="peak-to-peak amplitudes [mm], comma list"),
    freqs: str = typer.Option("1:50:1", help="frequencies [Hz]: start:stop:step (stop included) or comma list"),
    method: Optional[str] = typer.Option(None, help="tf (linearised transfer function), rk4gl (time marching), "
                                                     "hb (harmonic balance); default: tf for linear models, else rk4gl"),
    set_: List[str] = typer.Option([], "--set", help="NAME=VALUE parameter override (SI or 'value unit'), repeatable"),
    out_dir: Path = typer.Option(Path("out"), "--out", help="output folder"),
    data: Optional[Path] = typer.Option(None, help="measured data CSV to overlay on the plot"),
    points_per_period: Optional[int] = typer.Option(None, "--points-per-period", help="RK4/GL steps per period N_h"),
    tolerance: Optional[float] = typer.Option(None, help="steady-state tolerance (RMS change / peak-to-peak F_T)"),
    max_periods: Optional[int] = typer.Option(None, "--max-periods", help="RK4/GL periods at most"),
    history: Optional[int] = typer.Option(None, help="GL history length N_j in steps (default: all)"),
    no_plot: bool = typer.Option(False, "--no-plot", help="skip stiffness.png"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
):
    """Compute dynamic stiffness spectra of a model.

    Writes OUT/stiffness.csv, OUT/run.json and OUT/stiffness.png.

    Examples:

      bushframe run model_defs/IV-1.yaml

      bushframe run model_defs/II.yaml --amplitudes 0.1 --freqs 1:50:0.5 --set eta_c=3e4

      bushframe run model_defs/IV-1.yaml --method rk4gl --data examples/data/measured_dynamic_stiffness.csv
    """
    from .data import load_measured
    from .model import load_model, parse_assignment
    from .output import write_results
    from .solvers.rk4gl import RK4GLSettings
    from .sweep import run as run_sweep

    try:
        overrides = dict(parse_assignment(s) for s in set_)
        model = load_model(model_file, overrides)
        amps = parse_amplitudes(amplitudes)
        fr = parse_freqs(freqs)
        measured = load_measured(data) if data else None
        opts = model.solver_options
        settings = RK4GLSettings(
            points_per_period=points_per_period or opts.get("points_per_period", 512),
            max_periods=max_periods or opts.get("max_periods", 400),
            tolerance=tolerance or opts.get("tolerance", 1e-3),
            history=history if history is not None else opts.get("history"))
        meth = method or model.default_method()
        if not quiet:
            err.print(f"model {model.name} ({model_file}), method {meth}, {len(amps)} amplitudes x "
                      f"{len(fr)} frequencies")
        res = run_sweep(model, amps, fr, meth, settings)
        paths = write_results(res, model, out_dir, data=measured, plot=not no_plot)
    except (BushframeError, KeyError) as exc:
        _fail(exc)
    except KeyboardInterrupt:
        err.print("interrupted")
        raise typer.Exit(EXIT_INTERRUPT)
    n_bad = int(np.sum(~res.converged))
    if not quiet:
        err.print(f"{len(res.K) - n_bad}/{len(res.K)} points converged in {res.elapsed_s:.2f} s; wrote "
                  + ", ".join(str(p) for p in paths.values()))
    if n_bad:
        reasons = sorted({str(r) for r in res.diagnostics.get("reason", []) if r})
        err.print(f"[yellow]warning:[/] {n_bad} point(s) did not converge: {escape('; '.join(reasons))}",
                  markup=True)
        raise typer.Exit(EXIT_NOT_CONVERGED)


@app.command()
def elements():
    """List the installed element types, their parameters and where they come from."""
    from rich.table import Table

    from .registry import registry

    table = Table(title="bushframe elements")
    for col in ("type", "role", "parameters [SI unit]", "from"):
        table.add_column(col)
    status = 0
    for name, cls in registry.load_all().items():
        info = registry.info(name)
        if isinstance(cls, PluginError):
            table.add_row(name, "-", f"failed: {cls}", info.distribution)
            status = EXIT_PLUGIN
            continue
        params = ", ".join(f"{p.name} [{p.unit}]" for p in cls.parameters)
        table.add_row(name, cls.role, params, f"{info.distribution} ({info.target})")
    out.print(table)
    raise typer.Exit(status)


@app.command()
def validate(model_file: Path = typer.Argument(..., help="model file (YAML)")):
    """Check a model file: schema, units, parameter ranges, network assembly."""
    from .model import load_model

    try:
        m = load_model(model_file)
        asm = m.assembly()
        prep = asm.prepare(m.parameters.evaluate(np.array([1e-3])), 1)
        asm.rest_unknowns(prep)
    except (BushframeError, KeyError) as exc:
        _fail(exc)
    out.print(f"{model_file}: model {m.name} is valid; states {', '.join(asm.state_names) or '(none)'}; "
              f"{'linear' if m.is_linear() else 'nonlinear'}, default method {m.default_method()}")


def _register_extensions() -> None:
    """Commands that live in their own modules (fit, study, plot) add themselves here."""
    import importlib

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
