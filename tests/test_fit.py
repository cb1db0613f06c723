"""Tests of bushframe.fit and the ``bushframe fit`` command."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bushframe.cli import app
from bushframe.data import MeasuredData, load_measured, write_measured_csv
from bushframe.errors import InputError
from bushframe.fit import (Evaluator, FitOptions, PerAmplitudeFit, fit, fitted_model_text, hb_available,
                           resolve_vary, rms_by_amplitude, rms_error, static_stiffness, write_fit)
from bushframe.model import load_model
from bushframe.solvers.rk4gl import RK4GLSettings
from bushframe.solvers import Reason
from bushframe.sweep import run

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "model_defs"
EXAMPLE = ROOT / "examples" / "data" / "measured_dynamic_stiffness.csv"
FREQS = np.arange(1.0, 51.0, 1.0)


def synthetic(model, amps, freqs, noise=0.005, seed=1, method="tf", settings=None, K0=1.0e6):
    """Data made by bushframe itself: K of ``model`` times (1 + complex noise of relative size ``noise``)."""
    res = run(model, amps, freqs, method, settings)
    assert res.converged.all()
    rng = np.random.default_rng(seed)
    eps = noise * (rng.standard_normal(res.K.size) + 1j * rng.standard_normal(res.K.size)) / math.sqrt(2)
    return MeasuredData(res.amplitude_pp_m, res.frequency_hz, res.K * (1 + eps), K0=K0, source="synthetic")


def away(model, keys, factor=0.3):
    """Start values ``factor`` away from the model's values, alternately up and down."""
    vals = {}
    for i, k in enumerate(keys):
        e = next(e for e in model.parameters.entries() if e.key == k)
        vals[k] = e.value * ((1 + factor) if i % 2 == 0 else (1 - factor))
    return model.with_values(vals, origin="test start")


def assert_within(res, truth, nsigma=3.0):
    for k, p in res.parameters.items():
        if not p.identifiable or p.stderr is None:
            continue
        assert abs(p.value - truth[k]) <= nsigma * p.stderr, (k, p.value, truth[k], p.stderr)


# --- eq. (13) --------------------------------------------------------------------------

def test_rms_error_hand_example():
    # differences 1j and -2j: mean |d|^2 = (1 + 4)/2 = 2.5, eps = sqrt(2.5)/2
    assert rms_error([1 + 1j, 2], [1, 2 + 2j], 2.0) == pytest.approx(math.sqrt(2.5) / 2, rel=1e-15)
    # per amplitude: amplitude 1 has the points above, amplitude 2 a single difference 3
    out = rms_by_amplitude([1e-4, 1e-4, 2e-3], [1 + 1j, 2, 5], [1, 2 + 2j, 2], 2.0)
    assert out[1e-4] == pytest.approx(math.sqrt(2.5) / 2, rel=1e-15)
    assert out[2e-3] == pytest.approx(1.5, rel=1e-15)
    # a non-converged point is left out; an amplitude without converged points has no value
    out = rms_by_amplitude([1e-4, 1e-4, 2e-3], [1 + 1j, 99, 5], [1, 2 + 2j, 2], 2.0, ok=[True, False, False])
    assert out[1e-4] == pytest.approx(0.5, rel=1e-15)
    assert out[2e-3] is None


def test_fit_rms_matches_eq13():
    model = load_model(MODELS / "II.yaml")
    data = synthetic(model, [1e-3], FREQS[::5], noise=0.01)
    res = fit(model, data, vary=["k_r", "eta_r"], max_nfev=30)
    manual = math.sqrt(np.mean(np.abs(res.K_model - data.K) ** 2)) / 1.0e6
    assert res.rms[1e-3] == pytest.approx(manual, rel=1e-12)
    assert res.K0 == 1.0e6


# --- recovery of known parameters ------------------------------------------------------

