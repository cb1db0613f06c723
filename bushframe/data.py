"""Measured dynamic stiffness data: loading, checking and writing.

A data set is a table of points (peak-to-peak amplitude, frequency, complex
dynamic stiffness ``K = |K| exp(i phi)``), held in SI in :class:`MeasuredData`.

CSV files have a header row. Each quantity is read from the first of its
accepted columns that is present (extra columns are ignored):

========== ==========================================================
amplitude  ``amplitude_pp_m`` or ``amplitude_pp_mm``
frequency  ``frequency_hz``
stiffness  ``k_real_n_per_m`` + ``k_imag_n_per_m``, or
           ``stiffness_magnitude_n_per_m`` / ``stiffness_magnitude_n_per_mm``
           + ``loss_angle_rad`` / ``loss_angle_deg``
========== ==========================================================

If a ``converged`` column is present (bushframe's own stiffness.csv), rows
whose value is false or empty are skipped and counted. Leading comment lines
``# key: value`` may precede the header; ``# K0: 1.2e6 N/m`` gives the static
stiffness. So may a sidecar ``<stem>.meta.yaml`` next to the CSV (keys
``K0``, ``provenance``, ``description``). Precedence for K0: the ``K0``
argument, else the comment and the sidecar, which must agree if both are given.
"""
from __future__ import annotations

import csv
import io
import math
import os
import re
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .errors import InputError
from .units import parse_quantity, parse_unit
from .yamlio import did_you_mean, load_yaml, read_text

__all__ = ["MeasuredData", "load_measured", "write_measured_csv", "ENGINEERING_COLUMNS"]

ENGINEERING_COLUMNS = ("amplitude_pp_mm", "frequency_hz", "stiffness_magnitude_n_per_mm",
                       "loss_angle_deg")
"""Header of the shared engineering CSV format."""

_AMPLITUDE = {"amplitude_pp_m": "m", "amplitude_pp_mm": "mm"}
_MAGNITUDE = {"stiffness_magnitude_n_per_m": "N/m", "stiffness_magnitude_n_per_mm": "N/mm"}
_ANGLE = {"loss_angle_rad": "rad", "loss_angle_deg": "deg"}
_REAL, _IMAG = "k_real_n_per_m", "k_imag_n_per_m"
_ACCEPTED = ("accepted column sets: (1) " + ", ".join(ENGINEERING_COLUMNS) +
             "; (2) amplitude_pp_m, frequency_hz, stiffness_magnitude_n_per_m, loss_angle_rad "
             "(or loss_angle_deg); (3) amplitude_pp_m (or amplitude_pp_mm), frequency_hz, "
             f"{_REAL}, {_IMAG}")
