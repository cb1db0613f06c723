"""The static stiffness K(0) of a model, and the measured K0 as a datum of the fit."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from bushframe.cli import app
from bushframe.data import MeasuredData, write_measured_csv
from bushframe.fit import fit, static_stiffness_of
from bushframe.fit.static import static_sensitivities
from bushframe.model import load_model
from bushframe.sweep import run

from conftest import MODEL_DEFS

MODELS = MODEL_DEFS      # the installed model files (also outside the clone)
FREQS = np.arange(1.0, 51.0, 3.0)

CLOSED = """\
bushframe: 1
name: closed
parameters:
  k_r: {value: 1.0e6, min: 0, vary: true}
  eta_r: {value: 5.0e4, min: 0, vary: true}
  alpha_r: {value: 0.3, min: 0.01, max: 1, vary: true}
  A_x: {value: 2.0e-3, min: 1.0e-4, max: 1.0e-2}
  C: {value: 4.0e-11, min: 1.0e-13, max: 1.0e-8, vary: true}
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
  - {name: pumping, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [chamber, ground], A: A_x}
  - {name: chamber_compliance, type: compliance, between: [chamber, ground], C: C}
excitation: {node: sleeve}
"""


def _k0(model, amp=1e-4):
    asm = model.assembly()
    return float(static_stiffness_of(asm, asm.prepare(model.parameters.evaluate(np.array([amp])), 1))[0])


def test_closed_chamber_static_stiffness_is_k_r_plus_A2_over_C(tmp_path):
    path = tmp_path / "closed.yaml"
    path.write_text(CLOSED)
    m = load_model(path)
    # a closed incompressible chamber behind a compliance: K(0) = k_r + A_x^2 / C
    assert _k0(m) == pytest.approx(1.0e6 + (2.0e-3) ** 2 / 4.0e-11, rel=1e-12)
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.array([1e-4])), 1)
    tg = {n: {i: k for i, el in enumerate(asm.network.elements) for k, b in el.bindings.items() if b == n}
          for n in ("k_r", "C", "A_x", "eta_r")}
    d = static_sensitivities(asm, prep, tg)
    assert d["k_r"][0] == pytest.approx(1.0, rel=1e-8)
    assert d["C"][0] == pytest.approx(-(2.0e-3) ** 2 / 4.0e-11 ** 2, rel=1e-6)
    assert d["A_x"][0] == pytest.approx(2 * 2.0e-3 / 4.0e-11, rel=1e-6)
    assert d["eta_r"][0] == 0.0


@pytest.mark.parametrize("name", ["I", "II", "III", "IV-1", "IV-2"])
def test_shipped_models_static_stiffness_is_the_low_frequency_limit(name):
    """With the dampers switched off, K(i w) tends to K(0) as w -> 0 (fractional terms vanish only at 0)."""
    m = load_model(MODELS / f"{name}.yaml")
    k0 = _k0(m)
    # the chambers of every shipped model are joined by the track: the fluid carries no static load
    assert k0 == pytest.approx(m.parameters["k_r"].value, rel=1e-12)
    off = {e.key: 0.0 for e in m.parameters.entries() if e.name.startswith(("eta", "mu"))}
    m0 = m.with_values(off)
    asm = m0.assembly()
    prep = asm.prepare(m0.parameters.evaluate(np.array([1e-4])), 1)
    K = asm.stiffness(prep, np.array([2j * np.pi * 1e-6]))[0]
    assert abs(K - k0) / k0 < 1e-6


def _synthetic(model, amps, K0):
    res = run(model, amps, FREQS, "tf")
    rng = np.random.default_rng(4)
    eps = 0.005 * (rng.standard_normal(res.K.size) + 1j * rng.standard_normal(res.K.size)) / math.sqrt(2)
    return MeasuredData(res.amplitude_pp_m, res.frequency_hz, res.K * (1 + eps), K0=K0, source="synthetic")


def test_static_datum_pins_the_rubber_stiffness():
    """k_r and the fractional damper trade off in the spectra (alpha_r -> 0 turns the damper into a spring);
    the measured K0 fixes k_r."""
    true = load_model(MODELS / "II.yaml")
    data = _synthetic(true, [1e-3], 1.0e6)
    keys = ["k_r", "eta_r", "alpha_r"]
    start = true.with_values({"k_r": 3e5, "eta_r": 4e5, "alpha_r": 0.1})
    with_k0 = fit(start, data, vary=keys, start="file")
    assert with_k0.static is not None and with_k0.static["source"] == "data set"
    assert with_k0.static["weight_points"] == len(data)          # one amplitude: all its points
    assert with_k0.static["K0_model_n_per_m"] == pytest.approx(with_k0.values["k_r"], rel=1e-9)
    assert with_k0.values["k_r"] == pytest.approx(1.0e6, rel=0.01)
    # the datum is a residual: a wrong K0 pulls k_r, more with a larger weight
    off = MeasuredData(data.amplitude_pp_m, data.frequency_hz, data.K, K0=1.1e6, source="off")
    light = fit(start, off, vary=keys, start="file", static_weight=1.0)
    heavy = fit(start, off, vary=keys, start="file", static_weight=1000.0)
    assert abs(heavy.values["k_r"] - 1.1e6) < abs(light.values["k_r"] - 1.1e6)
    assert heavy.static["weight_points"] == 1000.0
    without = fit(start, off, vary=keys, start="file", static=False)
    assert without.static is None and without.K0 == 1.1e6        # K0 still normalises the error


def test_no_k0_in_the_data_says_which_normalises():
    true = load_model(MODELS / "II.yaml")
    data = _synthetic(true, [1e-3], None)
    start = true.with_values({"k_r": 9e5})
    res = fit(start, data, vary=["k_r", "eta_r"], start="file")
    assert res.static is None and res.K0 == pytest.approx(9e5)
    assert res.K0_source == "start model's K(0)"
    assert any(n.startswith("K0 = 900000 N/m normalises the RMS error") for n in res.notes)


def test_cli_shows_the_static_datum_and_no_static(tmp_path):
    true = load_model(MODELS / "II.yaml")
    csv = tmp_path / "d.csv"
    write_measured_csv(csv, _synthetic(true, [1e-4, 1e-3], 1.0e6))
    out = tmp_path / "o"
    r = CliRunner().invoke(app, ["fit", str(MODELS / "II.yaml"), "--data", str(csv), "--vary", "k_r,eta_r,alpha_r",
                                 "--out", str(out), "--static-weight", "20"])
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert "static stiffness (datum at 0 Hz, weight 20 points" in text and "measured 1e+06 N/m" in text
    rec = json.loads((out / "fit.json").read_text())
    assert rec["static_stiffness"]["weight_points"] == 20 and rec["K0_source"] == "data set"
    r = CliRunner().invoke(app, ["fit", str(MODELS / "II.yaml"), "--data", str(csv), "--vary", "k_r,eta_r",
                                 "--out", str(out), "--no-static", "-q"])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "fit.json").read_text())["static_stiffness"] is None
