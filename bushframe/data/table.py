"""From the rows of a table (CSV or a worksheet) to measured points: the header row, the columns, the values.

Every error names the file, the line (CSV) or row and cell (worksheet), the
column and the fix.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..yamlio import did_you_mean
from .columns import (COLUMN_KEYS, EXAMPLE_UNITS, Header, classify_header, describe_quantity, mapped_header, same_header,
                      split_mapped)

__all__ = ["Source", "Mapped", "ColumnPlan", "find_header", "plan_columns", "column_letter"]

#: Rows searched for the header row (lines above the table are skipped).
MAX_PREAMBLE_ROWS = 50
_TRUE = {"true", "1", "yes", "y", "t"}
_FALSE = {"false", "0", "no", "n", "f", ""}
_EXAMPLES = {
    "frequency": "'Frequency [Hz]' or frequency_hz",
    "amplitude": "'Amplitude p-p [mm]' or amplitude_pp_mm, or --amplitude for a file of one amplitude",
    "magnitude": "'|K*| [N/mm]' or stiffness_magnitude_n_per_mm",
    "angle": "'Phase [deg]' or loss_angle_deg",
    "storage": "\"K' [N/m]\" or k_real_n_per_m",
    "loss": "\"K'' [N/m]\" or k_imag_n_per_m",
}
_PARTNER = {"magnitude": "angle", "angle": "magnitude", "storage": "loss", "loss": "storage"}
RECOGNISED_HINT = ("headers with a unit such as 'Frequency [Hz]', 'Amplitude p-p [mm]', '|K*| [N/mm]', "
                   "'Phase [deg]', \"K' [N/m]\", \"K'' [N/m]\" are recognised, and bushframe's own columns "
                   "amplitude_pp_mm, frequency_hz, stiffness_magnitude_n_per_mm, loss_angle_deg (or amplitude_pp_m, "
                   "stiffness_magnitude_n_per_m, loss_angle_rad, k_real_n_per_m, k_imag_n_per_m); map any other "
                   "header with --columns KEY=HEADER (keys " + ", ".join(COLUMN_KEYS) + ") or the columns: key "
                   "of the <name>.meta.yaml sidecar (see the docs page 'Data files')")


def column_letter(index: int) -> str:
    """0-based column index -> spreadsheet letters (0 -> A, 26 -> AA)."""
    letters = ""
    index += 1
    while index:
        index, rem = divmod(index - 1, 26)
        letters = chr(65 + rem) + letters
    return letters


@dataclass(frozen=True)
class Source:
    """Where rows come from, for located errors: a CSV file, or a worksheet of a workbook.

    Parameters
    ----------
    file : str
        The file.
    sheet : str, optional
        The worksheet (workbooks): cells are then named ``B5``.
    """

    file: str
    sheet: str | None = None

    @property
    def row_word(self) -> str:
        """``line`` (CSV) or ``row`` (worksheet)."""
        return "row" if self.sheet is not None else "line"

    def column(self, header: Header) -> str:
        """``column 3 'Phase [deg]'`` (CSV) or ``column C 'Phase [deg]'`` (worksheet)."""
        number = column_letter(header.index) if self.sheet is not None else str(header.index + 1)
        return f"column {number} {header.text!r}"

    def error(self, message: str, line: int | None = None, index: int | None = None,
              hint: str | None = None) -> InputError:
        """An InputError at ``line`` (CSV line or worksheet row) and 0-based column ``index``."""
        if self.sheet is not None:
            cell = f", cell {column_letter(index)}{line}" if line is not None and index is not None else ""
            message += f" (sheet {self.sheet!r}{cell})"
        return InputError(message, file=self.file, line=line, column=None if index is None else index + 1,
                          hint=hint)


@dataclass(frozen=True)
class Mapped:
    """A ``--columns`` / sidecar ``columns:`` entry: the header text and where the mapping was given."""

    header: str
    origin: str


@dataclass
class ColumnPlan:
    """The columns of one table: quantity -> header, the stiffness form, the model and converged columns."""

    columns: dict[str, Header] = field(default_factory=dict)
    stiffness: str = "polar"           # "polar" (|K|, angle), "rect" (K', K'') or "both" (rect, polar checked)
    model: int | None = None
    converged: int | None = None
    width: int = 0                     # number of header cells (trailing empty cells dropped)


def _text(cell) -> str:
    return "" if cell is None else str(cell).strip()


def _names_quantities(cells, mapping: dict[str, Mapped]) -> int:
    """How many distinct quantities the cells of one row name (recognised or mapped)."""
    found = set()
    for cell in cells:
        text = _text(cell)
        if not text:
            continue
        quantity = classify_header(text).quantity
        if quantity:
            found.add(quantity)
        for key, m in mapping.items():
            if any(same_header(text, name) for name, _ in split_mapped(m.header)):
                found.add(key)
    return len(found)


def _looks_numeric(cell) -> bool:
    if isinstance(cell, (int, float)) and not isinstance(cell, bool):
        return True
    try:
        float(_text(cell))
    except ValueError:
        return False
    return True


def find_header(rows: list[tuple[int, list]], mapping: dict[str, Mapped]) -> int:
    """Index in ``rows`` of the header row: the first that names two quantities, searched up to the first data row.

    Without such a row, the first row (whose missing columns the error then names).
    """
    for i, (_, cells) in enumerate(rows[:MAX_PREAMBLE_ROWS]):
        if _names_quantities(cells, mapping) >= 2:
            return i
        if sum(_looks_numeric(c) for c in cells if _text(c)) >= 2:
            break
    return 0


def _find_mapped(key: str, m: Mapped, texts: list[str], line: int, src: Source) -> tuple[int, str | None]:
    """Column index of a mapped header (and a unit the mapping adds), or a located error."""
    for name, unit in split_mapped(m.header):
        found = [i for i, t in enumerate(texts) if same_header(t, name)]
        if len(found) > 1:
            raise src.error(f"{m.origin} {key}={m.header!r}: the header on {src.row_word} {line} has "
                            f"{len(found)} columns of that name", line, found[1],
                            hint="rename one of them in the file")
        if found:
            return found[0], unit
    present = [t for t in texts if t]
    guess = next((g for g in (did_you_mean(name, present) for name, _ in split_mapped(m.header)[::-1]) if g), None)
    raise src.error(f"{m.origin} {key}={m.header!r}: no such column in the header on {src.row_word} {line}",
                    line, hint=(f"did you mean {guess!r}? " if guess else "")
                    + "the header has: " + ", ".join(repr(t) for t in present))


def _auto_candidates(headers: list[Header], quantity: str, taken: set[int]) -> list[Header]:
    return [h for h in headers if h.quantity == quantity and not h.rejected and h.index not in taken]


def _map_key(header: Header) -> str:
    if header.quantity != "amplitude":
        return header.quantity
    return {"pp": "amplitude_pp", "peak": "amplitude_peak"}.get(header.kind, "amplitude_pp (or amplitude_peak)")


def _choose(headers, quantity, taken, line, src: Source) -> Header | None:
    """The one candidate column of ``quantity``; errors for two, or for one that cannot be read."""
    found = _auto_candidates(headers, quantity, taken)
    if len(found) > 1:
        listed = ", ".join(src.column(h) for h in found)
        raise src.error(f"{describe_quantity(quantity)} could be any of {listed} (header on {src.row_word} {line})",
                        line, found[1].index,
                        hint=f"say which with --columns {_map_key(found[0])}={found[0].text!r} (or the sidecar's "
                             "columns: key), or rename the others")
    if not found:
        return None
    h = found[0]
    if h.problem:
        unit = EXAMPLE_UNITS[quantity]
        if h.quantity == "amplitude" and h.unit is not None:
            fix = (f"rename it to say p-p or peak (e.g. 'Amplitude p-p [{h.unit}]'), or map it with "
                   f"--columns amplitude_pp={h.text!r} (or amplitude_peak={h.text!r})")
        else:
            fix = (f"write the unit in the header ('{h.text} [{unit}]'), or give it in a mapping: "
                   f"--columns {_map_key(h)}='{h.text} [{unit}]'")
        raise src.error(f"{src.column(h)} on {src.row_word} {line} looks like {describe_quantity(quantity)} but "
                        f"{h.problem}", line, h.index, hint=fix)
    return h


def _missing_error(missing: list[str], plan: ColumnPlan, headers: list[Header], texts: list[str], line: int,
                   src: Source) -> InputError:
    parts = []
    for q in missing:
        partner = plan.columns.get(_PARTNER.get(q, ""))
        with_it = f" to go with {src.column(partner)}" if partner is not None else ""
        parts.append(f"{describe_quantity(q)}{with_it} (a column such as {_EXAMPLES[q]})" if q != "stiffness" else
                     "the stiffness: |K*| and the phase (such as '|K*| [N/mm]', 'Phase [deg]'; "
                     "stiffness_magnitude_n_per_mm, loss_angle_deg) or K' and K'' (such as \"K' [N/m]\", "
                     "\"K'' [N/m]\"; k_real_n_per_m, k_imag_n_per_m)")
    rejected = [f"{src.column(h)} {h.problem}" for h in headers if h.rejected]
    hint = ("; ".join(rejected) + ". " if rejected else "") + RECOGNISED_HINT
    present = [t for t in texts if t]
    if len(present) == 1 and (";" in present[0] or "\t" in present[0]):
        hint = "the file seems to use ';' or tabs between values; use commas. " + hint
    return src.error(f"missing column(s): {'; '.join(parts)} (the header on {src.row_word} {line} has: "
                     f"{', '.join(present) or 'nothing'})", line, hint=hint)


def _check_duplicates(headers: list[Header], texts: list[str], line: int, src: Source) -> None:
    seen: dict[str, int] = {}
    for h in headers:
        key = h.text.lower()
        if not key:
            continue
        if key in seen and (h.quantity or key in ("model", "converged")):
            raise src.error(f"column {h.text!r} appears twice in the header", line, h.index,
                            hint="rename or remove one of them")
        seen[key] = h.index


def plan_columns(cells: list, line: int, src: Source, mapping: dict[str, Mapped],
                 amplitude_given: bool) -> ColumnPlan:
    """Which column holds which quantity, from the header row ``cells`` on ``line`` and the mapping.

    Raises
    ------
    InputError
        A mapped header that is not in the file, a quantity two columns could
        hold, a column that names a quantity without a unit or with an
        unusable one, missing columns, or an amplitude column beside
        ``--amplitude``.
    """
    texts = [_text(c) for c in cells]
    while texts and not texts[-1]:
        texts.pop()
    headers = [classify_header(t, i) for i, t in enumerate(texts)]
    _check_duplicates(headers, texts, line, src)
    plan = ColumnPlan(width=len(texts))
    for key, m in mapping.items():
        index, unit = _find_mapped(key, m, texts, line, src)
        h = mapped_header(key, texts[index], index, unit)
        if h.problem:
            raise src.error(f"{m.origin} {key}: {src.column(h)} {h.problem}", line, index,
                            hint=f"give the unit in the mapping, e.g. {key}='{h.text} [unit]'"
                            if h.unit is None else None)
        plan.columns[h.quantity] = h
    taken = {h.index for h in plan.columns.values()}
    skip = set()                       # a mapped stiffness pair: the other pair is not looked for
    if {"storage", "loss"} & set(mapping):
        skip |= {"magnitude", "angle"}
    if {"magnitude", "angle"} & set(mapping):
        skip |= {"storage", "loss"}
    for quantity in ("frequency", "amplitude", "magnitude", "angle", "storage", "loss"):
        if quantity not in plan.columns and quantity not in skip:
            chosen = _choose(headers, quantity, taken, line, src)
            if chosen is not None:
                plan.columns[quantity] = chosen
    cols = plan.columns
    if amplitude_given and "amplitude" in cols:
        raise src.error(f"the amplitude is given by --amplitude (or the sidecar) and the file has "
                        f"{src.column(cols['amplitude'])}", line, cols["amplitude"].index,
                        hint="drop --amplitude (the sidecar's amplitude:) to read the column")
    polar, rect = "magnitude" in cols and "angle" in cols, "storage" in cols and "loss" in cols
    plan.stiffness = "both" if polar and rect else "rect" if rect else "polar"
    missing = [q for q in ("amplitude", "frequency") if q not in cols and not (q == "amplitude" and amplitude_given)]
    if not (polar or rect):
        halves = [q for q in ("magnitude", "angle", "storage", "loss") if q in cols]
        missing += [_PARTNER[q] for q in halves] if halves else ["stiffness"]
    if missing:
        raise _missing_error(missing, plan, headers, texts, line, src)
    plan.model = next((h.index for h in headers if h.text.lower() == "model"), None)
    plan.converged = next((h.index for h in headers if h.text.lower() == "converged"), None)
    return plan


# ---------------------------------------------------------------------------
# values
# ---------------------------------------------------------------------------

def _cell_number(cell) -> tuple[float, str | None]:
    """A cell as a float, or NaN and what is wrong with it."""
    if isinstance(cell, bool):
        return np.nan, f"non-numeric value {cell!r}"
    if isinstance(cell, (int, float)):
        return float(cell), None
    text = _text(cell)
    if not text:
        return np.nan, "empty value"
    try:
        return float(text), None
    except ValueError:
        return np.nan, f"non-numeric value {text!r}"


class ColumnValues:
    """The values of one column over the data rows, with the first located problem of each kind."""

    def __init__(self, rows: list[tuple[int, list]], header: Header):
        self.header = header
        parsed = [_cell_number(cells[header.index] if header.index < len(cells) else None) for _, cells in rows]
        self.values = np.array([v for v, _ in parsed], dtype=float)
        self.problems = [p for _, p in parsed]
        self.cells = [_text(cells[header.index]) if header.index < len(cells) else "" for _, cells in rows]

    def first_problem(self, positive: bool = False) -> tuple[int, str, str] | None:
        """(row position, message, hint) of the first bad cell, or None."""
        bad = [i for i, p in enumerate(self.problems) if p]
        nonfinite = np.flatnonzero(~np.isfinite(self.values) & np.array([p is None for p in self.problems],
                                                                        dtype=bool))
        notpos = np.flatnonzero(np.isfinite(self.values) & (self.values <= 0)) if positive else np.array([], int)
        found = []
        if bad:
            found.append((bad[0], f"{self.problems[bad[0]]}", "give a decimal number such as 1332.48"))
        if nonfinite.size:
            i = int(nonfinite[0])
            found.append((i, f"non-finite value {self.cells[i]!r}", "give a finite number"))
        if notpos.size:
            i = int(notpos[0])
            found.append((i, f"must be positive, got {self.cells[i]!r}", "give a number > 0"))
        return min(found) if found else None


def converged_mask(rows: list[tuple[int, list]], index: int, src: Source) -> np.ndarray:
    """Rows whose ``converged`` cell is true (false or empty: skipped); another value is an error."""
    keep = np.zeros(len(rows), dtype=bool)
    for i, (line, cells) in enumerate(rows):
        cell = cells[index] if index < len(cells) else None
        text = ("true" if cell else "false") if isinstance(cell, bool) else _text(cell).lower()
        if text in _TRUE:
            keep[i] = True
        elif text not in _FALSE:
            raise src.error(f"converged must be true or false, got {_text(cell)!r}", line, index)
    return keep
