"""Starts, priors, held combinations, bound warnings, cross-validation and the new ``bushframe fit`` flags."""
from __future__ import annotations

import json
import math
import pickle
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from bushframe.cli import app
from bushframe.data import MeasuredData, write_measured_csv
from bushframe.errors import InputError
from bushframe.fit import (CrossValidation, FitOptions, cross_validate, fit, parse_prior, resolve_vary)
from bushframe.fit.starts import quasi_random_starts, thin
from bushframe.model import load_model
from bushframe.sweep import run

from conftest import MODEL_DEFS

MODELS = MODEL_DEFS      # the installed model files (also outside the clone)
FREQS = np.arange(1.0, 51.0, 3.0)


def synthetic(model, amps, noise=0.005, seed=1, K0=1.0e6, freqs=FREQS):
    res = run(model, amps, freqs, "tf")
    rng = np.random.default_rng(seed)
    eps = noise * (rng.standard_normal(res.K.size) + 1j * rng.standard_normal(res.K.size)) / math.sqrt(2)
    return MeasuredData(res.amplitude_pp_m, res.frequency_hz, res.K * (1 + eps), K0=K0, source="synthetic")


def flat(result) -> str:
    return " ".join(result.output.split())


# --- starts ----------------------------------------------------------------------------

def test_quasi_random_starts_are_reproducible_spread_and_inside_the_bounds():
    c = np.zeros(3)
    lo, hi = np.array([-0.2, -np.inf, -1.0]), np.array([np.inf, np.inf, 0.1])
    log = np.array([True, True, False])
    a = quasi_random_starts(c, lo, hi, log, 6, seed=3)
    b = quasi_random_starts(c, lo, hi, log, 6, seed=3)
    assert len(a) == 6 and all(np.array_equal(x, y) for x, y in zip(a, b))
    A = np.array(a)
    assert np.all(A >= lo) and np.all(A <= hi)
    assert np.ptp(A[:, 1]) > 0.5 * math.log(2.0)     # the log-scaled spread covers a good part of +- ln 2
    assert quasi_random_starts(c, lo, hi, log, 0) == []


def test_thin_keeps_every_amplitude():
    data = synthetic(load_model(MODELS / "II.yaml"), [1e-4, 1e-3])
    t = thin(data, 5)
    assert set(t.amplitudes()) == set(data.amplitudes())
    assert 8 <= len(t) <= 14


def test_multistart_escapes_a_bad_start():
    """From a start far in a flat region the file-value fit stalls; the multi-start finds the minimum."""
    true = load_model(MODELS / "II.yaml")
    data = synthetic(true, [1e-3])
    keys = ["k_r", "eta_r", "alpha_r", "A_x", "k_c", "R_i"]
    bad = true.with_values({"k_r": 3e5, "eta_r": 2e6, "alpha_r": 0.9, "A_x": 1.5e-4, "k_c": 3e6, "R_i": 1e10})
    single = fit(bad, data, vary=keys, start="file", max_nfev=60)
    multi = fit(bad, data, vary=keys, start="multistart", n_starts=8, extra_starts=[true.parameters.as_si()],
                max_nfev=60)
    assert multi.cost < 0.5 * single.cost
    stage = next(s for s in multi.stages if s["stage"].startswith("multi-start"))
    assert len(stage["starts"]) == 8 and stage["best"] in [s["label"] for s in stage["starts"]]


def test_staged_start_fits_the_small_signal_limit_first():
    m = load_model(MODELS / "IV-1.yaml")
    data = synthetic(m.with_values({"k_r": 1.1e6}), [1e-4, 2e-3], freqs=np.array([4.0, 12.0, 30.0]))
    res = fit(m, data, vary=["k_r", "eta_c", "mu_c", "xi_R"], method="hb", start="staged", max_nfev=4)
    st = res.stages[0]
    assert st["stage"].startswith("small-signal start") and st["amplitude_m"] == 1e-4
    # the linearisation does not see the turbulent resistance: held at its start value in that stage
    assert "xi_R" in st["held_at_start"] and "k_r" in st["free"]


# --- priors ----------------------------------------------------------------------------

def test_prior_text_parses_units_and_relative_or_absolute_sd():
    m = load_model(MODELS / "IV-1.yaml")
    p = parse_prior("k_r=1200 N/mm+-10%", m)
    assert (p.key, p.value, p.sd, p.relative) == ("k_r", 1.2e6, 0.1, True)
    p = parse_prior("mu_c=4 N+-2 N", m)
    assert (p.value, p.sd, p.relative) == (4.0, 2.0, False)
    for bad, frag in (("k_r=1200", "NAME=VALUE+-SD"), ("bogus=1+-1%", "no parameter 'bogus'"),
                      ("k_r=1200 N/mm+-0%", "SD positive"), ("k_r=12 kg+-1%", "k_r")):
        with pytest.raises(InputError, match=re.escape(frag)):
            parse_prior(bad, m)


