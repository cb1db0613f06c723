"""Outputs of a comparison: ``ranking.csv``, the figures, ``report.md`` and ``comparison.json``.

``ranking.csv`` has one row per candidate, best first. Its columns:

* ``rank``, ``model``, ``file``, ``method``;
* ``cv_rms_percent``: the mean over the left-out amplitudes of the prediction
  RMS (eq. 13) [%], the ranking key; ``cv_rms_<a>_percent`` per amplitude;
* ``cv_gap_percent``, ``cv_gap_se_percent``: the mean difference to the best
  candidate's prediction RMS, paired by amplitude, and its standard error [%]
  (:func:`cv_gap`);
* ``fit_rms_percent``: RMS of the fit to all amplitudes over every point [%];
  ``fit_rms_<a>_percent`` per amplitude;
* ``n_free``, ``n_points``, ``aic``, ``bic``, ``delta_aic`` (to the lowest),
  see :mod:`bushframe.compare.candidate` for the formulas;
* ``bound_hits``, ``poorly_determined``, ``held``, ``physical_warnings``,
  ``fit_warnings``: ``" | "``-separated texts ("" when none);
* ``elapsed_s``: time of the candidate's tasks (its fit, folds and write-up) [s].
"""
from __future__ import annotations

import csv
import io
import json
import math
import time
from pathlib import Path

import numpy as np

from ..output import atomic_write, jsonable
from ..parameters import amplitude_key
from .driver import Comparison

__all__ = ["cv_gap", "ranking_rows", "ranking_csv_text", "ranking_figure_png", "predictions_figure_png", "report_markdown",
           "write_comparison"]


def _pct(v) -> float | None:
    return None if v is None or not math.isfinite(v) else round(100 * float(v), 4)


def cv_gap(r, best, amplitudes) -> tuple[float | None, float | None]:
    """Mean and standard error of the per-amplitude difference of prediction RMS, ``r`` minus ``best`` [-].

    The differences are paired by left-out amplitude; the standard error is
    their sample standard deviation over ``sqrt(n)``. A gap within about one
    standard error means the data do not tell the two candidates apart.
    """
    d = [r.cv_rms.get(a) - best.cv_rms.get(a) for a in amplitudes
         if r.cv_rms.get(a) is not None and best.cv_rms.get(a) is not None]
    if len(d) < 2 or r.cv_rms_mean is None:
        return None, None
    return float(np.mean(d)), float(np.std(d, ddof=1) / np.sqrt(len(d)))


def ranking_rows(cmp: Comparison) -> list[dict]:
    """One dict per candidate, best first, with the columns of ``ranking.csv``."""
    best_aic = min(r.aic for r in cmp.ranking)
    rows = []
    for i, r in enumerate(cmp.ranking, 1):
        gap, gap_se = cv_gap(r, cmp.ranking[0], cmp.amplitudes)
        row = {"rank": i, "model": r.model, "cv_rms_percent": _pct(r.cv_rms_mean),
               "cv_gap_percent": _pct(gap), "cv_gap_se_percent": _pct(gap_se),
               "fit_rms_percent": _pct(r.fit_rms_all), "n_free": r.n_free, "n_points": r.n_points,
               "aic": round(r.aic, 3), "bic": round(r.bic, 3), "delta_aic": round(r.aic - best_aic, 3)}
        for a in cmp.amplitudes:
            row[f"cv_rms_{amplitude_key(a)}_percent"] = _pct(r.cv_rms.get(a))
        for a in cmp.amplitudes:
            row[f"fit_rms_{amplitude_key(a)}_percent"] = _pct(r.fit_rms.get(a))
        row.update({"bound_hits": " | ".join(r.bound_hits), "poorly_determined": " | ".join(r.poorly_determined),
                    "held": " | ".join(r.held), "physical_warnings": " | ".join(r.warnings),
                    "fit_warnings": " | ".join(r.fit_warnings), "method": r.method, "file": r.path,
                    "elapsed_s": round(r.elapsed_s, 2)})
        rows.append(row)
    return rows


