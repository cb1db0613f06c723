"""Model variants (``extends:``): a base plus a patch is the model written out in full; a bad patch is located."""
from __future__ import annotations

import re

import numpy as np
import pytest
from typer.testing import CliRunner

from bushframe.cli import app
from bushframe.errors import InputError
from bushframe.extends import resolve_model_file, resolved_model_text
from bushframe.model import load_model
from bushframe.sweep import run

from conftest import EXAMPLES, MODEL_DEFS, needs_clone, line_of

IV1 = (MODEL_DEFS / "IV-1.yaml").read_text()
IV2 = (MODEL_DEFS / "IV-2.yaml").read_text()
VARIANTS = EXAMPLES / "variants"
VARIANT_FILES = sorted(VARIANTS.glob("*.yaml")) if VARIANTS.is_dir() else []
#: Amplitudes [m] and frequencies [Hz] at which two models must give the same K.
AMPS = np.array([0.1e-3, 0.5e-3, 1e-3, 2e-3])
FREQS = np.array([1.0, 7.0, 15.0, 30.0, 50.0])


def network_record(model) -> tuple:
    """Everything the assembled network depends on, in a comparable form."""
    elements = [(el.name, el.type_name, tuple(sorted(el.ports.items())), tuple(sorted(el.bindings.items())))
                for el in model.network.elements]
    params = []
    for name, p in model.parameters.items():
        table = None if p.table_values is None else (tuple(p.table_amplitudes), tuple(p.table_values))
        params.append((name, p.value, p.unit, p.min, p.max, p.vary, table))
    return (tuple(elements), tuple(sorted(params, key=lambda t: t[0])), model.excitation_node
            if hasattr(model, "excitation_node") else None, model.pressure_datum, model.vapour_pressure_pa,
            model.default_method())


def tf_stiffness(model) -> np.ndarray:
    """The linearised K at every (amplitude, frequency) of the grid [N/m]."""
    asm = model.assembly()
    amp = np.repeat(AMPS, FREQS.size)
    prep = asm.prepare(model.parameters.evaluate(amp), amp.size)
    return asm.stiffness(prep, 2j * np.pi * np.tile(FREQS, AMPS.size))


def write(folder, name, text):
    p = folder / name
    p.write_text(text)
    return p


def expect_error(path, text, *needles, line_needle=None, file=None):
    """load_model(path) raises an InputError naming the file (``file``, default ``path``) and line."""
    with pytest.raises(InputError) as exc:
        load_model(path)
    msg = str(exc.value)
    assert str(file or path) in msg, msg
    assert exc.value.file == str(file or path), msg
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"
    if line_needle is not None:
        assert exc.value.line == line_of(text, line_needle), msg
    return msg


# ---------------------------------------------------------------------------
# a variant is the model written out in full
# ---------------------------------------------------------------------------

IV1_NO_FRICTION_VARIANT = """\
bushframe: 1
name: IV-1-nf
extends: {base}
parameters:
  remove: [mu_c, sigma_c]
network:
  remove: [wall1_friction, wall2_friction]
"""


def _iv1_without_friction_by_hand() -> str:
    """IV-1 with its friction written out of the text (lines deleted), named IV-1-nf."""
    keep = [ln for ln in IV1.splitlines(keepends=True)
            if not re.match(r"\s*(mu_c|sigma_c):", ln) and "_friction," not in ln]
    text = "".join(keep).replace("name: IV-1\n", "name: IV-1-nf\n", 1)
    assert text.count("tanh_friction") == 0 and "mu_c:" not in text
    return text


@pytest.mark.parametrize("base", ["IV-1", "IV-1.yaml", "{path}"])
def test_variant_equals_the_model_written_by_hand(tmp_path, base):
    """IV-1 minus friction as a variant (shipped name or a relative path) = IV-1 with the lines deleted by hand."""
    (tmp_path / "sub").mkdir()
    if base == "{path}":
        write(tmp_path, "base.yaml", IV1)
        base = "../base.yaml"
    variant = load_model(write(tmp_path / "sub", "nf.yaml", IV1_NO_FRICTION_VARIANT.format(base=base)))
    full = load_model(write(tmp_path, "full.yaml", _iv1_without_friction_by_hand()))
    assert network_record(variant) == network_record(full)
    assert [el.name for el in variant.network.elements] == [el.name for el in full.network.elements]
    K_var, K_full = tf_stiffness(variant), tf_stiffness(full)
    assert np.all(np.isfinite(K_var))
    assert np.array_equal(K_var, K_full)  # bit-identical
    # and the friction really is gone (the base model differs)
    assert not np.allclose(tf_stiffness(load_model(MODEL_DEFS / "IV-1.yaml")), K_var, rtol=1e-3)


