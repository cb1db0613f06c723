"""CLI polish: help with examples and exit codes, plot, --format json, --quiet/--verbose, --jobs, the Python API."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from bushframe.cli import app, parse_size
from bushframe.errors import InputError
from bushframe.model import load_model
from bushframe.solvers.rk4gl import RK4GLSettings
from bushframe.sweep import SweepResult, run

from conftest import DATA_CSV, MODEL_DEFS

RUNNER = CliRunner()
COMMANDS = ["run", "validate", "elements", "plot"]


def cli(*args):
    res = RUNNER.invoke(app, [str(a) for a in args])
    assert "Traceback" not in res.output, res.output
    return res


@pytest.mark.parametrize("cmd", COMMANDS)
def test_help_has_examples_exit_codes_and_quiet_verbose(cmd):
    res = cli(cmd, "--help")
    assert res.exit_code == 0
    text = " ".join(res.output.split())
    assert "Examples:" in res.output and f"bushframe {cmd}" in res.output
    assert "Exit codes: 0 ok" in text and "3 some points did not converge" in text and "130 interrupted" in text
    assert "--quiet" in res.output and "--verbose" in res.output


def test_top_level_help_lists_commands_and_exit_codes():
    res = cli("--help")
    assert res.exit_code == 0
    for cmd in COMMANDS:
        assert cmd in res.output
    assert "Exit codes" in res.output and "Examples:" in res.output


def test_run_help_documents_new_options():
    res = cli("run", "--help")
    for opt in ("--format", "--jobs", "--max-memory", "--chunk-rows", "--set"):
        assert opt in res.output


def test_format_json_has_the_same_rows_as_csv(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    common = ["--freqs", "2:20:2", "--amplitudes", "0.1,2", "--no-plot"]
    assert cli("run", MODEL_DEFS / "II.yaml", "--out", a, *common).exit_code == 0
    assert cli("run", MODEL_DEFS / "II.yaml", "--out", b, "--format", "json", *common).exit_code == 0
    rows = list(csv.DictReader(open(a / "stiffness.csv")))
    objs = json.loads((b / "stiffness.json").read_text())
    assert not (b / "stiffness.csv").exists()
    assert len(rows) == len(objs) == 20
    for r, o in zip(rows, objs):
        assert list(o) == list(r)
        assert o["model"] == r["model"] and o["converged"] is (r["converged"] == "true")
        for k in list(r)[1:-1]:
            assert o[k] == pytest.approx(float(r[k]), rel=1e-12)
    assert json.loads((b / "run.json").read_text())["outputs"]["stiffness.json"]


def test_json_format_writes_null_for_failed_points(tmp_path):
    out = tmp_path / "o"
    res = cli("run", MODEL_DEFS / "IV-1.yaml", "--set", "sigma_c=1", "--set", "eta_c=0", "--points-per-period", "16",
              "--freqs", "1,2", "--amplitudes", "1", "--out", out, "--no-plot", "--format", "json")
    assert res.exit_code == 3
    objs = json.loads((out / "stiffness.json").read_text())
    assert objs[0]["converged"] is False and objs[0]["k_real_n_per_m"] is None
    assert objs[1]["converged"] is True and objs[1]["k_real_n_per_m"] > 0


def test_quiet_prints_nothing_and_verbose_prints_settings(tmp_path):
    q = cli("run", MODEL_DEFS / "II.yaml", "--out", tmp_path / "q", "--no-plot", "--quiet")
    assert q.exit_code == 0 and q.output.strip() == ""
    v = cli("run", MODEL_DEFS / "IV-1.yaml", "--out", tmp_path / "v", "--no-plot", "--verbose", "--freqs", "5",
            "--amplitudes", "0.1", "--points-per-period", "32", "--tolerance", "0.01")
    assert v.exit_code == 0
    assert "settings: RK4GLSettings(points_per_period=32" in v.output and "chunks: 1" in v.output
    assert "memory estimate" in v.output
    assert "0.1 mm, 5 Hz: friction never slides" in v.output   # per-point warnings with --verbose
    assert cli("validate", MODEL_DEFS / "II.yaml", "-q").output == ""
    vv = cli("validate", MODEL_DEFS / "II.yaml", "-v").output
    assert "parameter k_r" in vv and "element track_inertance (inertance)" in vv
    names = cli("elements", "-q").output.split()
    assert "tanh_friction" in names and "spring" in names
    assert "summary" in cli("elements", "-v").output


def test_no_progress_bar_when_not_a_terminal(tmp_path):
    res = cli("run", MODEL_DEFS / "IV-1.yaml", "--out", tmp_path / "o", "--no-plot", "--freqs", "5",
              "--amplitudes", "0.1", "--points-per-period", "32", "--tolerance", "0.01")
    assert res.exit_code == 0 and "━" not in res.output and "points converged" in res.output


def test_rk4gl_flags_with_tf_are_reported_not_silently_ignored(tmp_path):
    res = cli("run", MODEL_DEFS / "II.yaml", "--method", "tf", "--points-per-period", "64", "--out", tmp_path / "o",
              "--no-plot")
    assert res.exit_code == 0 and "only apply to --method rk4gl" in res.output


def test_exit_code_3_when_points_do_not_converge(tmp_path):
    # from the periodic start 2 periods confirm the steady state to the default tolerance: ask for more
    res = cli("run", MODEL_DEFS / "II.yaml", "--method", "rk4gl", "--max-periods", "2", "--points-per-period", "32",
              "--tolerance", "1e-12", "--freqs", "5", "--amplitudes", "1", "--out", tmp_path / "o", "--no-plot")
    assert res.exit_code == 3 and "no steady state within 2 periods" in res.output


def test_plot_command(tmp_path):
    out = tmp_path / "o"
    assert cli("run", MODEL_DEFS / "II.yaml", "--out", out, "--no-plot", "--format", "csv").exit_code == 0
    res = cli("plot", out / "stiffness.csv", "--data", DATA_CSV)
    assert res.exit_code == 0, res.output
    png = out / "stiffness.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = cli("plot", out / "stiffness.csv", "--out", tmp_path / "fig.png", "--title", "my bushing", "-q")
    assert res.exit_code == 0 and res.output == "" and (tmp_path / "fig.png").stat().st_size > 1000
    # from the JSON format too, and a data file alone
    j = tmp_path / "j"
    assert cli("run", MODEL_DEFS / "II.yaml", "--out", j, "--no-plot", "--format", "json").exit_code == 0
    assert cli("plot", j / "stiffness.json", "--out", tmp_path / "j.png").exit_code == 0
    assert cli("plot", DATA_CSV, "--out", tmp_path / "d.png").exit_code == 0
    # errors: not a PNG name, a JSON file that is not a row list, nothing converged
    assert cli("plot", out / "stiffness.csv", "--out", tmp_path / "x.jpg").exit_code == 2
    bad = tmp_path / "bad.json"
    bad.write_text('{"a": 1}')
    r = cli("plot", bad)
    assert r.exit_code == 2 and "list of row objects" in r.output
    none = tmp_path / "none.csv"
    none.write_text("model,amplitude_pp_mm,frequency_hz,k_real_n_per_m,k_imag_n_per_m,converged\nII,1,5,,,false\n")
    r = cli("plot", none)
    assert r.exit_code == 2 and "not converged" in r.output


def test_jobs_2_gives_the_same_rows_as_jobs_1(tmp_path):
    common = ["--method", "rk4gl", "--points-per-period", "32", "--freqs", "2:16:2", "--amplitudes", "0.1,1",
              "--tolerance", "1e-3", "--no-plot"]
    a = cli("run", MODEL_DEFS / "IV-1.yaml", "--out", tmp_path / "a", *common)
    b = cli("run", MODEL_DEFS / "IV-1.yaml", "--out", tmp_path / "b", "--jobs", "2", *common)
    assert a.exit_code == b.exit_code == 0, a.output + b.output
    ra = list(csv.DictReader(open(tmp_path / "a" / "stiffness.csv")))
    rb = list(csv.DictReader(open(tmp_path / "b" / "stiffness.csv")))
    assert [(r["amplitude_pp_mm"], r["frequency_hz"]) for r in ra] == [(r["amplitude_pp_mm"], r["frequency_hz"])
                                                                        for r in rb]
    for x, y in zip(ra, rb):
        assert float(x["k_real_n_per_m"]) == pytest.approx(float(y["k_real_n_per_m"]), rel=1e-6)
        assert float(x["k_imag_n_per_m"]) == pytest.approx(float(y["k_imag_n_per_m"]), rel=1e-5)
    rec = json.loads((tmp_path / "b" / "run.json").read_text())
    assert rec["solver"]["jobs"] == 2 and rec["solver"]["chunks"] == 2
    wa = json.loads((tmp_path / "a" / "run.json").read_text())["points"]
    assert [p["warnings"] for p in rec["points"]] == [p["warnings"] for p in wa]


def test_parse_size():
    assert parse_size("8GiB") == 8 * 2**30 and parse_size("500 MB") == 5e8 and parse_size("1e9") == 1e9
    for bad in ("", "-1GB", "lots", "8XB"):
        with pytest.raises(InputError):
            parse_size(bad)


def test_python_api_load_model_and_run():
    m = load_model(MODEL_DEFS / "IV-1.yaml", {"mu_c": "8 N", "eta_c": 2e4})
    assert m.parameters["mu_c"].value == 8.0 and m.overrides == {"mu_c": 8.0, "eta_c": 2e4}
    with pytest.raises(InputError, match="does not fit parameter 'mu_c'"):
        load_model(MODEL_DEFS / "IV-1.yaml", {"mu_c": "8 mm"})
    r = run(m, [1e-4], [5.0, 10.0], "tf")
    assert isinstance(r, SweepResult) and r.complete and np.all(r.converged)
    assert r.magnitude_n_per_mm.shape == (2,) and r.settings["method"] == "tf"
    r2 = run(m, [1e-4], [5.0], "rk4gl", RK4GLSettings(points_per_period=32, tolerance=1e-2), jobs=1)
    assert r2.settings["points_per_period"] == 32 and r2.diagnostics["reason"][0] == ""
    assert "warnings" in r2.diagnostics
