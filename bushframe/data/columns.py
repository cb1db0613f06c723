"""Which column of a data table holds which quantity.

A header cell is split into a name and a unit (``Frequency [Hz]``,
``|K*| (N/mm)``, ``f / Hz``); the name is compared with the documented
synonyms of each quantity (:data:`SYNONYMS`, compared without case, spaces,
``_``, ``-`` and ``.``) and the unit is read by :func:`bushframe.units.parse_unit`
and checked against the quantity's dimension. An amplitude must say whether
it is peak-to-peak (``p-p``, ``pp``, ``peak-to-peak``, ...) or peak
(``peak``, ``0-p``, ``single``, ...): :data:`PEAK_TO_PEAK_WORDS`,
:data:`PEAK_WORDS`. Anything else is mapped explicitly
(``--columns frequency=...``, the sidecar's ``columns:`` key), see
:func:`parse_column_mapping`. Nothing is guessed: a quantity named by two
columns, an amplitude that does not say p-p or peak, a header without a unit
or with one of the wrong dimension is an error naming the column and the fix.
"""
from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass

from ..errors import InputError
from ..units import parse_unit
from ..yamlio import did_you_mean

__all__ = ["QUANTITIES", "COLUMN_KEYS", "SYNONYMS", "PEAK_TO_PEAK_WORDS", "PEAK_WORDS", "LEGACY_COLUMNS",
           "EXAMPLE_UNITS", "Header", "classify_header", "mapped_header", "split_mapped", "same_header",
           "unit_factor", "parse_column_mapping", "normalise_name", "describe_quantity"]

#: The quantities a data table may hold.
QUANTITIES = ("frequency", "amplitude", "magnitude", "angle", "storage", "loss")

#: Keys of ``--columns`` and of the sidecar's ``columns:``: the quantities, and the amplitude with its kind.
COLUMN_KEYS = ("frequency", "amplitude", "amplitude_pp", "amplitude_peak", "magnitude", "angle", "storage", "loss")

#: Header names recognised for each quantity, as documented (compared by :func:`normalise_name`).
SYNONYMS: dict[str, tuple[str, ...]] = {
    "frequency": ("Frequency", "Freq", "f", "Excitation frequency", "Test frequency"),
    "amplitude": ("Amplitude", "Ampl", "Amp", "Displacement", "Displacement amplitude", "Excitation amplitude",
                  "Dynamic amplitude", "Stroke", "x_a"),
    "magnitude": ("|K*|", "|K|", "|K_dyn|", "K*", "K_dyn", "abs(K)", "abs(K*)", "Magnitude", "Stiffness magnitude",
                  "Dynamic stiffness", "Dyn. stiffness", "Dynamic stiffness magnitude"),
    "angle": ("Phase", "Phase angle", "Phase shift", "Loss angle", "Angle", "delta", "δ", "phi", "φ"),
    "storage": ("K'", "K*'", "Re(K)", "Re(K*)", "Re K", "K_real", "K_re", "Storage stiffness", "In-phase stiffness"),
    "loss": ("K''", "K*''", "Im(K)", "Im(K*)", "Im K", "K_imag", "K_im", "Loss stiffness", "Quadrature stiffness",
             "Out-of-phase stiffness"),
}

#: Words that make an amplitude peak-to-peak (bushframe's convention).
PEAK_TO_PEAK_WORDS = ("p-p", "pp", "pk-pk", "peak-to-peak", "peak to peak", "ptp", "double")
#: Words that make an amplitude a peak (zero-to-peak, single) amplitude: it is doubled.
PEAK_WORDS = ("peak", "pk", "0-p", "0-pk", "0-peak", "zero-to-peak", "single")
_RMS_WORDS = ("rms",)

#: bushframe's own column names: quantity, unit, amplitude kind.
LEGACY_COLUMNS: dict[str, tuple[str, str, str | None]] = {
    "amplitude_pp_m": ("amplitude", "m", "pp"), "amplitude_pp_mm": ("amplitude", "mm", "pp"),
    "frequency_hz": ("frequency", "Hz", None),
    "stiffness_magnitude_n_per_m": ("magnitude", "N/m", None),
    "stiffness_magnitude_n_per_mm": ("magnitude", "N/mm", None),
    "loss_angle_rad": ("angle", "rad", None), "loss_angle_deg": ("angle", "deg", None),
    "k_real_n_per_m": ("storage", "N/m", None), "k_imag_n_per_m": ("loss", "N/m", None),
}

