"""Tests of bushframe.yamlio."""
import pytest

from bushframe.errors import InputError
from bushframe.yamlio import MAX_YAML_BYTES, Locator, did_you_mean, load_yaml, read_text

MODEL = """\
bushframe: 1
name: IV-1
parameters:
  k_r: 1000 N/mm
  eta_r: {value: 8.0e4, unit: N*s^a/m, vary: true}
network:
  - {name: spring, type: spring, k: k_r}
  - name: damper
    type: fractional_damper
    eta: eta_r
"""


def test_load_from_file_and_positions(tmp_path):
    path = tmp_path / "model.yaml"
    path.write_text(MODEL, encoding="utf-8")
    data, loc = load_yaml(path)
    assert data["parameters"]["eta_r"] == {"value": 8.0e4, "unit": "N*s^a/m", "vary": True}
    assert data["network"][1]["type"] == "fractional_damper"
    assert loc.file == str(path)
    assert loc.where(()) == (1, 1)
    assert loc.where(("parameters", "k_r")) == (4, 8)
    assert loc.where(("parameters", "eta_r", "value")) == (5, 18)
    assert loc.where(("network", 0, "k")) == (7, 37)
    assert loc.where(("network", 1)) == (8, 5)
    assert loc.where(("network", 1, "eta")) == (10, 10)
    assert loc.key_position(("network", 1, "eta")) == (10, 5)
    assert loc.key_position(("parameters",)) == (3, 1)


def test_text_argument_uses_source_as_display_name(tmp_path):
    data, loc = load_yaml(tmp_path / "does-not-exist.yaml", text="a: 1\n")
    assert data == {"a": 1}
    assert loc.file == str(tmp_path / "does-not-exist.yaml")


def test_where_falls_back_to_deepest_existing_prefix():
    _, loc = load_yaml("m.yaml", text=MODEL)
    assert loc.where(("network", 1, "nope", 3)) == loc.where(("network", 1))
    assert loc.where(("network", 9, "k")) == loc.where(("network",))
    assert loc.where(("nothing",)) == (1, 1)
    assert loc.key_position(("network", 1, "nope")) == loc.where(("network", 1))


def test_locator_error():
    _, loc = load_yaml("m.yaml", text=MODEL)
    err = loc.error(("network", 0, "k"), "unknown parameter 'k_r'", hint="define it")
    assert isinstance(err, InputError)
    assert (err.file, err.line, err.column) == ("m.yaml", 7, 37)
    assert err.hint == "define it"
    assert str(err).startswith("m.yaml:7:37: unknown parameter")
    at_key = loc.error(("network", 1, "eta"), "unknown key", at_key=True)
    assert (at_key.line, at_key.column) == (10, 5)


def test_hand_made_locator_without_positions():
    err = Locator("x.yaml").error(("a",), "bad")
    assert err.file == "x.yaml" and err.line is None


def test_yaml12_scalars():
    data, _ = load_yaml("s.yaml", text=(
        "f1: 8.0e4\nf2: 1e3\nf3: -2.5E-3\nf4: .5\nf5: 1.\ni1: 42\ni2: -7\ni3: 0x1F\n"
        "b1: true\nb2: False\ns1: yes\ns2: off\ns3: 1:30\ns4: 2024-01-01\ns5: 010\n"
        "s6: 1000 N/mm\nn1: null\nn2: ~\nn3:\nx1: !!str 12\nx2: !!float 1\n"))
    assert data["f1"] == 8.0e4 and isinstance(data["f1"], float)
    assert data["f2"] == 1000.0 and isinstance(data["f2"], float)
    assert (data["f3"], data["f4"], data["f5"]) == (-2.5e-3, 0.5, 1.0)
    assert (data["i1"], data["i2"], data["i3"]) == (42, -7, 31)
    assert isinstance(data["i1"], int)
    assert data["b1"] is True and data["b2"] is False
    assert [data[k] for k in ("s1", "s2", "s3", "s4", "s5", "s6")] == [
        "yes", "off", "1:30", "2024-01-01", "010", "1000 N/mm"]
    assert data["n1"] is None and data["n2"] is None and data["n3"] is None
    assert data["x1"] == "12" and data["x2"] == 1.0


@pytest.mark.parametrize("text, tag, line", [
    ("a: 1\nb: !!python/object/apply:os.system ['echo hi']\n", "!!python/object/apply:os.system", 2),
    ("a: !!python/object:collections.OrderedDict {}\n", "!!python/object:collections.OrderedDict", 1),
    ("x:\n  - !!python/name:os.system\n", "!!python/name:os.system", 2),
    ("a: !custom 3\n", "!custom", 1),
    ("a: !!set {x, y}\n", "!!set", 1),
    ("a: !!binary aGk=\n", "!!binary", 1),
    ("!!python/object:object\nk: 1\n", "!!python/object:object", 1),
])
def test_tags_are_rejected(text, tag, line):
    with pytest.raises(InputError) as info:
        load_yaml("t.yaml", text=text)
    assert tag in info.value.message
    assert info.value.file == "t.yaml" and info.value.line == line


