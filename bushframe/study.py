"""``bushframe study``: the paper's model comparison (sections 4-7) on a measured data set.

Steps (each reuses :mod:`bushframe.fit`):

1. Quasi-linear models I and II fitted per amplitude (tf): Table 2 (model II
   parameters normalised by their 0.1 mm values), Table 3 (RMS error, eq. 13)
   and Figs. 3-4.
2. Nonlinear models fitted jointly to all amplitudes: III; IV-0 evaluated with
   III's parameters (verification of the equivalent spring, Figs. 11-12);
   IV-1 started from III's values (Figs. 13-14); IV-2 started from IV-1's
   values with a free ``A_x(x_a)`` table (Figs. 15-16); Table 4.
3. Model IV-1 (fitted): time traces at 8 Hz, 2.0 mm (Fig. 5), sensitivity of
   ``|K|`` and the loss angle to ``eta_c``, ``alpha_c``, ``mu_c`` (x1/2, x2) and
   ``sigma_c`` (x1/10, x10) at 0.1 and 2.0 mm (Figs. 6-9, one batched
   evaluation per figure), and the chamber damping force ``g_c`` of wall 1
   against its displacement at 8, 16, 32 Hz, 0.1 and 1.0 mm (Fig. 10).

Everything goes to ``OUT/report.md`` with PNG figures next to it and the
individual fits (``fit.json``, fitted model files, ``fit.png``) in
``OUT/fits/<model>/``.

Gauge. The dynamic stiffness of the linear models I and II does not change
under ``A_x^2 -> l A_x^2`` with ``C -> l C`` (I) or ``k_c, eta_c -> k_c/l,
eta_c/l`` (II) and ``I_i, R_i -> I_i/l, R_i/l``: one combination is not
identifiable from K alone (the fitter reports it). The study therefore holds
``I_i`` at its model-file value in the per-amplitude fits of I and II (as
``A_c`` is held), so that Table 2 shows identifiable quantities.
"""
from __future__ import annotations

import io
import math
import os
import platform
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import InputError
from .fit import (Evaluator, FitResult, PerAmplitudeFit, default_method, default_settings, fit,
                  hb_available, rms_by_amplitude, write_fit)
from .model import Model, load_model
from .output import atomic_write
from .parameters import amplitude_key
from .solvers.rk4gl import RK4GLSettings, dft_first_harmonic, solve_rk4gl

__all__ = ["StudyOptions", "StudyResult", "run_study", "find_models_dir", "MODEL_NAMES"]

MODEL_NAMES = ("I", "II", "III", "IV-0", "IV-1", "IV-2")

#: Parameter order of the paper's Table 2.
TABLE2_ORDER = ("A_x", "k_c", "eta_c", "alpha_c", "k_r", "eta_r", "alpha_r", "I_i", "R_i", "A_c")
#: Units shown in Table 2.
TABLE2_UNITS = {"A_x": "m^2", "k_c": "N/m", "eta_c": "N s^a/m", "alpha_c": "-", "k_r": "N/m",
                "eta_r": "N s^a/m", "alpha_r": "-", "I_i": "kg/m^4", "R_i": "N s/m^5", "A_c": "m^2"}


@dataclass
class StudyOptions:
    """Sizes of the study (``quick()`` gives a smoke-test run).

    Attributes
    ----------
    freq_stride : int
        Use every ``freq_stride``-th measured frequency per amplitude [-].
    linear_max_nfev, nonlinear_max_nfev : int or None
        Residual evaluations per fit (None: the fitter's default).
    points_per_period, tolerance : int, float
        RK4/GL settings of the nonlinear fits and sensitivity sweeps (rk4gl only).
    trace_points_per_period : int
        ``N_h`` of the time traces (Figs. 5, 10).
    sensitivity_freqs : ndarray
        Frequencies of Figs. 6-9 [Hz].
    hold_linear : tuple of str
        Parameters held in the per-amplitude fits of I and II (see the module docstring).
    nonlinear_vary : dict of str to list, optional
        Free parameters per nonlinear model (default: the model files' ``vary`` flags).
    final_jacobian : {"central", "last"}
        Jacobian of the uncertainty analysis of the nonlinear fits (see :func:`bushframe.fit.fit`).
    """

    freq_stride: int = 1
    linear_max_nfev: int | None = None
    nonlinear_max_nfev: int | None = 100
    points_per_period: int = 64
    tolerance: float = 1e-5
    trace_points_per_period: int = 256
    sensitivity_freqs: np.ndarray = field(default_factory=lambda: np.arange(1.0, 51.0))
    hold_linear: tuple = ("I_i",)
    nonlinear_vary: dict | None = None
    final_jacobian: str = "central"

    @classmethod
    def quick(cls) -> "StudyOptions":
        """Every 5th frequency, 3 nonlinear residual evaluations, coarse time steps."""
        return cls(freq_stride=5, linear_max_nfev=200, nonlinear_max_nfev=3, points_per_period=32,
                   tolerance=1e-4, trace_points_per_period=64,
                   sensitivity_freqs=np.array([2.0, 8.0, 12.0, 16.0, 25.0, 40.0]), final_jacobian="last")


