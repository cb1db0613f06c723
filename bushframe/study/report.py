"""``OUT/report.md``: one function per section, each returning its lines.

The sections follow the paper: the header (data, method, run time), Table 2
(model II's parameters per amplitude), Table 3 (RMS error of I and II),
Table 4 (RMS error of III, IV-1, IV-2 and the IV-0 check, with the lowest
chamber pressures and the checks), the fitted parameters, model IV-1's
figures and the run time per step.
"""
from __future__ import annotations

import os
import platform

import numpy as np

from .fits import pct
from .options import TABLE2_ORDER, TABLE2_UNITS, StudyRun

__all__ = ["report_text", "rms_checks"]


def _fmt(v) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.4g}"


def _mean(vals):
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else None


def _all_less(a: dict, b: dict, strict: bool) -> bool:
    ok = True
    for k, va in a.items():
        vb = b.get(k)
        if va is None or vb is None:
            return False
        ok &= (va < vb) if strict else (va <= vb * (1 + 1e-9))
    return bool(ok)


def rms_checks(rms: dict) -> dict[str, bool]:
    """The paper's orderings of the RMS errors, each at every amplitude."""
    return {
        "II < I at every amplitude": _all_less(rms["II"], rms["I"], strict=True),
        "IV-1 < III at every amplitude": _all_less(rms["IV-1"], rms["III"], strict=True),
        "IV-2 <= IV-1 at every amplitude": _all_less(rms["IV-2"], rms["IV-1"], strict=False),
    }


def _amplitude_columns(amps) -> tuple[str, str]:
    """Header cells (``0.1 mm | 0.5 mm ...``) and the separator row of a table with one column per amplitude."""
    head = " | ".join(f"{a * 1e3:g} mm" for a in amps)
    sep = "|".join(["---"] * (len(amps) + 1))
    return head, sep


def _rms_row(label: str, rms_by_amp: dict, amps) -> str:
    vals = [rms_by_amp.get(a) for a in amps]
    return f"| {label} | " + " | ".join(pct(v) for v in vals) + f" | {pct(_mean(vals))} |"


def _header(run: StudyRun, elapsed: float) -> list[str]:
    opts, measured = run.opts, run.measured
    L = ["# bushframe study: comparison of the paper's bushing models\n"]
    L.append(f"Data: `{measured.source}` ({len(measured)} points; {len(run.data)} used"
             + (f", every {opts.freq_stride}th frequency" if opts.freq_stride > 1 else "") + f"), "
             f"K0 = {measured.K0:.6g} N/m. Models from `{run.models_dir}`.")
    L.append(f"Nonlinear models evaluated by **{run.method}**"
             + (f" (N_h = {opts.points_per_period}, steady-state tolerance {opts.tolerance:g})"
                if run.method == "rk4gl" else "") + "; linear models by their transfer function (tf).")
    if run.quick:
        L.append("\n**Quick mode**: fewer frequencies, iterations and time steps; the numbers are a smoke "
                 "test, not results.")
    L.append(f"\n**Whole study run time: {elapsed:.1f} s** on {platform.machine()} "
             f"({os.cpu_count()} CPUs), Python {platform.python_version()}.\n")
    L.append("RMS error, eq. (13): `eps = sqrt(mean_f |K_model(f) - K_meas(f)|^2) / K0` per amplitude.\n")
    return L


def _table2(run: StudyRun, amps) -> list[str]:
    """Model II's parameters per amplitude, normalised by their values at the first amplitude."""
    head, sep = _amplitude_columns(amps)
    fit_ii = run.fits["II"]
    ref_a = amps[0]
    ref_model = fit_ii.results[ref_a].model
    L = ["## Table 2. Amplitude sensitivity of the parameters of quasi-linear model II\n"]
    L.append(f"Each parameter normalised by its value at {ref_a * 1e3:g} mm (fit per amplitude); "
             f"absolute values at {ref_a * 1e3:g} mm in the last column.\n")
    L.append(f"| parameter | {head} | value at {ref_a * 1e3:g} mm |")
    L.append(f"|{sep}|---|")
    for pname in TABLE2_ORDER:
        if pname not in ref_model.parameters:
            continue
        ref = float(ref_model.parameters[pname].value)
        free = pname in fit_ii.results[ref_a].parameters
        cells = []
        for a in amps:
            v = float(fit_ii.results[a].model.parameters[pname].value)
            cells.append(f"{v / ref:.2f}" if ref else "-")
        tag = "" if free else " (held)"
        L.append(f"| {pname} [{TABLE2_UNITS.get(pname, '')}]{tag} | " + " | ".join(cells) + f" | {ref:.4g} |")
    L.append("\nHeld: A_c (only k_c/A_c^2 and eta_c/A_c^2 are identifiable) and I_i: the stiffness of models "
             "I and II is unchanged by A_x^2 -> l A_x^2, k_c, eta_c (I: 1/C), I_i, R_i -> /l, which the "
             "fitter reports as a non-identifiable combination when I_i is free.")
    for a in amps:
        for c in fit_ii.results[a].non_identifiable:
            L.append(f"- {a * 1e3:g} mm: {c['text']}")
    return L


