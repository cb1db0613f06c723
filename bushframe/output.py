"""Writing sweep results: stiffness.csv (or .json), run.json and stiffness.png, atomically.

Every file is written to a temporary file in the target folder, flushed to
disk and renamed into place, so an interrupted or crashed run leaves either
the previous file or a complete new one, never a truncated one. Points that
did not converge have empty value fields (``null`` in JSON) and
``converged = false``; no NaN is ever written.

An interrupted sweep keeps the rows that had finished in
``stiffness.partial.csv`` (or ``.json``) and ``run.partial.json`` beside
the complete outputs, which it leaves untouched; a later complete run in
the same folder removes them.
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import platform
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from typing import TYPE_CHECKING

from . import __version__
from .errors import InputError

if TYPE_CHECKING:  # annotations only: writing a table needs no solver machinery
    from .sweep import SweepResult

__all__ = ["jsonable", "CSV_COLUMNS", "FORMATS", "atomic_write", "stiffness_csv_text", "stiffness_json_text",
           "stiffness_rows", "write_results", "write_partial", "clear_partial", "partial_paths",
           "run_record"]

#: Columns of stiffness.csv, in order (also the keys of the rows of stiffness.json).
CSV_COLUMNS = ("model", "amplitude_pp_mm", "frequency_hz", "stiffness_magnitude_n_per_mm",
               "loss_angle_deg", "k_real_n_per_m", "k_imag_n_per_m", "converged")

#: Output formats of the stiffness table.
FORMATS = ("csv", "json")


def atomic_write(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename.

    Raises
    ------
    InputError
        When the folder cannot be created or the file cannot be written
        (permissions, a file where the folder should be, disk full); the
        previous file, if any, is unchanged.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        mode = "wb" if isinstance(data, bytes) else "w"
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise InputError(f"cannot write output: {exc.strerror or exc}", file=str(path),
                         hint="choose another output folder with --out") from None
    try:
        with os.fdopen(fd, mode, **({} if mode == "wb" else {"encoding": "utf-8", "newline": ""})) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise InputError(f"cannot write output: {exc.strerror or exc}", file=str(path),
                             hint="check the free space and permissions of the output folder") from None
        raise


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGINT/SIGTERM while a set of files that belong together is written.

    A Ctrl-C that arrives meanwhile takes effect right after, so a table and
    its run record are always both old or both new. No-op off the main
    thread or where signal masks are not available.
    """
    sigs = {signal.SIGINT, signal.SIGTERM}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    except (AttributeError, ValueError, OSError):
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _num(x: float, fmt: str) -> str:
    return "" if not math.isfinite(x) else format(x, fmt)


def _rows(res: SweepResult, rows) -> np.ndarray:
    return res.done_rows if rows is None else np.asarray(rows, dtype=int)


def stiffness_rows(res: SweepResult, rows: np.ndarray | None = None) -> list[dict]:
    """The stiffness table as a list of row dicts (text fields as written to the CSV).

    ``rows`` defaults to the computed rows (all of a complete sweep).
    """
    out = []
    for i in _rows(res, rows):
        K = complex(res.K[i])
        good = bool(res.converged[i]) and math.isfinite(K.real) and math.isfinite(K.imag)
        if good:
            vals = [_num(abs(K) / 1e3, ".6f"), _num(math.degrees(math.atan2(K.imag, K.real)), ".6f"),
                    _num(K.real, ".8g"), _num(K.imag, ".8g")]
            good = all(vals)
        if not good:
            vals = ["", "", "", ""]
        out.append(dict(zip(CSV_COLUMNS, [res.model, f"{res.amplitude_pp_m[i] * 1e3:.6g}",
                                          f"{res.frequency_hz[i]:.6g}", *vals, "true" if good else "false"])))
    return out


def stiffness_csv_text(res: SweepResult, rows: np.ndarray | None = None) -> str:
    """The stiffness.csv text of a result (optionally only some rows)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in stiffness_rows(res, rows):
        w.writerow([r[c] for c in CSV_COLUMNS])
    return buf.getvalue()


def stiffness_json_text(res: SweepResult, rows: np.ndarray | None = None) -> str:
    """The same rows as :func:`stiffness_csv_text`, as a JSON list of objects.

    Numbers are JSON numbers with the CSV's digits, empty values ``null``,
    ``converged`` a boolean.
    """
    objs = []
    for r in stiffness_rows(res, rows):
        o = {"model": r["model"]}
        for c in CSV_COLUMNS[1:-1]:
            o[c] = float(r[c]) if r[c] != "" else None
        o["converged"] = r["converged"] == "true"
        objs.append(o)
    return json.dumps(objs, indent=1, allow_nan=False) + "\n"


def jsonable(x):
    """``x`` as plain JSON data: arrays to lists, numpy scalars to Python, non-finite floats to None,
    complex to ``{"re": ..., "im": ...}``, paths and other objects to ``str``."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (complex, np.complexfloating)):
        z = complex(x)
        return {"re": jsonable(z.real), "im": jsonable(z.imag)}
    if isinstance(x, Path):
        return str(x)
    if x is None or isinstance(x, (str, int)):
        return x
    return str(x)


