""":func:`run_study`: the study as a sequence of named steps (see :mod:`bushframe.study`)."""
from __future__ import annotations

import time
from pathlib import Path

from ..errors import InputError
from ..fit import default_method, default_settings, hb_available
from ..model import load_model
from ..output import atomic_write
from ..solvers.rk4gl import RK4GLSettings
from . import figures
from .fits import check_iv0, fit_jointly, fit_linear_models, iv1_starts, iv2_start, thin
from .options import MODEL_NAMES, StudyOptions, StudyResult, StudyRun, find_models_dir
from .report import report_text, rms_checks

__all__ = ["run_study"]


def run_study(data, out_dir, *, quick: bool = False, method: str | None = None, models_dir=None,
              options: StudyOptions | None = None, log=None) -> StudyResult:
    """Run the comparison of the paper's models on a measured data set and write ``report.md``.

    Parameters
    ----------
    data : str, Path or MeasuredData
        Measured dynamic stiffness.
    out_dir : str or Path
        Output folder.
    quick : bool
        Smoke run (:meth:`StudyOptions.quick`) unless ``options`` is given.
    method : {"hb", "rk4gl"}, optional
        Evaluation of the nonlinear models; default hb when available, else rk4gl.
    models_dir : path, optional
        Folder with the model files (default: the shipped ``model_defs``).
    options : StudyOptions, optional
    log : callable, optional
        Progress messages.
    """
    t_start = time.perf_counter()
    run = _prepare(data, out_dir, quick, method, models_dir, options, log or (lambda msg: None))
    _linear_models(run)
    _nonlinear_models(run)
    figures.iv1_traces(run)
    figures.iv1_sensitivity(run)
    elapsed = time.perf_counter() - t_start
    checks = rms_checks(run.rms)
    report = run.out / "report.md"
    atomic_write(report, report_text(run, checks, elapsed))
    return StudyResult(report, elapsed, run.rms, checks, run.fits, run.timings, run.figures, run.method, run.cv)


def _prepare(data, out_dir, quick, method, models_dir, options, log) -> StudyRun:
    """Output folder, options, data set, model files and the nonlinear models' method and settings."""
    from ..data import MeasuredData, load_measured  # noqa: PLC0415

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    opts = options or (StudyOptions.quick() if quick else StudyOptions())
    measured = data if isinstance(data, MeasuredData) else load_measured(data)
    if measured.K0 is None:
        raise InputError("the data set gives no static stiffness K0", file=measured.source or None,
                         hint="add '# K0: 1.2e6 N/m' to the CSV or a <stem>.meta.yaml sidecar with K0")
    used = thin(measured, opts.freq_stride)
    mdir = find_models_dir(models_dir)
    models = {n: load_model(mdir / f"{n}.yaml") for n in MODEL_NAMES}
    nl_method = _nonlinear_method(method, models["IV-1"])
    if nl_method == "rk4gl":
        settings = RK4GLSettings(points_per_period=opts.points_per_period, tolerance=opts.tolerance, max_periods=400)
    else:
        settings = default_settings(models["IV-1"], nl_method, opts.fit_options.jacobian != "fd")
    return StudyRun(out=out, opts=opts, quick=quick, measured=measured, data=used, models_dir=mdir, models=models,
                    method=nl_method, settings=settings, log=log)


def _nonlinear_method(method: str | None, iv1) -> str:
    """``method`` (default: IV-1's default), refused unless it is an available hb or rk4gl."""
    nl_method = method or default_method(iv1)
    if nl_method not in ("hb", "rk4gl"):
        raise InputError(f"--method {nl_method!r}: the study evaluates the nonlinear models with hb or rk4gl",
                         file="command line")
    if nl_method == "hb" and not hb_available():
        raise InputError("method 'hb' is not available (bushframe.solvers.hb cannot be imported)",
                         file="command line", hint="use --method rk4gl")
    return nl_method


def _linear_models(run: StudyRun) -> None:
    """Step 1: I and II fitted per amplitude (Tables 2, 3), drawn on a fine frequency grid (Figs. 3-4)."""
    run.log(f"study of {run.measured.source or 'data'}: {len(run.data)} points, amplitudes "
            f"{', '.join(f'{a * 1e3:g}' for a in run.data.amplitudes())} mm; nonlinear models by {run.method}")
    fit_linear_models(run)
    curves_i, curves_ii = figures.linear_fit_curves(run, "I"), figures.linear_fit_curves(run, "II")
    figures.save_spectra(run, 3, "I_II", [("model I [1]", "-", "tab:blue", curves_i),
                                          ("model II", "--", "tab:red", curves_ii)],
                         "the quasi-linear models I and II (fitted per amplitude)")


def _nonlinear_models(run: StudyRun) -> None:
    """Step 2: III; IV-0 with III's parameters; IV-1 from III; IV-2 from IV-1 (Table 4, Figs. 11-16)."""
    fit_jointly(run, "III", run.models["III"])
    K_iv0 = check_iv0(run)
    curves_iii = figures.curve_from_fit(run.fits["III"])
    figures.save_spectra(run, 11, "III_IV-0", [("model III [1]", "-", "tab:blue", curves_iii),
                                               ("model IV-0", "--", "tab:orange",
                                                figures.curve_from_points(run.data, K_iv0))],
                         "models III and IV-0 (III's fitted parameters)")
    fit_jointly(run, "IV-1", run.models["IV-1"], iv1_starts(run))
    figures.save_spectra(run, 13, "III_IV-1", [("model III [1]", "-", "tab:blue", curves_iii),
                                               ("model IV-1", "--", "tab:green",
                                                figures.curve_from_fit(run.fits["IV-1"]))],
                         "models III and IV-1 (fitted jointly)")
    fit_jointly(run, "IV-2", iv2_start(run), start="file")
    figures.save_spectra(run, 15, "III_IV-2", [("model III [1]", "-", "tab:blue", curves_iii),
                                               ("model IV-2", "--", "tab:purple",
                                                figures.curve_from_fit(run.fits["IV-2"]))],
                         "models III and IV-2 (quasi-linear A_x(x_a), fitted jointly)")
