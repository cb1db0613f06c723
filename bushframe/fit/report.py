"""Outputs of a fit: the fitted model file, the figure, and ``write_fit``."""
from __future__ import annotations

import copy
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..model import Model
from ..output import jsonable
from ..parameters import amplitude_key
from .result import FitResult, PerAmplitudeFit

__all__ = ["fitted_model_text", "write_fit", "fit_figure", "fit_figure_png"]


def _format_value(si: float, unit: str | None, lo: float | None, hi: float | None):
    """A model-file number (in ``unit`` if given) whose SI value stays within [lo, hi]."""
    from ..units import from_si, to_si  # noqa: PLC0415

    if not unit:
        v = float(si)
        if lo is not None and v < lo:
            v = lo
        if hi is not None and v > hi:
            v = hi
        return v, v
    v = float(from_si(si, unit))
    for _ in range(8):
        back = to_si(v, unit)
        if lo is not None and back < lo:
            v = float(np.nextafter(v, np.inf))
        elif hi is not None and back > hi:
            v = float(np.nextafter(v, -np.inf))
        else:
            break
    return v, to_si(v, unit)


def _quantity_unit(spec) -> str | None:
    if isinstance(spec, str):
        parts = spec.strip().split(None, 1)
        return parts[1] if len(parts) > 1 else None
    return None


def fitted_model_text(model: Model, note: str = "") -> str:
    """Model-file YAML of ``model`` with its current parameter values, in the original file's structure.

    The original file's parameters keep their form (``value`` with ``unit``,
    ``"number unit"`` strings, ``by_amplitude`` tables, bounds, ``vary``
    flags); only the values change. The text is validated with the model-file
    loader before it is returned.
    """
    import yaml  # noqa: PLC0415

    from ..schema import load_network  # noqa: PLC0415
    from ..units import parse_quantity  # noqa: PLC0415
    from ..yamlio import load_yaml  # noqa: PLC0415

    path = Path(model.path)
    if model.path != "<python>" and path.is_file():
        data, _ = load_yaml(str(path))
        if isinstance(data, dict) and "extends" in data:  # a variant: the fitted model is written out in full
            from ..extends import resolve_model_file  # noqa: PLC0415

            data = copy.deepcopy(resolve_model_file(path).data)
    else:
        data = _network_to_data(model)
    raw_pars = data.setdefault("parameters", {})
    for name, p in model.parameters.items():
        spec = raw_pars.get(name)
        if p.is_table:
            if not isinstance(spec, dict) or "by_amplitude" not in spec:
                spec = {"unit": p.unit} if p.unit else {}
                spec.update({"min": p.min} if p.min is not None else {})
                spec.update({"max": p.max} if p.max is not None else {})
                raw_pars[name] = spec
                spec["by_amplitude"] = {}
                unit = None
            else:
                unit = spec.get("unit")
            old = spec.get("by_amplitude") or {}
            keymap = {}
            for key in old:
                try:
                    keymap[round(parse_quantity(key, expected="m"), 15)] = key
                except InputError:
                    pass
            table = {}
            for a, v in zip(p.table_amplitudes, p.table_values):
                key = keymap.get(round(float(a), 15), f"{a * 1e3:g} mm")
                table[key] = _format_value(v, unit, p.min, p.max)[0]
            spec["by_amplitude"] = table
            spec.pop("value", None)
            continue
        v = float(p.value)
        if isinstance(spec, dict):
            spec.pop("by_amplitude", None)
            unit = spec.get("unit")
            if unit is None and isinstance(spec.get("value"), str):
                qu = _quantity_unit(spec["value"])
                if qu:
                    num, _ = _format_value(v, qu, p.min, p.max)
                    spec["value"] = f"{num!r} {qu}"
                    continue
            spec["value"] = _format_value(v, unit, p.min, p.max)[0]
        elif isinstance(spec, str) and _quantity_unit(spec):
            qu = _quantity_unit(spec)
            num, _ = _format_value(v, qu, p.min, p.max)
            raw_pars[name] = f"{num!r} {qu}"
        else:
            raw_pars[name] = float(v)
    header = "# Written by bushframe fit" + (f": {note}" if note else "") + "\n"
    header += f"# from {model.path}\n" if model.path != "<python>" else ""
    text = header + yaml.safe_dump(data, sort_keys=False, allow_unicode=True, default_flow_style=None, width=110)
    load_network(path if model.path != "<python>" else Path("fitted.yaml"), text=text)  # must load as is
    return text