def test_recover_model_II_all_free_reports_the_gauge():
    """Report only (the fitter before): the invariant combination is reported, its parameters get no stderr."""
    true = load_model(MODELS / "II.yaml")
    data = synthetic(true, [1e-3], FREQS)
    keys = resolve_vary(true)
    assert "A_c" not in keys and len(keys) == 9
    truth = {k: e.value for e in true.parameters.entries() for k in [e.key]}
    res = fit(away(true, keys), data, identifiability="report")
    assert res.success, res.message
    # K of model II is invariant under A_x^2 -> l A_x^2, k_c, eta_c, I_i, R_i -> /l: reported, no stderr
    combos = [c for c in res.non_identifiable if c["kind"] == "non-identifiable"]
    assert combos, res.non_identifiable
    assert set(combos[0]["combination"]) == {"A_x", "k_c", "eta_c", "I_i", "R_i"}
    w = combos[0]["combination"]
    assert w["k_c"] / w["A_x"] == pytest.approx(-2.0, rel=1e-3)
    for k in ("A_x", "k_c", "eta_c", "I_i", "R_i"):
        assert not res.parameters[k].identifiable and res.parameters[k].stderr is None
    for k in ("k_r", "eta_r", "alpha_r", "alpha_c"):
        assert res.parameters[k].identifiable and res.parameters[k].stderr > 0
    assert_within(res, truth)
    # the invariant combinations themselves are recovered
    v = res.values
    assert v["A_x"] ** 2 * v["k_c"] == pytest.approx(truth["A_x"] ** 2 * truth["k_c"], rel=0.02)
    assert v["k_c"] / v["I_i"] == pytest.approx(truth["k_c"] / truth["I_i"], rel=0.02)
    # the noise level is 0.5 % of |K|: the residual RMS matches it
    assert res.rms[1e-3] == pytest.approx(0.005 * np.sqrt(np.mean(np.abs(data.K) ** 2)) / 1e6, rel=0.25)


def test_gauge_is_held_with_a_note_and_the_rest_determined():
    """Handled (the default): one parameter of the invariant combination is held, the note says which and why,
    and the other parameters of the combination are tied to it; every other parameter gets its stderr."""
    true = load_model(MODELS / "II.yaml")
    data = synthetic(true, [1e-3], FREQS)
    keys = resolve_vary(true)
    truth = {e.key: e.value for e in true.parameters.entries()}
    res = fit(away(true, keys), data)
    assert res.success, res.message
    gauge = {"A_x", "k_c", "eta_c", "I_i", "R_i"}
    held_gauge = [k for k, note in res.held.items() if "cannot determine it at all" in note]
    assert len(held_gauge) == 1, res.held
    note = res.held[held_gauge[0]]
    assert held_gauge[0] in gauge and all(f"ln {k}" in note for k in gauge) and "--prior" in note
    assert res.parameters[held_gauge[0]].held and res.parameters[held_gauge[0]].stderr is None
    # any other held parameter is held for a weakly determined combination, said in its note
    for k, n in res.held.items():
        assert k == held_gauge[0] or "determine it only to a factor" in n
    # the gauge is fixed: the tied parameters are now determined, and the invariants are those of the truth
    for k in gauge - set(res.held):
        assert res.parameters[k].stderr is not None and res.parameters[k].identifiable
    v = res.values
    assert v["A_x"] ** 2 * v["k_c"] == pytest.approx(truth["A_x"] ** 2 * truth["k_c"], rel=0.02)
    assert v["k_c"] / v["I_i"] == pytest.approx(truth["k_c"] / truth["I_i"], rel=0.02)
    # after holding, nothing is left that the data determine worse than a factor e
    for k, p in res.parameters.items():
        if not p.held:
            assert p.relative_stderr is not None and p.relative_stderr <= 1.0, (k, p.relative_stderr)


def test_recover_model_II_identifiable_within_3_sigma():
    true = load_model(MODELS / "II.yaml")
    data = synthetic(true, [5e-4, 2e-3], FREQS, seed=7)
    keys = [k for k in resolve_vary(true) if k != "I_i"]
    truth = {e.key: e.value for e in true.parameters.entries()}
    res = fit(away(true, keys), data, vary=keys)
    assert res.success, res.message
    assert all(p.identifiable and p.stderr is not None for p in res.parameters.values())
    assert_within(res, truth)
    weak = {k for c in res.non_identifiable for k, w in c["combination"].items() if abs(w) > 0.2} | set(res.held)
    for k, p in res.parameters.items():
        assert p.start != pytest.approx(truth[k], rel=0.1)
        # a standard error beyond a factor e (1 in ln x) always comes with a weak combination, reported or held
        # (every direction with a smaller standard deviation bounds each parameter's to it)
        if p.relative_stderr is None or p.relative_stderr > 1.0:
            assert k in weak, (k, res.non_identifiable)
    for k in ("k_r", "A_x", "R_i"):
        assert res.parameters[k].relative_stderr < 0.05
    # correlation matrix: unit diagonal, symmetric, within [-1, 1]
    C = res.correlation
    assert np.allclose(np.diag(C), 1.0)
    assert np.allclose(C, C.T, equal_nan=True)
    assert np.nanmax(np.abs(C)) <= 1 + 1e-9
    # sensitivities: every residual evaluation is one solver call of one set, its Jacobian included
    assert res.n_batches == res.n_model_evals == res.nfev