def test_variant_runs_bit_identical_to_its_full_model_with_hb(tmp_path):
    """A nonlinear run (harmonic balance) of the variant and of the hand-written full model give the same K."""
    variant = load_model(write(tmp_path, "nf.yaml", IV1_NO_FRICTION_VARIANT.format(base="IV-1")))
    full = load_model(write(tmp_path, "full.yaml", _iv1_without_friction_by_hand()))
    a, f = [0.5e-3, 2e-3], [5.0, 20.0]
    r_var, r_full = run(variant, a, f, method="hb"), run(full, a, f, method="hb")
    assert r_var.converged.all()
    assert np.array_equal(r_var.K, r_full.K)


@needs_clone
@pytest.mark.parametrize("path", VARIANT_FILES, ids=[p.stem for p in VARIANT_FILES])
def test_shipped_variant_equals_its_resolved_file(tmp_path, path):
    """Every examples/variants file: the resolved text (validate --resolved) is the same model, bit for bit."""
    variant = load_model(path)
    resolved = resolve_model_file(path)
    assert resolved.is_variant and "extends" not in resolved.data
    full = load_model(write(tmp_path, "full.yaml", resolved_model_text(resolved)))
    assert variant.name == full.name == path.stem
    assert network_record(variant) == network_record(full)
    assert np.array_equal(tf_stiffness(variant), tf_stiffness(full))


@needs_clone
def test_linear_track_variant_equals_iv2_edited_by_hand(tmp_path):
    """IV-2-linear-track = IV-2 with R_l added and the track split through node mid, written by hand."""
    text = IV2.replace("name: IV-2\n", "name: IV-2-linear-track\n", 1)
    text = text.replace("between: [track, chamber2], xi: xi_R, beta: beta_R}",
                        "between: [track, mid], xi: xi_R, beta: beta_R}\n"
                        "  - {name: track_laminar, type: resistor, between: [mid, chamber2], R: R_l}")
    text = text.replace("network:\n", "  R_l: {value: 3.0e8, unit: N*s/m^5, min: 0, max: 1.0e11, vary: true, "
                                      "description: laminar track resistance}\nnetwork:\n", 1)
    full = load_model(write(tmp_path, "full.yaml", text))
    variant = load_model(VARIANTS / "IV-2-linear-track.yaml")
    assert network_record(variant) == network_record(full)
    assert np.array_equal(tf_stiffness(variant), tf_stiffness(full))
    assert not np.array_equal(tf_stiffness(variant), tf_stiffness(load_model(MODEL_DEFS / "IV-2.yaml")))


def test_change_keeps_the_base_keys_and_solver_merges(tmp_path):
    write(tmp_path, "base.yaml", IV1)
    p = write(tmp_path, "v.yaml", "bushframe: 1\nname: v\nextends: base.yaml\n"
                                  "parameters:\n  change:\n    k_r: {value: 900 N/mm}\n    mu_c: 6 N\n"
                                  "  add:\n    extra: {value: 1.0}\n"
                                  "network:\n  add:\n    - {name: extra_spring, type: spring, "
                                  "between: [sleeve, ground], k: extra}\n"
                                  "solver: {method: hb}\n")
    m = load_model(p)
    base = load_model(MODEL_DEFS / "IV-1.yaml")
    assert m.parameters["k_r"].value == pytest.approx(9e5)
    assert m.parameters["k_r"].vary == base.parameters["k_r"].vary and m.parameters["k_r"].min == 0
    assert m.parameters["mu_c"].value == pytest.approx(6.0) and m.parameters["mu_c"].vary
    assert m.network.elements[-1].name == "extra_spring"
    assert m.default_method() == "hb"
    assert resolve_model_file(p).origin(("parameters", "k_r", "value")) == f"{p}:6"
    assert resolve_model_file(p).origin(("parameters", "k_r", "min")).startswith(str(tmp_path / "base.yaml"))


def test_sha256_follows_the_base(tmp_path):
    base = write(tmp_path, "base.yaml", IV1)
    p = write(tmp_path, "v.yaml", IV1_NO_FRICTION_VARIANT.format(base="base.yaml"))
    first = load_model(p).sha256
    base.write_text(IV1.replace("value: 4.0 N", "value: 5.0 N"))  # mu_c: removed, yet the base changed
    assert load_model(p).sha256 != first


# ---------------------------------------------------------------------------
# bad patches: the file and the line, and the fix
# ---------------------------------------------------------------------------

def _variant(tmp_path, body: str, name="v.yaml"):
    text = "bushframe: 1\nname: variant\nextends: IV-1\n" + body
    return write(tmp_path, name, text), text


