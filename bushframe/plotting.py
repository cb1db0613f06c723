"""Plots of dynamic stiffness spectra (matplotlib's object API and its Agg canvas, no pyplot).

matplotlib is imported when a figure is drawn, not with this module: a
command that writes no plot does not pay for it, and pyplot (with its
backend machinery) is never loaded.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import dataclass

import numpy as np

__all__ = ["stiffness_figure", "stiffness_figure_png", "stiffness_axes", "fill_stiffness_figure", "figure_png", "Curves",
           "load_curves", "thd_of", "THD_PANEL_MIN"]

#: figure size [in] and the margins of the two stacked axes (fixed: no layout pass at draw time)
_FIGSIZE = (7.5, 7.0)
_MARGINS = {"left": 0.105, "right": 0.975, "bottom": 0.075, "top": 0.955, "hspace": 0.07}
#: with a THD panel: three stacked axes
_FIGSIZE_THD = (7.5, 9.0)
_MARGINS_THD = {"left": 0.105, "right": 0.975, "bottom": 0.06, "top": 0.965, "hspace": 0.07}
#: THD [%] above which a result gets a THD panel: below it the harmonics are rounding noise (a linear model)
THD_PANEL_MIN = 1e-3


def thd_of(res) -> np.ndarray | None:
    """THD of F_T per row [%] of a sweep result or curves (NaN where none), or None without harmonics."""
    thd = getattr(res, "thd_percent", None)
    if thd is None and hasattr(res, "diagnostics"):
        from .harmonics import distortion  # noqa: PLC0415

        dist = distortion(res)
        thd = None if dist is None else dist["thd_percent"]
    if thd is None:
        return None
    thd = np.asarray(thd, dtype=float)
    return thd if np.nanmax(np.where(np.isfinite(thd), thd, -1.0)) > THD_PANEL_MIN else None


def stiffness_figure(res, data=None, title: str | None = None):
    """Magnitude [N/mm], loss angle [deg] and (nonlinear results) THD [%] against frequency [Hz], per amplitude.

    The THD panel (:mod:`bushframe.harmonics`: harmonics 2 to 5 of F_T) is
    drawn when the result has THD values above :data:`THD_PANEL_MIN`, that is
    for a nonlinear model solved by a method with harmonics (hb, rk4gl).

    Parameters
    ----------
    res : SweepResult or Curves
        Anything with ``model``, ``method``, ``amplitude_pp_m``, ``frequency_hz``, ``K`` and ``at_amplitude``.
    data : MeasuredData, optional
        Measured points to overlay (crosses, same colour per amplitude).
    """
    thd = thd_of(res)
    return fill_stiffness_figure(stiffness_axes(thd is not None), res, thd, data, title)


def stiffness_axes(with_thd: bool):
    """The empty figure of :func:`stiffness_figure`: its stacked axes, labels and grids, no curves."""
    from matplotlib.figure import Figure  # noqa: PLC0415 - on demand (see the module docstring)

    fig = Figure(figsize=_FIGSIZE_THD if with_thd else _FIGSIZE)
    axes = fig.subplots(3 if with_thd else 2, 1, sharex=True)
    fig.subplots_adjust(**(_MARGINS_THD if with_thd else _MARGINS))
    axes[0].set_ylabel("|K| [N/mm]")
    axes[1].set_ylabel("loss angle [deg]")
    if with_thd:
        axes[2].set_ylabel("THD of F_T, k = 2..5 [%]")
    axes[-1].set_xlabel("frequency [Hz]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig


def fill_stiffness_figure(fig, res, thd, data=None, title: str | None = None):
    """Draw the curves of ``res`` (and ``thd``, the THD per row or None) into :func:`stiffness_axes`' figure."""
    import matplotlib  # noqa: PLC0415

    axes = fig.axes
    ax1, ax2 = axes[0], axes[1]
    amps = np.unique(res.amplitude_pp_m)
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, a in enumerate(amps):
        c = colors[j % len(colors)]
        sel = res.at_amplitude(a)
        if getattr(res, "done", None) is not None:
            sel = sel & res.done
        f = res.frequency_hz[sel]
        order = np.argsort(f)
        K = res.K[sel][order]
        marker = "-" if len(f) > 1 else "o"
        ax1.plot(f[order], np.abs(K) / 1e3, marker, color=c, label=f"{res.model}, {a * 1e3:g} mm")
        ax2.plot(f[order], np.degrees(np.angle(K)), marker, color=c)
        if thd is not None:
            axes[2].plot(f[order], thd[sel][order], marker, color=c)
        if data is not None:
            sel_d = np.isclose(data.amplitude_pp_m, a, rtol=1e-9)
            if np.any(sel_d):
                ax1.plot(data.frequency_hz[sel_d], np.abs(data.K[sel_d]) / 1e3, "x", color=c, ms=4,
                         label=f"measured, {a * 1e3:g} mm")
                ax2.plot(data.frequency_hz[sel_d], np.degrees(np.angle(data.K[sel_d])), "x", color=c, ms=4)
    for ax in axes:
        ax.relim()
        ax.autoscale_view()
    ax1.legend(fontsize=8, ncol=2)
    ax1.set_title(title or f"Dynamic stiffness of model {res.model}" + (f" ({res.method})" if res.method else ""))
    return fig