_META_KEYS = ("K0", "provenance", "description")
_TRUE = {"true", "1", "yes", "y", "t"}
_FALSE = {"false", "0", "no", "n", "f", ""}
_COMMENT = re.compile(r"#\s*([A-Za-z_][\w ]*?)\s*:\s*(.*?)\s*")
_REL_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class MeasuredData:
    """Measured dynamic stiffness points, in SI.

    Parameters
    ----------
    amplitude_pp_m : ndarray
        Peak-to-peak displacement amplitude of each point [m].
    frequency_hz : ndarray
        Excitation frequency of each point [Hz].
    K : ndarray of complex
        Dynamic stiffness ``|K| exp(i phi)`` [N/m].
    K0 : float or None
        Static stiffness used to normalise error norms [N/m].
    source : str
        Where the data came from (file name).
    skipped : int
        Rows skipped as not converged when loading [-].
    provenance : str or None
        Free text on how the data were obtained.
    """

    amplitude_pp_m: np.ndarray
    frequency_hz: np.ndarray
    K: np.ndarray
    K0: float | None = None
    source: str = ""
    skipped: int = 0
    provenance: str | None = None

    def __post_init__(self) -> None:
        arrays = {"amplitude_pp_m": np.array(self.amplitude_pp_m, dtype=float),
                  "frequency_hz": np.array(self.frequency_hz, dtype=float),
                  "K": np.array(self.K, dtype=complex)}
        shapes = {a.shape for a in arrays.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 1:
            raise ValueError("amplitude_pp_m, frequency_hz and K must be 1-D arrays of one length")
        for name, array in arrays.items():
            array.setflags(write=False)
            object.__setattr__(self, name, array)
        if self.K0 is not None:
            object.__setattr__(self, "K0", float(self.K0))

    def __len__(self) -> int:
        return self.frequency_hz.size

    def amplitudes(self) -> np.ndarray:
        """Sorted distinct amplitudes (within 1e-9 relative) [m]."""
        distinct: list[float] = []
        for a in np.unique(self.amplitude_pp_m):
            if not distinct or a - distinct[-1] > _REL_TOL * abs(a):
                distinct.append(float(a))
        return np.array(distinct)

    def at_amplitude(self, a_m: float) -> MeasuredData:
        """The points at amplitude ``a_m`` [m] (1e-9 relative), sorted by frequency.

        Raises
        ------
        InputError
            If no point has that amplitude (the hint lists those present).
        """
        idx = np.flatnonzero(np.abs(self.amplitude_pp_m - a_m) <= _REL_TOL * abs(a_m))
        if idx.size == 0:
            present = ", ".join(f"{a * 1e3:g}" for a in self.amplitudes())
            raise InputError(f"no measured points at amplitude {a_m * 1e3:g} mm",
                             file=self.source or None, hint=f"amplitudes present: {present} mm")
        idx = idx[np.argsort(self.frequency_hz[idx], kind="stable")]
        return replace(self, amplitude_pp_m=self.amplitude_pp_m[idx],
                       frequency_hz=self.frequency_hz[idx], K=self.K[idx])

    @property
    def magnitude_n_per_mm(self) -> np.ndarray:
        """``|K|`` [N/mm]."""
        return np.abs(self.K) / 1e3

    @property
    def loss_angle_deg(self) -> np.ndarray:
        """Loss angle ``arg K`` [deg]."""
        return np.degrees(np.angle(self.K))


class _Rows:
    """Reads numbers from the rows of one CSV file with located errors."""

    def __init__(self, file: str):
        self.file = file

    def error(self, message: str, line: int | None, hint: str | None = None) -> InputError:
        return InputError(message, file=self.file, line=line, hint=hint)

    def number(self, rec: dict, column: str, line: int, *, positive: bool = False) -> float:
        text = rec[column]
        try:
            value = float(text)
        except ValueError:
            what = "empty value" if not text else f"non-numeric value {text!r}"
            raise self.error(f"{what} in column {column}", line,
                             hint="give a decimal number such as 1332.48") from None
        if not math.isfinite(value):
            raise self.error(f"non-finite value {text!r} in column {column}", line,
                             hint="give a finite number")
        if positive and value <= 0:
            raise self.error(f"{column} must be positive, got {text!r}", line,
                             hint="give a number > 0")
        return value

    def converged(self, text: str, line: int) -> bool:
        if text.lower() in _TRUE:
            return True
        if text.lower() in _FALSE:
            return False
        raise self.error(f"converged must be true or false, got {text!r}", line)


def _choose_columns(names: list[str], rows: _Rows, header_line: int) -> tuple:
    amplitude = next((c for c in _AMPLITUDE if c in names), None)
    if _REAL in names and _IMAG in names:
        stiffness: tuple | None = (_REAL, _IMAG)
    else:
        magnitude = next((c for c in _MAGNITUDE if c in names), None)
        angle = next((c for c in _ANGLE if c in names), None)
        stiffness = (magnitude, angle) if magnitude and angle else None
    missing = []
    if amplitude is None:
        missing.append("amplitude_pp_mm (or amplitude_pp_m)")
    if "frequency_hz" not in names:
        missing.append("frequency_hz")
    if stiffness is None:
        if _REAL in names or _IMAG in names:
            missing.append(_IMAG if _REAL in names else _REAL)
        elif any(c in names for c in _MAGNITUDE):
            missing.append("loss_angle_deg (or loss_angle_rad)")
        elif any(c in names for c in _ANGLE):
            missing.append("stiffness_magnitude_n_per_mm (or stiffness_magnitude_n_per_m)")
        else:
            missing.append("the stiffness (stiffness_magnitude_n_per_mm and loss_angle_deg, "
                           f"or {_REAL} and {_IMAG})")
    if missing:
        hint = _ACCEPTED
        if len(names) == 1 and (";" in names[0] or "\t" in names[0]):
            hint = "the file seems to use ';' or tabs between values; use commas. " + hint
        raise rows.error(f"missing column(s): {'; '.join(missing)} (the header has: "
                         f"{', '.join(names)})", header_line, hint=hint)
    return amplitude, stiffness


def _k0(value: object, file: str | None, line: int | None, column: int | None = None) -> float:
    k0 = parse_quantity(value, expected="N/m", file=file, line=line, column=column)
    if k0 <= 0:
        raise InputError(f"K0 must be positive, got {value!r}", file=file, line=line,
                         column=column, hint="e.g. K0: 1.2e6 N/m")
    return k0


def _read_sidecar(csv_path: str) -> tuple[float | None, int | None, str | None, str | None]:
    """K0, its line, provenance and the sidecar name, from ``<stem>.meta.yaml``."""
    meta = Path(csv_path).with_suffix(".meta.yaml")
    if not meta.is_file():
        return None, None, None, None
    data, loc = load_yaml(meta)
    for key in data:
        if key not in _META_KEYS:
            guess = did_you_mean(key, _META_KEYS)
            raise loc.error((key,), f"unknown key {key!r} in the data sidecar" +
                            (f"; did you mean {guess!r}?" if guess else ""),
                            hint=f"allowed keys: {', '.join(_META_KEYS)}", at_key=True)
    k0 = line = None
    if "K0" in data:
        line, column = loc.where(("K0",))
        k0 = _k0(data["K0"], loc.file, line, column)
    provenance = data.get("provenance")
    if provenance is not None and not isinstance(provenance, str):
        raise loc.error(("provenance",), "provenance must be text")
    return k0, line, provenance, loc.file


def load_measured(path: str | os.PathLike, *, K0: float | str | None = None,
                  model: str | None = None) -> MeasuredData:
    """Load measured dynamic stiffness from a CSV file.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file (format in the module docstring).
    K0 : float or str, optional
        Static stiffness [N/m] or a quantity string such as ``"1200 N/mm"``;
        overrides a ``# K0:`` comment and the sidecar.
    model : str, optional
        With a ``model`` column (bushframe's stiffness.csv), keep only the
        rows of this model; required if the file holds several models.

    Returns
    -------
    MeasuredData
        The points in file order, in SI.

    Raises
    ------
    InputError
        Missing or empty file, missing columns, a bad value (non-numeric,
        non-finite, non-positive frequency/amplitude/magnitude), a duplicate
        (amplitude, frequency) point, or no data rows; located by file and
        1-based line.
    """
    name = os.fspath(path)
    rows = _Rows(name)
    lines = read_text(name, limit=None).splitlines()
    start, comments = 0, {}
    while start < len(lines) and (not lines[start].strip() or lines[start].lstrip()[:1] == "#"):
        match = _COMMENT.fullmatch(lines[start].strip())
        if match:
            comments[match[1].lower()] = (match[2], start + 1)
        start += 1
    if start == len(lines):
        raise rows.error("the file is empty" if not comments and not "".join(lines).strip()
                         else "the file has no header row", None, hint=_ACCEPTED)
    reader = csv.reader(lines[start:])
    header_line = start + 1
    names = [c.strip().lower() for c in next(reader)]
    dup = next((c for c in names if names.count(c) > 1), None)
    if dup is not None:
        raise rows.error(f"column {dup!r} appears twice in the header", header_line)
    amplitude, stiffness = _choose_columns(names, rows, header_line)

    records = []
    for row in reader:
        line = start + reader.line_num
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(names):
            raise rows.error(f"row has {len(row)} values but the header has {len(names)} "
                             "columns", line)
        records.append((line, {n: v.strip() for n, v in zip(names, row)}))
    if "model" in names:
        models = sorted({rec["model"] for _, rec in records})
        if model is None and len(models) > 1:
            raise rows.error(f"the file holds several models ({', '.join(models)})", None,
                             hint="choose one with model=...")
        if model is not None:
            if model not in models:
                raise rows.error(f"no rows of model {model!r}", None,
                                 hint=f"models present: {', '.join(models)}")
            records = [(line, rec) for line, rec in records if rec["model"] == model]
    elif model is not None:
        raise rows.error(f"model={model!r} given but the file has no 'model' column", None)

    amp_factor = parse_unit(_AMPLITUDE[amplitude]).factor
    first_line: dict[tuple[float, float], int] = {}
    amps, freqs, ks = [], [], []
    skipped = 0
    for line, rec in records:
        if "converged" in rec and not rows.converged(rec["converged"], line):
            skipped += 1
            continue
        amp = rows.number(rec, amplitude, line, positive=True) * amp_factor
        freq = rows.number(rec, "frequency_hz", line, positive=True)
        if stiffness == (_REAL, _IMAG):
            k = complex(rows.number(rec, _REAL, line), rows.number(rec, _IMAG, line))
            if k == 0:
                raise rows.error("the stiffness is zero", line, hint="|K| must be positive")
        else:
            magnitude = rows.number(rec, stiffness[0], line, positive=True)
            angle = rows.number(rec, stiffness[1], line)
            k = (magnitude * parse_unit(_MAGNITUDE[stiffness[0]]).factor
                 * np.exp(1j * angle * parse_unit(_ANGLE[stiffness[1]]).factor))
        key = (float(f"{amp:.12g}"), float(f"{freq:.12g}"))
        if key in first_line:
            raise rows.error(f"duplicate point: amplitude {amp * 1e3:g} mm, frequency {freq:g} Hz "
                             f"on lines {first_line[key]} and {line}", line,
                             hint="each (amplitude, frequency) pair may appear once")
        first_line[key] = line
        amps.append(amp)
        freqs.append(freq)
        ks.append(k)
    if not amps:
        raise rows.error("no data rows" + (f" ({skipped} rows skipped as not converged)"
                                           if skipped else " after the header"), None)

    side_k0, side_line, provenance, side_name = _read_sidecar(name)
    if K0 is not None:
        k0 = _k0(K0, None, None)
    else:
        k0 = side_k0
        if "k0" in comments:
            text, line = comments["k0"]
            k0 = _k0(text, name, line)
            if side_k0 is not None and not math.isclose(k0, side_k0, rel_tol=1e-12):
                raise rows.error(f"K0 {text!r} on line {line} differs from K0 = {side_k0:g} N/m "
                                 f"in {side_name} (line {side_line})", line,
                                 hint="give K0 in one place only")
    return MeasuredData(np.array(amps), np.array(freqs), np.array(ks), K0=k0, source=name,
                        skipped=skipped, provenance=provenance)


def write_measured_csv(path: str | os.PathLike, data: MeasuredData, *,
                       k0_comment: bool = True) -> None:
    """Write ``data`` in the shared engineering CSV format, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; written to a temporary file in the same directory and
        then renamed over ``path``.
    data : MeasuredData
        The points, written in their order with 12 significant digits.
    k0_comment : bool
        Write a leading ``# K0: <value> N/m`` line when ``data.K0`` is set
        (read back by :func:`load_measured`).
    """
    buffer = io.StringIO()
    if k0_comment and data.K0 is not None:
        buffer.write(f"# K0: {data.K0:.12g} N/m\n")
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(ENGINEERING_COLUMNS)
    for a, f, m, phi in zip(data.amplitude_pp_m / 1e-3, data.frequency_hz,
                            data.magnitude_n_per_mm, data.loss_angle_deg):
        writer.writerow([f"{v:.12g}" for v in (a, f, m, phi)])
    target = Path(path)
    try:
        mode = target.stat().st_mode & 0o777 if target.exists() else 0o644
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                                   dir=target.parent)
    except OSError as exc:
        raise InputError(f"cannot write file: {exc.strerror or exc}", file=str(target)) from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(buffer.getvalue())
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
