"""Reading a measured data file (CSV or ``.xlsx``) into :class:`~bushframe.data.MeasuredData`.

The file is read into rows of cells (:func:`read_rows`), comment rows
``# key: value`` are collected, the header row is found below any lines of
preamble (:func:`~bushframe.data.table.find_header`), its columns are planned
(:func:`~bushframe.data.table.plan_columns`) and the values converted to SI
(:func:`points_from_rows`). The sidecar ``<stem>.meta.yaml`` may give ``K0``,
``provenance``, ``description``, ``columns``, ``amplitude`` and ``sheet``.
"""
from __future__ import annotations

import csv
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..units import parse_quantity
from ..yamlio import did_you_mean, load_yaml, read_text
from .columns import parse_column_mapping
from .measured import MeasuredData
from .table import RECOGNISED_HINT, ColumnValues, Mapped, Source, converged_mask, find_header, plan_columns

__all__ = ["load_measured", "read_rows", "read_sidecar", "Sidecar", "points_from_rows", "SIDECAR_KEYS",
           "WORKBOOK_SUFFIXES"]

#: Keys of the data sidecar ``<stem>.meta.yaml``.
SIDECAR_KEYS = ("K0", "provenance", "description", "columns", "amplitude", "sheet")
#: File name endings read as Excel workbooks (through openpyxl).
WORKBOOK_SUFFIXES = (".xlsx", ".xlsm")
_COMMENT = re.compile(r"#\s*([A-Za-z_][\w ]*?)\s*:\s*(.*?)\s*")
#: Relative agreement required between K', K'' and |K*|, phase when a file has both [-].
_POLAR_RECT_TOL = 1e-4


def _k0(value: object, file: str | None, line: int | None, column: int | None = None) -> float:
    k0 = parse_quantity(value, expected="N/m", file=file, line=line, column=column)
    if k0 <= 0:
        raise InputError(f"K0 must be positive, got {value!r}", file=file, line=line,
                         column=column, hint="e.g. K0: 1.2e6 N/m")
    return k0


@dataclass
class Sidecar:
    """What the data sidecar ``<stem>.meta.yaml`` says (all optional).

    Parameters
    ----------
    file : str or None
        The sidecar, None if there is none.
    K0 : float or None
        Static stiffness [N/m]; ``K0_line`` its line.
    provenance : str or None
        Free text.
    columns : dict
        ``columns:`` mapping (key -> header), ``columns_line`` its line.
    amplitude_m : float or None
        Peak-to-peak amplitude of a single-amplitude file [m].
    sheet : str or None
        Worksheet of a workbook.
    """

    file: str | None = None
    K0: float | None = None
    K0_line: int | None = None
    provenance: str | None = None
    columns: dict = field(default_factory=dict)
    columns_line: int | None = None
    amplitude_m: float | None = None
    sheet: str | None = None


def _needs_unit(value, where: str, **place) -> None:
    """An amplitude is given with its unit: a bare number would be read as metres (SI) and is refused."""
    if isinstance(value, str) and re.fullmatch(r"\s*[-+0-9.eE]+\s*", value) or \
            (not isinstance(value, str) and not isinstance(value, bool)):
        raise InputError(f"{where} {value!r} has no unit", hint="give the peak-to-peak amplitude with its unit, "
                         "e.g. 0.5mm (a bare number would be metres)", **place)


def _sidecar_amplitude(data, loc) -> float:
    line, column = loc.where(("amplitude",))
    _needs_unit(data["amplitude"], "amplitude", file=loc.file, line=line, column=column)
    value = parse_quantity(data["amplitude"], expected="m", file=loc.file, line=line, column=column)
    if value <= 0:
        raise loc.error(("amplitude",), f"amplitude must be positive, got {data['amplitude']!r}",
                        hint="the peak-to-peak amplitude, e.g. amplitude: 0.5 mm")
    return value