def ranking_csv_text(cmp: Comparison) -> str:
    """``ranking.csv`` as text (empty cells where a number is undefined)."""
    rows = ranking_rows(cmp)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if v is None else v) for k, v in row.items()})
    return buf.getvalue()


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt  # noqa: PLC0415

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def ranking_figure_png(cmp: Comparison) -> bytes:
    """Bar chart: per candidate (best left) the cross-validated RMS beside the fit RMS [%]."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    names = [r.model for r in cmp.ranking]
    cv = [np.nan if r.cv_rms_mean is None else 100 * r.cv_rms_mean for r in cmp.ranking]
    fr = [100 * r.fit_rms_all for r in cmp.ranking]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(1.6 * len(names) + 2.5, 4.2))
    ax.bar(x - 0.2, cv, 0.4, label="cross-validated (mean over left-out amplitudes)", color="tab:blue")
    ax.bar(x + 0.2, fr, 0.4, label="fit to all amplitudes", color="tab:gray")
    for xi, v in zip(x, cv):
        if np.isfinite(v):
            ax.text(xi - 0.2, v, f"{v:.2f}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, [f"{i}. {n}\n({r.n_free} free)" for i, (n, r) in enumerate(zip(names, cmp.ranking), 1)],
                  fontsize=8)
    ax.set_ylabel("RMS error, eq. (13) [%]")
    ax.set_title("Candidates ranked by cross-validated RMS (best left)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


def predictions_figure_png(cmp: Comparison) -> bytes:
    """Measured K against each candidate's prediction of it, fitted without that amplitude: a column per amplitude."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    amps = cmp.amplitudes
    fig, axes = plt.subplots(2, len(amps), figsize=(3.6 * len(amps) + 0.8, 6.4), squeeze=False, sharex=True)
    for c, a in enumerate(amps):
        ax1, ax2 = axes[0, c], axes[1, c]
        for k, r in enumerate(cmp.ranking):
            fold = r.folds.folds.get(a)
            if fold is None:
                continue
            o = np.argsort(fold.frequency_hz)
            f, Km, Kp = fold.frequency_hz[o], fold.K_meas[o], fold.K_pred[o]
            if k == 0:
                ax1.plot(f, np.abs(Km) / 1e3, "x", color="k", ms=4, label="measurement")
                ax2.plot(f, np.degrees(np.angle(Km)), "x", color="k", ms=4)
            rms = fold.prediction_rms
            ax1.plot(f, np.abs(Kp) / 1e3, "-", lw=1.3,
                     label=f"{r.model}" + (f" ({100 * rms:.2f} %)" if rms is not None else ""))
            ax2.plot(f, np.degrees(np.angle(Kp)), "-", lw=1.3)
        ax1.set_title(f"{a * 1e3:g} mm, predicted without it", fontsize=9)
        ax1.set_ylabel("|K| [N/mm]")
        ax2.set_ylabel("loss angle [deg]")
        ax2.set_xlabel("frequency [Hz]")
        for ax in (ax1, ax2):
            ax.grid(True, alpha=0.3)
        ax1.legend(fontsize=7)
    fig.suptitle("Each candidate's prediction of a left-out amplitude (fitted to the others)")
    fig.tight_layout()
    return _png(fig)


def _md_table(rows: list[dict], cols: list[str]) -> str:
    head = "| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n"
    body = "".join("| " + " | ".join("-" if row[c] in (None, "") else str(row[c]) for c in cols) + " |\n"
                   for row in rows)
    return head + body


def _ties(rows: list[dict]) -> str:
    """A sentence naming the candidates whose gap to the best is within one standard error ("" if none)."""
    tied = [r["model"] for r in rows[1:] if r["cv_gap_percent"] is not None and r["cv_gap_se_percent"] is not None
            and r["cv_gap_percent"] <= r["cv_gap_se_percent"]]
    if not tied:
        return ""
    return (f" Within one standard error of it (the amplitudes do not tell them apart): {', '.join(tied)}; "
            "prefer the one with fewer free parameters or the physics you can defend.")