def _batch_sizes(monkeypatch) -> list:
    """Record the rows of every batched solver call of the fitter (``Evaluator._solve``)."""
    from bushframe import fit as fitmod

    calls = []
    orig = fitmod.Evaluator._solve

    def spy(self, prep, amp, freq, **kw):
        calls.append(prep.B)
        return orig(self, prep, amp, freq, **kw)


    monkeypatch.setattr(fitmod.Evaluator, "_solve", spy)
    return calls


def test_jacobian_is_one_batched_call(monkeypatch):
    model = load_model(MODELS / "II.yaml")
    data = synthetic(model, [1e-3], FREQS[::2])
    calls = _batch_sizes(monkeypatch)
    keys = ["k_r", "eta_r", "alpha_c"]
    res = fit(away(model, keys, 0.1), data, vary=keys, options=FitOptions.legacy())
    # the Jacobians: batches of n sets x 25 points; the final central one 2n sets
    assert len(keys) * 25 in calls
    assert 2 * len(keys) * 25 in calls
    assert len(calls) == res.n_batches


def test_sensitivity_jacobian_needs_no_perturbed_sets(monkeypatch):
    """With the solver's sensitivities every solver call is one parameter set: residual and Jacobian together."""
    model = load_model(MODELS / "II.yaml")
    data = synthetic(model, [1e-3], FREQS[::2])
    calls = _batch_sizes(monkeypatch)
    keys = ["k_r", "eta_r", "alpha_c"]
    res = fit(away(model, keys, 0.1), data, vary=keys, start="file")
    assert res.success and res.settings["jacobian"] == "solver"
    assert set(calls) == {25} and len(calls) == res.n_batches == res.n_model_evals
    assert res.settings["final_jacobian"] == "solver sensitivities"


def test_bound_is_flagged():
    model = load_model(MODELS / "II.yaml")
    data = synthetic(model, [1e-3], FREQS[::2])
    # true k_r = 1e6, upper bound below it: the fit must end on the bound
    start = model.with_values({"k_r": 8e5})
    start.parameters["k_r"].max = 9e5
    res = fit(start, data, vary=["k_r", "eta_r", "alpha_r"])
    assert res.parameters["k_r"].at_bound == "max"
    assert res.parameters["k_r"].value == pytest.approx(9e5, rel=1e-3)
    assert res.parameters["k_r"].stderr is None
    assert any("k_r ended on its max bound" in n for n in res.notes)


# --- per amplitude ---------------------------------------------------------------------

