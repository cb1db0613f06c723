"""Tests of bushframe.units."""
import math
from fractions import Fraction

import pytest

from bushframe.errors import InputError
from bushframe.units import Unit, from_si, parse_quantity, parse_unit, same_dimension, to_si

F = Fraction


@pytest.mark.parametrize("text, si", [
    ("1000 N/mm", 1.0e6),
    ("1.2 kN/mm", 1.2e6),
    ("0.3 mm", 3.0e-4),
    ("121.3 kPa", 1.213e5),
    ("3.0e-3 m^2", 3.0e-3),
    ("2.0e-23 m^3/Pa^3", 2.0e-23),
    ("1.52e11 Pa*s^1.75/m^5.25", 1.52e11),
    ("1.2e7 kg/m^4", 1.2e7),
    ("8e4 N*s^a/m", 8.0e4),
    ("12 Hz", 12.0),
    ("45 deg", math.pi / 4),
    ("2 bar", 2.0e5),
    ("1 atm", 101325.0),
    ("3 L", 3.0e-3),
    ("2 min", 120.0),
    ("5 %", 0.05),
    ("0.5 rad", 0.5),
    ("7 -", 7.0),
    ("7 1", 7.0),
    ("4 ms", 4.0e-3),
    ("4 m", 4.0),
    ("3 cm^2", 3.0e-4),
    ("2 µm", 2.0e-6),
    ("2 μm", 2.0e-6),
    ("2 um", 2.0e-6),
    ("5 nm", 5.0e-9),
    ("1 GPa", 1.0e9),
    ("1 MPa", 1.0e6),
    ("3 mg", 3.0e-6),
    ("2 kHz", 2.0e3),
    ("2 mL", 2.0e-6),
    ("6e8 N s/m^5", 6.0e8),
    ("6e8 N·s/m^5", 6.0e8),
    ("1 m**2", 1.0),
    ("-2.5 N", -2.5),
    ("1.5e-3", 1.5e-3),
    ("  1000  N/mm ", 1.0e6),
    ("1000N/mm", 1.0e6),
    (".5 mm", 5.0e-4),
])
def test_parse_quantity_accepted_forms(text, si):
    assert parse_quantity(text) == pytest.approx(si, rel=1e-12)


@pytest.mark.parametrize("value", [3, 2.5, -1e-3])
def test_numbers_are_already_si(value):
    assert parse_quantity(value, expected="N/m") == value


@pytest.mark.parametrize("text, dims, symbolic", [
    ("N/m", (1, 0, -2), 0),
    ("kN/mm", (1, 0, -2), 0),
    ("Pa", (1, -1, -2), 0),
    ("Pa*s^1.75/m^5.25", (1, F(-25, 4), F(-1, 4)), 0),
    ("m^3/Pa^3", (-3, 6, 6), 0),
    ("kg/m^4", (1, -4, 0), 0),
    ("N*s^a/m", (1, 0, -2), 1),
    ("N*s^alpha/m", (1, 0, -2), 1),
    ("N/s^a", (1, 1, -2), -1),
    ("Hz", (0, 0, -1), 0),
    ("1/s", (0, 0, -1), 0),
    ("s^-1", (0, 0, -1), 0),
    ("m^(-2)", (0, -2, 0), 0),
    ("m^(1/3)", (0, F(1, 3), 0), 0),
    ("L", (0, 3, 0), 0),
    ("deg", (0, 0, 0), 0),
    ("%", (0, 0, 0), 0),
    ("-", (0, 0, 0), 0),
    ("1", (0, 0, 0), 0),
])
def test_dimensions(text, dims, symbolic):
    unit = parse_unit(text)
    assert unit.dims == tuple(F(d) for d in dims)
    assert unit.symbolic == symbolic


@pytest.mark.parametrize("a, b", [
    ("N s/m", "N*s/m"),
    ("N·s/m", "N*s/m"),
    ("N/(m*s)", "N/m/s"),
    ("N/m*s", "N/(m*s)"),          # everything after '/' is in the denominator
    ("N*s/m^5", "N*s*m^-5"),
    ("m**2", "m^2"),
    ("kg*m/s^2", "N"),
    ("N * s / m", "N*s/m"),
])
def test_equivalent_spellings(a, b):
    assert parse_unit(a) == parse_unit(b)