def _sha256(path) -> str | None:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def run_record(res: SweepResult, model, extra: dict | None = None) -> dict:
    """The run.json content: provenance, parameters, every setting, per-point diagnostics.

    Only computed rows are listed (all of them for a complete sweep).
    """
    B = len(res.K)
    # every per-row diagnostic as plain JSON data once (not value by value)
    cols: dict = {}
    for k, v in res.diagnostics.items():
        if v is None:
            continue
        if isinstance(v, dict):
            cols[k] = {kk: jsonable(vv) for kk, vv in v.items() if isinstance(vv, np.ndarray) and len(vv) == B}
        elif isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == B:
            cols[k] = jsonable(v)
    amp_mm = jsonable(res.amplitude_pp_m * 1e3)
    freq = jsonable(np.asarray(res.frequency_hz, dtype=float))
    conv = [bool(c) for c in res.converged]
    points = []
    for i in res.done_rows:
        pt = {"amplitude_pp_mm": amp_mm[i], "frequency_hz": freq[i], "converged": conv[i]}
        for k, col in cols.items():
            pt[k] = {kk: vv[i] for kk, vv in col.items()} if isinstance(col, dict) else col[i]
        points.append(pt)
    warn = [{"kind": k, "points": n, "example": m} for k, n, m in res.warning_summary()]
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
        "complete": res.complete,
        "n_points": len(res.K) if res.complete else int(len(res.done_rows)),
        "n_points_requested": len(res.K),
        "n_converged": int(np.sum(res.converged[res.done_rows])),
        "not_converged_reasons": res.reasons(),
        "warnings": warn,
        "points": points,
    }
    if extra:
        rec.update(extra)
    return jsonable(rec)


def _table_name(fmt: str, partial: bool) -> str:
    if fmt not in FORMATS:
        raise InputError(f"--format {fmt!r} is unknown", file="command line", hint="choose csv or json")
    return f"stiffness{'.partial' if partial else ''}.{fmt}"


def partial_paths(out_dir: str | Path) -> list[Path]:
    """The partial-result files an interrupted run may leave in ``out_dir``."""
    out = Path(out_dir)
    return [out / _table_name(f, True) for f in FORMATS] + [out / "run.partial.json"]


def clear_partial(out_dir: str | Path) -> None:
    """Remove the partial-result files of an earlier interrupted run."""
    for p in partial_paths(out_dir):
        try:
            p.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise InputError(f"cannot remove stale partial result: {exc.strerror or exc}", file=str(p)) from None


def _table_text(res: SweepResult, fmt: str) -> str:
    return stiffness_json_text(res) if fmt == "json" else stiffness_csv_text(res)


def write_partial(res: SweepResult, model, out_dir: str | Path, *, fmt: str = "csv",
                  extra: dict | None = None) -> dict[str, Path]:
    """Write the finished rows of an unfinished sweep to ``stiffness.partial.<fmt>`` + ``run.partial.json``.

    The complete outputs (``stiffness.csv``, ``run.json``) are not touched.
    """
    out = Path(out_dir)
    paths = {"table": out / _table_name(fmt, True), "json": out / "run.partial.json"}
    table = _table_text(res, fmt)
    rec = run_record(res, model, extra)
    rec["outputs"] = {paths["table"].name: hashlib.sha256(table.encode("utf-8")).hexdigest()}
    text = json.dumps(rec, indent=1, allow_nan=False) + "\n"
    with signals_deferred():
        atomic_write(paths["table"], table)
        atomic_write(paths["json"], text)
    return paths


def write_results(res: SweepResult, model, out_dir: str | Path, *, data=None, plot: bool = True,
                  extra: dict | None = None, fmt: str = "csv", plotter=None) -> dict[str, Path]:
    """Write stiffness.<fmt>, run.json and (optionally) stiffness.png into ``out_dir``.

    run.json is written after the table and records its SHA-256, so a reader
    can tell that the two belong together. Partial files of an earlier
    interrupted run in the folder are removed afterwards. ``plotter(res,
    data=...)`` draws the PNG bytes (default
    :func:`bushframe.plotting.stiffness_figure_png`; the CLI passes a
    :class:`~bushframe.plot_worker.PlotWorker`'s).
    """
    out = Path(out_dir)
    table = out / _table_name(fmt, False)
    paths = {fmt: table, "json": out / "run.json"}
    submit = getattr(plotter, "__self__", None)
    if plot and hasattr(submit, "submit"):         # a worker draws while the table and record are built
        submit.submit(res, data=data)
    text = _table_text(res, fmt)
    rec = run_record(res, model, extra)
    rec["outputs"] = {table.name: hashlib.sha256(text.encode("utf-8")).hexdigest()}
    png = None
    if plot:
        if plotter is None:
            from .plotting import stiffness_figure_png as plotter  # noqa: PLC0415 (matplotlib is slow to import)
        paths["png"] = out / "stiffness.png"
        png = plotter(res, data=data)
        rec["outputs"]["stiffness.png"] = hashlib.sha256(png).hexdigest()
    record = json.dumps(rec, indent=1, allow_nan=False) + "\n"
    with signals_deferred():
        atomic_write(table, text)
        if png is not None:
            atomic_write(paths["png"], png)
        atomic_write(paths["json"], record)
        if res.complete:
            clear_partial(out)
    return paths