def test_per_amplitude_sets_and_files(tmp_path):
    base = load_model(MODELS / "II.yaml")
    a1, a2 = 1e-4, 2e-3
    d1 = synthetic(base.with_values({"k_r": 1.1e6, "eta_c": 2e4}), [a1], FREQS[::2], seed=2)
    d2 = synthetic(base.with_values({"k_r": 0.9e6, "eta_c": 1e4}), [a2], FREQS[::2], seed=3)
    data = MeasuredData(np.r_[d1.amplitude_pp_m, d2.amplitude_pp_m], np.r_[d1.frequency_hz, d2.frequency_hz],
                        np.r_[d1.K, d2.K], K0=1e6, source="two")
    res = fit(base, data, vary=["k_r", "eta_r", "eta_c", "alpha_c"], per_amplitude=True)
    assert isinstance(res, PerAmplitudeFit)
    assert sorted(res.results) == [a1, a2]
    assert res.results[a1].values["k_r"] == pytest.approx(1.1e6, rel=0.01)
    assert res.results[a2].values["k_r"] == pytest.approx(0.9e6, rel=0.01)
    assert res.results[a1].values["eta_c"] == pytest.approx(2e4, rel=0.1)
    assert set(res.rms) == {a1, a2}
    paths = write_fit(res, tmp_path)
    assert (tmp_path / "fitted-0.1mm.yaml").is_file() and (tmp_path / "fitted-2mm.yaml").is_file()
    assert (tmp_path / "fit.png").stat().st_size > 1000
    rec = json.loads((tmp_path / "fit.json").read_text())
    assert set(rec["fits"]) == {"0.1mm", "2mm"}
    assert rec["fitted_files"] == {"0.1mm": "fitted-0.1mm.yaml", "2mm": "fitted-2mm.yaml"}
    for a, name in ((a1, "fitted-0.1mm.yaml"), (a2, "fitted-2mm.yaml")):
        m = load_model(tmp_path / name)
        r = run(m, [a], FREQS[::2])
        assert r.converged.all()
        assert m.parameters["k_r"].value == pytest.approx(res.results[a].values["k_r"], rel=1e-12)
        assert m.parameters["k_r"].vary and m.parameters["k_r"].unit == "N/mm"
        assert rms_error(r.K, res.results[a].K_model, 1e6) < 1e-9
    assert "yaml@0.1mm" in paths
    # the CLI accepts the fitted file as is
    result = CliRunner().invoke(app, ["run", str(tmp_path / "fitted-2mm.yaml"), "--amplitudes", "2",
                                      "--freqs", "5,10", "--out", str(tmp_path / "run"), "--no-plot", "-q"])
    assert result.exit_code == 0, result.output


def test_table_entries_per_amplitude_only_their_own(tmp_path):
    """IV-2's A_x table: at an amplitude that is a table point only that entry is free (linearised tf)."""
    m = load_model(MODELS / "IV-2.yaml")
    keys = resolve_vary(m, ["A_x", "k_r"])
    assert keys == ["A_x@0.1mm", "A_x@0.5mm", "A_x@1mm", "A_x@2mm", "k_r"]
    data = synthetic(m.with_values({"A_x@2mm": 3.3e-3}), [2e-3], FREQS[::5], method="tf")
    res = fit(m, data, vary=["A_x", "k_r"], method="tf")
    assert list(res.parameters) == ["A_x@2mm", "k_r"]
    assert res.values["A_x@2mm"] == pytest.approx(3.3e-3, rel=0.02)
    assert any("A_x@0.1mm: held" in n for n in res.notes)
    text = fitted_model_text(res.model)
    out = tmp_path / "IV-2-fitted.yaml"
    out.write_text(text)
    m2 = load_model(out)
    p = m2.parameters["A_x"]
    assert p.is_table and p.table_values[-1] == pytest.approx(res.values["A_x@2mm"], rel=1e-12)
    assert p.table_values[0] == pytest.approx(3.0e-3, rel=1e-12)


def test_fitted_file_value_on_bound_stays_admissible(tmp_path):
    m = load_model(MODELS / "IV-1.yaml")
    # a value exactly on a bound given in N/mm-free SI and one in a unit string
    m2 = m.with_values({"alpha_c": 1.0, "k_r": 1.23456789e6, "mu_c": 0.0})
    out = tmp_path / "f.yaml"
    out.write_text(fitted_model_text(m2, "test"))
    m3 = load_model(out)
    assert m3.parameters["alpha_c"].value == 1.0
    assert m3.parameters["mu_c"].value == 0.0
    assert m3.parameters["k_r"].value == pytest.approx(1.23456789e6, rel=1e-14)
    assert m3.parameters["k_r"].unit == "N/mm"
    assert m3.name == "IV-1" and m3.parameters["eta_c"].vary


# --- errors ----------------------------------------------------------------------------

def test_unknown_vary_name_lists_known():
    m = load_model(MODELS / "II.yaml")
    with pytest.raises(InputError) as info:
        resolve_vary(m, ["k_r", "eta_x"])
    text = str(info.value)
    assert "eta_x" in text and "known parameters" in text and "alpha_c" in text
    with pytest.raises(InputError, match="A_x@0.3mm"):
        resolve_vary(load_model(MODELS / "IV-2.yaml"), ["A_x@0.3mm"])