_SI_UNIT = {"frequency": "Hz", "amplitude": "m", "magnitude": "N/m", "angle": "rad", "storage": "N/m",
            "loss": "N/m"}
#: A typical unit of each quantity, for messages.
EXAMPLE_UNITS = {"frequency": "Hz", "amplitude": "mm", "magnitude": "N/mm", "angle": "deg", "storage": "N/mm",
                 "loss": "N/mm"}
_DESCRIPTION = {"frequency": "the frequency", "amplitude": "the amplitude", "magnitude": "the magnitude |K*|",
                "angle": "the loss angle (phase)", "storage": "the storage stiffness K'",
                "loss": "the loss stiffness K''"}
_DIMENSION_NAME = {"frequency": "a frequency", "amplitude": "a length", "magnitude": "a stiffness",
                   "angle": "an angle", "storage": "a stiffness", "loss": "a stiffness"}
_PRIMES = str.maketrans({"′": "'", "’": "'", "‘": "'", "`": "'", "´": "'", "″": "''", "＊": "*", "∗": "*"})


def _words(words) -> re.Pattern:
    alternatives = "|".join(re.escape(w).replace(r"\ ", r"[\s_]+") for w in sorted(words, key=len, reverse=True))
    return re.compile(rf"(?<![a-z0-9])(?:{alternatives})(?![a-z0-9])")


_PP, _PEAK, _RMS = _words(PEAK_TO_PEAK_WORDS), _words(PEAK_WORDS), _words(_RMS_WORDS)
_TRAILING_GROUP = re.compile(r"^(?P<name>.*?)\s*[\[(](?P<unit>[^\[\]()]*)[\])]\s*$", re.S)
_SLASH_UNIT = re.compile(r"^(?P<name>.*\S)\s+/\s+(?P<unit>[^/\s][^/]*)$", re.S)
_UNIT_WORDS = {"°": "deg", "degree": "deg", "degrees": "deg", "grad": "deg", "hertz": "Hz"}


def normalise_name(text: str) -> str:
    """A header name as compared with the synonyms: lower case, primes unified, no spaces, ``_``, ``-`` or ``.``."""
    text = unicodedata.normalize("NFKC", text).translate(_PRIMES).lower()
    return re.sub(r"[\s_.\-]+", "", text)


_LOOKUP = {normalise_name(s): q for q, names in SYNONYMS.items() for s in names}
if len(_LOOKUP) != sum(len(v) for v in SYNONYMS.values()):  # pragma: no cover - a table edit gone wrong
    raise RuntimeError("two quantities share a synonym")


def describe_quantity(quantity: str) -> str:
    """``"the amplitude"``, ``"the magnitude |K*|"``, ... for messages."""
    return _DESCRIPTION[quantity]


@dataclass(frozen=True)
class Header:
    """What one header cell says.

    Parameters
    ----------
    index : int
        0-based position of the column.
    text : str
        The cell as in the file (stripped).
    quantity : str or None
        The quantity its name is a synonym of (one of :data:`QUANTITIES`), or None.
    unit : str or None
        Its unit as written (``"N/mm"``), None if it gives none.
    factor : float or None
        The unit's SI factor; None without a usable unit.
    kind : {"pp", "peak"} or None
        An amplitude's kind (peak-to-peak or peak), None if it does not say.
    problem : str or None
        Why the column cannot be read as ``quantity`` as it stands (no unit,
        a unit of another dimension, an amplitude of unknown kind, ...).
    rejected : bool
        The problem rules the column out (a unit that is not understood or of
        another dimension, an RMS amplitude): it names the quantity but is
        not a candidate for it. Without a unit or an amplitude's kind it
        stays a candidate that cannot be read until the header or a mapping
        says more.
    """

    index: int
    text: str
    quantity: str | None = None
    unit: str | None = None
    factor: float | None = None
    kind: str | None = None
    problem: str | None = None
    rejected: bool = False


def _amplitude_kind(name: str) -> tuple[str, str | None, str | None]:
    """The name without its p-p / peak / rms words, the kind and a problem (two kinds, rms)."""
    low = unicodedata.normalize("NFKC", name).lower().replace("_", " ")
    kinds = []
    for kind, pattern in (("pp", _PP), ("peak", _PEAK), ("rms", _RMS)):
        if pattern.search(low):
            kinds.append(kind)
            low = pattern.sub(" ", low)
    low = re.sub(r"[\[\]()]", " ", low)
    if "rms" in kinds:
        return low, None, "it is an RMS amplitude; bushframe reads peak-to-peak or peak amplitudes"
    if len(kinds) > 1:
        return low, None, "it says both peak-to-peak and peak"
    return low, (kinds[0] if kinds else None), None


