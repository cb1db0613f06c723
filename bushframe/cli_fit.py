"""The ``bushframe fit`` and ``bushframe study`` commands (added to the CLI by :func:`register`).

Exit codes as in :mod:`bushframe.cli`: 0 success; 2 bad input (model file,
data file, flags); 3 the fit finished but did not converge (LM stopped on
``--max-nfev``, or model points did not converge at the solution; the
outputs are written and say so); 130 interrupted.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

import typer

from .cli_data import DataOptions, amplitude_option, columns_option, k0_option, k0_origin, load_data, sheet_option
from .cli_support import (EXIT_INTERRUPT, EXIT_NOT_CONVERGED, err, fail, guard, interrupts_deferred, parse_amplitudes,
                          say_note)

__all__ = ["register", "fit_command", "study_command", "parse_vary"]


def parse_vary(text: str | None) -> list[str] | None:
    """``"k_r,eta_r, A_x@0.1mm"`` -> ``["k_r", "eta_r", "A_x@0.1mm"]`` (None when not given)."""
    from .errors import InputError  # noqa: PLC0415

    if text is None:
        return None
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        raise InputError(f"--vary {text!r}: no parameter names", file="command line",
                         hint="give a comma list, e.g. --vary k_r,eta_c,alpha_c")
    return names


def _settings(model, method, points_per_period, tolerance, max_periods):
    """The fitter's settings for ``method`` with the RK4/GL flags applied (refused for other solvers)."""
    from .errors import InputError  # noqa: PLC0415
    from .fit import default_settings  # noqa: PLC0415

    st = default_settings(model, method)
    flags = {"--points-per-period": points_per_period, "--tolerance": tolerance, "--max-periods": max_periods}
    by_flag = {meta.get("flag"): name for name, _, meta in type(st).specs() if meta.get("flag")}
    given = [f for f, v in flags.items() if v is not None]
    missing = [f for f in given if f not in by_flag]
    if missing:
        raise InputError(f"{', '.join(missing)} do not apply to the method {method}", file="command line",
                         hint="add --method rk4gl or drop the option")
    return st.replace(**{by_flag[f]: flags[f] for f in given}).validate()


@dataclass
class _FitSetup:
    """What ``bushframe fit`` fits, resolved from its options.

    Attributes
    ----------
    model : Model
        The start (``--set`` applied).
    free : list of str or None
        ``--vary`` (None: the model file's ``vary`` flags).
    measured : MeasuredData
    amplitudes_m : ndarray or None
        ``--amplitudes`` [m] (None: all of the data set's).
    K0 : float or None
        ``--k0`` [N/m].
    method : str
    data_options : DataOptions
        ``--columns``, ``--sheet``, ``--amplitude``, ``--k0``.
    settings
        Solver settings of ``method``.
    """

    model: object
    free: list | None
    measured: object
    amplitudes_m: object
    K0: float | None
    method: str
    settings: object
    data_options: DataOptions


def _setup_fit(model_file, data, vary, method, max_nfev, amplitudes, opts: DataOptions, set_, points_per_period,
               tolerance, max_periods) -> _FitSetup:
    """Model, data, free parameters, method and solver settings of ``bushframe fit``, all checked."""
    from .errors import InputError  # noqa: PLC0415
    from .fit import default_method, hb_available  # noqa: PLC0415
    from .model import load_model, parse_assignment  # noqa: PLC0415
    from .units import parse_quantity  # noqa: PLC0415

    overrides = dict(parse_assignment(s) for s in set_)
    model = load_model(model_file, overrides)
    names = parse_vary(vary)
    measured = load_data(data, opts)
    amps = parse_amplitudes(amplitudes) if amplitudes else None
    K0 = parse_quantity(opts.k0, expected="N/m", file="command line") if opts.k0 else None
    if max_nfev is not None and max_nfev < 1:
        raise InputError(f"--max-nfev {max_nfev}: must be at least 1", file="command line")
    meth = method or default_method(model)
    if meth not in ("tf", "rk4gl", "hb"):
        raise InputError(f"unknown method {meth!r}", file="command line", hint="choose one of tf, rk4gl, hb")
    if meth == "hb" and not hb_available():
        raise InputError("method 'hb' is not available: bushframe.solvers.hb cannot be imported",
                         file="command line", hint="use --method rk4gl")
    settings = _settings(model, meth, points_per_period, tolerance, max_periods)
    return _FitSetup(model, names, measured, amps, K0, meth, settings, opts)


def _fit_progress(quiet: bool, verbose: bool):
    """The fitter's progress callback.

    --verbose: every residual evaluation; default: the best cost at each LM
    iteration, at most once a second; --quiet: nothing.
    """
    state = {"best": None, "shown": 0.0}

    def progress(ev):
        if quiet:
            return
        if ev.get("event") == "residual":
            c = ev["cost"]
            if state["best"] is None or c < state["best"]:
                state["best"] = c
            if verbose:
                err.print(f"  evaluation {ev['nfev']}: cost {c:.6g}")
        elif ev.get("event") == "jacobian" and not verbose and state["best"] is not None:
            now = time.monotonic()
            if now - state["shown"] >= 1.0:
                state["shown"] = now
                err.print(f"  iteration {ev['njev']}: best cost {state['best']:.6g}")
    return progress