def read_sidecar(data_path: str) -> Sidecar:
    """The sidecar ``<stem>.meta.yaml`` next to ``data_path`` (an empty :class:`Sidecar` if there is none).

    Raises
    ------
    InputError
        An unknown key (with a suggestion), a bad K0, amplitude, columns
        mapping, provenance or sheet, located by line in the sidecar.
    """
    meta = Path(data_path).with_suffix(".meta.yaml")
    if not meta.is_file():
        return Sidecar()
    data, loc = load_yaml(meta)
    for key in data:
        if key not in SIDECAR_KEYS:
            guess = did_you_mean(key, SIDECAR_KEYS)
            raise loc.error((key,), f"unknown key {key!r} in the data sidecar" +
                            (f"; did you mean {guess!r}?" if guess else ""),
                            hint=f"allowed keys: {', '.join(SIDECAR_KEYS)}", at_key=True)
    side = Sidecar(file=loc.file)
    if "K0" in data:
        side.K0_line, column = loc.where(("K0",))
        side.K0 = _k0(data["K0"], loc.file, side.K0_line, column)
    for key in ("provenance", "description", "sheet"):
        if key in data and not isinstance(data[key], str):
            raise loc.error((key,), f"{key} must be text")
    side.provenance, side.sheet = data.get("provenance"), data.get("sheet")
    if "columns" in data:
        side.columns_line = loc.where(("columns",))[0]
        if not isinstance(data["columns"], (dict, str)):
            raise loc.error(("columns",), "columns must map keys to headers, e.g. columns: {frequency: 'Freq [Hz]'}")
        side.columns = parse_column_mapping(data["columns"], source=loc.file, line=side.columns_line)
    if "amplitude" in data:
        side.amplitude_m = _sidecar_amplitude(data, loc)
    return side


def _csv_rows(name: str) -> tuple[list[tuple[int, list]], dict, Source]:
    """Rows (line, cells) of a CSV file without blank and ``#`` lines, and its ``# key: value`` comments."""
    text = read_text(name, limit=None)
    rows, comments = [], {}
    for number, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            match = _COMMENT.fullmatch(stripped)
            if match:
                comments[match[1].lower()] = (match[2], number)
            continue
        rows.append((number, [c.strip() for c in next(csv.reader([line]))]))
    return rows, comments, Source(name)


def _sheet_rows(name: str, sheet: str | None) -> tuple[list[tuple[int, list]], dict, Source]:
    """Rows (row number, cell values) of one worksheet (the first unless ``sheet``), and its comment rows."""
    try:
        import openpyxl  # noqa: PLC0415 - only workbooks need it
    except ImportError:  # pragma: no cover - a declared dependency
        raise InputError("reading .xlsx files needs openpyxl", file=name, hint="pip install openpyxl") from None
    if not os.path.isfile(name):
        raise InputError("file not found" if not os.path.exists(name) else "is a directory, not a file", file=name)
    try:
        book = openpyxl.load_workbook(name, read_only=True, data_only=True)
    except Exception as exc:  # openpyxl raises several types for a file that is not a workbook
        raise InputError(f"cannot read the workbook: {exc}", file=name,
                         hint="save it as an Excel .xlsx workbook, or export the sheet as CSV") from None
    try:
        names = book.sheetnames
        if sheet is not None and sheet not in names:
            guess = did_you_mean(sheet, names)
            raise InputError(f"no sheet {sheet!r} in the workbook" + (f"; did you mean {guess!r}?" if guess else ""),
                             file=name, hint="sheets: " + ", ".join(repr(n) for n in names))
        ws = book[sheet] if sheet is not None else book.worksheets[0]
        rows, comments = [], {}
        for number, values in enumerate(ws.iter_rows(values_only=True), 1):
            cells = list(values)
            texts = [str(c).strip() for c in cells if c is not None and str(c).strip()]
            if not texts:
                continue
            if texts[0].startswith("#"):
                match = _COMMENT.fullmatch(" ".join(texts))
                if match:
                    comments[match[1].lower()] = (match[2], number)
                continue
            rows.append((number, cells))
        return rows, comments, Source(name, ws.title)
    finally:
        book.close()


def read_rows(name: str, sheet: str | None = None) -> tuple[list[tuple[int, list]], dict, Source]:
    """The non-blank, non-comment rows of a CSV file or a workbook's sheet, its comments and its :class:`Source`.

    Parameters
    ----------
    name : str
        The file; ``.xlsx`` / ``.xlsm`` are read as workbooks, anything else as CSV.
    sheet : str, optional
        Worksheet of a workbook (default the first); refused for a CSV file.
    """
    if name.lower().endswith(WORKBOOK_SUFFIXES):
        return _sheet_rows(name, sheet)
    if sheet is not None:
        raise InputError(f"a sheet ({sheet!r}) is given but the file is not a workbook", file=name,
                         hint="drop --sheet (the sidecar's sheet:) or give the .xlsx file")
    return _csv_rows(name)


def _check_widths(rows, width: int, src: Source) -> None:
    if src.sheet is not None:
        return
    for line, cells in rows:
        used = len(cells)
        while used > width and not cells[used - 1]:
            used -= 1
        if used != width:
            raise src.error(f"row has {used} values but the header has {width} columns", line)