def _table3(run: StudyRun, amps) -> list[str]:
    """RMS error of the quasi-linear models I and II, with Figs. 3-4."""
    head, sep = _amplitude_columns(amps)
    rms = run.rms
    L = ["\n## Table 3. RMS error of the quasi-linear models (fitted per amplitude)\n"]
    L.append(f"| model | {head} | mean |")
    L.append(f"|{sep}|---|")
    for name, label in (("I", "Model I"), ("II", "Model II")):
        L.append(_rms_row(label, rms[name], amps))
    mean_i, mean_ii = _mean([rms["I"].get(a) for a in amps]), _mean([rms["II"].get(a) for a in amps])
    if mean_i and mean_ii:
        L.append(f"\nModel II reduces the mean RMS error of model I by {100 * (1 - mean_ii / mean_i):.0f} %.")
    L.append("\n![Fig. 3](" + run.figures["fig3"].name + ")\n\n![Fig. 4](" + run.figures["fig4"].name + ")\n")
    return L


def _table4(run: StudyRun, amps) -> list[str]:
    """RMS error of the nonlinear models and of the IV-0 check."""
    head, sep = _amplitude_columns(amps)
    rms = run.rms
    L = ["## Table 4. RMS error of the nonlinear models (one parameter set for all amplitudes)\n"]
    L.append(f"| model | {head} | mean |")
    L.append(f"|{sep}|---|")
    for name, label in (("III", "Model III"), ("IV-1", "Model IV-1"), ("IV-2", "Model IV-2"),
                        ("IV-0", "Model IV-0 (III's parameters, verification)")):
        L.append(_rms_row(label, rms[name], amps))
    mean_iii, mean_iv1 = _mean([rms["III"].get(a) for a in amps]), _mean([rms["IV-1"].get(a) for a in amps])
    if mean_iii and mean_iv1:
        L.append(f"\nModel IV-1 reduces the mean RMS error of model III by {100 * (1 - mean_iv1 / mean_iii):.0f} %.")
    if run.iv0_deviation is not None:
        L.append(f"IV-0 with III's parameters differs from III by at most {100 * run.iv0_deviation:.3g} % in "
                 f"|K - K_III|/|K_III| (the equivalent nonlinear spring reproduces the cubic compliance).")
    return L


def _cross_validation(run: StudyRun, amps) -> list[str]:
    """Beside Table 4: each amplitude predicted by a fit to the other amplitudes (III, IV-1, IV-2)."""
    if not run.cv:
        return []
    head, sep = _amplitude_columns(amps)
    L = ["\n### Cross-validation across amplitudes\n",
         "Prediction RMS error (eq. 13) at each amplitude of a fit to the *other* amplitudes (leave one "
         "amplitude out; each fold starts from the fit to all amplitudes, a table entry at the left-out "
         "amplitude is interpolated from the fold's fitted entries). Close to the row above (fitted with that "
         "amplitude) means the model's amplitude sensitivity is physics; much larger means curve fitting.\n"]
    L.append(f"| model | {head} | mean |")
    L.append(f"|{sep}|---|")
    for name in ("III", "IV-1", "IV-2"):
        cv = run.cv.get(name)
        if cv is None:
            continue
        L.append(_rms_row(f"{name}, fitted with the amplitude", run.rms[name], amps))
        L.append(_rms_row(f"{name}, predicted without it", cv.prediction_rms, amps))
    return L


def _static_and_held(run: StudyRun) -> list[str]:
    """The static stiffness datum and the parameters held per nonlinear fit."""
    L = ["\n### Static stiffness and held parameters of the joint fits\n",
         f"The measured static stiffness K0 = {run.K0:.6g} N/m is a datum at 0 Hz of every fit (weight: the points "
         "of one amplitude); the model's K(0) comes from its transfer function at 0 Hz.\n",
         "| model | K(0) fitted [N/m] | vs K0 | held (the data cannot determine them) |", "|---|---|---|---|"]
    for name in ("III", "IV-1", "IV-2"):
        r = run.fits.get(name)
        if r is None:
            continue
        st = r.static or {}
        k = st.get("K0_model_n_per_m")
        rel = st.get("relative_error")
        L.append(f"| {name} | {_fmt(k)} | {'-' if rel is None else f'{100 * rel:+.2f} %'} | "
                 f"{', '.join(r.held) or '-'} |")
    return L


def _min_pressure(run: StudyRun, amps) -> list[str]:
    """Lowest absolute chamber pressure of the fitted nonlinear models per amplitude."""
    head, sep = _amplitude_columns(amps)
    L = ["\nLowest absolute chamber pressure over the period (fitted models; p0 = rest pressure). Below the "
         "vapour pressure (2.3 kPa) a real bushing cavitates, which the models do not describe:\n"]
    L.append(f"| model | {head} |")
    L.append(f"|{sep}|")
    for name in ("III", "IV-1", "IV-2"):
        pm = run.fits[name].min_pressure_by_amplitude()
        L.append(f"| {name} | " + " | ".join("-" if pm.get(a) is None else f"{pm[a] / 1e3:.1f} kPa" for a in amps)
                 + " |")
    return L