def _report_fit(res, paths: dict, quiet: bool, k0_text: str) -> None:
    """Per fit: the stop reason, RMS errors (and the K0 that normalises them) and parameters; the files written;
    exit 3 unless every fit succeeded."""
    from .fit import PerAmplitudeFit  # noqa: PLC0415
    from .parameters import amplitude_key  # noqa: PLC0415

    parts = res.results.items() if isinstance(res, PerAmplitudeFit) else [(None, res)]
    if not quiet:
        err.print(f"RMS errors normalised by {k0_text}")
        for a, r in parts:
            head = f"[{amplitude_key(a)}] " if a is not None else ""
            err.print(f"{head}{r.message} after {r.iterations} iterations, {r.nfev} evaluations "
                      f"({r.n_model_evals} parameter sets), {r.elapsed_s:.2f} s")
            eps = ", ".join(f"{amplitude_key(k)} {100 * v:.2f} %" if v is not None else f"{amplitude_key(k)} -"
                            for k, v in r.rms.items())
            err.print(f"{head}RMS error (eq. 13): {eps}")
            for k, p in r.parameters.items():
                se = f" +- {p.stderr:.3g}" if p.stderr is not None else " (not identifiable)"
                flag = f" [on {p.at_bound} bound]" if p.at_bound else ""
                err.print(f"{head}  {k} = {p.value:.6g}{se}{flag}")
            for c in r.non_identifiable:
                err.print(f"{head}  note: {c['text']}")
        err.print("wrote " + ", ".join(str(p) for p in paths.values()))
    bad = [r for _, r in parts if not r.success]
    if bad:
        err.print("warning: " + "; ".join(r.message for r in bad))
        raise typer.Exit(EXIT_NOT_CONVERGED)


def fit_command(
    model_file: Path = typer.Argument(..., help="model file (YAML), e.g. model_defs/II.yaml, or the name of a "
                                                "shipped model (bushframe models), e.g. II"),
    data: Path = typer.Option(..., "--data", help="measured dynamic stiffness: a CSV file or an .xlsx workbook "
                                                  "(or the shipped example measured_dynamic_stiffness.csv)"),
    columns: Optional[str] = columns_option(),
    sheet: Optional[str] = sheet_option(),
    data_amplitude: Optional[str] = amplitude_option(),
    vary: Optional[str] = typer.Option(None, help="free parameters, comma list (overrides 'vary: true' of the "
                                                  "model file); a table name frees all its entries, "
                                                  "A_x@0.1mm one entry"),
    per_amplitude: bool = typer.Option(False, "--per-amplitude", help="fit one parameter set per amplitude "
                                                                      "(quasi-linear models I, II)"),
    method: Optional[str] = typer.Option(None, help="tf, rk4gl or hb; default tf for linear models, hb for "
                                                    "nonlinear ones when available, else rk4gl"),
    out_dir: Path = typer.Option(Path("fit-out"), "--out", help="output folder"),
    max_nfev: Optional[int] = typer.Option(None, "--max-nfev", help="most residual evaluations per fit"),
    amplitudes: Optional[str] = typer.Option(None, help="fit only these peak-to-peak amplitudes [mm], comma list"),
    k0: Optional[str] = k0_option("else k_r of the model"),
    set_: List[str] = typer.Option([], "--set", help="NAME=VALUE start-value override, repeatable"),
    points_per_period: Optional[int] = typer.Option(None, "--points-per-period",
                                                    help="RK4/GL steps per period N_h (fit default 64)"),
    tolerance: Optional[float] = typer.Option(None, help="RK4/GL steady-state tolerance (fit default 1e-5)"),
    max_periods: Optional[int] = typer.Option(None, "--max-periods", help="RK4/GL periods at most"),
    no_plot: bool = typer.Option(False, "--no-plot", help="skip fit.png"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="print every residual evaluation; on an internal error, the traceback"),
):
    """Fit model parameters to measured dynamic stiffness (Levenberg-Marquardt, eq. 13 residual).

    Writes OUT/fit.json (values, standard errors, correlations, RMS error per
    amplitude, identifiability), OUT/fitted.yaml (a model file 'bushframe run'
    accepts; with --per-amplitude OUT/fitted-0.1mm.yaml etc.), OUT/fit.png and
    OUT/report.html (the summary with fit.png, one self-contained page).

    Examples:

      bushframe fit model_defs/II.yaml --data examples/data/measured_dynamic_stiffness.csv --per-amplitude

      bushframe fit model_defs/IV-1.yaml --data examples/data/measured_dynamic_stiffness.csv --vary k_r,eta_c,mu_c
    """
    from .errors import BushframeError  # noqa: PLC0415
    from .fit import fit, write_fit  # noqa: PLC0415

    from .resources import resolve_data  # noqa: PLC0415

    try:
        found = resolve_data(data)
        say_note(found.note, quiet)
        data = found.path
        opts = DataOptions(columns, sheet, data_amplitude, k0)
        setup = _setup_fit(model_file, data, vary, method, max_nfev, amplitudes, opts, set_, points_per_period,
                           tolerance, max_periods)
        say_note(setup.model.source.note, quiet)
        if not quiet:
            err.print(f"fitting model {setup.model.name} ({model_file}) to {data} ({len(setup.measured)} points), "
                      f"method {setup.method}" + (", per amplitude" if per_amplitude else ""))
        with guard(verbose):
            res = fit(setup.model, setup.measured, vary=setup.free, per_amplitude=per_amplitude, method=setup.method,
                      settings=setup.settings, max_nfev=max_nfev, K0=setup.K0, amplitudes=setup.amplitudes_m,
                      progress=_fit_progress(quiet, verbose))
            with interrupts_deferred():  # the fitted files form one consistent set
                paths = write_fit(res, out_dir, plot=not no_plot)
                paths["html"] = _write_fit_html(paths, out_dir, data)
    except (BushframeError, KeyError) as exc:
        fail(exc)
    except KeyboardInterrupt:
        err.print("interrupted")
        raise typer.Exit(EXIT_INTERRUPT)
    _report_fit(res, paths, quiet, k0_origin(setup.measured, setup.data_options, _fit_k0(res), "k_r of the model"))