def _select_model(rows, plan, model: str | None, src: Source):
    """The rows of ``model`` (bushframe's stiffness.csv holds a ``model`` column)."""
    if plan.model is None:
        if model is not None:
            raise src.error(f"model={model!r} given but the file has no 'model' column")
        return rows
    names = [str(cells[plan.model]).strip() if plan.model < len(cells) else "" for _, cells in rows]
    models = sorted(set(names))
    if model is None:
        if len(models) > 1:
            raise src.error(f"the file holds several models ({', '.join(models)})", hint="choose one with model=...")
        return rows
    if model not in models:
        raise src.error(f"no rows of model {model!r}", hint=f"models present: {', '.join(models)}")
    return [r for r, n in zip(rows, names) if n == model]


def _values(rows, plan, quantity: str, src: Source, positive: bool = False) -> np.ndarray:
    """The SI values of ``quantity`` over ``rows``; the first bad cell is a located error."""
    header = plan.columns[quantity]
    col = ColumnValues(rows, header)
    problem = col.first_problem(positive=positive)
    if problem is not None:
        i, what, hint = problem
        text = f"{src.column(header)} {what}" if what.startswith("must") else f"{what} in {src.column(header)}"
        raise src.error(text, rows[i][0], header.index, hint=hint)
    return col.values * header.factor


def _stiffness(rows, plan, src: Source) -> np.ndarray:
    """Complex K [N/m] per row: from K', K'' (checked against |K*|, phase when both are given) or |K*|, phase."""
    if plan.stiffness in ("rect", "both"):
        K = _values(rows, plan, "storage", src) + 1j * _values(rows, plan, "loss", src)
        zero = np.flatnonzero(K == 0)
        if zero.size:
            raise src.error("the stiffness is zero", rows[zero[0]][0], plan.columns["storage"].index,
                            hint="|K| must be positive")
    if plan.stiffness in ("polar", "both"):
        polar = _values(rows, plan, "magnitude", src, positive=True) * np.exp(1j * _values(rows, plan, "angle", src))
        if plan.stiffness == "polar":
            return polar
        off = np.flatnonzero(np.abs(polar - K) > _POLAR_RECT_TOL * np.abs(K))
        if off.size:
            cols = ", ".join(src.column(plan.columns[q]) for q in ("storage", "loss", "magnitude", "angle"))
            raise src.error(f"K', K'' and |K*|, phase disagree ({cols}): {K[off[0]]:.6g} against "
                            f"{polar[off[0]]:.6g} N/m", rows[off[0]][0],
                            hint="correct the row, or map one pair with --columns (the others are then ignored)")
    return K


def _check_duplicates(amps, freqs, rows, src: Source) -> None:
    keys = np.round(np.column_stack([amps, freqs]) / np.array([1e-15, 1e-12])).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    repeated = np.flatnonzero(first[inverse.ravel()] != np.arange(len(rows)))
    if repeated.size:
        i = int(repeated[0])
        j = int(first[inverse.ravel()[i]])
        raise src.error(f"duplicate point: amplitude {amps[i] * 1e3:g} mm, frequency {freqs[i]:g} Hz "
                        f"on {src.row_word}s {rows[j][0]} and {rows[i][0]}", rows[i][0],
                        hint="each (amplitude, frequency) pair may appear once")


def points_from_rows(rows, plan, src: Source, amplitude_m: float | None):
    """Amplitudes [m] (peak-to-peak), frequencies [Hz] and K [N/m] of the data ``rows`` under ``plan``.

    A peak (zero-to-peak) amplitude column is doubled; ``amplitude_m`` (a
    peak-to-peak amplitude [m]) is used when the file has no amplitude column.
    """
    freqs = _values(rows, plan, "frequency", src, positive=True)
    if "amplitude" in plan.columns:
        amps = _values(rows, plan, "amplitude", src, positive=True)
        amps = amps * (2.0 if plan.columns["amplitude"].kind == "peak" else 1.0)
    else:
        amps = np.full(len(rows), float(amplitude_m))
    K = _stiffness(rows, plan, src)
    _check_duplicates(amps, freqs, rows, src)
    return amps, freqs, K


def _resolve_k0(K0, comments, side: Sidecar, src: Source) -> float | None:
    """K0 [N/m]: the argument, else the ``# K0:`` comment and the sidecar (which must agree)."""
    if K0 is not None:
        return _k0(K0, "command line" if isinstance(K0, str) else None, None)
    k0 = side.K0
    if "k0" in comments:
        text, line = comments["k0"]
        k0 = _k0(text, src.file, line)
        if side.K0 is not None and not math.isclose(k0, side.K0, rel_tol=1e-12):
            raise src.error(f"K0 {text!r} on {src.row_word} {line} differs from K0 = {side.K0:g} N/m in "
                            f"{side.file} (line {side.K0_line})", line, hint="give K0 in one place only")
    return k0


