"""The study's figures: spectra (Figs. 3-4, 11-16), model IV-1's time traces and chamber damping
force (Figs. 5, 10) and its parameter sensitivity (Figs. 6-9).

Every figure is written as a PNG into the output folder by :func:`save`.
"""
from __future__ import annotations

import io
import math
import time

import numpy as np

from ..errors import InputError
from ..fit import Evaluator, PerAmplitudeFit
from ..model import Model
from ..solvers import get_solver
from ..solvers.rk4gl import RK4GLSettings, dft_first_harmonic
from .options import StudyRun

__all__ = ["save", "curve_from_fit", "curve_from_points", "save_spectra", "linear_fit_curves", "iv1_traces",
           "iv1_sensitivity"]

#: The two panels of every spectra figure pair: (quantity, caption start).
SPECTRA_QUANTITIES = (("magnitude", "Dynamic stiffness magnitude"), ("phase", "Loss angle"))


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


def save(run: StudyRun, key: str, file_name: str, fig) -> None:
    """Write the matplotlib figure ``fig`` as ``OUT/file_name`` and record it as ``key``."""
    run.save_figure(key, file_name, _png(fig))


# ----------------------------------------------------------------------------- spectra
def curve_from_fit(r) -> dict:
    """amplitude [m] -> (f [Hz], K [N/m] with NaN where not converged) of a fit (or per-amplitude fit)."""
    parts = list(r.results.values()) if isinstance(r, PerAmplitudeFit) else [r]
    out = {}
    for p in parts:
        for a in p.rms:
            sel = np.isclose(p.amplitude_m, a, rtol=1e-9, atol=0)
            o = np.argsort(p.frequency_hz[sel])
            out[a] = (p.frequency_hz[sel][o], np.where(p.converged[sel], p.K_model[sel], np.nan)[o])
    return out


def curve_from_points(data, K) -> dict:
    """amplitude [m] -> (f [Hz], K [N/m]) of values ``K`` at the points of ``data``, by rising frequency."""
    out = {}
    for a in data.amplitudes():
        sel = np.isclose(data.amplitude_pp_m, a, rtol=1e-9, atol=0)
        o = np.argsort(data.frequency_hz[sel])
        out[a] = (data.frequency_hz[sel][o], K[sel][o])
    return out


def linear_fit_curves(run: StudyRun, name: str) -> dict:
    """The per-amplitude fit of linear model ``name`` on a fine frequency grid (200 points, tf)."""
    by_amp = {}
    for a, r in run.fits[name].results.items():
        f = np.linspace(run.data.frequency_hz.min(), run.data.frequency_hz.max(), 200)
        ev = Evaluator(r.model, np.full(f.size, a), f, "tf")
        by_amp[a] = (f, ev.evaluate([{}]).K[0])
    return by_amp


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


def save_spectra(run: StudyRun, first_number: int, stem: str, curves: list, caption: str) -> None:
    """Figs. ``first_number`` (|K|) and ``first_number + 1`` (loss angle): ``figNN_<quantity>_<stem>.png``.

    ``curves`` as in :func:`_spectra_figure`; the titles read "Fig. N. <quantity> of <caption>".
    """
    for offset, (quantity, what) in enumerate(SPECTRA_QUANTITIES):
        num = first_number + offset
        save(run, f"fig{num}", f"fig{num:02d}_{quantity}_{stem}.png",
             _spectra_figure(quantity, run.data, curves, f"Fig. {num}. {what} of {caption}"))


# ----------------------------------------------------------------------------- traces (Figs. 5, 10)
#: Time-trace points: (peak-to-peak amplitude [m], frequency [Hz]); the first is Fig. 5, the others Fig. 10.
TRACE_AMPLITUDES = np.array([2.0e-3] + [1.0e-4] * 3 + [1.0e-3] * 3)
TRACE_FREQUENCIES = np.array([8.0] + [8.0, 16.0, 32.0] * 2)


