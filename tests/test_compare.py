"""bushframe compare: the generating variant wins by cross-validated error although a bigger one fits better."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from bushframe.cli import app
from bushframe.compare import compare, cv_gap, information_criteria, rank, schedule, summarise_warnings, write_comparison
from bushframe.compare.candidate import CandidateJob
from bushframe.data import load_measured
from bushframe.errors import InputError
from bushframe.fit import static_stiffness
from bushframe.model import load_model
from bushframe.sweep import run

#: The generating model: model II's network (linear, so the transfer function is exact and fast) with the
#: pumping and wall areas and the wall damping held; its start values are 15-30 % off the truth below.
GENERATING = """\
bushframe: 1
name: gen
description: linear two-chamber bushing (model II's network), six free parameters
pressure_datum: gauge
parameters:
  k_r:     {value: 1150 N/mm, min: 0, vary: true}
  eta_r:   {value: 6.0e4, unit: N*s^a/m, min: 0, vary: true}
  alpha_r: {value: 0.32, min: 0.01, max: 1, vary: true}
  A_x:     {value: 3.0e-3, unit: m^2}
  A_c:     {value: 3.0e-3, unit: m^2}
  k_c:     {value: 3.6e5, unit: N/m, min: 0, vary: true}
  eta_c:   {value: 1.5e4, unit: N*s^a/m}
  alpha_c: {value: 0.3}
  I_i:     {value: 1.0e7, unit: kg/m^4, min: 1.0e5, max: 1.0e9, vary: true}
  R_i:     {value: 7.5e8, unit: N*s/m^5, min: 0, max: 1.0e11, vary: true}
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
  - {name: pumping, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [chamber1, chamber2], A: A_x}
  - {name: wall1_area, type: pumping_area, mechanical: [wall1, ground], hydraulic: [ground, chamber1], A: A_c}
  - {name: wall1_spring, type: spring, between: [wall1, ground], k: k_c}
  - {name: wall1_damper, type: fractional_damper, between: [wall1, ground], eta: eta_c, alpha: alpha_c}
  - {name: wall2_area, type: pumping_area, mechanical: [wall2, ground], hydraulic: [ground, chamber2], A: A_c}
  - {name: wall2_spring, type: spring, between: [wall2, ground], k: k_c}
  - {name: wall2_damper, type: fractional_damper, between: [wall2, ground], eta: eta_c, alpha: alpha_c}
  - {name: track_inertance, type: inertance, between: [chamber1, track], I: I_i}
  - {name: track_resistance, type: resistor, between: [track, chamber2], R: R_i}
excitation: {node: sleeve}
solver: {method: tf}
"""
#: The truth the data are made from [SI].
TRUTH = {"k_r": 1.0e6, "eta_r": 8.0e4, "alpha_r": 0.25, "k_c": 3.0e5, "I_i": 1.2e7, "R_i": 6.0e8}

#: Simpler: no fractional rubber damping (the rubber path is a plain spring).
SIMPLER = """\
bushframe: 1
name: simpler
extends: gen.yaml
parameters:
  remove: [eta_r, alpha_r]
network:
  remove: [rubber_damper]
"""

#: Bigger: the rubber stiffness and the track resistance as tables over amplitude (four entries each); it
#: contains the generating model (equal entries), so its fit can only be better.
BIGGER = """\
bushframe: 1
name: bigger
extends: gen.yaml
parameters:
  change:
    k_r: {by_amplitude: {0.25 mm: 1150 N/mm, 0.5 mm: 1150 N/mm, 1 mm: 1150 N/mm, 2 mm: 1150 N/mm}}
    R_i: {by_amplitude: {0.25 mm: 7.5e8, 0.5 mm: 7.5e8, 1 mm: 7.5e8, 2 mm: 7.5e8}}
"""

AMPS_MM = [0.25, 0.5, 1.0, 2.0]
FREQS_HZ = np.arange(2.0, 41.0, 3.0)
NOISE = 0.005  # relative standard deviation of each of the real and imaginary parts


def _make_case(folder, seed=15):
    """The three candidate files and the noisy data CSV (``# K0:`` the truth's static stiffness)."""
    gen = folder / "gen.yaml"
    gen.write_text(GENERATING)
    (folder / "simpler.yaml").write_text(SIMPLER)
    (folder / "bigger.yaml").write_text(BIGGER)
    truth = load_model(gen).with_values(TRUTH, origin="test truth")
    res = run(truth, np.array(AMPS_MM) * 1e-3, FREQS_HZ, method="tf")
    rng = np.random.default_rng(seed)
    K = res.K * (1 + NOISE * (rng.standard_normal(res.K.size) + 1j * rng.standard_normal(res.K.size)))
    K0 = static_stiffness(truth)
    lines = [f"# K0: {float(K0)!r} N/m", "amplitude_pp_mm,frequency_hz,stiffness_magnitude_n_per_mm,loss_angle_deg"]
    lines += [f"{float(a) * 1e3!r},{float(f)!r},{float(abs(k)) / 1e3!r},{float(np.degrees(np.angle(k)))!r}"
              for a, f, k in zip(res.amplitude_pp_m, res.frequency_hz, K)]
    data = folder / "data.csv"
    data.write_text("\n".join(lines) + "\n")
    return [str(folder / n) for n in ("simpler.yaml", "gen.yaml", "bigger.yaml")], data


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    folder = tmp_path_factory.mktemp("compare")
    paths, data = _make_case(folder)
    cmp = compare(paths, load_measured(data), folder / "out")
    write_comparison(cmp, folder / "out", command="test")
    return folder, cmp


def test_generating_variant_ranks_first_although_the_bigger_fits_better(case):
    _, cmp = case
    by = {r.model: r for r in cmp.ranking}
    assert [r.model for r in cmp.ranking][0] == "gen", [(r.model, r.cv_rms_mean, r.fit_rms_all) for r in cmp.ranking]
    assert by["bigger"].fit_rms_all < by["gen"].fit_rms_all  # the bigger one fits better ...
    assert by["gen"].cv_rms_mean < by["bigger"].cv_rms_mean  # ... and predicts worse
    assert by["gen"].cv_rms_mean < by["simpler"].cv_rms_mean
    assert by["bigger"].n_free == 12 and by["gen"].n_free == 6 and by["simpler"].n_free == 4
    # the generating model's prediction is at the noise level: |dK|/K0 of 0.5 % per part, K/K0 up to ~2.5
    assert by["gen"].cv_rms_mean < 0.03
    assert by["simpler"].fit_rms_all > 3 * by["gen"].fit_rms_all


def test_outputs_of_a_comparison(case):
    folder, cmp = case
    out = folder / "out"
    with open(out / "ranking.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["model"] for r in rows] == [r.model for r in cmp.ranking]
    for col in ("model", "cv_rms_percent", "fit_rms_percent", "n_free", "aic", "bic", "bound_hits",
                "poorly_determined", "physical_warnings", "cv_rms_0.25mm_percent", "fit_rms_2mm_percent"):
        assert col in rows[0], col
    cvs = [float(r["cv_rms_percent"]) for r in rows]
    assert cvs == sorted(cvs)
    for r in cmp.ranking:
        assert math.isclose(float(next(x for x in rows if x["model"] == r.model)["cv_rms_percent"]),
                            100 * r.cv_rms_mean, abs_tol=1e-4)  # written to 4 decimals of a percent
        fitted = out / r.model / "fitted.yaml"
        assert "extends" not in fitted.read_text()  # a variant's fitted model is written out in full
        m = load_model(fitted)
        assert m.name == r.model
        rec = json.loads((out / r.model / "fit.json").read_text())
        assert rec["comparison"]["mean_prediction_rms"] == pytest.approx(r.cv_rms_mean)
        assert rec["cross_validation"]["prediction_rms"] == rec["comparison"]["prediction_rms"]
        assert (out / r.model / "cv.png").stat().st_size > 0
    assert {r.cv_implementation for r in cmp.ranking} == {"bushframe.fit.crossval"}
    for name in ("ranking.png", "predictions.png", "report.md", "comparison.json"):
        assert (out / name).stat().st_size > 0
    assert "| 1 | gen |" in (out / "report.md").read_text()
    page = (out / "report.html").read_text()       # self-contained: both figures embedded, nothing fetched
    assert page.count('src="data:image/png;base64,') == 2 and "http://" not in page and "https://" not in page
    assert "<td>gen</td>" in page or ">gen<" in page


def test_aic_matches_its_formula_from_the_residuals(case):
    """AIC recomputed from fitted.yaml's K at the data points: m ln(RSS/m) + 2k."""
    folder, cmp = case
    data = load_measured(folder / "data.csv")
    for r in cmp.ranking:
        m = load_model(folder / "out" / r.model / "fitted.yaml")
        K = np.empty(len(data), complex)
        for i, (a, f) in enumerate(zip(data.amplitude_pp_m, data.frequency_hz)):
            K[i] = run(m, [a], [f], method="tf").K[0]
        d = (K - data.K) / r.K0
        rss, n = float(np.sum(np.abs(d) ** 2)), 2 * len(data)
        assert r.aic == pytest.approx(n * math.log(rss / n) + 2 * r.n_free, abs=0.05)


def test_information_criteria_closed_form():
    r = np.array([0.1, -0.2, 0.3, 0.0])
    aic, bic = information_criteria(r, 2)
    assert aic == pytest.approx(4 * math.log(0.14 / 4) + 4)
    assert bic == pytest.approx(4 * math.log(0.14 / 4) + 2 * math.log(4))


def test_warnings_are_grouped_with_counts():
    rows = [["cavitation: pressure falls to -12 kPa", "friction never slides: element 'wall1_friction' 0.1 < 1"],
            ["cavitation: pressure falls to -30.5 kPa", "other", "friction never slides: element 'wall2_friction' "
                                                                 "2e-3 < 1"], []]
    out = summarise_warnings(rows, 3)
    assert out == ["cavitation: pressure falls to -12 kPa (at 2 of 3 points)",
                   "friction never slides: element 'wall1_friction' 0.1 < 1", "other",
                   "friction never slides: element 'wall2_friction' 2e-3 < 1"]


def test_cv_gap_is_the_paired_mean_difference_and_its_standard_error():
    class R:
        def __init__(self, cv):
            self.cv_rms = dict(zip((1.0, 2.0, 3.0, 4.0), cv))
            self.cv_rms_mean = float(np.mean(cv))

    best, other = R([0.05, 0.03, 0.06, 0.19]), R([0.06, 0.04, 0.06, 0.18])
    gap, se = cv_gap(other, best, [1.0, 2.0, 3.0, 4.0])
    d = np.array([0.01, 0.01, 0.0, -0.01])
    assert gap == pytest.approx(d.mean()) and se == pytest.approx(d.std(ddof=1) / 2)
    assert cv_gap(best, best, [1.0, 2.0, 3.0, 4.0]) == (0.0, 0.0)


def test_rank_puts_failed_cross_validation_last():
    class R:
        def __init__(self, cv, aic):
            self.cv_rms_mean, self.aic = cv, aic

    a, b, c = R(0.02, 5.0), R(None, -100.0), R(0.01, 9.0)
    assert rank([a, b, c]) == [c, a, b]


def test_compare_refuses_one_candidate_and_twins(tmp_path):
    (tmp_path / "gen.yaml").write_text(GENERATING)
    (tmp_path / "twin.yaml").write_text(GENERATING)
    data = load_measured(_make_case(tmp_path)[1])
    with pytest.raises(InputError, match="at least two"):
        compare([str(tmp_path / "gen.yaml")], data, tmp_path / "o")
    with pytest.raises(InputError, match="two candidates are named 'gen'"):
        compare([str(tmp_path / "gen.yaml"), str(tmp_path / "twin.yaml")], data, tmp_path / "o")


def test_cli_compare_in_two_processes(tmp_path, case):
    """The command with --jobs 2 on two candidates (fits and folds as tasks in two processes): the ranking and
    the cross-validated errors of the in-process comparison of the same data."""
    paths, data = _make_case(tmp_path)
    res = CliRunner().invoke(app, ["compare", paths[0], paths[1], "--data", str(data), "--out",
                                   str(tmp_path / "cli"), "--jobs", "2", "--no-plot"])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(tmp_path / "cli" / "ranking.csv", newline="")))
    assert [r["model"] for r in rows] == ["gen", "simpler"]
    assert json.loads((tmp_path / "cli" / "comparison.json").read_text())["backend"] == {"backend": "processes",
                                                                                           "jobs": 2}
    assert "gen" in res.output and "cv RMS" in res.output
    serial = {r.model: r for r in case[1].ranking}
    for row in rows:
        assert float(row["cv_rms_percent"]) == pytest.approx(100 * serial[row["model"]].cv_rms_mean, abs=1e-4)
        assert float(row["fit_rms_percent"]) == pytest.approx(100 * serial[row["model"]].fit_rms_all, abs=1e-4)


class _DeferredExecutor:
    """Records the tasks as submitted; finishes them one at a time, oldest first (workers of equal speed)."""

    def __init__(self):
        self.log, self.queue = [], []

    def submit(self, fn, *args):
        from concurrent.futures import Future  # noqa: PLC0415

        fut = Future()
        self.queue.append((fut, fn, args))
        task = args[0].__name__ if fn is schedule.timed else fn.__name__
        job = args[1] if fn is schedule.timed else args[0]
        self.log.append((task, job if isinstance(job, tuple) else job.path))
        return fut

    def wait_first(self, futures):
        fut, fn, args = self.queue.pop(0)
        fut.set_result(fn(*args))
        return [fut]


class _Free:
    """A stand-in model with ``n`` free parameters."""

    def __init__(self, n):
        self.parameters = self
        self.n = n

    def free(self):
        return [f"p{k}" for k in range(self.n)]


def test_schedule_runs_folds_of_the_slowest_fit_first_and_every_task_once(monkeypatch):
    """The task order of a parallel comparison (fits by free parameters, folds by their fit's time, write-ups
    first), with the fitter replaced by stand-ins that say how long they took."""
    fit_s = {"a": 1.0, "b": 9.0, "c": 4.0}
    n_vary = {"a": 3, "b": 8, "c": 5}
    monkeypatch.setattr(schedule, "_load", lambda job: _Free(n_vary[job.path]))
    monkeypatch.setattr(schedule, "fit_candidate", lambda job: f"fit-{job.path}")
    monkeypatch.setattr(schedule, "fold_jobs_of", lambda job, full, model: [(job.path, k) for k in range(2)])
    monkeypatch.setattr(schedule, "_fold", lambda job: f"fold-{job[0]}{job[1]}")
    monkeypatch.setattr(schedule, "finish_candidate",
                        lambda job, full, folds, t_fit, t_folds: (job.path, full, list(folds), t_fit, t_folds))

    def timed(fn, *args):
        out = fn(*args)
        return out, (fit_s[args[0].path] if fn is schedule.fit_candidate else 0.5)

    monkeypatch.setattr(schedule, "timed", timed)
    for name in ("fit_candidate", "_fold", "finish_candidate"):       # names for the log
        getattr(schedule, name).__name__ = name
    ex = _DeferredExecutor()
    jobs = [CandidateJob(p, None, "out") for p in ("a", "b", "c")]
    out = schedule.run_candidates(jobs, ex, slots=2)
    assert [r[:3] for r in out] == [(p, f"fit-{p}", [f"fold-{p}0", f"fold-{p}1"]) for p in "abc"]
    assert [r[3:] for r in out] == [(fit_s[p], 1.0) for p in "abc"]
    assert ex.log[:2] == [("fit_candidate", "b"), ("fit_candidate", "c")]     # most free parameters first
    # b's fit (9 s) finishes first: its folds come before the last fit, and before c's folds (4 s fit)
    assert ex.log[2:4] == [("_fold", ("b", 0)), ("_fold", ("b", 1))]
    order = [t for t in ex.log if t[0] != "finish_candidate"]
    assert order.index(("_fold", ("c", 0))) < order.index(("_fold", ("a", 0)))
    assert sorted(ex.log) == sorted(set(ex.log)) and len(ex.log) == 3 * 4          # every task once
    finish_b = ex.log.index(("finish_candidate", "b"))
    assert all(ex.log.index(("_fold", ("b", k))) < finish_b for k in range(2))


@pytest.mark.slow
def test_cli_compare_on_a_local_dask_cluster(tmp_path):
    """--scheduler local: the candidates run on Dask workers and rank as in this process."""
    pytest.importorskip("distributed")
    paths, data = _make_case(tmp_path)
    res = CliRunner().invoke(app, ["compare", *paths, "--data", str(data), "--out", str(tmp_path / "dask"),
                                   "--jobs", "2", "--scheduler", "local", "--no-plot"])
    assert res.exit_code == 0, res.output
    rec = json.loads((tmp_path / "dask" / "comparison.json").read_text())
    assert rec["backend"]["backend"] == "dask" and rec["backend"]["workers"] == 2
    serial = compare(paths, load_measured(data), tmp_path / "serial", plot=False)
    assert [r["model"] for r in rec["ranking"]] == [r.model for r in serial.ranking]
    for row, r in zip(rec["ranking"], serial.ranking):
        assert row["cv_rms_percent"] == pytest.approx(100 * r.cv_rms_mean, abs=1e-4)