def _split_unit(text: str) -> list[tuple[str, str | None]]:
    """Readings of a header as (name, unit text or None): with a trailing ``[unit]``/``(unit)``/``/ unit``, then whole."""
    readings = []
    for pattern in (_TRAILING_GROUP, _SLASH_UNIT):
        m = pattern.match(text)
        if m and m["name"].strip():
            readings.append((m["name"].strip(), m["unit"].strip()))
    readings.append((text, None))
    return readings


def _unit_words(unit: str) -> str:
    """Spellings the unit parser does not know, in its terms: ``°`` -> ``deg``, ``degree`` -> ``deg``."""
    unit = unicodedata.normalize("NFKC", unit).strip()
    return _UNIT_WORDS.get(unit.lower(), unit.replace("°", "deg"))


def unit_factor(quantity: str, unit: str) -> tuple[float | None, str | None]:
    """The SI factor of ``unit`` for ``quantity``, or a problem (unknown unit, wrong dimension).

    Angles take ``deg`` or ``rad`` only; a frequency in ``rad/s`` is refused
    (the unit parser would read it as Hz).
    """
    spelled = _unit_words(unit)
    try:
        parsed = parse_unit(spelled)
    except InputError as exc:
        return None, f"its unit '{unit}' is not understood ({exc.message})"
    if quantity == "angle":
        if spelled not in ("deg", "rad"):
            return None, f"its unit '{unit}' is not an angle unit (give deg or rad)"
        return parsed.factor, None
    if quantity == "frequency" and re.search(r"rad|deg", spelled):
        return None, f"its unit '{unit}' is an angular frequency; give the frequency in Hz"
    if not parsed.same_dimension(parse_unit(_SI_UNIT[quantity])):
        return None, (f"its unit '{unit}' (dimension {parsed.dimension}) is not {_DIMENSION_NAME[quantity]}, "
                      f"e.g. {EXAMPLE_UNITS[quantity]}")
    return parsed.factor, None


def _with_unit(index: int, text: str, quantity: str, unit: str | None, kind: str | None,
               problem: str | None) -> Header:
    factor, rejected = None, problem is not None
    if problem is None and unit is not None:
        factor, problem = unit_factor(quantity, unit)
        rejected = problem is not None
    if problem is None and unit is None:
        problem = f"it gives no unit (write it as '{text} [{EXAMPLE_UNITS[quantity]}]')"
    if problem is None and quantity == "amplitude" and kind is None:
        problem = "it does not say whether the amplitude is peak-to-peak or peak"
    return Header(index, text, quantity, unit, factor, kind, problem, rejected)


def classify_header(text: str, index: int = 0) -> Header:
    """Read one header cell: its quantity (if a synonym), unit, amplitude kind and any problem.

    Parameters
    ----------
    text : str
        The header cell.
    index : int
        0-based column position (kept in the result).
    """
    text = str(text).strip()
    legacy = LEGACY_COLUMNS.get(text.lower())
    if legacy is not None:
        quantity, unit, kind = legacy
        return Header(index, text, quantity, unit, parse_unit(unit).factor, kind)
    for name, unit in _split_unit(text):
        bare, kind, problem = _amplitude_kind(name)
        quantity = _LOOKUP.get(normalise_name(name))
        if quantity is None and _LOOKUP.get(normalise_name(bare)) == "amplitude":
            quantity = "amplitude"
        if quantity is None:
            continue
        if quantity == "amplitude" and unit is not None:
            unit_bare, unit_kind, unit_problem = _amplitude_kind(unit)   # "[mm p-p]"
            if unit_kind and not kind:
                kind, unit = unit_kind, unit_bare.strip() or None
            problem = problem or unit_problem
        if quantity != "amplitude":
            kind, problem = None, None
        return _with_unit(index, text, quantity, unit, kind, problem)
    return Header(index, text)


