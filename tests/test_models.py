"""The paper's models end to end: IV-0 = III, amplitude sensitivity, the CLI on every model file."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from bushframe.cli import app
from bushframe.model import load_model
from bushframe.solvers.rk4gl import RK4GLSettings
from bushframe.sweep import run

from conftest import DATA_CSV, MODEL_DEFS, MODEL_NAMES

AMPS = np.array([0.1, 0.5, 1.0, 2.0]) * 1e-3


def test_IV0_reproduces_III_figs_11_12():
    """Equivalent nonlinear spring (IV-0) against the C(p) compliance (III), same integrator."""
    st = RK4GLSettings(points_per_period=64, tolerance=1e-4)
    fr = np.array([4.0, 11.0, 13.0, 24.0])
    r3 = run(load_model(MODEL_DEFS / "III.yaml"), AMPS, fr, "rk4gl", st)
    r4 = run(load_model(MODEL_DEFS / "IV-0.yaml"), AMPS, fr, "rk4gl", st)
    assert np.all(r3.converged) and np.all(r4.converged)
    assert np.max(np.abs(np.abs(r4.K) / np.abs(r3.K) - 1)) < 5e-3
    assert np.max(np.abs(r4.loss_angle_deg - r3.loss_angle_deg)) < 0.5
    # and the nonlinearity is real: 0.1 mm and 2.0 mm differ strongly near the track resonance
    a01, a2 = r3.at_amplitude(1e-4), r3.at_amplitude(2e-3)
    assert np.max(np.abs(np.abs(r3.K[a01]) / np.abs(r3.K[a2]) - 1)) > 0.2


def test_IV1_peak_loss_angle_falls_with_amplitude():
    """Paper Figs. 13-14: the friction-damped chambers soften the loss peak at large amplitude."""
    st = RK4GLSettings(points_per_period=64, tolerance=1e-3)
    fr = np.arange(6.0, 19.0, 1.0)
    r = run(load_model(MODEL_DEFS / "IV-1.yaml"), [1e-4, 5e-4, 2e-3], fr, "rk4gl", st)
    assert np.all(r.converged)
    peaks = [r.loss_angle_deg[r.at_amplitude(a)].max() for a in (1e-4, 5e-4, 2e-3)]
    assert peaks[0] > peaks[1] > peaks[2]
    assert peaks[0] - peaks[2] > 10.0


def test_small_amplitude_limit_of_nonlinear_model_is_its_transfer_function():
    """At 1 um the turbulent track and friction are linear-ish: RK4/GL approaches the linearised K."""
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    fr = np.array([3.0, 30.0])
    r = run(m, [1e-9], fr, "rk4gl", RK4GLSettings(points_per_period=256, tolerance=1e-5))
    rt = run(m, [1e-9], fr, "tf")
    assert np.max(np.abs(np.abs(r.K) / np.abs(rt.K) - 1)) < 2e-3


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_file_runs_through_the_cli(name, tmp_path):
    out = tmp_path / "out"
    args = ["run", str(MODEL_DEFS / f"{name}.yaml"), "--out", str(out), "--freqs", "5,12",
            "--amplitudes", "0.1,2.0", "--points-per-period", "64", "--data", str(DATA_CSV)]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(out / "stiffness.csv")))
    assert list(rows[0]) == ["model", "amplitude_pp_mm", "frequency_hz", "stiffness_magnitude_n_per_mm",
                             "loss_angle_deg", "k_real_n_per_m", "k_imag_n_per_m", "converged",
                             "thd_percent", "harmonic_ratio_2", "harmonic_ratio_3"]
    assert len(rows) == 4 and all(r["converged"] == "true" and r["model"] == name for r in rows)
    for r in rows:
        K = complex(float(r["k_real_n_per_m"]), float(r["k_imag_n_per_m"]))
        assert abs(K) / 1e3 == pytest.approx(float(r["stiffness_magnitude_n_per_mm"]), rel=1e-6)
        assert np.degrees(np.angle(K)) == pytest.approx(float(r["loss_angle_deg"]), abs=1e-5)
    rec = json.loads((out / "run.json").read_text())
    assert rec["model"]["name"] == name and len(rec["model"]["sha256"]) == 64
    assert rec["n_points"] == 4 and len(rec["points"]) == 4
    assert rec["solver"]["method"] == ("tf" if name in ("I", "II") else "rk4gl")
    assert (out / "stiffness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_set_changes_result(tmp_path):
    r1 = CliRunner().invoke(app, ["run", str(MODEL_DEFS / "II.yaml"), "--out", str(tmp_path / "a"), "--no-plot"])
    r2 = CliRunner().invoke(app, ["run", str(MODEL_DEFS / "II.yaml"), "--out", str(tmp_path / "b"), "--no-plot",
                                  "--set", "eta_c=3e4"])
    assert r1.exit_code == 0 and r2.exit_code == 0
    a = (tmp_path / "a" / "stiffness.csv").read_text()
    b = (tmp_path / "b" / "stiffness.csv").read_text()
    assert len(a.splitlines()) == 201 and a != b
    rec = json.loads((tmp_path / "b" / "run.json").read_text())
    assert rec["overrides_si"] == {"eta_c": 3e4} and rec["parameters_si"]["eta_c"] == 3e4


def test_cli_bad_input_exit_code_and_message(tmp_path):
    res = CliRunner().invoke(app, ["run", str(MODEL_DEFS / "II.yaml"), "--out", str(tmp_path), "--freqs", "1:x"])
    assert res.exit_code == 2
    assert "--freqs" in res.output
    res = CliRunner().invoke(app, ["run", str(tmp_path / "missing.yaml"), "--out", str(tmp_path)])
    assert res.exit_code == 2 and "missing.yaml" in res.output
    assert not (tmp_path / "stiffness.csv").exists()