def _checks(run: StudyRun, checks: dict) -> list[str]:
    """The checks, then Figs. 11-16."""
    L = ["\n### Checks\n"]
    for k, v in checks.items():
        L.append(f"- {k}: **{'yes' if v else 'no'}**")
    for num in (11, 12, 13, 14, 15, 16):
        L.append(f"\n![Fig. {num}]({run.figures[f'fig{num}'].name})")
    return L


def _joint_fit_parameters(run: StudyRun) -> list[str]:
    """Start, fitted value and standard error of every free parameter of III, IV-1, IV-2."""
    L = ["\n## Fitted parameters (SI)\n"]
    for name in ("III", "IV-1", "IV-2"):
        r = run.fits[name]
        L.append(f"### Model {name} ({r.method}; {r.message}; {r.iterations} iterations, {r.nfev} evaluations, "
                 f"{r.n_model_evals} parameter sets, {r.elapsed_s:.1f} s)\n")
        L.append("| parameter | start | fitted | std. error | note |")
        L.append("|---|---|---|---|---|")
        for k, p in r.parameters.items():
            note = []
            if p.at_bound:
                note.append(f"on {p.at_bound} bound")
            if p.held:
                note.append("held (weak combination)")
            elif not p.identifiable:
                note.append("not identifiable")
            L.append(f"| {k} | {p.start:.4g} | {p.value:.5g} | {_fmt(p.stderr)} | {', '.join(note)} |")
        for c in r.non_identifiable:
            L.append(f"- {c['text']}")
        for w in r.warnings:
            L.append(f"- **warning**: {w}")
        if r.notes:
            L.append("")
            L.extend(f"- {s}" for s in r.notes)
        L.append("")
    return L


def _per_amplitude_parameters(run: StudyRun) -> list[str]:
    """Fitted value and standard error of the free parameters of I and II at each amplitude."""
    L = ["### Models I and II per amplitude\n"]
    for name in ("I", "II"):
        per_amp = run.fits[name]
        keys = list(next(iter(per_amp.results.values())).parameters)
        L.append(f"| model {name} | " + " | ".join(f"{a * 1e3:g} mm" for a in per_amp.results) + " |")
        L.append("|" + "|".join(["---"] * (len(per_amp.results) + 1)) + "|")
        for k in keys:
            L.append(f"| {k} | " + " | ".join(
                f"{r.parameters[k].value:.4g} ± {_fmt(r.parameters[k].stderr)}" if k in r.parameters else "-"
                for r in per_amp.results.values()) + " |")
        L.append("")
    return L


def _iv1_figures(run: StudyRun) -> list[str]:
    """Figs. 5-10 of model IV-1 with the harmonic content of F_T and the sensitivity notes."""
    L = ["## Model IV-1: time traces, sensitivity, chamber damping\n"]
    L.append(f"![Fig. 5]({run.figures['fig5'].name})\n")
    harmonics = run.harmonics
    if harmonics is not None and np.all(np.isfinite(harmonics)):
        L.append("Harmonic content of F_T at 8 Hz, 2.0 mm: |F_k|/|F_1| for k = 2..5 = "
                 + ", ".join(f"{h:.3g}" for h in harmonics) + ".\n")
    for num in (6, 7, 8, 9):
        L.append(f"![Fig. {num}]({run.figures[f'fig{num}'].name})\n")
    L.extend(f"- {s}" for s in run.sensitivity_notes)
    L.append(f"\n![Fig. 10]({run.figures['fig10'].name})\n")
    return L


def _run_time(run: StudyRun, elapsed: float) -> list[str]:
    L = ["## Run time\n"]
    L.append("| step | wall time [s] |")
    L.append("|---|---|")
    for k, v in run.timings.items():
        L.append(f"| {k} | {v:.1f} |")
    L.append(f"| **whole study** | **{elapsed:.1f}** |")
    L.append("\nIndividual fits (fit.json with standard errors and correlations, fitted model files, fit.png) "
             "are in `fits/<model>/`.\n")
    return L


def report_text(run: StudyRun, checks: dict, elapsed: float) -> str:
    """The whole ``report.md`` of a finished study (``elapsed``: its wall time so far [s])."""
    amps = list(run.data.amplitudes())
    sections = (_header(run, elapsed), _table2(run, amps), _table3(run, amps), _table4(run, amps),
                _cross_validation(run, amps), _static_and_held(run), _min_pressure(run, amps), _checks(run, checks),
                _joint_fit_parameters(run),
                _per_amplitude_parameters(run), _iv1_figures(run), _run_time(run, elapsed))
    return "\n".join(line for lines in sections for line in lines) + "\n"