@dataclass
class StudyResult:
    """What :func:`run_study` produced.

    Attributes
    ----------
    report : Path
        ``report.md``.
    elapsed_s : float
        Wall time of the whole study up to writing the report [s] (the figure in report.md).
    rms : dict of str to dict
        Model name -> amplitude [m] -> RMS error (eq. 13) [-].
    checks : dict of str to bool
        ``II < I``, ``IV-1 < III``, ``IV-2 <= IV-1`` at every amplitude.
    fits : dict
        Model name -> FitResult or PerAmplitudeFit.
    timings : dict of str to float
        Wall time per step [s].
    figures : dict of str to Path
    """

    report: Path
    elapsed_s: float
    rms: dict
    checks: dict
    fits: dict
    timings: dict
    figures: dict
    method: str


def find_models_dir(models_dir: str | Path | None = None) -> Path:
    """Folder holding the model files I.yaml ... IV-2.yaml (default: the shipped ``model_defs``)."""
    cands = [Path(models_dir)] if models_dir else [Path(__file__).resolve().parent / "model_defs",
                                                    Path(__file__).resolve().parents[1] / "model_defs",
                                                    Path.cwd() / "model_defs"]
    for c in cands:
        if all((c / f"{n}.yaml").is_file() for n in MODEL_NAMES):
            return c
    missing = [n for n in MODEL_NAMES if not (cands[0] / f"{n}.yaml").is_file()]
    raise InputError(f"no model files {', '.join(m + '.yaml' for m in missing)} in {cands[0]}",
                     file=str(cands[0]), hint="give --models DIR with I.yaml, II.yaml, III.yaml, IV-0.yaml, "
                                               "IV-1.yaml and IV-2.yaml")


def _thin(data, stride: int):
    """Every ``stride``-th frequency of each amplitude."""
    if stride <= 1:
        return data
    keep = np.zeros(len(data), dtype=bool)
    for a in data.amplitudes():
        idx = np.flatnonzero(np.isclose(data.amplitude_pp_m, a, rtol=1e-9, atol=0))
        idx = idx[np.argsort(data.frequency_hz[idx])]
        keep[idx[::stride]] = True
    return replace(data, amplitude_pp_m=data.amplitude_pp_m[keep], frequency_hz=data.frequency_hz[keep],
                   K=data.K[keep])


def _free_without(model: Model, held) -> list[str]:
    return [e.key for e in model.parameters.entries() if e.vary and e.name not in held]


def _shared_values(src: Model, dst: Model) -> dict[str, float]:
    """Scalar values of ``src`` for the parameters ``dst`` also has (by name)."""
    out = {}
    for name, p in src.parameters.items():
        if name in dst.parameters and not p.is_table and not dst.parameters[name].is_table:
            out[name] = float(p.value)
    return out


def _best_per_amplitude(model: Model, data, vary, max_nfev, log) -> PerAmplitudeFit:
    """Per-amplitude fits, each started from the model file and from the previous amplitude's solution."""
    t0 = time.perf_counter()
    results = {}
    prev: FitResult | None = None
    for a in data.amplitudes():
        da = data.at_amplitude(a)
        cands = [fit(model, da, vary=vary, method="tf", max_nfev=max_nfev)]
        if prev is not None:
            start = model.with_values(prev.values, origin="previous amplitude")
            cands.append(fit(start, da, vary=vary, method="tf", max_nfev=max_nfev))
        best = min(cands, key=lambda r: r.cost)
        best.start_model = model
        results[float(a)] = best
        prev = best
        log(f"  {model.name} at {a * 1e3:g} mm: RMS {100 * best.rms[float(a)]:.2f} % "
            f"({best.iterations} iterations)")
    return PerAmplitudeFit(results, time.perf_counter() - t0)


# ----------------------------------------------------------------------------- figures
def _plt():
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def _png(fig) -> bytes:
    plt = _plt()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _curve_from_fit(r) -> dict:
    """amplitude [m] -> (f [Hz], K [N/m] with NaN where not converged) of a fit (or per-amplitude fit)."""
    parts = list(r.results.values()) if isinstance(r, PerAmplitudeFit) else [r]
    out = {}
    for p in parts:
        for a in p.rms:
            sel = np.isclose(p.amplitude_m, a, rtol=1e-9, atol=0)
            o = np.argsort(p.frequency_hz[sel])
            out[a] = (p.frequency_hz[sel][o], np.where(p.converged[sel], p.K_model[sel], np.nan)[o])
    return out


