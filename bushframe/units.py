"""Unit strings to SI.

Input files may give a quantity as ``"1000 N/mm"``; inside the code every
value is SI (kg, m, s and derived units). This module parses unit strings into
a :class:`Unit` (an SI factor and dimension exponents) and quantities into SI
floats.

Grammar
-------
- products: ``*``, ``·`` or a space between factors (``N s/m`` = ``N*s/m``);
- quotients: ``/``; everything after a ``/`` up to the next ``/`` is in the
  denominator (``N*s/m^5`` = N s m^-5, ``N/m*s`` = N m^-1 s^-1); parentheses
  group (``N/(m*s)``);
- powers: ``^`` or ``**`` with an integer or decimal exponent, optionally
  signed or in parentheses, where a ratio is allowed (``m^5.25``, ``s^-1``,
  ``m^(-2)``, ``m^(1/3)``);
- ``1`` and ``-`` are dimensionless;
- ``s^a`` / ``s^alpha``: seconds to the power of the element's fractional
  order. It is kept as a separate *symbolic* exponent, so ``N*s^a/m`` is
  compatible with ``N*s^a/m`` only. A prefixed base under it (``ms^a``) is
  rejected, because its SI factor would depend on the order.

Units: m, g, s, N, Pa, Hz, L (SI prefixes n u µ m c k M G allowed on these),
bar, atm, min, rad, deg, %. Angles are dimensionless: ``deg`` converts to
radians (factor pi/180).
"""
from __future__ import annotations

import difflib
import math
import numbers
import re
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache

from .errors import InputError

__all__ = ["Unit", "parse_unit", "parse_quantity", "split_quantity", "to_si", "from_si", "same_dimension"]

_ZERO = Fraction(0)


def _fmt_exponent(value: Fraction) -> str:
    """Exponent as text: ``2``, ``5.25``, ``(1/3)``."""
    if value.denominator == 1:
        return str(value.numerator)
    d = value.denominator
    for p in (2, 5):
        while d % p == 0:
            d //= p
    return repr(float(value)) if d == 1 else f"({value})"


@dataclass(frozen=True)
class Unit:
    """A unit: SI factor and dimension exponents.

    Parameters
    ----------
    factor : float
        Multiply a value in this unit by ``factor`` to get SI [-].
    dims : tuple of Fraction
        Exponents of kg, m and s [-].
    symbolic : Fraction
        Exponent of ``s^a``, ``a`` being the fractional order of the element
        the value belongs to (``1`` for ``N*s^a/m``) [-].
    """

    factor: float
    dims: tuple[Fraction, Fraction, Fraction] = (_ZERO, _ZERO, _ZERO)
    symbolic: Fraction = _ZERO

    def __post_init__(self) -> None:
        dims = tuple(Fraction(d) for d in self.dims)
        if len(dims) != 3:
            raise ValueError("dims needs the exponents of kg, m and s")
        object.__setattr__(self, "factor", float(self.factor))
        object.__setattr__(self, "dims", dims)
        object.__setattr__(self, "symbolic", Fraction(self.symbolic))

    def __mul__(self, other: Unit) -> Unit:
        return Unit(self.factor * other.factor,
                    tuple(a + b for a, b in zip(self.dims, other.dims)),
                    self.symbolic + other.symbolic)

    def __truediv__(self, other: Unit) -> Unit:
        return self * other ** -1

    def __pow__(self, exponent: int | Fraction) -> Unit:
        e = Fraction(exponent)
        return Unit(self.factor ** float(e), tuple(d * e for d in self.dims), self.symbolic * e)

    @property
    def dimension(self) -> str:
        """SI dimension as text, e.g. ``kg*s^-2`` or ``1`` [-]."""
        parts = []
        for name, e in zip(("kg", "m", "s"), self.dims):
            if e:
                parts.append(name if e == 1 else f"{name}^{_fmt_exponent(e)}")
        if self.symbolic:
            k = self.symbolic
            parts.append({1: "s^a", -1: "s^-a"}.get(k, f"s^({_fmt_exponent(k)}a)"))
        return "*".join(parts) or "1"

    def same_dimension(self, other: Unit) -> bool:
        """True if both units measure the same kind of quantity."""
        return self.dims == other.dims and self.symbolic == other.symbolic

    def __str__(self) -> str:
        return self.dimension if self.factor == 1.0 else f"{self.factor:.12g} {self.dimension}"