def _traces(model: Model, amp, freq, n_h: int):
    """Steady-state RK4/GL solution of ``model`` with time traces, at ``n_h`` steps per period."""
    asm = model.assembly()
    amp = np.asarray(amp, float)
    freq = np.asarray(freq, float)
    prep = asm.prepare(model.parameters.evaluate(amp), amp.size)
    solver = get_solver("rk4gl")(RK4GLSettings(points_per_period=n_h, max_periods=400, tolerance=1e-4, traces=True))
    res = solver.solve(asm, prep, freq, amp)
    if not np.all(res.converged):
        bad = [f"{a * 1e3:g} mm {f:g} Hz: {r}" for a, f, r, c in zip(amp, freq, res.message, res.converged) if not c]
        raise InputError(f"time traces of model {model.name} did not reach a steady state: {'; '.join(bad)}",
                         file=model.path)
    return res


def _force_split(model: Model, traces: dict):
    """F_r (rubber path) and F_f (the transformer elements' part) of F_T, shape (B, N) each."""
    roles = {el.name: el.role for el in model.network.elements}
    F_rubber = 0.0
    F_fluid = 0.0
    for name, sign in traces["excitation_contribution"].items():
        part = sign * traces[f"force[{name}]"]
        if roles[name] == "transformer":
            F_fluid = F_fluid + part
        else:
            F_rubber = F_rubber + part
    return F_rubber, F_fluid


