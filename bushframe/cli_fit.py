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


def _settings(model, method, points_per_period, tolerance, max_periods, sensitivities: bool = True):
    """The fitter's settings for ``method`` with the RK4/GL flags applied (refused for other solvers)."""
    from .errors import InputError  # noqa: PLC0415
    from .fit import default_settings  # noqa: PLC0415

    st = default_settings(model, method, sensitivities)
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
               tolerance, max_periods, sensitivities: bool = True) -> _FitSetup:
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
    settings = _settings(model, meth, points_per_period, tolerance, max_periods, sensitivities)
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


def _report_one(r, head: str) -> None:
    """The stop reason, RMS table, static stiffness, parameters, held combinations and warnings of one fit."""
    from .parameters import amplitude_key  # noqa: PLC0415

    err.print(f"{head}{r.message} after {r.iterations} iterations, {r.nfev} evaluations "
              f"({r.n_model_evals} parameter sets), {r.elapsed_s:.2f} s")
    err.print(f"{head}RMS error (eq. 13, K0 = {r.K0:.6g} N/m from the {r.K0_source}):")
    err.print(f"{head}  | " + " | ".join(f"{amplitude_key(k):>7s}" for k in r.rms) + " |")
    err.print(f"{head}  | " + " | ".join(f"{100 * v:6.2f}%" if v is not None else "      -" for v in r.rms.values())
              + " |")
    if r.static is not None:
        st = r.static
        rel = st["relative_error"]
        err.print(f"{head}static stiffness (datum at 0 Hz, weight {st['weight_points']:g} points, from the "
                  f"{st['source']}): measured {st['K0_measured_n_per_m']:.6g} N/m, model K(0) "
                  + (f"{st['K0_model_n_per_m']:.6g} N/m ({100 * rel:+.2f} %)" if rel is not None else "-"))
    for k, p in r.parameters.items():
        se = (" (held)" if p.held else f" +- {p.stderr:.3g}" if p.stderr is not None else " (not identifiable)")
        flag = f" [on {p.at_bound} bound]" if p.at_bound else ""
        err.print(f"{head}  {k} = {p.value:.6g}{se}{flag}")
    for pr in r.priors:
        err.print(f"{head}  prior: {pr['text']}")
    for note in r.held.values():
        err.print(f"{head}  held: {note}")
    for c in r.non_identifiable:
        if not any(k in r.held for k in c["combination"]):
            err.print(f"{head}  note: {c['text']}")
    for n in r.notes:
        if n.startswith("K0 ="):
            err.print(f"{head}  note: {n}")
    for w in r.warnings:
        err.print(f"{head}warning: {w}")


def _report_fit(res, paths: dict, quiet: bool, k0_text: str, cv=None) -> None:
    """Per fit: the stop reason, RMS errors (and the K0 that normalises them) and parameters; the files written;
    exit 3 unless every fit succeeded."""
    from .fit import PerAmplitudeFit  # noqa: PLC0415
    from .parameters import amplitude_key  # noqa: PLC0415

    parts = res.results.items() if isinstance(res, PerAmplitudeFit) else [(None, res)]
    if not quiet:
        err.print(f"RMS errors normalised by {k0_text}")
        for a, r in parts:
            _report_one(r, f"[{amplitude_key(a)}] " if a is not None else "")
        if cv is not None:
            for line in cv.table():
                err.print(line)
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
    k0: Optional[str] = k0_option("else the start model's K(0)"),
    set_: List[str] = typer.Option([], "--set", help="NAME=VALUE start-value override, repeatable"),
    points_per_period: Optional[int] = typer.Option(None, "--points-per-period",
                                                    help="RK4/GL steps per period N_h (fit default 64)"),
    tolerance: Optional[float] = typer.Option(None, help="RK4/GL steady-state tolerance (fit default 1e-5)"),
    max_periods: Optional[int] = typer.Option(None, "--max-periods", help="RK4/GL periods at most"),
    static: Optional[bool] = typer.Option(None, "--static/--no-static",
                                          help="use the measured static stiffness K0 as a datum at 0 Hz (default: "
                                               "in joint fits, not per amplitude); --no-static: it only normalises "
                                               "the error"),
    static_weight: Optional[float] = typer.Option(None, "--static-weight",
                                                  help="how many measured points K0 counts as (default: the "
                                                       "points of one amplitude)"),
    start: str = typer.Option("auto", "--start", help="auto, file, staged or multistart: where the fit starts "
                                                      "(auto: staged small-signal start and multi-start where the "
                                                      "solver has sensitivities)"),
    starts: Optional[int] = typer.Option(None, "--starts", help="starts of the multi-start (default 4)"),
    prior: List[str] = typer.Option([], "--prior", help="NAME=VALUE+-SD prior on a free parameter, repeatable, "
                                                        "e.g. 'k_r=1200 N/mm+-10%'"),
    report_only: bool = typer.Option(False, "--report-only", help="only report combinations the data cannot "
                                                                   "determine (default: hold one parameter of each)"),
    jacobian: str = typer.Option("auto", "--jacobian", help="auto (solver sensitivities where available) or fd "
                                                            "(finite differences)"),
    cross_validate: bool = typer.Option(False, "--cross-validate", help="also fit on all amplitudes but one and "
                                                                        "predict the one left out, for each "
                                                                        "amplitude (fit.json, console, cv.png)"),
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
    from .resources import resolve_data  # noqa: PLC0415

    try:
        found = resolve_data(data)
        say_note(found.note, quiet)
        data = found.path
        data_opts = DataOptions(columns, sheet, data_amplitude, k0)
        setup = _setup_fit(model_file, data, vary, method, max_nfev, amplitudes, data_opts, set_, points_per_period,
                           tolerance, max_periods, sensitivities=jacobian != "fd")
        say_note(setup.model.source.note, quiet)
        fit_opts = _fit_options(setup.model, static, static_weight, start, starts, prior, report_only, jacobian)
        if cross_validate and per_amplitude:
            from .errors import InputError  # noqa: PLC0415

            raise InputError("--cross-validate needs a joint fit (one parameter set for all amplitudes)",
                             file="command line", hint="drop --per-amplitude")
        if not quiet:
            err.print(f"fitting model {setup.model.name} ({model_file}) to {data} ({len(setup.measured)} points), "
                      f"method {setup.method}" + (", per amplitude" if per_amplitude else ""))
        res, cv, paths = _fit_and_write(setup, fit_opts, max_nfev, per_amplitude, cross_validate, out_dir, no_plot,
                                        data, quiet, verbose)
    except (BushframeError, KeyError) as exc:
        fail(exc)
    except KeyboardInterrupt:
        err.print("interrupted")
        raise typer.Exit(EXIT_INTERRUPT)
    first = next(iter(res.results.values())) if hasattr(res, "results") else res
    _report_fit(res, paths, quiet, k0_origin(setup.measured, setup.data_options, first.K0, f"the {first.K0_source}"), cv)