def _spectra_figure(quantity: str, data, curves: list, title: str):
    """One panel per amplitude of |K| [N/mm] (``quantity='magnitude'``) or loss angle [deg].

    ``curves``: list of (label, style, colour, {amplitude: (f, K)}).
    """
    plt = _plt()
    amps = list(data.amplitudes())
    n = len(amps)
    ncol = 2 if n > 1 else 1
    nrow = int(math.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(6.0 * ncol, 3.6 * nrow), squeeze=False)
    conv = (lambda K: np.abs(K) / 1e3) if quantity == "magnitude" else (lambda K: np.degrees(np.angle(K)))
    for i, a in enumerate(amps):
        ax = axes[i // ncol, i % ncol]
        d = data.at_amplitude(a)
        ax.plot(d.frequency_hz, conv(d.K), "x", color="k", ms=4, label="measurement")
        for label, style, colour, by_amp in curves:
            hit = [k for k in by_amp if np.isclose(k, a, rtol=1e-9, atol=0)]
            if not hit:
                continue
            f, K = by_amp[hit[0]]
            ax.plot(f, conv(K), style, color=colour, lw=1.5, label=label)
        ax.set_title(f"({chr(97 + i)}) {a * 1e3:g} mm peak-to-peak")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("|K| [N/mm]" if quantity == "magnitude" else "loss angle [deg]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    for j in range(n, nrow * ncol):
        axes[j // ncol, j % ncol].axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _sensitivity_figure(freqs, amps, K, labels, styles, title):
    """Figs. 6-9: (a, b) |K| at the two amplitudes, (c, d) loss angle; K shape (sets, amps, freqs)."""
    plt = _plt()
    fig, axes = plt.subplots(2, len(amps), figsize=(5.6 * len(amps), 7.0), squeeze=False)
    colours = ["k", "tab:blue", "tab:red"]
    for j, a in enumerate(amps):
        for s in range(K.shape[0]):
            Ks = K[s, j]
            axes[0, j].plot(freqs, np.abs(Ks) / 1e3, styles[s], color=colours[s % 3], lw=1.5, label=labels[s])
            axes[1, j].plot(freqs, np.degrees(np.angle(Ks)), styles[s], color=colours[s % 3], lw=1.5,
                            label=labels[s])
        axes[0, j].set_title(f"({chr(97 + j)}) |K| at {a * 1e3:g} mm")
        axes[1, j].set_title(f"({chr(97 + len(amps) + j)}) loss angle at {a * 1e3:g} mm")
        axes[0, j].set_ylabel("|K| [N/mm]")
        axes[1, j].set_ylabel("loss angle [deg]")
        for ax in axes[:, j]:
            ax.set_xlabel("frequency [Hz]")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------- traces (Figs. 5, 10)
def _traces(model: Model, amp, freq, n_h: int) -> dict:
    asm = model.assembly()
    amp = np.asarray(amp, float)
    freq = np.asarray(freq, float)
    prep = asm.prepare(model.parameters.evaluate(amp), amp.size)
    st = RK4GLSettings(points_per_period=n_h, max_periods=400, tolerance=1e-4, traces=True)
    res = solve_rk4gl(asm, prep, freq, amp, st)
    if not np.all(res.converged):
        bad = [f"{a * 1e3:g} mm {f:g} Hz: {r}" for a, f, r, c in zip(amp, freq, res.reason, res.converged) if not c]
        raise InputError(f"time traces of model {model.name} did not reach a steady state: {'; '.join(bad)}",
                         file=model.path)
    return {"res": res, "tr": res.traces}


def _force_split(model: Model, tr: dict):
    """F_r (rubber path) and F_f (pumping-area part) of F_T, shape (B, N) each."""
    types = {el.name: el.type_name for el in model.network.elements}
    Fr = 0.0
    Ff = 0.0
    for name, sign in tr["excitation_contribution"].items():
        part = sign * tr[f"force[{name}]"]
        if types[name] == "pumping_area":
            Ff = Ff + part
        else:
            Fr = Fr + part
    return Fr, Ff


def _wall_damping(model: Model):
    """(wall node, [damping element names]) of chamber wall 1: velocity/fractional elements at the wall."""
    net = model.network
    walls = []
    for el in net.elements:
        if el.type_name == "pumping_area":
            a, b = el.ports["mechanical"]
            node = a if a != "ground" else b
            if node != net.excitation:
                walls.append(node)
    if not walls:
        raise InputError(f"model {model.name} has no chamber wall (pumping_area off the excitation node)",
                         file=model.path)
    wall = sorted(walls)[0]
    names = []
    for el in net.elements:
        if el.role != "mechanical" or wall not in el.ports.get("between", ()):
            continue
        deps = type(el.element).depends_on
        if "v" in deps or "d" in deps:
            names.append(el.name)
    return wall, names


# ----------------------------------------------------------------------------- the study
def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.2f} %"


def _fmt(v) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.4g}"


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
    from .data import MeasuredData, load_measured  # noqa: PLC0415

    T0 = time.perf_counter()
    log = log or (lambda msg: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    opts = options or (StudyOptions.quick() if quick else StudyOptions())
    measured = data if isinstance(data, MeasuredData) else load_measured(data)
    if measured.K0 is None:
        raise InputError("the data set gives no static stiffness K0", file=measured.source or None,
                         hint="add '# K0: 1.2e6 N/m' to the CSV or a <stem>.meta.yaml sidecar with K0")
    dset = _thin(measured, opts.freq_stride)
    amps_all = list(dset.amplitudes())
    mdir = find_models_dir(models_dir)
    models = {n: load_model(mdir / f"{n}.yaml") for n in MODEL_NAMES}
    nl_method = method or default_method(models["IV-1"])
    if nl_method not in ("hb", "rk4gl"):
        raise InputError(f"--method {nl_method!r}: the study evaluates the nonlinear models with hb or rk4gl",
                         file="command line")
    if nl_method == "hb" and not hb_available():
        raise InputError("method 'hb' is not available (bushframe.solvers.hb cannot be imported)",
                         file="command line", hint="use --method rk4gl")
    if nl_method == "rk4gl":
        settings = RK4GLSettings(points_per_period=opts.points_per_period, tolerance=opts.tolerance, max_periods=400)
    else:
        settings = default_settings(models["IV-1"], nl_method)
    timings: dict[str, float] = {}
    fits: dict[str, object] = {}
    figures: dict[str, Path] = {}
    rms: dict[str, dict] = {}
    K0 = float(measured.K0)

    def fig(key: str, name: str, figure) -> None:
        p = out / name
        atomic_write(p, _png(figure))
        figures[key] = p

    # ---------------------------------------------------------------- 1. quasi-linear I, II
    t = time.perf_counter()
    log(f"study of {measured.source or 'data'}: {len(dset)} points, amplitudes "
        f"{', '.join(f'{a * 1e3:g}' for a in amps_all)} mm; nonlinear models by {nl_method}")
    for n in ("I", "II"):
        vary = _free_without(models[n], opts.hold_linear)
        fits[n] = _best_per_amplitude(models[n], dset, vary, opts.linear_max_nfev, log)
        write_fit(fits[n], out / "fits" / n)
        rms[n] = fits[n].rms
    timings["I, II (per amplitude, tf)"] = time.perf_counter() - t
    # linear models drawn on a fine frequency grid
    fine = {}
    for n in ("I", "II"):
        by_amp = {}
        for a, r in fits[n].results.items():
            f = np.linspace(dset.frequency_hz.min(), dset.frequency_hz.max(), 200)
            ev = Evaluator(r.model, np.full(f.size, a), f, "tf")
            by_amp[a] = (f, ev.evaluate([{}]).K[0])
        fine[n] = by_amp
    for q, num, what in (("magnitude", 3, "Dynamic stiffness magnitude"), ("phase", 4, "Loss angle")):
        fig(f"fig{num}", f"fig{num:02d}_{q}_I_II.png", _spectra_figure(
            q, dset, [("model I [1]", "-", "tab:blue", fine["I"]), ("model II", "--", "tab:red", fine["II"])],
            f"Fig. {num}. {what} of the quasi-linear models I and II (fitted per amplitude)"))

    # ---------------------------------------------------------------- 2. nonlinear III, IV-0, IV-1, IV-2
    nl_vary = opts.nonlinear_vary or {}

    def nl_fit(name, model):
        t1 = time.perf_counter()
        log(f"fitting {name} jointly ({nl_method}) ...")
        best = [None]

        def progress(e):
            """The best cost so far, once per LM iteration (at each Jacobian)."""
            if e.get("event") == "residual":
                best[0] = e["cost"] if best[0] is None else min(best[0], e["cost"])
            elif e.get("event") == "jacobian" and best[0] is not None:
                log(f"  {name}: iteration {e['njev']}, best cost {best[0]:.5g}")

        r = fit(model, dset, vary=nl_vary.get(name), method=nl_method, settings=settings,
                max_nfev=opts.nonlinear_max_nfev, final_jacobian=opts.final_jacobian, progress=progress)
        r.start_model = models[name]
        write_fit(r, out / "fits" / name)
        timings[f"{name} (joint fit, {nl_method})"] = time.perf_counter() - t1
        log(f"  {name}: RMS " + ", ".join(f"{amplitude_key(a)} {_pct(v)}" for a, v in r.rms.items())
            + f" ({r.iterations} iterations, {r.elapsed_s:.1f} s)")
        return r

    fits["III"] = nl_fit("III", models["III"])
    rms["III"] = fits["III"].rms
    # IV-0 with III's parameters: a verification, no fit
    t = time.perf_counter()
    iv0 = models["IV-0"].with_values(_shared_values(fits["III"].model, models["IV-0"]), origin="model III fit")
    ev0 = Evaluator(iv0, dset.amplitude_pp_m, dset.frequency_hz, nl_method, settings)
    b0 = ev0.evaluate([{}])
    K_iv0 = np.where(b0.ok[0], b0.K[0], np.nan)
    rms["IV-0"] = rms_by_amplitude(dset.amplitude_pp_m, b0.K[0], dset.K, K0, b0.ok[0])
    r3 = fits["III"]
    both = b0.ok[0] & r3.converged
    iv0_dev = float(np.max(np.abs(b0.K[0][both] - r3.K_model[both]) / np.abs(r3.K_model[both]))) if both.any() else None
    timings["IV-0 (III parameters)"] = time.perf_counter() - t
    iv0_curve = {}
    for a in amps_all:
        sel = np.isclose(dset.amplitude_pp_m, a, rtol=1e-9, atol=0)
        o = np.argsort(dset.frequency_hz[sel])
        iv0_curve[a] = (dset.frequency_hz[sel][o], K_iv0[sel][o])
    c3 = _curve_from_fit(fits["III"])
    for q, num, what in (("magnitude", 11, "Dynamic stiffness magnitude"), ("phase", 12, "Loss angle")):
        fig(f"fig{num}", f"fig{num:02d}_{q}_III_IV-0.png", _spectra_figure(
            q, dset, [("model III [1]", "-", "tab:blue", c3), ("model IV-0", "--", "tab:orange", iv0_curve)],
            f"Fig. {num}. {what} of models III and IV-0 (III's fitted parameters)"))

    start1 = models["IV-1"].with_values(_shared_values(fits["III"].model, models["IV-1"]) if _in_bounds(
        fits["III"].model, models["IV-1"]) else {}, origin="model III fit")
    fits["IV-1"] = nl_fit("IV-1", start1)
    rms["IV-1"] = fits["IV-1"].rms
    c41 = _curve_from_fit(fits["IV-1"])
    for q, num, what in (("magnitude", 13, "Dynamic stiffness magnitude"), ("phase", 14, "Loss angle")):
        fig(f"fig{num}", f"fig{num:02d}_{q}_III_IV-1.png", _spectra_figure(
            q, dset, [("model III [1]", "-", "tab:blue", c3), ("model IV-1", "--", "tab:green", c41)],
            f"Fig. {num}. {what} of models III and IV-1 (fitted jointly)"))

    vals2 = _shared_values(fits["IV-1"].model, models["IV-2"])
    ax = fits["IV-1"].model.parameters["A_x"]
    if models["IV-2"].parameters["A_x"].is_table and not ax.is_table:
        for a in models["IV-2"].parameters["A_x"].table_amplitudes:
            vals2[f"A_x@{amplitude_key(a)}"] = float(ax.value)
    start2 = models["IV-2"].with_values(vals2, origin="model IV-1 fit")
    fits["IV-2"] = nl_fit("IV-2", start2)
    rms["IV-2"] = fits["IV-2"].rms
    c42 = _curve_from_fit(fits["IV-2"])
    for q, num, what in (("magnitude", 15, "Dynamic stiffness magnitude"), ("phase", 16, "Loss angle")):
        fig(f"fig{num}", f"fig{num:02d}_{q}_III_IV-2.png", _spectra_figure(
            q, dset, [("model III [1]", "-", "tab:blue", c3), ("model IV-2", "--", "tab:purple", c42)],
            f"Fig. {num}. {what} of models III and IV-2 (quasi-linear A_x(x_a), fitted jointly)"))

    # ---------------------------------------------------------------- 3. IV-1 traces and sensitivity
    m41 = fits["IV-1"].model
    t = time.perf_counter()
    log("time traces of IV-1 (Figs. 5, 10) ...")
    tr_amp = np.array([2.0e-3] + [1.0e-4] * 3 + [1.0e-3] * 3)
    tr_freq = np.array([8.0] + [8.0, 16.0, 32.0] * 2)
    T = _traces(m41, tr_amp, tr_freq, opts.trace_points_per_period)
    tr = T["tr"]
    Fr, Ff = _force_split(m41, tr)
    plt = _plt()
    f5, ax5 = plt.subplots(figsize=(7.5, 4.6))
    tt = (tr["t"][0] - tr["t"][0, 0]) * 1e3
    N = tr["F_T"].shape[1]
    F1 = dft_first_harmonic(tr["F_T"][0:1])[0]
    fitT = tr["F_T"][0].mean() + 2.0 / N * np.real(F1 * np.exp(2j * np.pi * np.arange(N) / N))
    ax5.plot(tt, Fr[0], "-", color="tab:blue", label="F_r (rubber path)")
    ax5.plot(tt, Ff[0], "--", color="tab:red", label="F_f (fluid path)")
    ax5.plot(tt, tr["F_T"][0], ":", color="k", lw=2, label="F_T(t) response")
    ax5.plot(tt, fitT, "-", color="tab:green", lw=1, label="F_T(t) sinusoidal fit (first harmonic)")
    ax5.set_xlabel("time within the steady-state period [ms]")
    ax5.set_ylabel("force [N]")
    ax5.grid(True, alpha=0.3)
    ax5.legend(fontsize=8)
    ax5.set_title("Fig. 5. Forces of model IV-1 (fitted) at 8 Hz, 2.0 mm peak-to-peak")
    f5.tight_layout()
    fig("fig5", "fig05_time_traces_IV-1.png", f5)
    harm = T["res"].harmonics[0]
    wall, damp = _wall_damping(m41)
    f10, ax10 = plt.subplots(1, 2, figsize=(11, 4.4))
    styles10 = {8.0: "-", 16.0: ":", 32.0: "--"}
    for j, a in enumerate((1.0e-4, 1.0e-3)):
        for i in range(1, 7):
            if not np.isclose(tr_amp[i], a):
                continue
            g = sum(tr[f"force[{n}]"][i] for n in damp)
            y = tr[f"u[{wall}]"][i]
            ax10[j].plot(np.append(y, y[0]) * 1e3, np.append(g, g[0]), styles10[tr_freq[i]], lw=1.5,
                         label=f"f = {tr_freq[i]:g} Hz")
        ax10[j].set_title(f"({chr(97 + j)}) {a * 1e3:g} mm peak-to-peak excitation")
        ax10[j].set_xlabel("wall displacement y1 [mm]")
        ax10[j].set_ylabel("chamber damping force g_c [N]")
        ax10[j].grid(True, alpha=0.3)
        ax10[j].legend(fontsize=8)
    f10.suptitle(f"Fig. 10. Chamber damping force g_c(y, y') = {' + '.join(damp)} of model IV-1 against y1")
    f10.tight_layout()
    fig("fig10", "fig10_chamber_damping_IV-1.png", f10)
    timings["IV-1 time traces (rk4gl)"] = time.perf_counter() - t

    t = time.perf_counter()
    sens_amps = [1.0e-4, 2.0e-3]
    sf = np.asarray(opts.sensitivity_freqs, float)
    A = np.repeat(sens_amps, sf.size)
    Fq = np.tile(sf, len(sens_amps))
    evs = Evaluator(m41, A, Fq, nl_method, settings)
    sens_notes = []
    for num, pname, lo_f, hi_f in ((6, "eta_c", 0.5, 2.0), (7, "alpha_c", 0.5, 2.0), (8, "mu_c", 0.5, 2.0),
                                   (9, "sigma_c", 0.1, 10.0)):
        base = float(m41.parameters[pname].value)
        lo_v, hi_v = base * lo_f, base * hi_f
        hi_lab = f"{hi_f:g} {pname}"
        if pname == "alpha_c" and hi_v > 1.0:
            hi_v = 1.0
            hi_lab = f"{pname} = 1 (2 {pname} > 1 is not admissible)"
            sens_notes.append(f"Fig. {num}: 2 alpha_c = {2 * base:.3g} > 1, drawn at alpha_c = 1")
        lo_lab = f"{pname}/{1 / lo_f:g}"
        b = evs.evaluate([{}, {pname: lo_v}, {pname: hi_v}])
        K = np.where(b.ok, b.K, np.nan).reshape(3, len(sens_amps), sf.size)
        nbad = int(np.sum(~b.ok))
        if nbad:
            sens_notes.append(f"Fig. {num}: {nbad} point(s) did not converge and are left out")
        fig(f"fig{num}", f"fig{num:02d}_sensitivity_{pname}.png", _sensitivity_figure(
            sf, sens_amps, K, [f"baseline {pname} = {base:.4g}", lo_lab, hi_lab], [":", "-", "--"],
            f"Fig. {num}. Effect of {pname} on model IV-1 (fitted) at 0.1 and 2.0 mm"))
    timings[f"IV-1 sensitivity, Figs. 6-9 ({nl_method}, 4 batched evaluations)"] = time.perf_counter() - t

    # ---------------------------------------------------------------- report
    elapsed = time.perf_counter() - T0
    checks = {
        "II < I at every amplitude": _all_less(rms["II"], rms["I"], strict=True),
        "IV-1 < III at every amplitude": _all_less(rms["IV-1"], rms["III"], strict=True),
        "IV-2 <= IV-1 at every amplitude": _all_less(rms["IV-2"], rms["IV-1"], strict=False),
    }
    report = out / "report.md"
    text = _report_text(measured, dset, opts, quick, nl_method, fits, rms, checks, timings, figures, iv0_dev,
                        harm, sens_notes, elapsed, mdir, out)
    atomic_write(report, text)
    return StudyResult(report, elapsed, rms, checks, fits, timings, figures, nl_method)


def _in_bounds(src: Model, dst: Model) -> bool:
    for k, v in _shared_values(src, dst).items():
        p = dst.parameters[k]
        if (p.min is not None and v < p.min) or (p.max is not None and v > p.max):
            return False
    return True


def _all_less(a: dict, b: dict, strict: bool) -> bool:
    ok = True
    for k, va in a.items():
        vb = b.get(k)
        if va is None or vb is None:
            return False
        ok &= (va < vb) if strict else (va <= vb * (1 + 1e-9))
    return bool(ok)


def _report_text(measured, dset, opts, quick, nl_method, fits, rms, checks, timings, figures, iv0_dev, harm,
                 sens_notes, elapsed, mdir, out) -> str:
    amps = list(dset.amplitudes())
    head = " | ".join(f"{a * 1e3:g} mm" for a in amps)
    sep = "|".join(["---"] * (len(amps) + 1))
    L = []
    L.append("# bushframe study: comparison of the paper's bushing models\n")
    L.append(f"Data: `{measured.source}` ({len(measured)} points; {len(dset)} used"
             + (f", every {opts.freq_stride}th frequency" if opts.freq_stride > 1 else "") + f"), "
             f"K0 = {measured.K0:.6g} N/m. Models from `{mdir}`.")
    L.append(f"Nonlinear models evaluated by **{nl_method}**"
             + (f" (N_h = {opts.points_per_period}, steady-state tolerance {opts.tolerance:g})"
                if nl_method == "rk4gl" else "") + "; linear models by their transfer function (tf).")
    if quick:
        L.append("\n**Quick mode**: fewer frequencies, iterations and time steps; the numbers are a smoke "
                 "test, not results.")
    L.append(f"\n**Whole study run time: {elapsed:.1f} s** on {platform.machine()} "
             f"({os.cpu_count()} CPUs), Python {platform.python_version()}.\n")
    L.append("RMS error, eq. (13): `eps = sqrt(mean_f |K_model(f) - K_meas(f)|^2) / K0` per amplitude.\n")

    # Table 2
    L.append("## Table 2. Amplitude sensitivity of the parameters of quasi-linear model II\n")
    f2 = fits["II"]
    ref_a = amps[0]
    L.append(f"Each parameter normalised by its value at {ref_a * 1e3:g} mm (fit per amplitude); "
             f"absolute values at {ref_a * 1e3:g} mm in the last column.\n")
    L.append(f"| parameter | {head} | value at {ref_a * 1e3:g} mm |")
    L.append(f"|{sep}|---|")
    for pname in TABLE2_ORDER:
        if pname not in f2.results[ref_a].model.parameters:
            continue
        ref = float(f2.results[ref_a].model.parameters[pname].value)
        free = pname in f2.results[ref_a].parameters
        cells = []
        for a in amps:
            v = float(f2.results[a].model.parameters[pname].value)
            cells.append(f"{v / ref:.2f}" if ref else "-")
        tag = "" if free else " (held)"
        L.append(f"| {pname} [{TABLE2_UNITS.get(pname, '')}]{tag} | " + " | ".join(cells) + f" | {ref:.4g} |")
    L.append("\nHeld: A_c (only k_c/A_c^2 and eta_c/A_c^2 are identifiable) and I_i: the stiffness of models "
             "I and II is unchanged by A_x^2 -> l A_x^2, k_c, eta_c (I: 1/C), I_i, R_i -> /l, which the "
             "fitter reports as a non-identifiable combination when I_i is free.")
    for a in amps:
        for c in f2.results[a].non_identifiable:
            L.append(f"- {a * 1e3:g} mm: {c['text']}")
    # Table 3
    L.append("\n## Table 3. RMS error of the quasi-linear models (fitted per amplitude)\n")
    L.append(f"| model | {head} | mean |")
    L.append(f"|{sep}|---|")
    for n, lab in (("I", "Model I"), ("II", "Model II")):
        vals = [rms[n].get(a) for a in amps]
        L.append(f"| {lab} | " + " | ".join(_pct(v) for v in vals) + f" | {_pct(_mean(vals))} |")
    mI, mII = _mean([rms["I"].get(a) for a in amps]), _mean([rms["II"].get(a) for a in amps])
    if mI and mII:
        L.append(f"\nModel II reduces the mean RMS error of model I by {100 * (1 - mII / mI):.0f} %.")
    L.append("\n![Fig. 3](" + figures["fig3"].name + ")\n\n![Fig. 4](" + figures["fig4"].name + ")\n")
    # Table 4
    L.append("## Table 4. RMS error of the nonlinear models (one parameter set for all amplitudes)\n")
    L.append(f"| model | {head} | mean |")
    L.append(f"|{sep}|---|")
    for n, lab in (("III", "Model III"), ("IV-1", "Model IV-1"), ("IV-2", "Model IV-2"),
                   ("IV-0", "Model IV-0 (III's parameters, verification)")):
        vals = [rms[n].get(a) for a in amps]
        L.append(f"| {lab} | " + " | ".join(_pct(v) for v in vals) + f" | {_pct(_mean(vals))} |")
    m3, m41 = _mean([rms["III"].get(a) for a in amps]), _mean([rms["IV-1"].get(a) for a in amps])
    if m3 and m41:
        L.append(f"\nModel IV-1 reduces the mean RMS error of model III by {100 * (1 - m41 / m3):.0f} %.")
    if iv0_dev is not None:
        L.append(f"IV-0 with III's parameters differs from III by at most {100 * iv0_dev:.3g} % in |K - K_III|/|K_III| "
                 f"(the equivalent nonlinear spring reproduces the cubic compliance).")
    L.append("\nLowest absolute chamber pressure over the period (fitted models; p0 = rest pressure). Below the "
             "vapour pressure (2.3 kPa) a real bushing cavitates, which the models do not describe:\n")
    L.append(f"| model | {head} |")
    L.append(f"|{sep}|")
    for n in ("III", "IV-1", "IV-2"):
        pm = fits[n].min_pressure_by_amplitude()
        L.append(f"| {n} | " + " | ".join("-" if pm.get(a) is None else f"{pm[a] / 1e3:.1f} kPa" for a in amps) + " |")
    L.append("\n### Checks\n")
    for k, v in checks.items():
        L.append(f"- {k}: **{'yes' if v else 'no'}**")
    for num in (11, 12, 13, 14, 15, 16):
        L.append(f"\n![Fig. {num}]({figures[f'fig{num}'].name})")
    # fitted parameters
    L.append("\n## Fitted parameters (SI)\n")
    for n in ("III", "IV-1", "IV-2"):
        r = fits[n]
        L.append(f"### Model {n} ({r.method}; {r.message}; {r.iterations} iterations, {r.nfev} evaluations, "
                 f"{r.n_model_evals} parameter sets, {r.elapsed_s:.1f} s)\n")
        L.append("| parameter | start | fitted | std. error | note |")
        L.append("|---|---|---|---|---|")
        for k, p in r.parameters.items():
            note = []
            if p.at_bound:
                note.append(f"on {p.at_bound} bound")
            if not p.identifiable:
                note.append("not identifiable")
            L.append(f"| {k} | {p.start:.4g} | {p.value:.5g} | {_fmt(p.stderr)} | {', '.join(note)} |")
        for c in r.non_identifiable:
            L.append(f"- {c['text']}")
        if r.notes:
            L.append("")
            L.extend(f"- {s}" for s in r.notes)
        L.append("")
    L.append("### Models I and II per amplitude\n")
    for n in ("I", "II"):
        f = fits[n]
        keys = list(next(iter(f.results.values())).parameters)
        L.append(f"| model {n} | " + " | ".join(f"{a * 1e3:g} mm" for a in f.results) + " |")
        L.append("|" + "|".join(["---"] * (len(f.results) + 1)) + "|")
        for k in keys:
            L.append(f"| {k} | " + " | ".join(
                f"{r.parameters[k].value:.4g} ± {_fmt(r.parameters[k].stderr)}" if k in r.parameters else "-"
                for r in f.results.values()) + " |")
        L.append("")
    # IV-1 figures
    L.append("## Model IV-1: time traces, sensitivity, chamber damping\n")
    L.append(f"![Fig. 5]({figures['fig5'].name})\n")
    if harm is not None and np.all(np.isfinite(harm)):
        L.append("Harmonic content of F_T at 8 Hz, 2.0 mm: |F_k|/|F_1| for k = 2..5 = "
                 + ", ".join(f"{h:.3g}" for h in harm) + ".\n")
    for num in (6, 7, 8, 9):
        L.append(f"![Fig. {num}]({figures[f'fig{num}'].name})\n")
    L.extend(f"- {s}" for s in sens_notes)
    L.append(f"\n![Fig. 10]({figures['fig10'].name})\n")
    # timings
    L.append("## Run time\n")
    L.append("| step | wall time [s] |")
    L.append("|---|---|")
    for k, v in timings.items():
        L.append(f"| {k} | {v:.1f} |")
    L.append(f"| **whole study** | **{elapsed:.1f}** |")
    L.append("\nIndividual fits (fit.json with standard errors and correlations, fitted model files, fit.png) "
             "are in `fits/<model>/`.\n")
    return "\n".join(L) + "\n"


def _mean(vals):
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else None