def _wall_damping(model: Model):
    """(wall node, [damping element names]) of chamber wall 1: velocity/fractional elements at the wall."""
    net = model.network
    walls = []
    for el in net.elements:
        if el.role == "transformer":
            a, b = el.ports["mechanical"]
            node = a if a != "ground" else b
            if node != net.excitation:
                walls.append(node)
    if not walls:
        raise InputError(f"model {model.name} has no chamber wall (transformer element off the excitation node)",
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


def _forces_figure(traces: dict, F_rubber, F_fluid):
    """Fig. 5: F_r, F_f, F_T and F_T's first harmonic over the steady-state period of trace 0."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    t_ms = (traces["t"][0] - traces["t"][0, 0]) * 1e3
    N = traces["F_T"].shape[1]
    F1 = dft_first_harmonic(traces["F_T"][0:1])[0]
    first_harmonic = traces["F_T"][0].mean() + 2.0 / N * np.real(F1 * np.exp(2j * np.pi * np.arange(N) / N))
    ax.plot(t_ms, F_rubber[0], "-", color="tab:blue", label="F_r (rubber path)")
    ax.plot(t_ms, F_fluid[0], "--", color="tab:red", label="F_f (fluid path)")
    ax.plot(t_ms, traces["F_T"][0], ":", color="k", lw=2, label="F_T(t) response")
    ax.plot(t_ms, first_harmonic, "-", color="tab:green", lw=1, label="F_T(t) sinusoidal fit (first harmonic)")
    ax.set_xlabel("time within the steady-state period [ms]")
    ax.set_ylabel("force [N]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Fig. 5. Forces of model IV-1 (fitted) at 8 Hz, 2.0 mm peak-to-peak")
    fig.tight_layout()
    return fig


def _chamber_damping_figure(traces: dict, wall: str, damping: list):
    """Fig. 10: the damping force of wall 1 against its displacement, traces 1-6 (0.1 and 1.0 mm)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    styles = {8.0: "-", 16.0: ":", 32.0: "--"}
    for j, a in enumerate((1.0e-4, 1.0e-3)):
        for i in range(1, 7):
            if not np.isclose(TRACE_AMPLITUDES[i], a):
                continue
            g = sum(traces[f"force[{n}]"][i] for n in damping)
            y = traces[f"u[{wall}]"][i]
            axes[j].plot(np.append(y, y[0]) * 1e3, np.append(g, g[0]), styles[TRACE_FREQUENCIES[i]], lw=1.5,
                         label=f"f = {TRACE_FREQUENCIES[i]:g} Hz")
        axes[j].set_title(f"({chr(97 + j)}) {a * 1e3:g} mm peak-to-peak excitation")
        axes[j].set_xlabel("wall displacement y1 [mm]")
        axes[j].set_ylabel("chamber damping force g_c [N]")
        axes[j].grid(True, alpha=0.3)
        axes[j].legend(fontsize=8)
    fig.suptitle(f"Fig. 10. Chamber damping force g_c(y, y') = {' + '.join(damping)} of model IV-1 against y1")
    fig.tight_layout()
    return fig


def iv1_traces(run: StudyRun) -> None:
    """Figs. 5 and 10 from time traces of the fitted IV-1 (rk4gl); records :attr:`StudyRun.harmonics`."""
    fitted_iv1 = run.fits["IV-1"].model
    t0 = time.perf_counter()
    run.log("time traces of IV-1 (Figs. 5, 10) ...")
    res = _traces(fitted_iv1, TRACE_AMPLITUDES, TRACE_FREQUENCIES, run.opts.trace_points_per_period)
    traces = res.traces
    F_rubber, F_fluid = _force_split(fitted_iv1, traces)
    save(run, "fig5", "fig05_time_traces_IV-1.png", _forces_figure(traces, F_rubber, F_fluid))
    run.harmonics = res.diagnostics["harmonic_ratio_2_5"][0]
    wall, damping = _wall_damping(fitted_iv1)
    save(run, "fig10", "fig10_chamber_damping_IV-1.png", _chamber_damping_figure(traces, wall, damping))
    run.timings["IV-1 time traces (rk4gl)"] = time.perf_counter() - t0


# ----------------------------------------------------------------------------- sensitivity (Figs. 6-9)
#: Sensitivity figures: (figure number, parameter, low factor, high factor).
SENSITIVITY_CASES = ((6, "eta_c", 0.5, 2.0), (7, "alpha_c", 0.5, 2.0), (8, "mu_c", 0.5, 2.0),
                     (9, "sigma_c", 0.1, 10.0))
#: Amplitudes of the sensitivity figures [m].
SENSITIVITY_AMPLITUDES = [1.0e-4, 2.0e-3]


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


def iv1_sensitivity(run: StudyRun) -> None:
    """Figs. 6-9: the fitted IV-1 with one parameter lowered and raised, one batched evaluation per figure."""
    fitted_iv1 = run.fits["IV-1"].model
    t0 = time.perf_counter()
    freqs = np.asarray(run.opts.sensitivity_freqs, float)
    amps = SENSITIVITY_AMPLITUDES
    settings = run.settings
    if run.method == "hb":   # curves for the eye: K to about 2e-3 (the fitter's iteration resolution) is plenty
        settings = settings.replace(k_tol=max(settings.k_tol, 3e-3), harmonics=min(settings.harmonics, 4))
    evaluator = Evaluator(fitted_iv1, np.repeat(amps, freqs.size), np.tile(freqs, len(amps)), run.method,
                          settings)
    for num, pname, lo_factor, hi_factor in SENSITIVITY_CASES:
        base = float(fitted_iv1.parameters[pname].value)
        lo_value, hi_value = base * lo_factor, base * hi_factor
        hi_label = f"{hi_factor:g} {pname}"
        if pname == "alpha_c" and hi_value > 1.0:
            hi_value = 1.0
            hi_label = f"{pname} = 1 (2 {pname} > 1 is not admissible)"
            run.sensitivity_notes.append(f"Fig. {num}: 2 alpha_c = {2 * base:.3g} > 1, drawn at alpha_c = 1")
        lo_label = f"{pname}/{1 / lo_factor:g}"
        batch = evaluator.evaluate([{}, {pname: lo_value}, {pname: hi_value}])
        K = np.where(batch.ok, batch.K, np.nan).reshape(3, len(amps), freqs.size)
        n_failed = int(np.sum(~batch.ok))
        if n_failed:
            run.sensitivity_notes.append(f"Fig. {num}: {n_failed} point(s) did not converge and are left out")
        save(run, f"fig{num}", f"fig{num:02d}_sensitivity_{pname}.png", _sensitivity_figure(
            freqs, amps, K, [f"baseline {pname} = {base:.4g}", lo_label, hi_label], [":", "-", "--"],
            f"Fig. {num}. Effect of {pname} on model IV-1 (fitted) at 0.1 and 2.0 mm"))
    run.timings[f"IV-1 sensitivity, Figs. 6-9 ({run.method}, 4 batched evaluations)"] = time.perf_counter() - t0