def test_prefix_and_symbol_disambiguation():
    assert parse_unit("m").factor == 1.0 and parse_unit("m").dims == (0, 1, 0)
    assert parse_unit("mm").factor == pytest.approx(1e-3) and parse_unit("mm").dims == (0, 1, 0)
    assert parse_unit("ms").factor == pytest.approx(1e-3) and parse_unit("ms").dims == (0, 0, 1)
    assert parse_unit("min").factor == 60.0 and parse_unit("min").dims == (0, 0, 1)
    assert parse_unit("kg").factor == 1.0
    assert parse_unit("mPa").factor == pytest.approx(1e-3)


def test_deg_converts_to_radians():
    assert parse_quantity("180 deg", expected="rad") == pytest.approx(math.pi)
    assert parse_quantity("3.472 deg") == pytest.approx(math.radians(3.472))


def test_unit_str_and_arithmetic():
    assert str(parse_unit("N/m")) == "kg*s^-2"
    assert str(parse_unit("kN/mm")) == "1000000 kg*s^-2"
    assert str(parse_unit("N*s^a/m")) == "kg*s^-2*s^a"
    assert str(parse_unit("Pa*s^1.75/m^5.25")) == "kg*m^-6.25*s^-0.25"
    assert str(parse_unit("-")) == "1"
    assert parse_unit("N") / parse_unit("m") == parse_unit("N/m")
    assert parse_unit("m") ** 2 == parse_unit("m^2")
    assert parse_unit("N") * parse_unit("s^a") == parse_unit("N*s^a")


def test_fractional_order_exponent_is_symbolic():
    assert same_dimension("N*s^a/m", "N*s^alpha/m")
    assert not same_dimension("N*s^a/m", "N*s/m")
    assert not same_dimension("N*s^a/m", "N/m")
    assert parse_quantity("8e4 N*s^a/m", expected="N*s^a/m") == 8e4
    with pytest.raises(InputError) as info:
        parse_quantity("8e4 N*s/m", expected="N*s^a/m")
    assert "N*s/m" in info.value.message and "s^a" in info.value.message


@pytest.mark.parametrize("text", ["ms^a", "ks^alpha", "min^a"])
def test_prefixed_base_under_symbolic_exponent_is_ambiguous(text):
    with pytest.raises(InputError, match="ambiguous"):
        parse_unit(text)


def test_symbolic_exponent_only_on_seconds():
    with pytest.raises(InputError, match="only 's'"):
        parse_unit("m^a")
    with pytest.raises(InputError, match="only 's'"):
        parse_unit("(N*s)^a")


def test_same_dimension():
    assert same_dimension("N/mm", "kN/m")
    assert same_dimension("Pa", "bar")
    assert same_dimension("deg", "1")
    assert not same_dimension("N", "N/m")


def test_expected_dimension_ok_with_other_units():
    assert parse_quantity("1.2 kN/mm", expected="N/m") == pytest.approx(1.2e6)
    assert parse_quantity("121.3 kPa", expected="Pa") == pytest.approx(1.213e5)


def test_expected_dimension_mismatch_message():
    with pytest.raises(InputError) as info:
        parse_quantity("1.2 kN", expected="N/m", file="model.yaml", line=4, column=7)
    err = info.value
    assert "'kN'" in err.message                  # what was given
    assert "kg*s^-2" in err.message                # the dimension needed
    assert "stiffness" in err.message
    assert "N/mm" in err.hint                      # an example of an allowed unit
    assert (err.file, err.line, err.column) == ("model.yaml", 4, 7)
    assert str(err).startswith("model.yaml:4:7:")


def test_mismatch_with_unlisted_dimension_uses_expected_as_example():
    with pytest.raises(InputError) as info:
        parse_quantity("3 m", expected="kg*m^7")
    assert "kg*m^7" in info.value.hint


@pytest.mark.parametrize("text, fragment", [
    ("3 furlong", "unknown unit 'furlong'"),
    ("3 Ns/m", "did you mean 'N*s'"),
    ("3 kn/mm", "did you mean 'kN'"),
    ("3 hz", "did you mean 'Hz'"),
])
def test_unknown_unit(text, fragment):
    with pytest.raises(InputError) as info:
        parse_quantity(text, file="f.yaml", line=2)
    assert fragment in info.value.message
    assert text in info.value.message
    assert "known units" in info.value.hint and "Pa" in info.value.hint
    assert info.value.file == "f.yaml" and info.value.line == 2


