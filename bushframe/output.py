"""Writing sweep results: stiffness.csv, run.json and stiffness.png, atomically.

Every file is written to a temporary file in the target folder and renamed
into place, so an interrupted run leaves either the previous file or a
complete new one, never a truncated one. Points that did not converge have
empty value fields and ``converged = false``; no NaN is ever written.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from . import __version__
from .sweep import SweepResult

__all__ = ["CSV_COLUMNS", "atomic_write", "stiffness_csv_text", "write_results", "run_record"]

#: Columns of stiffness.csv, in order.
CSV_COLUMNS = ("model", "amplitude_pp_mm", "frequency_hz", "stiffness_magnitude_n_per_mm",
               "loss_angle_deg", "k_real_n_per_m", "k_imag_n_per_m", "converged")


def atomic_write(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **({} if mode == "wb" else {"encoding": "utf-8", "newline": ""})) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _num(x: float, fmt: str) -> str:
    return "" if not math.isfinite(x) else format(x, fmt)


def stiffness_csv_text(res: SweepResult, rows: np.ndarray | None = None) -> str:
    """The stiffness.csv text of a result (optionally only some rows)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    idx = np.arange(len(res.K)) if rows is None else np.asarray(rows)
    for i in idx:
        K = complex(res.K[i])
        good = bool(res.converged[i]) and math.isfinite(K.real) and math.isfinite(K.imag)
        if good:
            vals = [_num(abs(K) / 1e3, ".6f"), _num(math.degrees(math.atan2(K.imag, K.real)), ".6f"),
                    _num(K.real, ".8g"), _num(K.imag, ".8g")]
        else:
            vals = ["", "", "", ""]
        w.writerow([res.model, f"{res.amplitude_pp_m[i] * 1e3:.6g}", f"{res.frequency_hz[i]:.6g}", *vals,
                    "true" if good else "false"])
    return buf.getvalue()


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def run_record(res: SweepResult, model, extra: dict | None = None) -> dict:
    """The run.json content: provenance, parameters, settings, per-point diagnostics."""
    points = []
    for i in range(len(res.K)):
        pt = {"amplitude_pp_mm": float(res.amplitude_pp_m[i] * 1e3), "frequency_hz": float(res.frequency_hz[i]),
              "converged": bool(res.converged[i])}
        for k, v in res.diagnostics.items():
            if v is None:
                continue
            pt[k] = v[i]
        points.append(pt)
    rec = {
        "bushframe_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": sys.argv,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "model": {"name": model.name, "file": os.path.abspath(model.path) if model.path != "<python>" else model.path,
                  "sha256": model.sha256, "pressure_datum": model.pressure_datum},
        "parameters_si": model.parameters.as_si(),
        "overrides_si": dict(model.overrides or {}),
        "solver": res.settings,
        "elapsed_s": res.elapsed_s,
        "n_points": len(res.K),
        "n_converged": int(np.sum(res.converged)),
        "points": points,
    }
    if extra:
        rec.update(extra)
    return _jsonable(rec)


def write_results(res: SweepResult, model, out_dir: str | Path, *, data=None, plot: bool = True,
                  extra: dict | None = None) -> dict[str, Path]:
    """Write stiffness.csv, run.json and (optionally) stiffness.png into ``out_dir``."""
    out = Path(out_dir)
    paths = {"csv": out / "stiffness.csv", "json": out / "run.json"}
    atomic_write(paths["csv"], stiffness_csv_text(res))
    atomic_write(paths["json"], json.dumps(run_record(res, model, extra), indent=1, allow_nan=False) + "\n")
    if plot:
        from .plotting import stiffness_figure_png  # noqa: PLC0415 (matplotlib is slow to import)
        paths["png"] = out / "stiffness.png"
        atomic_write(paths["png"], stiffness_figure_png(res, data=data))
    return paths