def _u(factor: float, kg: int = 0, m: int = 0, s: int = 0) -> Unit:
    return Unit(factor, (Fraction(kg), Fraction(m), Fraction(s)))


_PASCAL = _u(1.0, kg=1, m=-1, s=-2)
_BASE = {
    "m": _u(1.0, m=1), "g": _u(1e-3, kg=1), "s": _u(1.0, s=1),
    "N": _u(1.0, kg=1, m=1, s=-2), "Pa": _PASCAL, "Hz": _u(1.0, s=-1), "L": _u(1e-3, m=3),
    "bar": _u(1e5, kg=1, m=-1, s=-2), "atm": _u(101325.0, kg=1, m=-1, s=-2),
    "min": _u(60.0, s=1), "rad": _u(1.0), "deg": _u(math.pi / 180.0), "%": _u(0.01),
}
_PREFIXABLE = ("m", "g", "s", "N", "Pa", "L", "Hz")
_PREFIXES = {"n": 1e-9, "u": 1e-6, "µ": 1e-6, "μ": 1e-6, "m": 1e-3, "c": 1e-2,
             "k": 1e3, "M": 1e6, "G": 1e9}
_KNOWN_HINT = ("known units: m, g, s, N, Pa, Hz, L (with SI prefixes n, u, µ, m, c, k, M, G), "
               "bar, atm, min, rad, deg, %, and 1 or - for dimensionless")
_GRAMMAR_HINT = ("write products with '*' or a space, quotients with '/', powers with '^', "
                 "e.g. 'kN/mm', 'N*s/m^5', 'm^2', 'Pa*s^1.75/m^5.25', 'N*s^a/m'")
_ALL_SYMBOLS = list(_BASE) + [p + b for p in _PREFIXES for b in _PREFIXABLE]

# (dims, symbolic) -> (what it is, example units) for "wrong dimension" hints.
_EXAMPLES = {
    _u(1, m=1): ("a length", "m, mm"),
    _u(1, m=2): ("an area", "m^2, mm^2"),
    _u(1, m=3): ("a volume", "m^3, L"),
    _u(1, kg=1, m=1, s=-2): ("a force", "N, kN"),
    _u(1, kg=1, s=-2): ("a stiffness", "N/m, N/mm, kN/mm"),
    _u(1, kg=1, s=-1): ("a damping coefficient", "N*s/m"),
    _PASCAL: ("a pressure", "Pa, kPa, bar"),
    _u(1, s=-1): ("a frequency", "Hz, 1/s"),
    _u(1, s=1): ("a time", "s, ms"),
    _u(1): ("a dimensionless number", "1, -, %, deg"),
    _u(1, kg=-1, m=4, s=2): ("a hydraulic compliance", "m^5/N"),
    _u(1, kg=1, m=-4): ("an inertance", "kg/m^4"),
    _u(1, kg=1, m=-4, s=-1): ("a hydraulic resistance", "N*s/m^5, Pa*s/m^3"),
    _u(1, m=3, s=-1): ("a volume flow", "m^3/s, L/min"),
}


def _describe(unit: Unit, spelled: str) -> tuple[str, str]:
    for ref, (what, examples) in _EXAMPLES.items():
        if ref.same_dimension(unit):
            return what, examples
    return "a quantity", spelled


def _lookup(symbol: str) -> tuple[Unit, bool]:
    """Unit of one symbol and whether it carries an SI prefix."""
    if symbol in _BASE:
        return _BASE[symbol], False
    if symbol[:1] in _PREFIXES and symbol[1:] in _PREFIXABLE:
        base = _BASE[symbol[1:]]
        return Unit(_PREFIXES[symbol[0]] * base.factor, base.dims), True
    raise KeyError(symbol)


def _suggest(symbol: str) -> str:
    for cut in range(1, len(symbol)):
        head, tail = symbol[:cut], symbol[cut:]
        if head in _ALL_SYMBOLS and tail in _ALL_SYMBOLS:
            return f"; did you mean '{head}*{tail}'?"
    same_case = [s for s in _ALL_SYMBOLS if s.lower() == symbol.lower()]
    close = same_case or difflib.get_close_matches(symbol, _ALL_SYMBOLS, n=1)
    return f"; did you mean '{close[0]}'?" if close else ""


_TOKEN = re.compile(r"(?P<sp>\s+)|(?P<op>\*\*|[*·⋅/^()+-])|(?P<num>\d+(?:\.\d*)?|\.\d+)"
                    r"|(?P<sym>[A-Za-zµμ%]+)")