def test_prior_pulls_a_weak_parameter_and_is_reported():
    true = load_model(MODELS / "II.yaml")
    data = synthetic(true, [1e-3])
    keys = ["k_r", "eta_r", "alpha_r", "alpha_c", "eta_c", "k_c"]
    free = fit(true.with_values({"eta_c": 3e4}), data, vary=keys, start="file", identifiability="report")
    tight = fit(true.with_values({"eta_c": 3e4}), data, vary=keys, start="file", identifiability="report",
                priors=["eta_c=30000+-1%"])
    assert abs(math.log(tight.values["eta_c"] / 3e4)) < 0.5 * abs(math.log(free.values["eta_c"] / 3e4))
    assert tight.priors[0]["key"] == "eta_c" and tight.priors[0]["sd"] == 0.01
    assert tight.parameters["eta_c"].stderr < free.parameters["eta_c"].stderr


# --- bounds ----------------------------------------------------------------------------

def test_parameter_on_a_bound_is_a_warning_with_the_fix():
    model = load_model(MODELS / "II.yaml")
    data = synthetic(model, [1e-3])
    start = model.with_values({"k_r": 8e5})
    start.parameters["k_r"].max = 9e5
    res = fit(start, data, vary=["k_r", "eta_r", "alpha_r"], start="file")
    assert res.parameters["k_r"].at_bound == "max"
    (w,) = [w for w in res.warnings if w.startswith("k_r stopped on its max bound")]
    assert "widen it" in w and "vary: false" in w and "--prior" in w
    # without the static datum the fix also names it (k_r sets K(0))
    res = fit(start, data, vary=["k_r", "eta_r", "alpha_r"], start="file", static=False)
    assert any("static stiffness K0" in w for w in res.warnings)


# --- cross-validation ------------------------------------------------------------------

def _two_amp_data():
    return synthetic(load_model(MODELS / "II.yaml").with_values({"k_r": 1.1e6}), [1e-4, 5e-4, 2e-3])


def test_cross_validation_predicts_each_left_out_amplitude():
    m = load_model(MODELS / "II.yaml")
    data = _two_amp_data()
    keys = ["k_r", "eta_r", "alpha_r", "alpha_c"]
    cv = cross_validate(m, data, vary=keys, method="tf")
    assert isinstance(cv, CrossValidation) and cv.amplitudes == [1e-4, 5e-4, 2e-3]
    for a, f in cv.folds.items():
        assert a not in f.fit.rms and len(f.fit.rms) == 2              # the fold never saw amplitude a
        assert np.all(f.converged) and f.prediction_rms is not None
        # a linear model made the data: the prediction is as good as the noise, like the in-sample fit
        assert f.prediction_rms < 3 * cv.in_sample_rms[a]
    rec = cv.record()
    assert set(rec["prediction_rms"]) == {"0.1mm", "0.5mm", "2mm"}
    assert json.dumps(rec, allow_nan=False)
    assert any("prediction RMS" in line for line in cv.table())


def test_cross_validation_table_entry_is_interpolated_not_taken_from_the_full_fit():
    m = load_model(MODELS / "IV-2.yaml")
    truth = {"A_x@0.1mm": 3.0e-3, "A_x@0.5mm": 3.1e-3, "A_x@1mm": 3.2e-3, "A_x@2mm": 3.4e-3}
    data = synthetic(m.with_values(truth), [1e-4, 5e-4, 1e-3, 2e-3], freqs=np.arange(2.0, 50.0, 6.0))
    cv = cross_validate(m, data, vary=["A_x", "k_r"], method="tf")
    fold = cv.folds[1e-3]
    assert "A_x@1mm" not in fold.fit.parameters
    # linear between the fold's 0.5 and 2 mm entries (about 3.1e-3 and 3.4e-3)
    v = fold.fit.model.parameters["A_x"].table_values[2]
    lo, hi = fold.fit.values["A_x@0.5mm"], fold.fit.values["A_x@2mm"]
    assert v == pytest.approx(lo + (hi - lo) * (1e-3 - 5e-4) / (2e-3 - 5e-4), rel=1e-9)
    assert any("A_x@1mm" in n and "interpolated" in n for n in fold.notes)
    # beyond the ends: linear extrapolation from the two nearest fitted entries
    end = cv.folds[2e-3].fit
    v2 = end.model.parameters["A_x"].table_values[3]
    x1, x2 = end.values["A_x@1mm"], end.values["A_x@0.5mm"]
    assert v2 == pytest.approx(x1 + (x2 - x1) * (2e-3 - 1e-3) / (5e-4 - 1e-3), rel=1e-9)


