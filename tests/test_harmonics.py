"""Harmonic distortion of F_T: the definition, two independent solvers, stiffness.csv and the THD panel."""
from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from bushframe.harmonics import distortion, harmonic_ratios, thd_percent
from bushframe.model import load_model
from bushframe.output import DISTORTION_COLUMNS, stiffness_csv_text
from bushframe.plotting import stiffness_figure
from bushframe.sweep import default_settings, run

from conftest import MODEL_DEFS

FREQS = np.array([2.0, 5.0, 8.0, 10.0, 12.0, 15.0, 20.0, 30.0, 50.0])


def test_thd_of_a_synthetic_signal_is_the_closed_form():
    n = 64
    wt = 2 * np.pi * np.arange(n) / n
    F = 3.0 * np.sin(wt + 0.2) + 0.3 * np.sin(2 * wt - 1.0) + 0.4 * np.cos(3 * wt) + 0.12 * np.sin(5 * wt) \
        + 0.5 * np.sin(7 * wt) + 7.0                     # a mean and a 7th harmonic: outside k = 2..5
    r = harmonic_ratios(F)
    np.testing.assert_allclose(r, [0.1, 0.4 / 3, 0.0, 0.04], atol=1e-14)
    assert thd_percent(r) == pytest.approx(100 * np.sqrt(0.1 ** 2 + (0.4 / 3) ** 2 + 0.04 ** 2), rel=1e-12)
    assert np.isnan(thd_percent([0.1, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="resolve harmonics below"):
        harmonic_ratios(F[::8])


@pytest.fixture(scope="module")
def iv1():
    model = load_model(MODEL_DEFS / "IV-1.yaml")
    amps = np.array([0.1e-3, 2e-3])
    hb = run(model, amps, FREQS, "hb", default_settings(model, "hb"))
    st = default_settings(model, "rk4gl")
    st.points_per_period = 256
    st.traces = True
    rk = run(model, amps, FREQS, "rk4gl", st)
    return hb, rk


def test_rk4gl_ratios_are_those_of_its_transmitted_force_trace(iv1):
    _, rk = iv1
    trace = np.asarray(rk.traces["F_T"])
    np.testing.assert_allclose(harmonic_ratios(trace), rk.diagnostics["harmonic_ratio_2_5"], rtol=1e-6, atol=1e-12)


def test_thd_of_iv1_hb_against_rk4gl(iv1):
    """Two independent solvers (frequency domain, time marching) agree within 0.1 percentage points above 1 %."""
    hb, rk = iv1
    assert hb.converged.all() and rk.converged.all()
    thd_hb, thd_rk = distortion(hb)["thd_percent"], distortion(rk)["thd_percent"]
    big = (thd_hb > 1.0) | (thd_rk > 1.0)
    for a in (0.1e-3, 2e-3):                                      # both amplitudes have distorted points
        assert np.sum(big & np.isclose(hb.amplitude_pp_m, a)) >= 2
    assert np.max(np.abs(thd_hb - thd_rk)[big]) < 0.1
    # the friction of IV-1 distorts most at small amplitude near the track resonance (9 % at 0.1 mm, 10 Hz)
    at = np.isclose(hb.amplitude_pp_m, 1e-4) & (hb.frequency_hz == 10.0)
    assert 5.0 < thd_hb[at][0] < 15.0


def _rows(res):
    return list(csv.DictReader(io.StringIO(stiffness_csv_text(res))))


def test_stiffness_csv_columns(iv1):
    hb, _ = iv1
    rows = _rows(hb)
    ratios = hb.diagnostics["harmonic_ratio_2_5"]
    for r, thd, (r2, r3, _, _) in zip(rows, distortion(hb)["thd_percent"], ratios):
        assert float(r["thd_percent"]) == pytest.approx(thd, rel=1e-5)
        assert float(r["harmonic_ratio_2"]) == pytest.approx(r2, rel=1e-5, abs=1e-300)
        assert float(r["harmonic_ratio_3"]) == pytest.approx(r3, rel=1e-5)
        r2, r3 = float(r["harmonic_ratio_2"]), float(r["harmonic_ratio_3"])
        assert 100 * np.hypot(r2, r3) <= float(r["thd_percent"]) * (1 + 1e-5)
    linear = load_model(MODEL_DEFS / "II.yaml")
    tf_rows = _rows(run(linear, np.array([1e-3]), FREQS[:3], "tf"))
    assert all(r[c] == "" for r in tf_rows for c in DISTORTION_COLUMNS)      # tf gives no harmonics: empty
    assert all(r["converged"] == "true" for r in tf_rows)
    text = stiffness_csv_text(hb) + stiffness_csv_text(run(linear, np.array([1e-3]), FREQS[:3], "tf"))
    assert "nan" not in text.lower()


def test_thd_panel_for_nonlinear_results_only(iv1):
    hb, _ = iv1
    assert len(stiffness_figure(hb).axes) == 3
    linear = load_model(MODEL_DEFS / "II.yaml")
    st = default_settings(linear, "rk4gl")
    st.points_per_period = 64
    res = run(linear, np.array([1e-3]), FREQS[:3], "rk4gl", st)
    assert distortion(res) is not None and np.nanmax(distortion(res)["thd_percent"]) < 1e-3   # rounding noise
    assert len(stiffness_figure(res).axes) == 2
    assert len(stiffness_figure(run(linear, np.array([1e-3]), FREQS[:3], "tf")).axes) == 2


def test_plot_reads_thd_back_from_stiffness_csv_and_json(iv1, tmp_path):
    from bushframe.output import stiffness_json_text
    from bushframe.plotting import load_curves

    hb, _ = iv1
    (tmp_path / "stiffness.csv").write_text(stiffness_csv_text(hb))
    (tmp_path / "stiffness.json").write_text(stiffness_json_text(hb))
    for name in ("stiffness.csv", "stiffness.json"):
        curves = load_curves(tmp_path / name)
        np.testing.assert_allclose(curves.thd_percent, distortion(hb)["thd_percent"], rtol=1e-5)
        assert len(stiffness_figure(curves).axes) == 3
    linear = load_model(MODEL_DEFS / "II.yaml")
    (tmp_path / "tf.csv").write_text(stiffness_csv_text(run(linear, np.array([1e-3]), FREQS[:3], "tf")))
    assert load_curves(tmp_path / "tf.csv").thd_percent is None