def _network_to_data(model: Model) -> dict:
    net = model.network
    els = []
    for el in net.elements:
        d = {"name": el.name, "type": el.type_name}
        d.update({g: list(pair) for g, pair in el.ports.items()})
        d.update({k: (b if isinstance(b, str) else float(b)) for k, b in el.bindings.items()})
        els.append(d)
    pars = {}
    for name, p in net.parameters.items():
        spec = {}
        if p.is_table:
            spec["by_amplitude"] = {f"{a * 1e3:g} mm": float(v) for a, v in zip(p.table_amplitudes, p.table_values)}
        else:
            spec["value"] = float(p.value)
        if p.min is not None:
            spec["min"] = float(p.min)
        if p.max is not None:
            spec["max"] = float(p.max)
        if p.vary:
            spec["vary"] = True
        if p.description:
            spec["description"] = p.description
        pars[name] = spec
    solver = {k: v for k, v in net.options.get("solver", {}).items() if v is not None}
    return {"bushframe": 1, "name": net.name, "description": net.description,
            "pressure_datum": net.options.get("pressure_datum", "gauge"), "parameters": pars,
            "network": els, "excitation": {"node": net.excitation}, "solver": solver}


def fit_figure(results: list, title: str | None = None, labels: list[str] | None = None,
               styles: list[str] | None = None):
    """|K| [N/mm] and loss angle [deg] of fitted models against the data: one column per amplitude.

    Parameters
    ----------
    results : list of FitResult
        Curves to draw; each at its own points. A per-amplitude fit is given
        as the list of its per-amplitude results.
    """
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    amps = sorted({a for r in results for a in r.rms})
    n = len(amps)
    fig, axes = plt.subplots(2, n, figsize=(3.6 * n + 0.8, 6.2), squeeze=False, sharex=True)
    labels = labels or [f"model {r.model.name}" for r in results]
    styles = styles or ["-"] * len(results)
    for c, a in enumerate(amps):
        ax1, ax2 = axes[0, c], axes[1, c]
        drawn_meas = False
        for r, lab, sty in zip(results, labels, styles):
            sel = np.isclose(r.amplitude_m, a, rtol=1e-9, atol=0)
            if not sel.any():
                continue
            o = np.argsort(r.frequency_hz[sel])
            f = r.frequency_hz[sel][o]
            K = r.K_model[sel][o]
            ok = r.converged[sel][o]
            Kp = np.where(ok, K, np.nan)
            if not drawn_meas:
                Kd = r.K_meas[sel][o]
                ax1.plot(f, np.abs(Kd) / 1e3, "x", color="k", ms=4, label="measurement")
                ax2.plot(f, np.degrees(np.angle(Kd)), "x", color="k", ms=4)
                drawn_meas = True
            rms = r.rms.get(a)
            ax1.plot(f, np.abs(Kp) / 1e3, sty, lw=1.4,
                     label=f"{lab}" + (f" (eps {100 * rms:.2f} %)" if rms is not None else ""))
            ax2.plot(f, np.degrees(np.angle(Kp)), sty, lw=1.4)
        ax1.set_title(f"({chr(97 + c)}) {a * 1e3:g} mm peak-to-peak")
        ax1.set_ylabel("|K| [N/mm]")
        ax2.set_ylabel("loss angle [deg]")
        ax2.set_xlabel("frequency [Hz]")
        for ax in (ax1, ax2):
            ax.grid(True, alpha=0.3)
        ax1.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def fit_figure_png(results: list, title: str | None = None, labels=None, styles=None) -> bytes:
    """:func:`fit_figure` as PNG bytes."""
    import io  # noqa: PLC0415

    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig = fit_figure(results, title, labels, styles)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def write_fit(result: FitResult | PerAmplitudeFit, out_dir, *, plot: bool = True,
              extra: dict | None = None, cross_validation=None) -> dict[str, Path]:
    """Write ``fit.json``, the fitted model file(s) and ``fit.png`` into ``out_dir``, atomically.

    A joint fit writes ``fitted.yaml``; a per-amplitude fit writes one file
    per amplitude, ``fitted-0.1mm.yaml`` etc. With ``cross_validation`` (a
    :class:`~bushframe.fit.crossval.CrossValidation`) fit.json gets its
    record under ``cross_validation`` and ``cv.png`` shows the predictions.

    Returns
    -------
    dict of str to Path
        ``json``, ``png`` (and ``cv_png``) and ``yaml`` (joint) or ``yaml@<amplitude>`` paths.
    """
    import sys  # noqa: PLC0415

    from .. import __version__  # noqa: PLC0415
    from ..output import atomic_write  # noqa: PLC0415

    out = Path(out_dir)
    paths: dict[str, Path] = {}
    rec = result.record()
    rec = {"bushframe_version": __version__, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "command": sys.argv, **rec, **(jsonable(extra) if extra else {})}
    if cross_validation is not None:
        rec["cross_validation"] = cross_validation.record()
    if isinstance(result, PerAmplitudeFit):
        parts = list(result.results.items())
        for a, r in parts:
            p = out / f"fitted-{amplitude_key(a)}.yaml"
            atomic_write(p, fitted_model_text(r.model, _note(r, a)))
            paths[f"yaml@{amplitude_key(a)}"] = p
        rec["fitted_files"] = {amplitude_key(a): f"fitted-{amplitude_key(a)}.yaml" for a, _ in parts}
        curves = [r for _, r in parts]
        name = result.model_name
    else:
        p = out / "fitted.yaml"
        atomic_write(p, fitted_model_text(result.model, _note(result)))
        paths["yaml"] = p
        rec["fitted_files"] = {"all": "fitted.yaml"}
        curves = [result]
        name = result.model.name
    paths["json"] = out / "fit.json"
    atomic_write(paths["json"], json.dumps(rec, indent=1, allow_nan=False) + "\n")
    if plot:
        paths["png"] = out / "fit.png"
        per = isinstance(result, PerAmplitudeFit)
        title = f"Model {name} fitted {'per amplitude' if per else 'jointly'} ({curves[0].method})"
        if per:
            # one merged curve set: each amplitude from its own fit
            atomic_write(paths["png"], fit_figure_png([_merge(curves)], title=title,
                                                      labels=[f"model {name} (fit per amplitude)"]))
        else:
            atomic_write(paths["png"], fit_figure_png(curves, title=title, labels=[f"model {name} (fit)"]))
        if cross_validation is not None:
            from .crossval import cv_figure_png  # noqa: PLC0415

            paths["cv_png"] = out / "cv.png"
            atomic_write(paths["cv_png"], cv_figure_png(cross_validation, None if per else result))
    return paths


def _merge(parts: list[FitResult]) -> FitResult:
    """Concatenate per-amplitude results into one for plotting."""
    first = parts[0]
    cat = lambda attr: np.concatenate([getattr(p, attr) for p in parts])  # noqa: E731
    rms = {}
    for p in parts:
        rms.update(p.rms)
    return replace(first, amplitude_m=cat("amplitude_m"), frequency_hz=cat("frequency_hz"), K_meas=cat("K_meas"),
                   K_model=cat("K_model"), converged=cat("converged"), reason=cat("reason"), rms=rms)


def _note(r: FitResult, a: float | None = None) -> str:
    eps = ", ".join(f"{amplitude_key(k)} {100 * v:.2f} %" for k, v in r.rms.items() if v is not None)
    where = f" at {amplitude_key(a)}" if a is not None else ""
    return f"model {r.model.name}{where} to {Path(r.data_source).name or 'data'} ({r.method}); RMS error {eps}"