def test_free_parameter_without_bounds_at_zero():
    m = load_model(MODELS / "IV-1.yaml")
    data = synthetic(load_model(MODELS / "II.yaml"), [1e-3], FREQS[::10])
    # beta_C2 has no bounds; at 0 the fitter cannot scale it
    m0 = m.copy()
    m0.parameters["beta_C2"].value = 0.0
    with pytest.raises(InputError, match="starts at 0 and lacks bounds"):
        fit(m0, data, vary=["beta_C2"], method="tf")


def test_unused_parameter_and_missing_amplitude():
    m = load_model(MODELS / "II.yaml")
    data = synthetic(m, [1e-3], FREQS[::10])
    with pytest.raises(InputError, match="no measured points at amplitude 0.3 mm"):
        fit(m, data, vary=["k_r"], amplitudes=[0.3e-3])
    with pytest.raises(InputError, match="cannot determine"):
        fit(m, MeasuredData([1e-3], [10.0], [1e6 + 1e5j], K0=1e6), vary=["k_r", "eta_r", "alpha_r"])


def test_unevaluable_start_is_an_input_error(monkeypatch):
    from bushframe import fit as fitmod

    m = load_model(MODELS / "II.yaml")
    data = synthetic(m, [1e-3], FREQS[::10])
    orig = fitmod.Evaluator._solve

    def failing(self, prep, amp, freq, **kw):
        res = orig(self, prep, amp, freq, **kw)
        res.fail([0], Reason.NOT_CONVERGED, "no steady state within 3 periods")
        return res

    monkeypatch.setattr(fitmod.Evaluator, "_solve", failing)
    with pytest.raises(InputError, match=r"cannot be evaluated .* 1 mm 1 Hz: no steady state"):
        fit(m, data, vary=["k_r"])


def test_rk4gl_evaluation_refuses_steps_beyond_the_stability_limit():
    """The fitter refuses what the sweep refuses: RK4/GL rows whose step is far beyond the stability limit.

    With strong wall friction (mu_c = 60 N) at N_h = 16 the numerically
    unstable fast mode is bounded by tanh friction, so solve_rk4gl settles
    and reports these rows as converged; their K is not to be trusted.
    """
    from bushframe.solvers.rk4gl import solve_rk4gl
    from bushframe.sweep import rk4_refusal

    m = load_model(MODELS / "IV-1.yaml")
    f = np.array([3.0, 5.0, 8.0, 12.0, 20.0, 40.0])
    amp = np.full(f.size, 1e-3)
    st = RK4GLSettings(points_per_period=16, max_periods=200)
    vals = m.parameters.evaluate(amp)
    vals["mu_c"] = np.full(f.size, 60.0)
    asm = m.assembly()
    prep = asm.prepare(vals, f.size)
    raw = solve_rk4gl(asm, prep, f, amp, st)
    refuse, why = rk4_refusal(asm, prep, f, st)
    assert (raw.converged & refuse).any()          # the march alone would have accepted them
    assert (~refuse).any()                         # and some rows are not refused
    b = Evaluator(m, amp, f, "rk4gl", st).evaluate([{"mu_c": 60.0}])
    assert not b.ok[0][refuse].any()
    assert all("stability limit" in r and "--points-per-period" in r for r in b.reason[0][refuse])
    assert np.array_equal(b.ok[0][~refuse], raw.converged[~refuse])


def test_non_converged_point_gets_an_error_not_a_value(tmp_path):
    m = load_model(MODELS / "II.yaml")
    res = fit(m, synthetic(m, [1e-3], FREQS[::10]), vary=["k_r"])
    res.converged[1] = False
    res.K_model[1] = np.nan
    res.reason[1] = "diverged"
    write_fit(res, tmp_path, plot=False)
    text = (tmp_path / "fit.json").read_text()
    assert "NaN" not in text
    pt = json.loads(text)["points"][1]
    assert pt["converged"] is False and pt["error"] == "diverged" and "k_model_real_n_per_m" not in pt


# --- CLI -------------------------------------------------------------------------------

def flat(result) -> str:
    """CLI output with rich's line wrapping undone."""
    return " ".join(result.output.split())


