"""Design and tolerance studies (issue 13): the study file, the variants, the figures of merit, the outputs,
failures contained per variant, the CLI, and interrupt + resume without recomputation."""
from __future__ import annotations

import json
import textwrap

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from bushframe.cli import app
from bushframe.design import StudyInterrupted, load_study, make_variants, plan_tasks, run_study
from bushframe.design.merit import refine_extremum
from bushframe.design.sampling import to_values
from bushframe.errors import InputError
from bushframe.fit.result import rms_error
from bushframe.data import load_measured
from bushframe.model import load_model
from bushframe.solvers.hb import HBSettings
from bushframe.sweep import run

from conftest import DATA_CSV, MODEL_DEFS, ROOT, needs_clone

RUNNER = CliRunner()


def write_study(tmp_path, body: str, name="study.yaml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(body).lstrip(), encoding="utf-8")
    return p


BASE = f"""
sweep: 1
name: t
model: {MODEL_DEFS / "IV-1.yaml"}
parameters:
  k_r: {{tolerance: 10 %}}
  I_i: {{tolerance: 10 %, distribution: normal}}
sampling: {{method: lhs, samples: 6, seed: 2}}
amplitudes: [0.1 mm, 2 mm]
frequencies: {{start: 4 Hz, stop: 24 Hz, step: 4 Hz}}
solver: {{method: hb, settings: {{k_tol: 1.0e-3}}}}
execution: {{variants_per_task: 2}}
"""


# --- the study file ---------------------------------------------------------------------------------

@pytest.mark.parametrize("change, line, words", [
    (("  k_r: {tolerance: 10 %}", "  k_r: {tolerence: 10 %}"), 5, ["unknown key 'tolerence'", "tolerance"]),
    (("  k_r: {tolerance: 10 %}", "  kr: {tolerance: 10 %}"), 5, ["no parameter 'kr'", "k_r"]),
    (("  k_r: {tolerance: 10 %}", "  k_r: {tolerance: 0.1}"), 5, ["has no unit", "10 %"]),
    (("  k_r: {tolerance: 10 %}", "  k_r: {tolerance: 5 mm}"), 5, ["dimension"]),
    (("  k_r: {tolerance: 10 %}", "  k_r: {min: -1 N/mm, max: 5 N/mm}"), 5, ["goes past the min 0"]),
    (("amplitudes: [0.1 mm, 2 mm]", "amplitudes: [0.1, 2]"), 8, ["not a bushing amplitude", "metres"]),
    (("method: lhs, samples: 6", "method: sobol, samples: 6"), 7, ["not a power of 2"]),
    (("k_tol: 1.0e-3", "k_toll: 1.0e-3"), 10, ["unknown setting 'k_toll'", "k_tol"]),
    (("sweep: 1", "sweep: 2"), 1, ["sweep", "format version 1"]),
])
def test_study_file_errors_name_file_line_and_fix(tmp_path, change, line, words):
    p = write_study(tmp_path, BASE.replace(*change))
    with pytest.raises(InputError) as exc:
        load_study(p)
    assert exc.value.file == str(p) and exc.value.line == line, str(exc.value)
    for w in words:
        assert w in str(exc.value)


def test_a_model_file_given_as_study_says_so(tmp_path):
    with pytest.raises(InputError) as exc:
        load_study(MODEL_DEFS / "IV-1.yaml")
    assert "study file starts with 'sweep: 1'" in str(exc.value)


def test_sensitivity_method_must_fit_the_sampling(tmp_path):
    p = write_study(tmp_path, BASE + "sensitivity: {method: sobol}\n")
    with pytest.raises(InputError, match="needs sampling saltelli"):
        load_study(p)


def test_units_and_tolerances_resolve_to_si(tmp_path):
    p = write_study(tmp_path, BASE.replace("  I_i: {tolerance: 10 %, distribution: normal}",
                                           "  I_i: {tolerance: 1.2e6 kg/m^4, distribution: normal}\n"
                                           "  mu_c: {min: 2 N, max: 8 N}"))
    study, model = load_study(p)
    kr, ii, mu = study.parameters
    assert (kr.lo, kr.nominal, kr.hi) == pytest.approx((0.9e6, 1e6, 1.1e6))
    assert (ii.lo, ii.hi) == pytest.approx((1.08e7, 1.32e7))
    assert (mu.lo, mu.nominal, mu.hi) == (2.0, 5.0, 8.0)
    np.testing.assert_allclose(study.amplitudes_m, [1e-4, 2e-3])
    np.testing.assert_allclose(study.frequencies_hz, [4, 8, 12, 16, 20, 24])


# --- the variants -----------------------------------------------------------------------------------

@pytest.mark.parametrize("sampling, n", [("method: lhs, samples: 10", 10), ("method: sobol, samples: 8", 8),
                                         ("method: monte-carlo, samples: 7", 7), ("method: saltelli, samples: 8",
                                                                                  8 * (2 + 2)),
                                         ("method: morris, samples: 5, levels: 4", 5 * 3),
                                         ("method: grid, levels: 3", 9)])
def test_every_sampling_gives_its_count_within_bounds_and_is_reproducible(tmp_path, sampling, n):
    p = write_study(tmp_path, BASE.replace("method: lhs, samples: 6, seed: 2", sampling + ", seed: 4"))
    study, _ = load_study(p)
    v = make_variants(study)
    assert v.values.shape == (n, 2) and v.unit.shape == (n, 2)
    for j, par in enumerate(study.parameters):
        assert np.all(v.values[:, j] >= par.lo) and np.all(v.values[:, j] <= par.hi)
    np.testing.assert_array_equal(make_variants(study).values, v.values)


def test_distributions_map_quantiles_as_documented():
    from bushframe.design.spec import VariedParameter
    from scipy import stats

    u = np.array([0.0, 0.1, 0.5, 0.9, 1.0])
    uni = VariedParameter("x", "1", 10.0, 9.0, 11.0, "uniform")
    np.testing.assert_allclose(to_values(uni, u), 9 + 2 * u)
    nor = VariedParameter("x", "1", 10.0, 9.0, 11.0, "normal", sigmas=3.0)
    # truncated normal at +-3 sigma: the median is the nominal value, the ends are the bounds
    np.testing.assert_allclose(to_values(nor, u)[[0, 2, 4]], [9, 10, 11], atol=1e-12)
    tn = stats.truncnorm(-3, 3, loc=10, scale=1 / 3)
    np.testing.assert_allclose(to_values(nor, u), tn.ppf(u), atol=1e-12)
    logn = VariedParameter("x", "1", 10.0, 10 / 1.1, 11.0, "lognormal", sigmas=3.0)
    np.testing.assert_allclose(to_values(logn, np.array([0.0, 0.5, 1.0])), [10 / 1.1, 10, 11], rtol=1e-12)


def test_tasks_are_consecutive_blocks_of_the_requested_size(tmp_path):
    study, _ = load_study(write_study(tmp_path, BASE))
    tasks = plan_tasks(study, make_variants(study))
    assert [list(t[1]) for t in tasks] == [[0, 1], [2, 3], [4, 5]]


# --- figures of merit -----------------------------------------------------------------------------

def test_refined_extremum_is_exact_for_a_parabola_and_stays_at_the_grid_ends():
    f = np.array([1.0, 2.5, 3.0, 4.5, 6.0])
    y = np.vstack([-(f - 3.3) ** 2 + 7.0, f])   # interior maximum at 3.3; a monotone row
    fs, ys = refine_extremum(f, y, np.argmax(y, axis=1))
    np.testing.assert_allclose(fs, [3.3, 6.0])
    np.testing.assert_allclose(ys, [7.0, 6.0])


@pytest.fixture(scope="module")
def tf_study(tmp_path_factory):
    """Model II with the transfer function (linear, exact): fast, and its figures of merit have closed checks."""
    tmp = tmp_path_factory.mktemp("tf")
    p = write_study(tmp, f"""
    sweep: 1
    name: tf
    model: {MODEL_DEFS / "II.yaml"}
    parameters:
      k_r: {{tolerance: 10 %}}
      eta_c: {{tolerance: 20 %}}
    sampling: {{method: lhs, samples: 5, seed: 1}}
    amplitudes: [0.1 mm, 1 mm]
    frequencies: {{start: 1 Hz, stop: 50 Hz, step: 1 Hz}}
    solver: {{method: tf}}
    merit: {{frequencies: [12.5 Hz], data: {DATA_CSV}}}
    execution: {{variants_per_task: 2}}
    """)
    study, model = load_study(p)
    return study, model, run_study(study, model, tmp / "out"), tmp / "out"


def test_merits_agree_with_an_independent_dense_evaluation(tf_study):
    study, model, res, _ = tf_study
    dense = np.linspace(1.0, 50.0, 4901)
    for v in range(res.n_variants):
        m = model.with_values(dict(zip(study.keys, res.values[v])))
        r = run(m, [1e-4], dense, "tf")
        loss, mag = r.loss_angle_deg, r.magnitude_n_per_mm
        # refined 1 Hz grid vs a 0.01 Hz search: within the parabola's error
        assert res.merits["loss_peak_deg"][v, 0] == pytest.approx(loss.max(), abs=0.05)
        assert res.merits["loss_peak_hz"][v, 0] == pytest.approx(dense[np.argmax(loss)], abs=0.05)
        assert res.merits["notch_n_per_mm"][v, 0] == pytest.approx(mag.min(), rel=2e-4)
        assert res.merits["notch_hz"][v, 0] == pytest.approx(dense[np.argmin(mag)], abs=0.05)
        named = run(m, [1e-4], [12.5], "tf").magnitude_n_per_mm[0]
        assert res.merits["k_n_per_mm"][v, 0, 0] == pytest.approx(named, rel=1e-12)
        # model II at rest: the fluid path has no static stiffness, K_static = k_r
        assert res.merits["k_static_n_per_mm"][v, 0] == pytest.approx(res.values[v, 0] / 1e3, rel=1e-8)
        assert res.merits["ratio"][v, 0, 0] == pytest.approx(named / (res.values[v, 0] / 1e3), rel=1e-8)


def test_rms_error_is_eq_13_on_the_data_points(tf_study):
    study, model, res, _ = tf_study
    data = load_measured(DATA_CSV).at_amplitude(1e-3)
    m = model.with_values(dict(zip(study.keys, res.values[3])))
    K = run(m, [1e-3], data.frequency_hz, "tf").K
    assert res.merits["rms"][3, 1] == pytest.approx(rms_error(K, data.K, data.K0), rel=1e-10)


def test_outputs_have_nulls_not_nan_and_the_documented_shapes(tf_study):
    study, _, res, out = tf_study
    var, pts = pq.read_table(out / "variants.parquet"), pq.read_table(out / "points.parquet")
    assert var.num_rows == 5 and pts.num_rows == 5 * 2 * 51   # 1..50 Hz and the named 12.5 Hz
    for t in (var, pts):
        for name in t.column_names:
            col = t.column(name)
            if pa.types.is_floating(col.type):
                assert not pc.any(pc.is_nan(col)).as_py(), name   # missing values are nulls
    assert var.column("p_min_pa@0.1mm").null_count == 5   # tf has no pressures: null, not NaN
    assert {"k_r", "eta_c", "status", "reason", "loss_peak_deg@0.1mm", "k_n_per_mm@1mm@12.5Hz", "rms@1mm"} \
        <= set(var.column_names)
    assert (out / "envelope.png").read_bytes()[:4] == b"\x89PNG"
    # 5 variants are too few for RBD-FAST: every row says so, no number, no ranking plot
    rows = (out / "sensitivity.csv").read_text().splitlines()
    assert len(rows) > 1 and all("not analysed" in r and ",," in r for r in rows[1:])
    assert any("RBD-FAST needs more than 20 variants" in r for r in rows)
    assert any(r.startswith("p_min_pa@0.1mm") and "5 of 5 variants have no value" in r for r in rows)
    assert not (out / "sensitivity.png").exists()
    assert json.loads((out / "study.json").read_text())["complete"] is True
    ds = res.to_xarray()
    assert ds["K"].dims == ("variant", "amplitude_pp_m", "frequency_hz") and ds["K"].shape == (5, 2, 51)
    assert ds["loss_peak_deg"].dims == ("variant", "amplitude_pp_m")
    np.testing.assert_allclose(ds["parameter:k_r"].values, var.column("k_r").to_numpy())


def test_sweep_result_converts_to_xarray():
    m = load_model(MODEL_DEFS / "II.yaml")
    r = run(m, [1e-4, 1e-3], [1.0, 2.0, 5.0], "tf")
    ds = r.to_xarray()
    assert ds["K"].shape == (2, 3)
    np.testing.assert_array_equal(ds["K"].sel(amplitude_pp_m=1e-3).values, r.K[r.at_amplitude(1e-3)])


# --- failures are contained per variant -----------------------------------------------------------

def test_inadmissible_and_unconverged_variants_fail_alone_with_their_reason(tmp_path):
    body = BASE.replace("  k_r: {tolerance: 10 %}\n  I_i: {tolerance: 10 %, distribution: normal}",
                        "  beta_C2: {values: [-2.2278e-17 m^3/Pa^2, 4.9e-17 m^3/Pa^2]}\n"
                        "  mu_c: {values: [4 N, 5 N]}")
    body = body.replace("method: lhs, samples: 6, seed: 2", "method: grid").replace(
        "{k_tol: 1.0e-3}", "{k_tol: 1.0e-3, max_harmonics: 8, max_samples: 32}")
    study, model = load_study(write_study(tmp_path, body))
    res = run_study(study, model, tmp_path / "out")
    status = list(res.status)
    assert status[2:] == ["inadmissible", "inadmissible"]
    assert all("not monotone" in r for r in res.reason[2:])
    assert "not_converged" in status[:2] or "ok" in status[:2]
    var = pq.read_table(tmp_path / "out" / "variants.parquet")
    assert var.column("status").to_pylist() == status
    assert var.column("loss_peak_deg@2mm").null_count >= 2   # no value, a null (never NaN) and a reason


def test_cli_exit_codes_and_the_failed_variants_listed(tmp_path):
    bad = write_study(tmp_path, BASE.replace("tolerance: 10 %}", "tolerance: 10 %, foo: 1}", 1), "bad.yaml")
    r = RUNNER.invoke(app, ["sweep", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and f"{bad}:5" in r.output and "unknown key 'foo'" in r.output
    body = BASE.replace("  k_r: {tolerance: 10 %}\n  I_i: {tolerance: 10 %, distribution: normal}",
                        "  beta_C2: {values: [-2.2278e-17 m^3/Pa^2, 4.9e-17 m^3/Pa^2]}\n  k_r: {tolerance: 5 %}")
    body = body.replace("method: lhs, samples: 6, seed: 2", "method: grid, levels: 2")
    r = RUNNER.invoke(app, ["sweep", str(write_study(tmp_path, body)), "--out", str(tmp_path / "o")])
    assert r.exit_code == 3, r.output
    assert "2 variant(s) failed" in r.output and "variant 2: inadmissible" in " ".join(r.output.split())
    assert pq.read_table(tmp_path / "o" / "variants.parquet").num_rows == 4


# --- interrupt, resume: the fresh run's table, the finished variants not recomputed ----------------

def test_interrupted_study_resumes_without_recomputing_finished_variants(tmp_path):
    study, model = load_study(write_study(tmp_path, BASE.replace("samples: 6", "samples: 10")))
    fresh = tmp_path / "fresh"
    run_study(study, model, fresh)
    out, log1, log2 = tmp_path / "out", tmp_path / "first.log", tmp_path / "resume.log"

    def stop_after_two(res, backend):
        if res["task"] == 1:
            raise KeyboardInterrupt
    with pytest.raises(StudyInterrupted) as exc:
        run_study(study, model, out, on_task=stop_after_two, task_log=str(log1))
    assert exc.value.done == 2 and exc.value.total == 5
    kept = {p.name: p.stat().st_mtime_ns for p in (out / "parts").iterdir()}
    assert len(kept) == 4
    res = run_study(study, model, out, resume=True, task_log=str(log2))
    started = [int(line.split()[0]) for line in log2.read_text().splitlines()]
    assert sorted(started) == [2, 3, 4]   # tasks 0 and 1 (variants 0-3) were not solved again
    assert res.record["tasks_resumed"] == 2 and res.record["tasks_run"] == 3
    for name, t in kept.items():   # their part files were not rewritten
        assert (out / "parts" / name).stat().st_mtime_ns == t
    for name in ("variants.parquet", "points.parquet"):
        assert pq.read_table(out / name).equals(pq.read_table(fresh / name))
    assert (out / "sensitivity.csv").read_text() == (fresh / "sensitivity.csv").read_text()


def test_resume_refuses_a_folder_of_another_study(tmp_path):
    study, model = load_study(write_study(tmp_path, BASE))
    run_study(study, model, tmp_path / "out")
    other, _ = load_study(write_study(tmp_path, BASE.replace("seed: 2", "seed: 3"), "other.yaml"))
    with pytest.raises(InputError, match="holds another study"):
        run_study(other, model, tmp_path / "out", resume=True)


@needs_clone
def test_shipped_tolerance_study_loads(tmp_path):
    study, model = load_study(ROOT / "examples" / "sweeps" / "tolerance-IV-1.yaml")
    assert study.keys == ["k_r", "I_i", "eta_c", "A_x"] and len(make_variants(study)) == 96
    assert study.solver == "hb" and isinstance(HBSettings(**study.solver_settings), HBSettings)