def report_markdown(cmp: Comparison, command: str = "", plot: bool = True) -> str:
    """``report.md``: the ranking, per-amplitude errors and every candidate's warnings."""
    rows = ranking_rows(cmp)
    best = cmp.ranking[0]
    amp_cols = [f"cv_rms_{amplitude_key(a)}_percent" for a in cmp.amplitudes]
    out = [f"# Comparison of {len(rows)} candidate models\n\n",
           f"Data: `{cmp.data_source}` ({', '.join(f'{a * 1e3:g}' for a in cmp.amplitudes)} mm), "
           f"K0 = {cmp.K0:.6g} N/m. " + (f"Command: `{command}`. " if command else ""),
           f"Ran {cmp.backend.get('backend')} (jobs {cmp.backend.get('jobs')}) in {cmp.elapsed_s:.1f} s.\n\n",
           f"**{best.model}** predicts a left-out amplitude best: mean cross-validated RMS "
           f"{_pct(best.cv_rms_mean)} % (fit RMS {_pct(best.fit_rms_all)} %, {best.n_free} free parameters)."
           + _ties(rows) + "\n\n",
           "The ranking key `cv_rms_percent` is the mean over the amplitudes of the RMS error (eq. 13) of a fit to "
           "the other amplitudes predicting that one; `fit_rms_percent` is the fit to all amplitudes. "
           "`aic` = m ln(RSS/m) + 2k over the m = 2 x points real residuals (K_model - K_meas)/K0 with k free "
           "parameters (lower is better; only differences count).\n\n",
           "## Ranking\n\n",
           _md_table(rows, ["rank", "model", "cv_rms_percent", "cv_gap_percent", "cv_gap_se_percent",
                            "fit_rms_percent", "n_free", "aic", "delta_aic"]),
           "\n![ranking](ranking.png)\n\n" if plot else "\n",
           "## Prediction RMS per left-out amplitude [%]\n\n",
           _md_table(rows, ["model"] + amp_cols),
           "\n![predictions](predictions.png)\n\n" if plot else "\n",
           "## Candidates\n\n"]
    for r in cmp.ranking:
        out.append(f"### {r.model}\n\n`{r.path}`, {r.method}, {r.n_free} free parameters, {r.elapsed_s:.1f} s; "
                   f"[fitted.yaml]({r.model}/fitted.yaml), [fit.json]({r.model}/fit.json).\n\n")
        for title, items in (("Parameters on a bound", r.bound_hits), ("Poorly determined", r.poorly_determined),
                             ("Held by the fit", r.held), ("Physical warnings", r.warnings),
                             ("Fit warnings", r.fit_warnings)):
            if items:
                out.append(f"{title}:\n\n" + "".join(f"- {t}\n" for t in items) + "\n")
        if not any((r.bound_hits, r.poorly_determined, r.held, r.warnings, r.fit_warnings)):
            out.append("No bound hits, weak combinations or warnings.\n\n")
    return "".join(out)


def write_comparison(cmp: Comparison, out_dir, *, plot: bool = True, command: str = "") -> dict[str, Path]:
    """Write ``ranking.csv``, ``comparison.json``, ``report.md``, ``report.html`` (one self-contained page, the
    figures embedded) and, with ``plot``, ``ranking.png`` and ``predictions.png``."""
    from .. import __version__  # noqa: PLC0415
    from ..report_html import study_report_html  # noqa: PLC0415

    out = Path(out_dir)
    paths = {"csv": out / "ranking.csv", "json": out / "comparison.json", "md": out / "report.md"}
    atomic_write(paths["csv"], ranking_csv_text(cmp))
    rec = {"bushframe_version": __version__, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": command,
           "data": cmp.data_source, "K0_n_per_m": cmp.K0, "amplitudes_pp_mm": [a * 1e3 for a in cmp.amplitudes],
           "backend": cmp.backend, "elapsed_s": cmp.elapsed_s,
           "cv_implementation": sorted({r.cv_implementation for r in cmp.ranking}),
           "aic_formula": "m ln(RSS/m) + 2k; m = 2 x points (real and imaginary residuals / K0), k = free parameters",
           "ranking": ranking_rows(cmp)}
    atomic_write(paths["json"], json.dumps(jsonable(rec), indent=1, allow_nan=False) + "\n")
    if plot:
        paths["ranking_png"] = out / "ranking.png"
        atomic_write(paths["ranking_png"], ranking_figure_png(cmp))
        paths["predictions_png"] = out / "predictions.png"
        atomic_write(paths["predictions_png"], predictions_figure_png(cmp))
    markdown = report_markdown(cmp, command, plot)
    atomic_write(paths["md"], markdown)
    paths["html"] = out / "report.html"
    data_file = Path(cmp.data_source) if cmp.data_source and Path(cmp.data_source).is_file() else None
    atomic_write(paths["html"], study_report_html(markdown, out, data_file, "bushframe compare"))
    return paths