def test_remove_unknown_element(tmp_path):
    p, text = _variant(tmp_path, "network:\n  remove: [wall1_fiction]\n")
    expect_error(p, text, "cannot remove element 'wall1_fiction'", "did you mean 'wall1_friction'",
                 line_needle="wall1_fiction")


def test_replace_unknown_element(tmp_path):
    p, text = _variant(tmp_path, "network:\n  replace:\n    - {name: track_resistence, type: resistor, "
                                 "between: [track, chamber2], R: 1.0e9}\n")
    expect_error(p, text, "cannot replace element 'track_resistence'", "did you mean 'track_resistance'",
                 "'add:'", line_needle="track_resistence")


def test_add_an_element_the_base_has(tmp_path):
    p, text = _variant(tmp_path, "network:\n  add:\n    - {name: rubber_spring, type: spring, "
                                 "between: [sleeve, ground], k: k_r}\n")
    expect_error(p, text, "cannot add element 'rubber_spring'", "IV-1.yaml:", "'replace:'",
                 line_needle="name: rubber_spring")


def test_add_an_element_twice(tmp_path):
    p, text = _variant(tmp_path, "network:\n  add:\n    - {name: s2, type: spring, between: [sleeve, ground], k: k_r}"
                                 "\n    - {name: s2, type: spring, between: [sleeve, ground], k: k_r}\n")
    last = max(i for i, ln in enumerate(text.splitlines(), 1) if "name: s2" in ln)
    msg = expect_error(p, text, "element 's2' is added twice", "also add item 1")
    assert f"{p}:{last}:" in msg, msg


def test_remove_and_replace_the_same_element(tmp_path):
    p, text = _variant(tmp_path, "network:\n  remove: [track_resistance]\n  replace:\n"
                                 "    - {name: track_resistance, type: resistor, between: [track, chamber2], R: 1e9}\n"
                                 "parameters:\n  remove: [xi_R]\n")
    expect_error(p, text, "both removed", line_needle="- {name: track_resistance")


def test_change_unknown_parameter(tmp_path):
    p, text = _variant(tmp_path, "parameters:\n  change:\n    k_rr: {value: 1.0e6}\n")
    expect_error(p, text, "cannot change parameter 'k_rr'", "did you mean 'k_r'", line_needle="k_rr")


def test_add_a_parameter_the_base_has(tmp_path):
    p, text = _variant(tmp_path, "parameters:\n  add:\n    eta_c: {value: 1.0e4, unit: N*s^a/m}\n")
    expect_error(p, text, "cannot add parameter 'eta_c'", "'change:'", line_needle="eta_c:")


def test_remove_a_parameter_still_used(tmp_path):
    p, text = _variant(tmp_path, "parameters:\n  remove: [mu_c]\n")
    expect_error(p, text, "parameter 'mu_c' is removed", "wall1_friction", "IV-1.yaml:", line_needle="mu_c")


def test_orphaned_base_parameter(tmp_path):
    p, text = _variant(tmp_path, "network:\n  remove: [wall1_friction, wall2_friction]\n")
    expect_error(p, text, "no element uses the base parameter(s) mu_c, sigma_c", "remove: [mu_c, sigma_c]",
                 line_needle="network:")


def test_full_parameters_mapping_in_a_variant(tmp_path):
    p, text = _variant(tmp_path, "parameters:\n  R_l: {value: 1.0e8}\n")
    expect_error(p, text, "unknown key 'R_l' in a variant", "under 'add:'", line_needle="R_l")


def test_network_list_in_a_variant(tmp_path):
    p, text = _variant(tmp_path, "network:\n  - {name: s, type: spring, between: [sleeve, ground], k: k_r}\n")
    expect_error(p, text, "network: is a patch", line_needle="- {name: s,")


def test_variant_named_as_its_base(tmp_path):
    text = "bushframe: 1\nname: IV-1\nextends: IV-1\n"
    expect_error(write(tmp_path, "v.yaml", text), text, "the name of its base", line_needle="name: IV-1")


def test_missing_base(tmp_path):
    p, text = _variant(tmp_path, "")
    text = text.replace("extends: IV-1", "extends: IV-9")
    p.write_text(text)
    expect_error(p, text, "base model 'IV-9' not found", "IV-1, IV-2", line_needle="extends:")


def test_missing_relative_base(tmp_path):
    text = "bushframe: 1\nname: v\nextends: ../nowhere/base.yaml\n"
    p = write(tmp_path, "v.yaml", text)
    expect_error(p, text, "not found", str(tmp_path / "../nowhere/base.yaml"), line_needle="extends:")