def mapped_header(key: str, text: str, index: int, unit: str | None) -> Header:
    """The header of a column mapped to ``key`` by ``--columns`` / ``columns:`` (its own reading ignored).

    ``unit``: a unit given in the mapping (``"Stroke [mm]"``) for a header
    that has none.
    """
    quantity = "amplitude" if key.startswith("amplitude") else key
    own = classify_header(text, index)
    head_unit = None
    for name, u in _split_unit(text):
        if u is not None and unit_factor(quantity, u)[1] is None:
            head_unit = u
            break
    if unit is not None and head_unit is not None and unit_factor(quantity, unit)[0] != \
            unit_factor(quantity, head_unit)[0]:
        return Header(index, text, quantity, problem=f"the mapping gives the unit '{unit}' but the header says "
                                                        f"'{head_unit}'")
    kind, problem = {"amplitude_pp": "pp", "amplitude_peak": "peak"}.get(key), None
    if quantity == "amplitude":
        _, said, problem = _amplitude_kind(text)
        if kind and said and said != kind:
            problem = f"it is mapped as {key} but its header says {'peak' if said == 'peak' else 'peak-to-peak'}"
        kind = kind or said or "pp"    # key 'amplitude': bushframe's convention (peak-to-peak) unless the header says peak
    return _with_unit(index, text, quantity, unit or head_unit or (own.unit if own.quantity == quantity else None),
                      kind, problem)


def parse_column_mapping(spec, *, source: str = "command line", line: int | None = None) -> dict[str, str]:
    """``"frequency=Freq [Hz],magnitude=Kdyn [N/mm]"`` (or a dict) -> ``{key: header}``.

    Parameters
    ----------
    spec : str or dict or None
        ``KEY=HEADER`` pairs separated by commas, or a mapping (the sidecar's
        ``columns:``). Keys: :data:`COLUMN_KEYS`; ``amplitude`` is read as
        peak-to-peak (bushframe's convention) unless its header says peak,
        ``amplitude_pp`` / ``amplitude_peak`` say which. A header may end in a unit
        in brackets for a column whose header gives none (``Stroke [mm]``).
    source, line : optional
        Where the mapping came from, for the error messages.

    Raises
    ------
    InputError
        An unknown key (with a suggestion), a pair without ``=``, an empty
        header, a key given twice, or two amplitude keys.
    """
    hint = ("give KEY=HEADER pairs separated by commas, keys: " + ", ".join(COLUMN_KEYS)
            + "; e.g. --columns \"frequency=Freq [Hz],amplitude_pp=Stroke [mm]\"")
    if spec is None or spec == "":
        return {}
    pairs: list[tuple[str, object]]
    if isinstance(spec, dict):
        pairs = list(spec.items())
    elif isinstance(spec, str):
        pairs = []
        for part in (p for p in spec.split(",") if p.strip()):
            if "=" not in part:
                raise InputError(f"column mapping {part.strip()!r} has no '='", file=source, line=line, hint=hint)
            key, value = part.split("=", 1)
            pairs.append((key.strip(), value))
    else:
        raise InputError(f"columns must be KEY=HEADER pairs, got {spec!r}", file=source, line=line, hint=hint)
    mapping: dict[str, str] = {}
    for key, value in pairs:
        key = str(key).strip()
        if key not in COLUMN_KEYS:
            guess = did_you_mean(key, COLUMN_KEYS)
            raise InputError(f"unknown column key {key!r}" + (f"; did you mean {guess!r}?" if guess else ""),
                             file=source, line=line, hint=hint)
        if not isinstance(value, str) or not value.strip():
            raise InputError(f"columns: {key} needs a header name, got {value!r}", file=source, line=line, hint=hint)
        if key in mapping:
            raise InputError(f"columns: {key} is given twice", file=source, line=line, hint=hint)
        mapping[key] = value.strip()
    amplitude_keys = [k for k in mapping if k.startswith("amplitude")]
    if len(amplitude_keys) > 1:
        raise InputError(f"columns: {' and '.join(amplitude_keys)} both name the amplitude", file=source,
                         line=line, hint="give one of amplitude, amplitude_pp, amplitude_peak")
    return mapping


def split_mapped(value: str) -> list[tuple[str, str | None]]:
    """Readings of a mapping's header text: as written, then as ``NAME [unit]``."""
    readings: list[tuple[str, str | None]] = [(value, None)]
    m = _TRAILING_GROUP.match(value)
    if m and m["name"].strip() and m["unit"].strip():
        readings.append((m["name"].strip(), m["unit"].strip()))
    return readings


def same_header(a: str, b: str) -> bool:
    """Header texts equal up to case and runs of white space."""
    def norm(s: str) -> str:
        return re.sub(r"\s+", " ", unicodedata.normalize("NFKC", str(s))).strip().casefold()
    return norm(a) == norm(b)