def test_duplicate_keys():
    with pytest.raises(InputError) as info:
        load_yaml("d.yaml", text="a: 1\nb:\n  k: 1\n  j: 2\n  k: 3\n")
    err = info.value
    assert "'k'" in err.message and "line 3" in err.message and "line 5" in err.message
    assert (err.file, err.line, err.column) == ("d.yaml", 5, 3)


def test_duplicate_top_level_keys():
    with pytest.raises(InputError, match=r"duplicate key 'a': first at line 1, again at line 3"):
        load_yaml("d.yaml", text="a: 1\nb: 2\na: 3\n")


@pytest.mark.parametrize("text, line, column", [
    ("a: [1, 2\n", 2, 1),
    ("a: 1\n b: 2\n", 2, 3),
    ("a: 'unterminated\n", 2, 1),
    ("a: 1\n---\nb: 2\n", 2, 1),
])
def test_syntax_errors(text, line, column):
    with pytest.raises(InputError) as info:
        load_yaml("bad.yaml", text=text)
    err = info.value
    assert err.message.startswith("invalid YAML")
    assert (err.file, err.line, err.column) == ("bad.yaml", line, column)


def test_tab_indentation_hint():
    with pytest.raises(InputError) as info:
        load_yaml("tab.yaml", text="a:\n\tb: 1\n")
    assert info.value.line == 2 and "tabs" in info.value.hint


@pytest.mark.parametrize("text", ["", "   \n", "# just a comment\n", "---\n"])
def test_empty_document(text):
    with pytest.raises(InputError, match="empty") as info:
        load_yaml("e.yaml", text=text)
    assert info.value.file == "e.yaml"


@pytest.mark.parametrize("text, kind", [("- 1\n- 2\n", "list"), ("42\n", "single value"),
                                        ("just text\n", "single value")])
def test_top_level_must_be_mapping(text, kind):
    with pytest.raises(InputError) as info:
        load_yaml("l.yaml", text=text)
    assert "mapping" in info.value.message and kind in info.value.message
    assert info.value.line == 1


def test_aliases_are_shared_and_recursion_is_rejected():
    data, loc = load_yaml("a.yaml", text="a: &x [1, 2]\nb: *x\n")
    assert data["a"] == data["b"] == [1, 2]
    assert loc.where(("b", 1)) == loc.where(("b",))
    with pytest.raises(InputError, match="recursive") as info:
        load_yaml("a.yaml", text="a: &x [1, *x]\n")
    assert info.value.line == 1


def test_merge_keys_rejected():
    with pytest.raises(InputError, match="merge") as info:
        load_yaml("m.yaml", text="base: &b {x: 1}\nd:\n  <<: *b\n  y: 2\n")
    assert (info.value.line, info.value.column) == (3, 3)


def test_complex_keys_rejected():
    with pytest.raises(InputError, match="mapping key") as info:
        load_yaml("k.yaml", text="? [1, 2]\n: 3\n")
    assert info.value.line == 1


def test_bad_explicit_scalar():
    with pytest.raises(InputError, match="'abc' as int") as info:
        load_yaml("k.yaml", text="a: 1\nb: !!int abc\n")
    assert info.value.line == 2


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="not found") as info:
        load_yaml(tmp_path / "nope.yaml")
    assert info.value.file == str(tmp_path / "nope.yaml")


def test_directory_is_not_a_file(tmp_path):
    with pytest.raises(InputError, match="directory"):
        load_yaml(tmp_path)


def test_size_guard_file(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_bytes(b"a: " + b"x" * MAX_YAML_BYTES + b"\n")
    with pytest.raises(InputError, match="too large") as info:
        load_yaml(path)
    assert info.value.file == str(path) and "5 MB" in info.value.hint


def test_size_guard_text():
    with pytest.raises(InputError, match="too large"):
        load_yaml("big.yaml", text="a: " + "x" * MAX_YAML_BYTES)


def test_file_just_under_limit_loads(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text("a: 1\n# " + "x" * 1000 + "\n", encoding="utf-8")
    assert load_yaml(path)[0] == {"a": 1}


def test_non_utf8_file(tmp_path):
    path = tmp_path / "latin.yaml"
    path.write_bytes(b"a: 1\nname: caf\xe9\n")
    with pytest.raises(InputError, match="UTF-8") as info:
        load_yaml(path)
    assert info.value.line == 2


def test_bom_is_accepted(tmp_path):
    path = tmp_path / "bom.yaml"
    path.write_bytes(b"\xef\xbb\xbfa: 1\n")
    assert load_yaml(path)[0] == {"a": 1}
    assert read_text(path) == "a: 1\n"


def test_did_you_mean():
    assert did_you_mean("stifness", ["stiffness", "mass"]) == "stiffness"
    assert did_you_mean("k0", ["K0", "provenance"]) == "K0"
    assert did_you_mean("fractional_dampr", ["spring", "fractional_damper"]) == "fractional_damper"
    assert did_you_mean("zzz", ["spring", "mass"]) is None
    assert did_you_mean("x", []) is None