def _mapping(columns, side: Sidecar) -> dict[str, Mapped]:
    """The column mapping: the sidecar's ``columns:``, each key overridden by ``columns`` (``--columns``)."""
    given = parse_column_mapping(columns, source="--columns") if not isinstance(columns, dict) else \
        parse_column_mapping(columns, source="columns")
    mapping = {k: Mapped(v, f"{side.file}:{side.columns_line}: columns:") for k, v in side.columns.items()}
    if any(k.startswith("amplitude") for k in given):
        mapping = {k: m for k, m in mapping.items() if not k.startswith("amplitude")}
    mapping.update({k: Mapped(v, "--columns") for k, v in given.items()})
    return mapping


def _amplitude_arg(amplitude, side: Sidecar) -> float | None:
    if amplitude is None:
        return side.amplitude_m
    if isinstance(amplitude, str):
        _needs_unit(amplitude, "--amplitude", file="command line")
    value = parse_quantity(amplitude, expected="m", file="command line")
    if value <= 0:
        raise InputError(f"--amplitude {amplitude!r} must be positive", file="command line",
                         hint="the peak-to-peak amplitude, e.g. --amplitude 0.5mm")
    return value


def load_measured(path: str | os.PathLike, *, K0: float | str | None = None, model: str | None = None,
                  columns: str | dict | None = None, sheet: str | None = None,
                  amplitude: float | str | None = None) -> MeasuredData:
    """Load measured dynamic stiffness from a CSV file or an Excel workbook.

    Parameters
    ----------
    path : str or os.PathLike
        The file (format in :mod:`bushframe.data` and the docs page "Data files").
    K0 : float or str, optional
        Static stiffness [N/m] or a quantity string such as ``"1200 N/mm"``;
        overrides a ``# K0:`` comment and the sidecar.
    model : str, optional
        With a ``model`` column (bushframe's stiffness.csv), keep only the
        rows of this model; required if the file holds several models.
    columns : str or dict, optional
        Column mapping ``"frequency=Freq [Hz],magnitude=Kdyn [N/mm]"``
        (``--columns``); overrides the sidecar's ``columns:`` key by key.
    sheet : str, optional
        Worksheet of a workbook (default: the sidecar's ``sheet:``, else the first).
    amplitude : float or str, optional
        Peak-to-peak amplitude of a file without an amplitude column [m] or a
        quantity string with its unit such as ``"0.5 mm"`` (a string without
        a unit is refused; default: the sidecar's ``amplitude:``, also with a unit).

    Returns
    -------
    MeasuredData
        The points in file order, in SI.

    Raises
    ------
    InputError
        Missing or empty file, an ambiguous or unreadable header, missing
        columns, a bad value (non-numeric, non-finite, non-positive
        frequency/amplitude/magnitude), a duplicate (amplitude, frequency)
        point, or no data rows; located by file, line (or sheet and cell) and column.
    """
    name = os.fspath(path)
    side = read_sidecar(name)
    rows, comments, src = read_rows(name, sheet if sheet is not None else side.sheet)
    if not rows:
        empty = not comments and (src.sheet is not None or not read_text(name, limit=None).strip())
        raise src.error("the file is empty" if empty else "the file has no header row", hint=RECOGNISED_HINT)
    amplitude_m = _amplitude_arg(amplitude, side)
    at = find_header(rows, _mapping(columns, side))
    header_line, header_cells = rows[at]
    plan = plan_columns(header_cells, header_line, src, _mapping(columns, side), amplitude_m is not None)
    data_rows = rows[at + 1:]
    _check_widths(data_rows, plan.width, src)
    data_rows = _select_model(data_rows, plan, model, src)
    skipped = 0
    if plan.converged is not None and data_rows:
        keep = converged_mask(data_rows, plan.converged, src)
        skipped = int((~keep).sum())
        data_rows = [r for r, k in zip(data_rows, keep) if k]
    if not data_rows:
        raise src.error("no data rows" + (f" ({skipped} rows skipped as not converged)" if skipped
                                          else " after the header"))
    amps, freqs, K = points_from_rows(data_rows, plan, src, amplitude_m)
    return MeasuredData(amps, freqs, K, K0=_resolve_k0(K0, comments, side, src), source=name, skipped=skipped,
                        provenance=side.provenance)