def _fit_and_write(setup: _FitSetup, fit_opts, max_nfev, per_amplitude: bool, cross_validate: bool, out_dir,
                   no_plot: bool, data, quiet: bool, verbose: bool):
    """Run the fit (and the cross-validation when asked) and write its files; (result, cross-validation, paths)."""
    from .fit import fit, write_fit  # noqa: PLC0415

    cv = None
    log = (lambda msg: None) if quiet else err.print
    kwargs = dict(vary=setup.free, method=setup.method, settings=setup.settings, max_nfev=max_nfev, K0=setup.K0,
                  options=fit_opts)
    with guard(verbose):
        t0 = time.perf_counter()
        res = fit(setup.model, setup.measured, per_amplitude=per_amplitude, amplitudes=setup.amplitudes_m,
                  progress=_fit_progress(quiet, verbose), log=log, **kwargs)
        if cross_validate:
            cv = _cross_validation(setup, res, kwargs, log)
        with interrupts_deferred():  # the fitted files form one consistent set
            paths = write_fit(res, out_dir, plot=not no_plot, cross_validation=cv)
            paths["html"] = _write_fit_html(paths, out_dir, data)
        if not quiet:
            err.print(f"fit finished in {time.perf_counter() - t0:.1f} s")
    return res, cv, paths


def _write_fit_html(paths: dict, out_dir, data) -> Path:
    """OUT/report.html: fit.json's summary and parameters, fit.png embedded, provenance (one self-contained file)."""
    import json  # noqa: PLC0415

    from .output import atomic_write  # noqa: PLC0415
    from .report_html import fit_report_html  # noqa: PLC0415

    target = Path(out_dir) / "report.html"
    record = json.loads(Path(paths["json"]).read_text(encoding="utf-8"))
    atomic_write(target, fit_report_html(record, out_dir, data_file=data))
    return target


def _fit_options(model, static, static_weight, start, starts, prior, report_only, jacobian):
    """The :class:`FitOptions` of the fit flags (bad values: InputError naming the flag)."""
    from .errors import InputError  # noqa: PLC0415
    from .fit import FitOptions, parse_prior  # noqa: PLC0415

    checks = {"--start": (start, ("auto", "file", "staged", "multistart")), "--jacobian": (jacobian, ("auto", "fd"))}
    for flag, (v, allowed) in checks.items():
        if v not in allowed:
            raise InputError(f"{flag} {v!r} is unknown", file="command line", hint=f"choose {', '.join(allowed)}")
    if starts is not None and starts < 1:
        raise InputError(f"--starts {starts}: must be at least 1", file="command line")
    if static_weight is not None and not static_weight > 0:
        raise InputError(f"--static-weight {static_weight}: must be positive", file="command line")
    return FitOptions(static=static, static_weight=static_weight, start=start, n_starts=starts,
                      priors=[parse_prior(p, model) for p in prior],
                      identifiability="report" if report_only else "freeze", jacobian=jacobian)


def _cross_validation(setup, res, kwargs, log):
    """Leave-one-amplitude-out cross-validation of the joint fit ``res`` on the fitted amplitudes."""
    from dataclasses import replace  # noqa: PLC0415

    import numpy as np  # noqa: PLC0415

    from .fit import cross_validate  # noqa: PLC0415

    data = setup.measured
    if setup.amplitudes_m is not None:
        keep = np.zeros(len(data), dtype=bool)
        for a in setup.amplitudes_m:
            keep |= np.isclose(data.amplitude_pp_m, a, rtol=1e-6, atol=0)
        data = replace(data, amplitude_pp_m=data.amplitude_pp_m[keep], frequency_hz=data.frequency_hz[keep],
                       K=data.K[keep])
    log("cross-validation across amplitudes ...")
    return cross_validate(setup.model, data, full_fit=res, log=log, **kwargs)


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