class _Parser:
    """Recursive-descent parser over the tokens of one unit string."""

    def __init__(self, text: str):
        self.text = text
        raw: list[tuple[str, str]] = []
        pos = 0
        while pos < len(text):
            match = _TOKEN.match(text, pos)
            if match is None:
                self.fail(f"unexpected character '{text[pos]}'")
            kind, tok = match.lastgroup, match.group()
            if kind == "op":
                tok = {"**": "^", "·": "*", "⋅": "*"}.get(tok, tok)
            raw.append((kind, tok))
            pos = match.end()
        # A space multiplies two factors; elsewhere (around operators) it is ignored.
        self.tokens = []
        for i, (kind, tok) in enumerate(raw):
            if kind == "sp":
                before = raw[i - 1] if i else ("op", "")
                after = raw[i + 1] if i + 1 < len(raw) else ("op", "")
                if (before[0] in ("sym", "num") or before[1] == ")") and \
                        (after[0] in ("sym", "num") or after[1] == "("):
                    self.tokens.append(("op", "*"))
            else:
                self.tokens.append((kind, tok))
        self.i = 0

    def fail(self, what: str, hint: str = _GRAMMAR_HINT):
        raise InputError(f"malformed unit '{self.text}': {what}", hint=hint)

    def peek(self) -> tuple[str, str]:
        return self.tokens[self.i] if self.i < len(self.tokens) else ("end", "")

    def take(self) -> tuple[str, str]:
        tok = self.peek()
        if tok[0] == "end":
            self.fail("it ends too early")
        self.i += 1
        return tok

    def accept(self, op: str) -> bool:
        if self.peek() == ("op", op):
            self.i += 1
            return True
        return False

    def parse(self) -> Unit:
        unit = self.quotient()
        kind, tok = self.peek()
        if kind != "end":
            self.fail(f"unexpected '{tok}'")
        return unit

    def quotient(self) -> Unit:
        unit = self.product()
        while self.accept("/"):
            unit = unit / self.product()
        return unit

    def product(self) -> Unit:
        unit = self.power()
        while self.accept("*"):
            unit = unit * self.power()
        return unit

    def power(self) -> Unit:
        kind, tok = self.take()
        symbol = None
        if (kind, tok) == ("op", "("):
            unit = self.quotient()
            if not self.accept(")"):
                self.fail("missing ')'")
        elif kind == "num":
            if Fraction(tok) != 1:
                self.fail(f"the number {tok} cannot be part of a unit (only 1 can)",
                          hint="put the value before the unit, e.g. '1000 N/mm'")
            unit = Unit(1.0)
        elif kind == "sym":
            symbol = tok
            try:
                unit, _ = _lookup(tok)
            except KeyError:
                raise InputError(f"unknown unit '{tok}' in '{self.text}'{_suggest(tok)}",
                                 hint=_KNOWN_HINT) from None
        else:
            self.fail(f"unexpected '{tok}'")
        if not self.accept("^"):
            return unit
        exponent, symbolic = self.exponent()
        if not symbolic:
            return unit ** exponent
        if symbol == "s":
            return Unit(1.0, symbolic=exponent)
        if symbol is not None and (symbol == "min" or (symbol[1:] == "s" and symbol[0] in _PREFIXES)):
            self.fail(f"'{symbol}^a' is ambiguous: its SI factor would depend on the fractional "
                      "order", hint="write the coefficient in s^a (e.g. 'N*s^a/m') and convert it")
        self.fail("only 's' may carry the fractional-order exponent 'a'",
                  hint="write e.g. 'N*s^a/m'")

    def exponent(self) -> tuple[Fraction, bool]:
        paren = self.accept("(")
        sign = -1 if self.accept("-") else 1
        if sign == 1:
            self.accept("+")
        kind, tok = self.take()
        if kind == "num":
            value, symbolic = sign * Fraction(tok), False
            if paren and self.accept("/"):
                kind, den = self.take()
                if kind != "num" or Fraction(den) == 0:
                    self.fail(f"expected a non-zero number after '/' in the exponent, found '{den}'")
                value /= Fraction(den)
        elif kind == "sym" and tok in ("a", "alpha"):
            value, symbolic = Fraction(sign), True
        else:
            self.fail(f"expected a number or 'a' after '^', found '{tok}'")
        if paren and not self.accept(")"):
            self.fail("missing ')' after the exponent")
        return value, symbolic


