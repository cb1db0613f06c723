"""Tests of bushframe.study and the ``bushframe study`` command (quick mode)."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bushframe.cli import app
from bushframe.errors import InputError
from bushframe.study import find_models_dir, run_study

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "data" / "measured_dynamic_stiffness.csv"

#: RMS errors [-] of ``run_study(EXAMPLE, quick=True)`` when these tests were written (0.1, 0.5, 1, 2 mm; the
#: hb fits of fit11 after main's HB of issue 12). The study's numbers must stay within a factor 1.5 of them.
QUICK_RMS = {
    "I": (0.1375, 0.0785, 0.0635, 0.0779),
    "II": (0.0392, 0.0263, 0.0314, 0.0391),
    "III": (0.2674, 0.1078, 0.1130, 0.2936),
    "IV-0": (0.2674, 0.1078, 0.1130, 0.2936),
    "IV-1": (0.1067, 0.0988, 0.0576, 0.2481),
    "IV-2": (0.0523, 0.0167, 0.0240, 0.0235),
}
RMS_FACTOR = 1.5

@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    """``bushframe study --quick`` through its Python entry point (about 20 s)."""
    out = tmp_path_factory.mktemp("study")
    res = run_study(EXAMPLE, out, quick=True)
    return out, res


def test_study_writes_report_with_tables(quick_study):
    out, res = quick_study
    text = (out / "report.md").read_text()
    for head in ("## Table 2.", "## Table 3.", "## Table 4.", "Whole study run time", "Quick mode"):
        assert head in text
    # Table 3: a row per quasi-linear model with four amplitudes and the mean
    row_I = re.search(r"^\| Model I \|(.*)\|$", text, re.M)
    assert row_I and len(re.findall(r"\d+\.\d+ %", row_I.group(1))) == 5
    for lab in ("Model II", "Model III", "Model IV-1", "Model IV-2"):
        assert re.search(rf"^\| {lab} \|( \d+\.\d+ % \|){{5}}$", text, re.M), lab
    # Table 2 normalised at 0.1 mm: the first column is 1.00 for every parameter
    rows = re.findall(r"^\| (\w+) \[[^\]]*\][^|]* \| 1\.00 \|", text, re.M)
    assert {"A_x", "k_c", "eta_c", "alpha_c", "k_r", "I_i", "R_i", "A_c"} <= set(rows)
    # every figure of the paper's comparison exists and is linked
    for key in ["fig3", "fig4"] + [f"fig{n}" for n in range(5, 17)]:
        p = res.figures[key]
        assert p.is_file() and p.stat().st_size > 5000, key
        assert f"]({p.name})" in text
    assert set(res.rms) == {"I", "II", "III", "IV-0", "IV-1", "IV-2"}
    assert all(len(v) == 4 for v in res.rms.values())
    assert set(res.checks) == {"II < I at every amplitude", "IV-1 < III at every amplitude",
                               "IV-2 <= IV-1 at every amplitude"}
    # ... and each conclusion holds, and the report says so
    assert all(res.checks.values()), res.checks
    for name in res.checks:
        assert f"- {name}: **yes**" in text, name
    # the individual fits with their model files
    for sub in ("I", "II"):
        assert (out / "fits" / sub / "fitted-0.1mm.yaml").is_file()
    for sub in ("III", "IV-1", "IV-2"):
        assert (out / "fits" / sub / "fitted.yaml").is_file() and (out / "fits" / sub / "fit.json").is_file()
    assert res.elapsed_s > 0 and f"{res.elapsed_s:.1f} s" in text
    # report.html: the same report in one page, every figure embedded
    page = (out / "report.html").read_text(encoding="utf-8")
    assert page.count('<img alt="Fig. ') == 14 and page.count("data:image/png;base64,") == 15   # + the THD figure
    # the THD figure of the fitted IV-1 and IV-2 (harmonics computed by the study's method)
    assert res.figures["fig_thd"].is_file() and f"]({res.figures['fig_thd'].name})" in text
    assert "## Harmonic distortion of the fitted nonlinear models" in text
    for name in ("IV-1", "IV-2"):
        line = re.search(rf"^- {name}, largest THD: (.*)$", text, re.M)
        assert line and len(re.findall(r"\d+(?:\.\d+)? mm \d+\.\d+ % at \d+ Hz", line.group(1))) == 4
    assert "Table 4. RMS error of the nonlinear models" in page and 'id="provenance"' in page


def test_study_numbers_are_consistent(quick_study):
    out, res = quick_study
    amps = sorted(res.rms["I"])
    rms = {name: [res.rms[name][a] for a in amps] for name in res.rms}
    # the paper's conclusions, recomputed from the RMS table (not read from res.checks)
    assert all(ii < i for ii, i in zip(rms["II"], rms["I"])), (rms["II"], rms["I"])
    assert all(iv1 < iii for iv1, iii in zip(rms["IV-1"], rms["III"])), (rms["IV-1"], rms["III"])
    assert all(iv2 <= iv1 * (1 + 1e-9) for iv2, iv1 in zip(rms["IV-2"], rms["IV-1"])), (rms["IV-2"], rms["IV-1"])
    # the fitted linear models beat the nonlinear III by their real margin: II's worst amplitude is more than
    # twice better than III's best (0.039 against 0.108 when written)
    assert 2.0 * max(rms["II"]) < min(rms["III"]), (rms["II"], rms["III"])
    # IV-0 with III's parameters reproduces III (equivalent nonlinear spring): same solver, same points
    for a in amps:
        assert res.rms["IV-0"][a] == pytest.approx(res.rms["III"][a], rel=1e-4), a
    # IV-2 starts at IV-1's solution with one more freedom: the fit does not get worse overall
    assert np.mean(rms["IV-2"]) <= np.mean(rms["IV-1"]) * (1 + 1e-6)
    # every number within a factor 1.5 of what the study produced when this test was written
    for name, ref in QUICK_RMS.items():
        for a, v, r in zip(amps, rms[name], ref):
            assert r / RMS_FACTOR <= v <= r * RMS_FACTOR, (name, a, v, r)


def test_study_cli_errors(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["study", "--data", str(tmp_path / "none.csv"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "file not found" in " ".join(r.output.split())
    r = runner.invoke(app, ["study", "--data", str(EXAMPLE), "--out", str(tmp_path / "o"), "--models",
                            str(tmp_path)])
    assert r.exit_code == 2 and "I.yaml" in r.output
    r = runner.invoke(app, ["study", "--data", str(EXAMPLE), "--out", str(tmp_path / "o"), "--method", "tf"])
    assert r.exit_code == 2 and "hb or rk4gl" in " ".join(r.output.split())


def test_study_needs_k0(tmp_path):
    csv = tmp_path / "d.csv"
    csv.write_text("amplitude_pp_mm,frequency_hz,stiffness_magnitude_n_per_mm,loss_angle_deg\n0.1,1,1000,3\n")
    with pytest.raises(InputError, match="K0"):
        run_study(csv, tmp_path / "o")


def test_models_dir_default():
    d = find_models_dir()
    assert (d / "IV-2.yaml").is_file()


@pytest.mark.slow
def test_study_quick_cli(tmp_path):
    """The documented smoke run: ``bushframe study --quick``."""
    r = CliRunner().invoke(app, ["study", "--data", str(EXAMPLE), "--out", str(tmp_path), "--quick", "-q"])
    assert r.exit_code == 0, r.output
    assert "## Table 4." in (tmp_path / "report.md").read_text()