def figure_png(fig) -> bytes:
    """PNG bytes of a figure of this module (Agg canvas, the resolution of every stiffness plot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415

    FigureCanvasAgg(fig)                   # the figure draws on an Agg canvas (no pyplot, no GUI backend)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def stiffness_figure_png(res, data=None, title: str | None = None) -> bytes:
    """:func:`stiffness_figure` rendered to PNG bytes."""
    return figure_png(stiffness_figure(res, data, title))


@dataclass
class Curves:
    """Stiffness curves read back from a file (see :func:`load_curves`)."""

    model: str
    method: str
    amplitude_pp_m: np.ndarray
    frequency_hz: np.ndarray
    K: np.ndarray
    thd_percent: np.ndarray | None = None

    def at_amplitude(self, a_m: float) -> np.ndarray:
        return np.isclose(self.amplitude_pp_m, a_m, rtol=1e-9, atol=0)


def _method_from_record(path: str) -> str:
    rec = os.path.join(os.path.dirname(os.path.abspath(path)), "run.json")
    try:
        with open(rec, encoding="utf-8") as fh:
            return str(json.load(fh).get("solver", {}).get("method", ""))
    except (OSError, ValueError, AttributeError):
        return ""


def load_curves(path, model: str | None = None) -> Curves:
    """Read a stiffness table written by ``bushframe run`` (CSV or JSON) for plotting.

    CSV files go through :func:`bushframe.data.load_measured` (so any data
    file it reads works too); rows with ``converged = false`` are left out.

    Raises
    ------
    InputError
        Missing or malformed file, located by line (CSV) or item (JSON).
    """
    from .data import load_measured  # noqa: PLC0415
    from .errors import InputError  # noqa: PLC0415
    from .yamlio import read_text  # noqa: PLC0415

    name = os.fspath(path)
    if name.lower().endswith(".json"):
        text = read_text(name, limit=None)
        try:
            items = json.loads(text)
        except ValueError as exc:
            raise InputError(f"not valid JSON: {exc.msg}", file=name, line=getattr(exc, "lineno", None),
                             column=getattr(exc, "colno", None)) from None
        if not isinstance(items, list):
            raise InputError("expected a JSON list of row objects (stiffness.json of 'bushframe run')", file=name)
        rows = []
        models = set()
        for i, it in enumerate(items, 1):
            if not isinstance(it, dict):
                raise InputError(f"item {i} is not an object", file=name)
            if model is not None and it.get("model") != model:
                continue
            models.add(str(it.get("model", "")))
            if it.get("converged") is not True:
                continue
            try:
                a = float(it["amplitude_pp_mm"]) * 1e-3
                f = float(it["frequency_hz"])
                k = complex(float(it["k_real_n_per_m"]), float(it["k_imag_n_per_m"]))
            except (KeyError, TypeError, ValueError):
                raise InputError(f"item {i}: needs numbers amplitude_pp_mm, frequency_hz, k_real_n_per_m and "
                                 f"k_imag_n_per_m", file=name) from None
            if not (a > 0 and f > 0 and math.isfinite(a) and math.isfinite(f)
                    and math.isfinite(k.real) and math.isfinite(k.imag)):
                raise InputError(f"item {i}: amplitude and frequency must be positive, K finite", file=name)
            thd = it.get("thd_percent")
            rows.append((a, f, k, float(thd) if isinstance(thd, (int, float)) else np.nan))
        if len(models) > 1:
            raise InputError(f"the file holds several models ({', '.join(sorted(models))})", file=name,
                             hint="choose one with --model")
        if not rows:
            raise InputError("no converged rows to plot" + (f" of model {model!r}" if model else ""), file=name)
        a, f, k, thd = (np.array(v) for v in zip(*rows))
        return Curves(next(iter(models)) or "?", _method_from_record(name), a, f, k,
                      thd if np.isfinite(thd).any() else None)
    d = load_measured(name, model=model)
    label, thd = model, None
    try:
        with open(name, encoding="utf-8-sig", newline="") as fh:
            rows = list(csv.DictReader(line for line in fh if not line.lstrip().startswith("#")))
    except (OSError, UnicodeDecodeError, csv.Error):
        rows = []
    if label is None:
        label = (rows[0] if rows else {}).get("model") or os.path.splitext(os.path.basename(name))[0]
    if rows and "thd_percent" in rows[0]:          # bushframe's stiffness.csv: the rows load_measured kept
        kept = [r for r in rows if (model is None or r.get("model") == model)
                and str(r.get("converged", "true")).strip().lower() in ("true", "1", "yes", "y", "t")]
        values = np.array([float(r["thd_percent"]) if r["thd_percent"] else np.nan for r in kept])
        thd = values if len(values) == len(d) and np.isfinite(values).any() else None
    return Curves(str(label), _method_from_record(name), np.asarray(d.amplitude_pp_m), np.asarray(d.frequency_hz),
                  np.asarray(d.K), thd)