@lru_cache(maxsize=1024)
def _parse_unit_cached(text: str) -> Unit:
    stripped = text.strip()
    if not stripped:
        raise InputError("empty unit string", hint=_KNOWN_HINT)
    if stripped == "-":
        return Unit(1.0)
    return _Parser(stripped).parse()


def parse_unit(text: str) -> Unit:
    """Parse a unit string.

    Parameters
    ----------
    text : str
        A unit such as ``"kN/mm"``, ``"N*s^a/m"``, ``"-"``.

    Returns
    -------
    Unit
        Its SI factor and dimension.

    Raises
    ------
    InputError
        Empty or malformed string, unknown symbol (the hint lists the known
        ones), or a prefixed unit under the fractional-order exponent.
    """
    if not isinstance(text, str):
        raise InputError(f"a unit must be a string, got {text!r}", hint=_KNOWN_HINT)
    return _parse_unit_cached(text)


_QUANTITY = re.compile(
    r"\s*(?P<num>[+-]?(?:(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?|inf(?:inity)?|nan))"
    r"(?P<unit>.*?)\s*", re.IGNORECASE | re.DOTALL)


def parse_quantity(value: object, *, expected: str | None = None, file: str | None = None,
                   line: int | None = None, column: int | None = None) -> float:
    """Convert a number or a quantity string to an SI float.

    Parameters
    ----------
    value : int, float or str
        A number, taken as already SI, or a string ``"<number> <unit>"``
        such as ``"1.2 kN/mm"``; a string without unit is SI as well.
    expected : str, optional
        A unit whose dimension the value must have, e.g. ``"N/m"``.
    file, line, column : optional
        Where the value came from, for the error message.

    Returns
    -------
    float
        The value in SI units.

    Raises
    ------
    InputError
        Malformed string, unknown unit, non-finite number, or a dimension
        other than that of ``expected``.
    """
    where = {"file": file, "line": line, "column": column}
    example = "e.g. '1000 N/mm', '0.3 mm', '121.3 kPa'"
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, str)):
        raise InputError(f"expected a number or a quantity string, got {value!r}",
                         hint=f"write a number (SI) or a number with a unit, {example}", **where)
    unit_text = ""
    if isinstance(value, str):
        match = _QUANTITY.fullmatch(value)
        if match is None:
            raise InputError(f"malformed quantity {value!r}: expected a number followed by a unit",
                             hint=example, **where)
        number, unit_text = float(match["num"]), match["unit"].strip()
    else:
        number = float(value)
    if not math.isfinite(number):
        raise InputError(f"non-finite value {value!r}", hint="give a finite number, " + example,
                         **where)
    if not unit_text:
        return number
    try:
        unit = parse_unit(unit_text)
    except InputError as exc:
        raise InputError(f"{exc.message} (in {value!r})", hint=exc.hint, **where) from None
    if expected is not None:
        wanted = parse_unit(expected)
        if not unit.same_dimension(wanted):
            what, examples = _describe(wanted, expected)
            raise InputError(
                f"{value!r} has unit '{unit_text}' of dimension {unit.dimension}, but {what} "
                f"[{expected}] is needed, of dimension {wanted.dimension}",
                hint=f"use a unit such as {examples}", **where)
    result = number * unit.factor
    if not math.isfinite(result):
        raise InputError(f"{value!r} overflows when converted to SI", **where)
    return result


def split_quantity(value: str) -> tuple[float, str]:
    """Split a quantity string ``"1.2 kN/mm"`` into its number and unit text (``""`` if none).

    Raises
    ------
    InputError
        When the text does not start with a number.
    """
    match = _QUANTITY.fullmatch(str(value))
    if match is None:
        raise InputError(f"malformed quantity {value!r}: expected a number followed by a unit",
                         hint="e.g. '1000 N/mm', '0.3 mm', '121.3 kPa'")
    return float(match["num"]), match["unit"].strip()


def to_si(value: float, unit: str) -> float:
    """Convert ``value`` given in ``unit`` to SI [SI unit of ``unit``]."""
    return value * parse_unit(unit).factor


def from_si(value: float, unit: str) -> float:
    """Convert an SI ``value`` to ``unit`` [``unit``]."""
    return value / parse_unit(unit).factor


def same_dimension(a: str, b: str) -> bool:
    """True if unit strings ``a`` and ``b`` measure the same kind of quantity."""
    return parse_unit(a).same_dimension(parse_unit(b))
