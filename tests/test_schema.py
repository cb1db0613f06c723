"""Model-file validation: every bad input names the file, the place and what is allowed."""
from __future__ import annotations

import re

import numpy as np
import pytest

from bushframe.errors import InputError
from bushframe.model import load_model, parse_assignment

from conftest import MODEL_DEFS, MODEL_NAMES, line_of

IV1 = (MODEL_DEFS / "IV-1.yaml").read_text()


def write(tmp_path, text, name="bad.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def expect_error(tmp_path, text, *needles, line_needle=None):
    p = write(tmp_path, text)
    with pytest.raises(InputError) as exc:
        load_model(p)
    msg = str(exc.value)
    assert str(p) in msg, msg
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"
    if line_needle is not None:
        assert exc.value.line == line_of(text, line_needle), msg
    return msg


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_shipped_models_load(name):
    m = load_model(MODEL_DEFS / f"{name}.yaml")
    assert m.name == name
    assert len(m.sha256) == 64


def test_unknown_element_type(tmp_path):
    text = IV1.replace("type: tanh_friction", "type: tanh_fricton", 1)
    expect_error(tmp_path, text, "unknown element type 'tanh_fricton'", "did you mean 'tanh_friction'",
                 "cubic_compliance_spring", line_needle="tanh_fricton")


def test_unknown_parameter_reference(tmp_path):
    text = IV1.replace("mu: mu_c,", "mu: mu_cc,", 1)
    expect_error(tmp_path, text, "unknown parameter 'mu_cc'", "did you mean 'mu_c'", line_needle="mu_cc")


def test_unknown_element_key(tmp_path):
    text = IV1.replace("mu: mu_c,", "muu: mu_c,", 1)
    expect_error(tmp_path, text, "unknown key 'muu'", "allowed keys", "mu", line_needle="muu")


def test_missing_value(tmp_path):
    text = IV1.replace("  mu_c:    {value: 4.0 N, min: 0, vary: true, description: chamber wall friction level}",
                       "  mu_c:    {min: 0, vary: true}")
    expect_error(tmp_path, text, "'mu_c' has no value", "value:", line_needle="  mu_c:")


def test_missing_element_parameter(tmp_path):
    text = IV1.replace(", mu: mu_c, sigma: sigma_c}", ", sigma: sigma_c}", 1)
    expect_error(tmp_path, text, "missing parameter 'mu'", "[N]")


def test_wrong_unit(tmp_path):
    text = IV1.replace("mu_c:    {value: 4.0 N,", "mu_c:    {value: 4.0 N/mm,")
    msg = expect_error(tmp_path, text, "mu_c", "'N'", line_needle="  mu_c:")
    assert "dimension" in msg


def test_unknown_unit_symbol(tmp_path):
    text = IV1.replace("value: 4.0 N,", "value: 4.0 Nw,")
    expect_error(tmp_path, text, "Nw", line_needle="  mu_c:")


@pytest.mark.parametrize("alpha", ["0", "1.5", "-0.2"])
def test_alpha_outside_range(tmp_path, alpha):
    text = IV1.replace("alpha_c: {value: 0.3, min: 0.01, max: 1,", f"alpha_c: {{value: {alpha},")
    expect_error(tmp_path, text, "alpha", "0 < alpha <= 1", line_needle="  alpha_c:")


def test_non_monotone_cubic(tmp_path):
    text = IV1.replace("beta_C2: {value: -2.2278e-17,", "beta_C2: {value: -6.0e-17,")
    expect_error(tmp_path, text, "not monotone", "3*beta_C1*beta_C3")


def test_negative_stiffness(tmp_path):
    text = (MODEL_DEFS / "II.yaml").read_text().replace("k_c:     {value: 3.0e5, unit: N/m, min: 0,",
                                                       "k_c:     {value: -3.0e5, unit: N/m,")
    expect_error(tmp_path, text, "k_c", "0 <= k", line_needle="  k_c:")


def test_unknown_top_level_key_did_you_mean(tmp_path):
    text = IV1.replace("excitation: {node: sleeve}", "excitation: {node: sleeve}\nsolvr: {method: tf}")
    expect_error(tmp_path, text, "unknown key 'solvr'", "did you mean 'solver'", line_needle="solvr")


def test_wrong_format_version(tmp_path):
    expect_error(tmp_path, IV1.replace("bushframe: 1", "bushframe: 2"), "bushframe", "version 1", line_needle="bushframe: 2")


def test_yaml_syntax_error(tmp_path):
    text = IV1.replace("  k_r:     {value: 1000 N/mm,", "  k_r:     {value: [1000 N/mm,")
    msg = expect_error(tmp_path, text)
    assert re.search(r"bad\.yaml:\d+", msg)


def test_python_tags_are_refused(tmp_path):
    text = IV1.replace("name: IV-1", "name: !!python/object/apply:os.system ['echo pwned']")
    expect_error(tmp_path, text, "tag")


def test_bad_excitation_node(tmp_path):
    expect_error(tmp_path, IV1.replace("excitation: {node: sleeve}", "excitation: {node: chamber1}"),
                 "hydraulic node", line_needle="excitation")
    expect_error(tmp_path, IV1.replace("excitation: {node: sleeve}", "excitation: {node: slev}"),
                 "not a port of any element", "sleeve")


def test_duplicate_element_name(tmp_path):
    text = IV1.replace("name: wall2_friction", "name: wall1_friction")
    expect_error(tmp_path, text, "duplicate element name 'wall1_friction'")


def test_set_override_checks_bounds_and_names():
    m = load_model(MODEL_DEFS / "IV-1.yaml", {"eta_c": 3e4})
    assert m.parameters["eta_c"].value == 3e4
    with pytest.raises(InputError) as exc:
        load_model(MODEL_DEFS / "IV-1.yaml", {"alpha_c": 1.2})
    assert "alpha" in str(exc.value) and "--set" in str(exc.value)
    with pytest.raises(InputError) as exc:
        load_model(MODEL_DEFS / "IV-1.yaml", {"eta_cc": 1.0})
    assert "did you mean 'eta_c'" in str(exc.value)
    assert parse_assignment("k_r=1.2 kN/mm") == ("k_r", pytest.approx(1.2e6))
    with pytest.raises(InputError):
        parse_assignment("k_r")


def test_amplitude_table_interpolates_and_holds_ends():
    m = load_model(MODEL_DEFS / "IV-2.yaml")
    A = m.parameters["A_x"]
    a = np.array([0.05e-3, 0.1e-3, 0.3e-3, 2.0e-3, 3.0e-3])
    assert np.allclose(A.evaluate(a), [3.00e-3, 3.00e-3, (3.00e-3 + 2.97e-3) / 2, 3.57e-3, 3.57e-3])