def _small_csv(tmp_path, model_name="II", amps=(1e-3,)):
    data = synthetic(load_model(MODELS / f"{model_name}.yaml"), list(amps), FREQS[::3])
    path = tmp_path / "data.csv"
    write_measured_csv(path, data)
    return path


def test_cli_fit_writes_outputs(tmp_path):
    csv = _small_csv(tmp_path, amps=(1e-4, 1e-3))
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["fit", str(MODELS / "II.yaml"), "--data", str(csv), "--vary", "k_r,eta_r,alpha_r",
                                 "--out", str(out), "-q"])
    assert r.exit_code == 0, r.output
    rec = json.loads((out / "fit.json").read_text())
    assert rec["success"] and set(rec["parameters"]) == {"k_r", "eta_r", "alpha_r"}
    assert set(rec["rms_error"]) == {"0.1mm", "1mm"}
    assert rec["parameters"]["k_r"]["stderr"] > 0
    assert load_model(out / "fitted.yaml").parameters["k_r"].value == pytest.approx(rec["parameters"]["k_r"]["value"])
    r = CliRunner().invoke(app, ["fit", str(MODELS / "I.yaml"), "--data", str(csv), "--per-amplitude",
                                 "--out", str(tmp_path / "pa"), "--no-plot"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "pa" / "fitted-0.1mm.yaml").is_file() and (tmp_path / "pa" / "fitted-1mm.yaml").is_file()
    assert "RMS error" in flat(r)
    # progress: the best cost per iteration (at most one line a second) by default, every evaluation with -v
    assert "iteration 1: best cost" in flat(r) and "evaluation 1:" not in flat(r)
    rv = CliRunner().invoke(app, ["fit", str(MODELS / "I.yaml"), "--data", str(csv), "--per-amplitude",
                                  "--out", str(tmp_path / "pv"), "--no-plot", "--verbose"])
    assert rv.exit_code == 0, rv.output
    n_eval = flat(rv).count("evaluation ")
    assert n_eval > flat(r).count("iteration ") and "evaluation 1: cost" in flat(rv)


@pytest.mark.parametrize("args, fragment", [
    (["--vary", "k_r,bogus"], "no parameter 'bogus'"),
    (["--vary", ","], "no parameter names"),
    (["--method", "euler"], "unknown method"),
    (["--amplitudes", "0.3"], "no measured points at amplitude 0.3 mm"),
    (["--max-nfev", "0"], "at least 1"),
])
def test_cli_fit_input_errors(tmp_path, args, fragment):
    csv = _small_csv(tmp_path)
    r = CliRunner().invoke(app, ["fit", str(MODELS / "II.yaml"), "--data", str(csv), "--out", str(tmp_path / "o"),
                                 *args])
    assert r.exit_code == 2, r.output
    assert fragment in flat(r)


def test_cli_fit_data_file_problems(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["fit", str(MODELS / "II.yaml"), "--data", str(tmp_path / "missing.csv")])
    assert r.exit_code == 2 and "file not found" in flat(r)
    bad = tmp_path / "bad.csv"
    bad.write_text("amplitude_pp_mm,frequency_hz,stiffness_magnitude_n_per_mm\n0.1,1,1000\n")
    r = runner.invoke(app, ["fit", str(MODELS / "II.yaml"), "--data", str(bad)])
    assert r.exit_code == 2 and "missing column" in flat(r)
    nan = tmp_path / "nan.csv"
    nan.write_text("amplitude_pp_mm,frequency_hz,stiffness_magnitude_n_per_mm,loss_angle_deg\n0.1,1,nan,3\n")
    r = runner.invoke(app, ["fit", str(MODELS / "II.yaml"), "--data", str(nan)])
    assert r.exit_code == 2 and "non-finite" in flat(r)
    r = runner.invoke(app, ["fit", str(tmp_path / "nomodel.yaml"), "--data", str(EXAMPLE)])
    assert r.exit_code == 2


def test_k0_default_is_data_then_k_r():
    m = load_model(MODELS / "II.yaml")
    d = synthetic(m, [1e-3], FREQS[::10], K0=None)
    assert fit(m, d, vary=["k_r"]).K0 == pytest.approx(1e6)
    assert fit(m, load_measured(EXAMPLE), vary=["k_r"], amplitudes=[1e-4]).K0 == 1.2e6


# --- nonlinear model -------------------------------------------------------------------

def _nonlinear_recovery(method, settings=None):
    true = load_model(MODELS / "IV-1.yaml").with_values({"k_r": 1.05e6, "eta_c": 2.0e4, "mu_c": 6.0})
    amps = [1e-4, 2e-3]
    freqs = np.array([4.0, 8.0, 12.0, 16.0, 25.0, 40.0])
    A, F = np.repeat(amps, freqs.size), np.tile(freqs, 2)
    b = Evaluator(true, A, F, method, settings).evaluate([{}])
    assert b.ok.all(), b.reason
    rng = np.random.default_rng(5)
    eps = 0.005 * (rng.standard_normal(b.K.size) + 1j * rng.standard_normal(b.K.size)) / math.sqrt(2)
    # the data's K0 is a measurement at 0 Hz for the fitter (the static datum): the true model's own K(0)
    data = MeasuredData(A, F, b.K[0] * (1 + eps), K0=static_stiffness(true), source="synthetic IV-1")
    keys = ["k_r", "A_x", "eta_c", "mu_c"]
    truth = {e.key: e.value for e in true.parameters.entries()}
    res = fit(away(true, keys, 0.3), data, vary=keys, method=method, settings=settings, max_nfev=20)
    assert res.success, res.message
    assert_within(res, truth)
    for k in keys:
        assert res.parameters[k].identifiable
        assert res.values[k] == pytest.approx(truth[k], rel=0.15)
    return res


@pytest.mark.slow
@pytest.mark.skipif(not hb_available(), reason="bushframe.solvers.hb not available")
def test_recover_IV1_hb():
    _nonlinear_recovery("hb")


@pytest.mark.slow
def test_recover_IV1_rk4gl():
    _nonlinear_recovery("rk4gl", RK4GLSettings(points_per_period=32, tolerance=1e-5))


def test_table_entries_perturbed_only_at_their_amplitudes(monkeypatch):
    """IV-2 joint fit: a perturbation of A_x@a is evaluated only at the points of amplitude a."""
    m = load_model(MODELS / "IV-2.yaml")
    amps = [1e-4, 5e-4, 1e-3, 2e-3]
    true = m.with_values({"A_x@0.5mm": 3.2e-3, "A_x@2mm": 3.4e-3})
    data = synthetic(true, amps, FREQS[::5], method="tf")
    calls = _batch_sizes(monkeypatch)
    res = fit(m, data, vary=["A_x", "k_r"], method="tf", options=FitOptions.legacy())
    n = len(data)
    # forward Jacobian: k_r at all 40 points + 4 entries x 10 points (not 5 x 40)
    assert n + 4 * (n // 4) in calls
    assert 5 * n not in calls
    # with sensitivities (the default) each entry's column is dK/dA_x times its interpolation weight
    res = fit(m, data, vary=["A_x", "k_r"], method="tf")
    for k, v in {"A_x@0.1mm": 3.0e-3, "A_x@0.5mm": 3.2e-3, "A_x@1mm": 3.06e-3, "A_x@2mm": 3.4e-3}.items():
        assert res.values[k] == pytest.approx(v, rel=0.02), k
        assert res.parameters[k].stderr is not None


@pytest.mark.skipif(not hb_available(), reason="bushframe.solvers.hb not available")
def test_min_pressure_reported_for_nonlinear_fit(tmp_path):
    m = load_model(MODELS / "IV-1.yaml")
    data = MeasuredData([2e-3, 2e-3, 2e-3], [5.0, 10.0, 20.0], [1.4e6 + 1e5j, 2.3e6 + 1.2e6j, 3.1e6 + 1e6j],
                        K0=1.2e6)
    res = fit(m, data, vary=["k_r"], method="hb", max_nfev=3, final_jacobian="last")
    p = res.min_pressure_by_amplitude()[2e-3]
    assert p is not None and p < m.parameters["p0"].value   # absolute pressure, dips below the rest value
    write_fit(res, tmp_path, plot=False)
    rec = json.loads((tmp_path / "fit.json").read_text())
    assert rec["min_pressure_pa"]["2mm"] == pytest.approx(p)
    assert all("min_pressure_pa" in pt for pt in rec["points"])
    if p < 2.3e3:
        assert any(n.startswith("cavitation") for n in res.notes)