def test_cycle_of_extends(tmp_path):
    a = "bushframe: 1\nname: a\nextends: b.yaml\n"
    b = "bushframe: 1\nname: b\ndescription: the second\nextends: c.yaml\n"
    c = "bushframe: 1\nname: c\nextends: a.yaml\n"
    pa = write(tmp_path, "a.yaml", a)
    write(tmp_path, "b.yaml", b)
    write(tmp_path, "c.yaml", c)
    msg = expect_error(pa, c, "extends: cycle", "a.yaml -> ", "b.yaml -> ", "c.yaml -> ", line_needle="extends:",
                       file=tmp_path / "c.yaml")
    assert msg.count("a.yaml") >= 2, msg


def test_extends_itself(tmp_path):
    text = "bushframe: 1\nname: a\nextends: a.yaml\n"
    p = write(tmp_path, "a.yaml", text)
    expect_error(p, text, "extends: cycle", line_needle="extends:")


def test_base_not_a_model(tmp_path):
    write(tmp_path, "study.yaml", "bushframe_study: 1\nmodels: [IV-1]\n")
    text = "bushframe: 1\nname: v\nextends: study.yaml\n"
    expect_error(write(tmp_path, "v.yaml", text), text, "is not a bushframe model file", line_needle="extends:")


def test_error_in_an_added_element_points_at_the_variant(tmp_path):
    """Schema errors found after merging are placed in the file the value came from: here the variant."""
    p, text = _variant(tmp_path, "network:\n  add:\n    - {name: s2, type: sprung, between: [sleeve, ground], "
                                 "k: k_r}\n")
    expect_error(p, text, "unknown element type 'sprung'", "did you mean 'spring'", line_needle="sprung")


def test_error_in_an_inherited_element_points_at_the_base(tmp_path):
    base_text = IV1.replace("mu: mu_c,", "mu: mu_cc,", 1)
    base = write(tmp_path, "base.yaml", base_text)
    text = "bushframe: 1\nname: v\nextends: base.yaml\n"
    msg = expect_error(write(tmp_path, "v.yaml", text), base_text, "unknown parameter 'mu_cc'",
                       "base model of", line_needle="mu_cc", file=base)
    assert str(tmp_path / "v.yaml") in msg


def test_changed_unit_must_not_reinterpret_bare_numbers(tmp_path):
    p, text = _variant(tmp_path, "parameters:\n  change:\n    eta_c: {unit: N*s^a/mm}\n")
    expect_error(p, text, "would read the base's bare number(s) of value", line_needle="unit: N*s^a/mm")


def test_bare_number_for_a_parameter_with_a_unit(tmp_path):
    """A bare number changing a parameter whose base gives a non-SI unit is ambiguous: refused; in SI it is not."""
    write(tmp_path, "base.yaml", IV1.replace("k_r:     {value: 1000 N/mm,", "k_r:     {value: 1000, unit: N/mm,"))
    text = "bushframe: 1\nname: v\nextends: base.yaml\nparameters:\n  change:\n    k_r: 900\n"
    expect_error(write(tmp_path, "v.yaml", text), text, "bare number 900 for 'k_r'", "'900 N/mm'",
                 line_needle="k_r: 900")
    ok = write(tmp_path, "ok.yaml", text.replace("k_r: 900", "k_r: {value: 900}\n    eta_c: 7.0e3"))
    m = load_model(ok)
    assert m.parameters["k_r"].value == pytest.approx(9e5)  # in the base's N/mm
    assert m.parameters["eta_c"].value == 7.0e3  # the base's unit is SI


# ---------------------------------------------------------------------------
# bushframe validate --resolved
# ---------------------------------------------------------------------------

@needs_clone
def test_validate_resolved_prints_a_full_model(tmp_path):
    path = VARIANTS / "IV-2-linear-track-no-friction.yaml"
    res = CliRunner().invoke(app, ["validate", str(path), "--resolved"])
    assert res.exit_code == 0, res.output
    yaml_text = res.stdout
    assert "extends" not in yaml_text.split("\n", 2)[2]  # only the header comment names the chain
    assert "IV-2-linear-track.yaml" in yaml_text.splitlines()[0] and "IV-2.yaml" in yaml_text.splitlines()[0]
    full = write(tmp_path, "full.yaml", yaml_text)
    assert network_record(load_model(full)) == network_record(load_model(path))
    assert "is valid" in res.stderr and "is valid" not in res.stdout


def test_validate_resolved_refuses_a_bad_patch(tmp_path):
    p, _ = _variant(tmp_path, "network:\n  remove: [nothing_here]\n")
    res = CliRunner().invoke(app, ["validate", str(p), "--resolved"])
    assert res.exit_code == 2
    assert f"{p}:5" in res.output and "cannot remove element 'nothing_here'" in res.output