def _write_fit_html(paths: dict, out_dir, data) -> Path:
    """OUT/report.html: fit.json's summary and parameters, fit.png embedded, provenance (one self-contained file)."""
    import json  # noqa: PLC0415

    from .output import atomic_write  # noqa: PLC0415
    from .report_html import fit_report_html  # noqa: PLC0415

    target = Path(out_dir) / "report.html"
    record = json.loads(Path(paths["json"]).read_text(encoding="utf-8"))
    atomic_write(target, fit_report_html(record, out_dir, data_file=data))
    return target


def _fit_k0(res) -> float:
    """The K0 [N/m] the fit's RMS errors are normalised by."""
    from .fit import PerAmplitudeFit  # noqa: PLC0415

    return next(iter(res.results.values())).K0 if isinstance(res, PerAmplitudeFit) else res.K0


def study_command(
    data: Path = typer.Option(..., "--data", help="measured dynamic stiffness: a CSV file or an .xlsx workbook "
                                                  "(or the shipped example measured_dynamic_stiffness.csv)"),
    columns: Optional[str] = columns_option(),
    sheet: Optional[str] = sheet_option(),
    data_amplitude: Optional[str] = amplitude_option(),
    k0: Optional[str] = typer.Option(None, "--k0", help="static stiffness K0 that normalises the RMS errors, "
                                                       "e.g. '1200 N/mm' (default: the data file's; the study "
                                                       "needs one)"),
    out_dir: Path = typer.Option(Path("study-out"), "--out", help="output folder (report.md and figures)"),
    quick: bool = typer.Option(False, "--quick", help="fewer frequencies, iterations and time steps (smoke run)"),
    method: Optional[str] = typer.Option(None, help="evaluation of the nonlinear models: hb or rk4gl "
                                                    "(default hb when available)"),
    models: Optional[Path] = typer.Option(None, "--models", help="folder with I.yaml ... IV-2.yaml "
                                                                 "(default: the shipped model_defs)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="on an internal error, print the traceback"),
):
    """Reproduce the paper's model comparison on a data set: Tables 2-4 and Figs. 3-16 in OUT/report.md and
    OUT/report.html (one self-contained page: figures embedded, contents, provenance).

    Example:

      bushframe study --data examples/data/measured_dynamic_stiffness.csv --out study

      bushframe study --data measured_dynamic_stiffness.csv --quick --out study   (the shipped data, any folder)
    """
    from .errors import BushframeError  # noqa: PLC0415
    from .resources import resolve_data  # noqa: PLC0415
    from .study import run_study  # noqa: PLC0415

    def log(msg: str) -> None:
        if not quiet:
            err.print(msg)

    try:
        with guard(verbose):
            found = resolve_data(data)
            say_note(found.note, quiet)
            data = found.path
            measured = load_data(data, DataOptions(columns, sheet, data_amplitude, k0))
            if measured.K0 is not None:
                log(f"RMS errors normalised by {k0_origin(measured, DataOptions(k0=k0), measured.K0, '')}")
            res = run_study(measured, out_dir, quick=quick, method=method, models_dir=models, log=log)
    except (BushframeError, KeyError) as exc:
        fail(exc)
    except KeyboardInterrupt:
        err.print("interrupted")
        raise typer.Exit(EXIT_INTERRUPT)
    log(f"study finished in {res.elapsed_s:.1f} s; wrote {res.report}")


def register(app: typer.Typer) -> None:
    """Add the ``fit`` and ``study`` commands to the bushframe CLI ``app``."""
    app.command("fit")(fit_command)
    app.command("study")(study_command)