@pytest.mark.parametrize("unit", ["N/", "m2", "N//m", "(N", "N)", "m^", "m^2^3", "N$m",
                                  "3 m", "*N", "m^x", "m^(1/0)", "m^(2"])
def test_malformed_unit(unit):
    with pytest.raises(InputError) as info:
        parse_unit(unit)
    assert unit in info.value.message
    assert info.value.hint


@pytest.mark.parametrize("value, message", [
    ("abc", "malformed quantity 'abc': expected a number followed by a unit"),
    ("N/m", "malformed quantity 'N/m': expected a number followed by a unit"),
    ("", "malformed quantity '': expected a number followed by a unit"),
    ("   ", "malformed quantity '   ': expected a number followed by a unit"),
    # the number is 1, the rest is read as a unit: the message names the character and the whole value
    ("1,5 mm", "malformed unit ',5 mm': unexpected character ',' (in '1,5 mm')"),
])
def test_malformed_quantity(value, message):
    with pytest.raises(InputError) as info:
        parse_quantity(value, file="f.yaml", line=9, column=3)
    assert info.value.message == message
    assert (info.value.file, info.value.line, info.value.column) == ("f.yaml", 9, 3)


@pytest.mark.parametrize("value", ["nan", "nan N/m", "inf Pa", "-inf", "Infinity",
                                   float("nan"), float("inf"), "1e400 Pa", "1e308 GPa"])
def test_non_finite(value):
    with pytest.raises(InputError) as info:
        parse_quantity(value, line=5)
    assert repr(value) in info.value.message
    assert info.value.line == 5


@pytest.mark.parametrize("value", [None, True, [1, "N"], {"value": 1}])
def test_wrong_type(value):
    with pytest.raises(InputError) as info:
        parse_quantity(value)
    assert repr(value) in info.value.message


@pytest.mark.parametrize("text", ["", "  "])
def test_empty_unit(text):
    with pytest.raises(InputError, match="empty unit"):
        parse_unit(text)


def test_unit_must_be_string():
    with pytest.raises(InputError, match="must be a string"):
        parse_unit(3)


#: SI factor of each unit, written out by hand from the unit definitions (not from bushframe.units).
INDEPENDENT_FACTORS = {
    "mm": 1e-3,
    "N/mm": 1e3,
    "kN/mm": 1e6,
    "kPa": 1e3,
    "bar": 1e5,
    "deg": math.pi / 180,
    "%": 1e-2,
    "mm^2": 1e-6,
    "Pa*s^1.75/m^5.25": 1.0,
    "m^3/Pa^3": 1.0,
    "L/min": 1e-3 / 60,
    "N*s^a/m": 1.0,
    "µm": 1e-6,
    "cm^3": 1e-6,
    "MPa*ms": 1e3,
    "kN*s/mm": 1e6,
}


@pytest.mark.parametrize("unit", sorted(INDEPENDENT_FACTORS))
@pytest.mark.parametrize("value", [0.0, 1.0, -3.25, 1.2e6])
def test_to_si_from_si_round_trip(unit, value):
    si = value * INDEPENDENT_FACTORS[unit]
    assert to_si(value, unit) == pytest.approx(si, rel=1e-14, abs=0)
    assert from_si(si, unit) == pytest.approx(value, rel=1e-14, abs=0)
    assert from_si(to_si(value, unit), unit) == pytest.approx(value, rel=1e-14, abs=0)


def test_to_si_values():
    assert to_si(1332.48, "N/mm") == pytest.approx(1.33248e6)
    assert from_si(1.2e6, "N/mm") == pytest.approx(1200.0)
    assert from_si(math.pi, "deg") == pytest.approx(180.0)


def test_unit_is_frozen_and_normalised():
    unit = Unit(2, (1, 0, -2))
    assert unit.dims == (F(1), F(0), F(-2)) and isinstance(unit.factor, float)
    with pytest.raises(AttributeError):
        unit.factor = 3.0
    with pytest.raises(ValueError):
        Unit(1.0, (1, 2))