def test_fits_and_cross_validations_pickle():
    m = load_model(MODELS / "II.yaml")
    data = _two_amp_data()
    cv = cross_validate(m, data, vary=["k_r", "eta_r"], method="tf", workers=2)
    back = pickle.loads(pickle.dumps(cv))
    assert back.prediction_rms == cv.prediction_rms
    f = back.folds[1e-4].fit
    assert f.values == cv.folds[1e-4].fit.values and f.model.parameters["k_r"].value == f.values["k_r"]


# --- CLI -------------------------------------------------------------------------------

def test_cli_cross_validate_and_flags(tmp_path):
    csv = tmp_path / "d.csv"
    write_measured_csv(csv, _two_amp_data())
    out = tmp_path / "o"
    r = CliRunner().invoke(app, ["fit", str(MODELS / "II.yaml"), "--data", str(csv), "--vary",
                                 "k_r,eta_r,alpha_r,alpha_c", "--out", str(out), "--cross-validate",
                                 "--prior", "alpha_c=0.3+-50%", "--starts", "3"])
    assert r.exit_code == 0, r.output
    text = flat(r)
    assert "cross-validation of II" in text and "0.5mm: prediction RMS" in text
    rec = json.loads((out / "fit.json").read_text())
    assert set(rec["cross_validation"]["prediction_rms"]) == {"0.1mm", "0.5mm", "2mm"}
    assert rec["priors"][0]["key"] == "alpha_c"
    assert (out / "cv.png").stat().st_size > 5000
    r = CliRunner().invoke(app, ["fit", str(MODELS / "II.yaml"), "--data", str(csv), "--vary", "k_r,eta_r",
                                 "--out", str(out), "--start", "file", "--report-only", "--jacobian", "fd", "-q"])
    assert r.exit_code == 0, r.output
    rec = json.loads((out / "fit.json").read_text())
    assert rec["settings"]["jacobian"] == "fd" and rec["settings"]["options"]["start"] == "file"


@pytest.mark.parametrize("args, fragment", [
    (["--start", "random"], "--start 'random' is unknown"),
    (["--jacobian", "exact"], "--jacobian 'exact' is unknown"),
    (["--starts", "0"], "--starts 0: must be at least 1"),
    (["--static-weight", "-1"], "--static-weight -1.0: must be positive"),
    (["--prior", "k_r=1e6"], "NAME=VALUE+-SD"),
    (["--cross-validate", "--per-amplitude"], "--cross-validate needs a joint fit"),
])
def test_cli_fit_option_errors(tmp_path, args, fragment):
    csv = tmp_path / "d.csv"
    write_measured_csv(csv, _two_amp_data())
    r = CliRunner().invoke(app, ["fit", str(MODELS / "II.yaml"), "--data", str(csv), "--out", str(tmp_path / "o"),
                                 *args])
    assert r.exit_code == 2, r.output
    assert fragment in flat(r)


def test_fit_options_validate():
    with pytest.raises(ValueError, match="start"):
        FitOptions(start="somewhere")
    with pytest.raises(ValueError, match="n_starts"):
        FitOptions(n_starts=0)
    legacy = FitOptions.legacy()
    assert legacy.jacobian == "fd" and legacy.start == "file" and legacy.static is False
    assert FitOptions().uses_static(False) and not FitOptions().uses_static(True)
    assert set(resolve_vary(load_model(MODELS / "II.yaml"))) >= {"k_r", "eta_r"}


def test_solver_without_sensitivities_falls_back_to_finite_differences():
    from bushframe.solvers.rk4gl import RK4GLSettings

    m = load_model(MODELS / "IV-1.yaml")
    data = MeasuredData(np.array([1e-3, 1e-3]), np.array([5.0, 10.0]), np.array([1.4e6 + 1e5j, 1.9e6 + 6e5j]),
                        K0=1.2e6)
    res = fit(m, data, vary=["k_r"], method="rk4gl", settings=RK4GLSettings(points_per_period=32, tolerance=1e-4),
              max_nfev=2, final_jacobian="last")
    assert res.settings["jacobian"] == "fd"
    assert any("computes no sensitivities" in n and "finite differences" in n for n in res.notes)
    assert not any(s["stage"].startswith("multi-start") for s in res.stages)
