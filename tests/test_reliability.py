"""Reliability: one clear error per bad input, per-point failures, warnings, atomic and partial outputs.

Every case goes through the command line (in process, ``CliRunner``) and
checks the exit code, that no traceback leaks, and that the message names
the file and the place, the offending value and what is allowed.
"""
from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

import bushframe.solvers.rk4gl.solver as rk4gl_solver
import bushframe.sweep.execution as sweep_execution
from bushframe.cli import app
from bushframe.errors import InputError
from bushframe.model import load_model
from bushframe.output import CSV_COLUMNS, atomic_write
from bushframe.solvers import Reason, SteadyState
from bushframe.solvers.diagnostics import apply_diagnoses
from bushframe.solvers.rk4gl import RK4GLSettings
from bushframe.sweep import SweepInterrupted, SweepMemoryError, plan_chunks, run

from conftest import DATA_CSV, MODEL_DEFS, interrupt_after, line_of

IV1 = (MODEL_DEFS / "IV-1.yaml").read_text()
II = (MODEL_DEFS / "II.yaml").read_text()
RUNNER = CliRunner()


def cli(*args):
    res = RUNNER.invoke(app, [str(a) for a in args])
    assert "Traceback" not in res.output, res.output
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        raise AssertionError(f"exception leaked: {res.exception!r}\n{res.output}")
    return res


def write(tmp_path, text, name="bad.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------------------
# model files: one located error each, exit code 2
# ---------------------------------------------------------------------------

MODEL_CASES = {
    # malformed YAML
    "unclosed_bracket": (IV1.replace("{value: 1000 N/mm,", "{value: [1000 N/mm,"), ["invalid YAML"], None),
    "tab_indent": (IV1.replace("  k_r:", "\tk_r:"), ["invalid YAML"], None),
    "truncated": (IV1[: IV1.index("network:") + 40], [], None),
    "empty": ("", ["empty"], None),
    "top_level_list": ("- a\n- b\n", ["mapping"], None),
    "python_tag": (IV1.replace("name: IV-1", "name: !!python/object/apply:os.system ['true']"), ["tag"],
                   "name: !!python"),
    "duplicate_key": (IV1.replace("  A_c: ", "  k_r: {value: 1}\n  A_c: "), ["duplicate key 'k_r'"], None),
    # unknown keys, did-you-mean
    "unknown_top_key": (IV1.replace("solver: {method: rk4gl}", "solvr: {method: rk4gl}"),
                        ["unknown key 'solvr'", "did you mean 'solver'"], "solvr"),
    "unknown_element_key": (IV1.replace("mu: mu_c,", "muu: mu_c,", 1), ["unknown key 'muu'", "allowed keys"], "muu"),
    "unknown_type": (IV1.replace("type: tanh_friction", "type: tanh_fricton", 1),
                     ["unknown element type 'tanh_fricton'", "did you mean 'tanh_friction'"], "tanh_fricton"),
    "unknown_solver_key": (IV1.replace("solver: {method: rk4gl}", "solver: {methd: rk4gl}"),
                           ["unknown key 'methd'", "did you mean 'method'"], "methd"),
    # wrong types
    "name_is_list": (IV1.replace("name: IV-1", "name: [IV, 1]"), ["name"], "name: [IV"),
    "value_is_list": (IV1.replace("{value: 4.0 N,", "{value: [4.0],"), ["mu_c"], "  mu_c:"),
    "vary_not_bool": (IV1.replace("mu_c:    {value: 4.0 N, min: 0, vary: true",
                                  "mu_c:    {value: 4.0 N, min: 0, vary: maybe"), ["vary"], "  mu_c:"),
    "between_one_node": (IV1.replace("between: [sleeve, ground], k: k_r", "between: [sleeve], k: k_r"),
                         ["list of two node names"], "between: [sleeve], k: k_r"),
    "n_h_not_int": (IV1.replace("solver: {method: rk4gl}", "solver: {method: rk4gl, points_per_period: lots}"),
                    ["points_per_period"], "solver:"),
    # bad and inconsistent units
    "unknown_unit": (IV1.replace("value: 4.0 N,", "value: 4.0 Nw,"), ["Nw"], "  mu_c:"),
    "wrong_dimension": (IV1.replace("mu_c:    {value: 4.0 N,", "mu_c:    {value: 4.0 N/mm,"),
                        ["dimension", "mu_c"], "  mu_c:"),
    "unit_key_mismatch": (II.replace("k_c:     {value: 3.0e5, unit: N/m,", "k_c:     {value: 3.0e5, unit: N*s/m,"),
                          ["k_c", "N/m"], "  k_c:"),
    "nan_value": (IV1.replace("{value: 4.0 N,", "{value: .nan,"), ["finite"], "  mu_c:"),
    # out-of-range parameters
    "negative_stiffness": (II.replace("k_c:     {value: 3.0e5, unit: N/m, min: 0,", "k_c:     {value: -3.0e5, unit: N/m,"),
                           ["k_c", "0 <= k"], "  k_c:"),
    "alpha_above_one": (IV1.replace("alpha_c: {value: 0.3, min: 0.01, max: 1,", "alpha_c: {value: 1.5,"),
                        ["0 < alpha <= 1"], "  alpha_c:"),
    "alpha_zero": (IV1.replace("alpha_c: {value: 0.3, min: 0.01, max: 1,", "alpha_c: {value: 0,"),
                   ["0 < alpha <= 1"], "  alpha_c:"),
    "non_monotone_cubic": (IV1.replace("beta_C2: {value: -2.2278e-17,", "beta_C2: {value: -6.0e-17,"),
                           ["not monotone", "3*beta_C1*beta_C3"], None),
    "zero_area": (IV1.replace("A_x:     {value: 3.0e-3, unit: m^2, min: 1.0e-4, max: 1.0e-2,", "A_x:     {value: 0, unit: m^2,"),
                  ["A_x", "0 < A"], "  A_x:"),
    "negative_area": (IV1.replace("A_c:     {value: 3.0e-3, unit: m^2, min: 1.0e-4, max: 1.0e-2,", "A_c:     {value: -3e-3, unit: m^2,"),
                      ["A_c"], "  A_c:"),
    "outside_file_bounds": (IV1.replace("{value: 0.3, min: 0.01, max: 1,", "{value: 0.005, min: 0.01, max: 1,"),
                            ["outside its bounds"], "  alpha_c:"),
    # networks that cannot be assembled
    "floating_node": (IV1.replace("network:\n", "network:\n  - {name: stray, type: spring, between: [island1, island2], k: k_r}\n"),
                      ["floating", "island1"], None),
    "dangling_node": (IV1.replace("between: [track, chamber2], xi: xi_R", "between: [track, chamber_2], xi: xi_R"),
                      ["'chamber_2'", "joined only to element", "did you mean 'chamber2'"], "chamber_2"),
    "inertance_only_node": (IV1.replace("type: turbulent_resistor, between: [track, chamber2], xi: xi_R, beta: beta_R}",
                                        "type: inertance, between: [track, chamber2], I: I_i}"),
                            ["cannot be assembled", "pressure is not determined"], None),
    "inertance_loop": (IV1.replace("excitation: {node: sleeve}",
                                   "  - {name: bypass, type: inertance, between: [chamber1, track], I: I_i}\n"
                                   "excitation: {node: sleeve}"),
                       ["'track_inertance', 'bypass'", "closed loop of inertances", "resistance in series"],
                       "name: bypass"),
    "excitation_hydraulic": (IV1.replace("excitation: {node: sleeve}", "excitation: {node: chamber1}"),
                             ["hydraulic node"], "excitation"),
    "excitation_unknown": (IV1.replace("excitation: {node: sleeve}", "excitation: {node: slev}"),
                           ["not a port of any element", "sleeve"], "excitation"),
    "two_domains": (IV1.replace("between: [chamber1, track], I: I_i", "between: [wall1, track], I: I_i"),
                    ["domain", "wall1"], None),
    "self_loop": (IV1.replace("between: [sleeve, ground], k: k_r", "between: [sleeve, sleeve], k: k_r"),
                  ["to itself"], None),
}


@pytest.mark.parametrize("case", sorted(MODEL_CASES))
def test_bad_model_file_gives_one_located_error(tmp_path, case):
    text, needles, line_needle = MODEL_CASES[case]
    p = write(tmp_path, text)
    for cmd in (["validate", p], ["run", p, "--out", tmp_path / "o", "--method", "tf", "--freqs", "5"]):
        res = cli(*cmd)
        assert res.exit_code == 2, (case, res.output)
        msg = res.output
        assert msg.count("error:") == 1, msg
        assert str(p) in msg, msg
        for n in needles:
            assert n in msg, (case, n, msg)
        if line_needle is not None:
            assert re.search(rf"{re.escape(str(p))}:{line_of(text, line_needle)}\b", msg), (case, msg)
    assert not (tmp_path / "o" / "stiffness.csv").exists()


def test_model_file_cannot_run_code(tmp_path):
    marker = tmp_path / "pwned"
    for tag in (f"!!python/object/apply:os.system ['touch {marker}']",
                f"!!python/object/new:subprocess.Popen [['touch', '{marker}']]",
                "!!python/name:os.system"):
        p = write(tmp_path, IV1.replace("name: IV-1", f"name: {tag}"))
        res = cli("validate", p)
        assert res.exit_code == 2 and "tag" in res.output
    assert not marker.exists()


# ---------------------------------------------------------------------------
# flags and data files
# ---------------------------------------------------------------------------

FLAG_CASES = [
    (["--method", "foo"], ["unknown", "tf, rk4gl, hb"]),
    (["--method", "rk4gl", "--points-per-period", "0"], ["--points-per-period", "16 <= value <= 65536"]),
    (["--method", "rk4gl", "--points-per-period", "-5"], ["--points-per-period"]),
    (["--method", "rk4gl", "--max-periods", "0"], ["--max-periods", "2 <= value"]),
    (["--method", "rk4gl", "--tolerance", "0"], ["--tolerance", "0.0 < value < 1.0"]),
    (["--method", "rk4gl", "--tolerance", "-1"], ["--tolerance"]),
    (["--method", "rk4gl", "--history", "-3"], ["--history", "1 <= value"]),
    (["--set", "k_r=3 m"], ["'m'", "k_r", "N/m"]),
    (["--set", "k_r=abc"], ["malformed quantity 'abc'"]),
    (["--set", "k_r=-1"], ["'k'", "0 <= k"]),
    (["--set", "k_r"], ["NAME=VALUE"]),
    (["--set", "k_rr=1"], ["did you mean 'k_r'"]),
    (["--set", "A_x@0.1mm=1"], ["not an amplitude table"]),
    (["--set", "alpha_c=0.001"], ["outside the bounds"]),
    (["--freqs", "1:x"], ["--freqs"]),
    (["--freqs", "10:1:1"], ["below start"]),
    (["--freqs", "1:1e9:1"], ["1,000,000"]),
    (["--freqs", "0,5"], ["positive"]),
    (["--amplitudes", "1e400"], ["positive and finite"]),
    (["--amplitudes", "-1"], ["positive"]),
    (["--format", "xml"], ["csv or json"]),
    (["--jobs", "-1"], ["--jobs"]),
    (["--max-memory", "lots"], ["--max-memory"]),
    (["--data", "/nonexistent/x.csv"], ["file not found"]),
]


@pytest.mark.parametrize("args, needles", FLAG_CASES, ids=[" ".join(a) for a, _ in FLAG_CASES])
def test_bad_flags(tmp_path, args, needles):
    model = MODEL_DEFS / ("II.yaml" if "A_x@0.1mm=1" in args[-1] or "k_r" in " ".join(args) else "IV-1.yaml")
    res = cli("run", model, "--out", tmp_path / "o", "--no-plot", *args)
    assert res.exit_code == 2, res.output
    assert res.output.count("error:") == 1
    for n in needles:
        assert n in res.output, (n, res.output)
    assert not (tmp_path / "o" / "stiffness.csv").exists()


def test_output_path_that_is_a_file(tmp_path):
    f = tmp_path / "taken"
    f.write_text("x")
    res = cli("run", MODEL_DEFS / "II.yaml", "--out", f)
    assert res.exit_code == 2 and str(f) in res.output and "--out" in res.output
    assert f.read_text() == "x"


DATA = DATA_CSV.read_text().splitlines()
DATA_CASES = {
    "non_numeric": ("\n".join(DATA[:3] + [DATA[3].replace("1352.36", "abc")] + DATA[4:]), 4, ["non-numeric", "'abc'"]),
    "empty_cell": ("\n".join(DATA[:3] + [DATA[3].replace("1352.36", "")] + DATA[4:]), 4, ["empty value"]),
    "duplicate_row": ("\n".join(DATA[:3] + [DATA[2]] + DATA[3:]), 4, ["duplicate point", "lines 3 and 4"]),
    "truncated_row": ("\n".join(DATA[:5] + [DATA[5][:8]]), 6, ["values but the header has"]),
    "negative_frequency": ("\n".join(DATA[:2] + [DATA[2].replace(",2.0,", ",-2.0,")] + DATA[3:]), 3, ["positive"]),
    "inf_magnitude": ("\n".join(DATA[:2] + [DATA[2].replace("1366.30", "inf")] + DATA[3:]), 3, ["non-finite"]),
    "missing_column": ("\n".join(["amplitude_pp_mm,frequency_hz,stiffness_magnitude_n_per_mm"] +
                                 [",".join(r.split(",")[:3]) for r in DATA[1:]]), 1, ["missing column", "loss_angle"]),
    "semicolons": ("\n".join(r.replace(",", ";") for r in DATA), 1, ["';'"]),
}


@pytest.mark.parametrize("case", sorted(DATA_CASES))
def test_bad_data_file(tmp_path, case):
    text, line, needles = DATA_CASES[case]
    p = write(tmp_path, text + "\n", "data.csv")
    for cmd in (["run", MODEL_DEFS / "II.yaml", "--out", tmp_path / "o", "--data", p],
                ["plot", p, "--out", tmp_path / "p.png"]):
        res = cli(*cmd)
        assert res.exit_code == 2, res.output
        assert f"{p}:{line}" in res.output, res.output
        for n in needles:
            assert n in res.output, (n, res.output)
    assert not (tmp_path / "o" / "stiffness.csv").exists()


def test_unreadable_bytes_in_data_and_model(tmp_path):
    p = tmp_path / "bin.csv"
    p.write_bytes(b"amplitude_pp_mm,frequency_hz\n\xff\xfe\x00\n")
    res = cli("plot", p)
    assert res.exit_code == 2 and "UTF-8" in res.output
    m = tmp_path / "bin.yaml"
    m.write_bytes(b"bushframe: 1\nname: \xff\n")
    res = cli("validate", m)
    assert res.exit_code == 2 and "UTF-8" in res.output


# ---------------------------------------------------------------------------
# sizes: refused before anything runs, with the estimate
# ---------------------------------------------------------------------------

def test_sweep_too_large_for_memory_is_refused_before_starting(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(rk4gl_solver, "solve_rk4gl", lambda *a, **k: calls.append(1))
    res = cli("run", MODEL_DEFS / "IV-1.yaml", "--out", tmp_path / "o", "--points-per-period", "65536",
              "--max-periods", "100000")
    assert res.exit_code == 2
    assert "GiB" in res.output and "3 fractional element(s) x 16 bytes" in res.output
    assert "nothing was run" in res.output and "--points-per-period" in res.output
    assert not calls and not (tmp_path / "o").exists()
    # the API raises the same error, before calling the solver
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    with pytest.raises(SweepMemoryError):
        run(m, [1e-3], [5.0], "rk4gl", RK4GLSettings(points_per_period=65536, max_periods=1000), memory_limit=1e9)
    assert not calls


def test_large_sweep_is_split_into_chunks_that_fit():
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    st = RK4GLSettings()          # 400 periods x 512 points: about 9.8 MB of history per point
    plan = plan_chunks(m, 2000, "rk4gl", st, jobs=1, memory_limit=2e9)
    assert len(plan.chunks) > 1 and plan.peak_bytes <= 2e9
    assert sorted(np.concatenate(plan.chunks).tolist()) == list(range(2000))
    assert "memory" in plan.reason
    assert plan_chunks(m, 200, "rk4gl", st, jobs=1).chunks[0].size == 200   # default sweep: one batch
    two = plan_chunks(m, 200, "rk4gl", st, jobs=2)
    assert [c.size for c in two.chunks] == [100, 100] and two.jobs == 2


def test_grid_too_large_is_refused():
    m = load_model(MODEL_DEFS / "II.yaml")
    with pytest.raises(InputError, match="more than the 1,000,000"):
        run(m, np.full(2000, 1e-3), np.arange(1.0, 1001.0), "tf")


# ---------------------------------------------------------------------------
# numerics: per-point failures, the rest of the sweep completes
# ---------------------------------------------------------------------------

def _csv_rows(path):
    return list(csv.DictReader(open(path, newline="")))


def test_diverging_point_is_marked_and_the_rest_completes(tmp_path):
    """Explicit RK4 is unstable for a wall time constant far below the step: a real divergence."""
    out = tmp_path / "o"
    res = cli("run", MODEL_DEFS / "IV-1.yaml", "--set", "sigma_c=1", "--set", "eta_c=0", "--points-per-period", "16",
              "--freqs", "1,2", "--amplitudes", "1", "--out", out, "--no-plot")
    assert res.exit_code == 3, res.output
    assert "did not converge" in res.output and "diverged" in res.output
    rows = _csv_rows(out / "stiffness.csv")
    assert [r["converged"] for r in rows] == ["false", "true"]
    assert all(rows[0][c] == "" for c in CSV_COLUMNS[3:7])
    assert all(rows[1][c] != "" for c in CSV_COLUMNS[3:7])
    rec = json.loads((out / "run.json").read_text())
    assert "diverged" in rec["points"][0]["reason"] and "stability limit" in rec["points"][0]["reason"]
    assert rec["n_converged"] == 1 and rec["points"][0]["rk4_amplification"] > 10
    assert "nan" not in (out / "stiffness.csv").read_text().lower()


def test_solver_exception_on_one_row_is_contained(monkeypatch):
    """A solver that raises for one row: that row fails with the exception as reason, the others run."""
    real = rk4gl_solver.solve_rk4gl

    def flaky(asm, prep, freq, amp, settings, progress=None):
        if np.any(np.isclose(freq, 7.0)):
            raise FloatingPointError("synthetic breakdown at 7 Hz")
        return real(asm, prep, freq, amp, settings, progress=progress)

    monkeypatch.setattr(rk4gl_solver, "solve_rk4gl", flaky)
    m = load_model(MODEL_DEFS / "II.yaml")
    r = run(m, [1e-3], [5.0, 6.0, 7.0, 8.0], "rk4gl", RK4GLSettings(points_per_period=32))
    assert r.converged.tolist() == [True, True, False, True]
    assert "synthetic breakdown" in r.diagnostics["reason"][2]
    assert np.isnan(r.K[2]) and np.all(np.isfinite(r.K[[0, 1, 3]]))


def test_non_finite_K_reported_as_converged_is_refused(monkeypatch):
    """Defence in depth: a solver claiming convergence with a NaN K never writes a number."""
    def liar(asm, prep, freq, amp, settings, progress=None):
        B = len(freq)
        K = np.full(B, 1e6 + 0j)
        K[0] = np.nan
        return SteadyState("rk4gl", K, np.ones(B, dtype=bool), np.zeros(B), [""] * B,
                           diagnostics={"periods": np.full(B, 3), "min_pressure_pa": np.full(B, 1e5)})

    monkeypatch.setattr(rk4gl_solver, "solve_rk4gl", liar)
    r = run(load_model(MODEL_DEFS / "II.yaml"), [1e-3], [5.0, 6.0], "rk4gl", RK4GLSettings(points_per_period=32))
    assert r.converged.tolist() == [False, True]
    assert r.diagnostics["reason"][0] == "non-finite stiffness"


# ---------------------------------------------------------------------------
# physically suspect states
# ---------------------------------------------------------------------------

def _fake_result(periods, pmin, conv=True):
    """A solve_rk4gl stand-in: every row converged (or not) after ``periods`` periods, lowest pressure ``pmin``,
    and friction elements whose |sigma v| peaks at 0.5 over the period (diagnosed by the real plugin)."""
    def fake(asm, prep, freq, amp, settings, progress=None):
        B = len(freq)
        res = SteadyState("rk4gl", np.full(B, 1e6 + 1e5j), np.full(B, conv), np.where(conv, 0, Reason.NOT_CONVERGED),
                          [""] * B, diagnostics={"periods": np.full(B, periods), "min_pressure_pa": np.full(B, pmin)})
        els = asm.network.elements
        N = settings.points_per_period
        signals = {}
        for i, e in enumerate(els):
            if e.type_name == "tanh_friction":
                sigma = np.asarray(prep.eparams[i]["sigma"], dtype=float)[:, None]
                v = 0.5 / sigma * np.sin(np.linspace(0, 2 * np.pi, N))[None, :]
                signals[i] = {"v": v}
        apply_diagnoses(res, asm.network, prep.eparams, np.arange(B), signals)
        return res
    return fake


def test_suspect_states_are_warned_per_point_and_summarised(tmp_path, monkeypatch):
    monkeypatch.setattr(rk4gl_solver, "solve_rk4gl", _fake_result(periods=5, pmin=1.0e3))
    out = tmp_path / "o"
    res = cli("run", MODEL_DEFS / "IV-1.yaml", "--freqs", "5,10", "--amplitudes", "2", "--max-periods", "5",
              "--out", out, "--no-plot")
    assert res.exit_code == 0, res.output
    for kind in ("cavitation", "friction never slides", "slow steady state"):
        assert f"2 point(s) {kind}" in res.output, res.output
    rec = json.loads((out / "run.json").read_text())
    w = rec["points"][0]["warnings"]
    assert any("1 kPa" in x and "vapour pressure 2.3 kPa" in x for x in w)
    assert any("'wall1_friction'" in x and "0.5" in x for x in w)
    assert any("last allowed period (5)" in x for x in w)
    assert rec["points"][0]["friction_max_sigma_v"]["wall1_friction"] == pytest.approx(0.5, rel=1e-4)
    assert {x["kind"] for x in rec["warnings"]} == {"cavitation", "friction never slides", "slow steady state"}


def test_no_cavitation_warning_for_gauge_models(monkeypatch):
    monkeypatch.setattr(rk4gl_solver, "solve_rk4gl", _fake_result(periods=3, pmin=-5e4))
    r = run(load_model(MODEL_DEFS / "II.yaml"), [1e-3], [5.0], "rk4gl", RK4GLSettings(points_per_period=32))
    assert r.warning_summary() == []


def test_friction_and_cavitation_from_a_real_run():
    """IV-1: at 0.1 mm and 2 Hz the walls never slide; at 2 mm and 12 Hz they slide and a chamber cavitates."""
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    r = run(m, [1e-4, 2e-3], [2.0, 12.0], "rk4gl", RK4GLSettings(points_per_period=32, tolerance=1e-2))
    s = r.diagnostics["friction_max_sigma_v"]["wall1_friction"]
    assert np.all(np.isfinite(s)) and s[0] < 1 < s[3]
    w = r.diagnostics["warnings"]
    assert any("friction never slides" in x for x in w[0])
    assert not any("friction never slides" in x for x in w[3])
    assert r.diagnostics["min_pressure_pa"][3] < 2.3e3
    assert any(x.startswith("cavitation") for x in w[3]) and not any(x.startswith("cavitation") for x in w[0])


# ---------------------------------------------------------------------------
# outputs: atomic, partial results on Ctrl-C, provenance
# ---------------------------------------------------------------------------

def test_atomic_write_failure_keeps_previous_file(tmp_path, monkeypatch):
    p = tmp_path / "stiffness.csv"
    p.write_text("previous\n")

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(InputError, match="No space left"):
        atomic_write(p, "new\n")
    assert p.read_text() == "previous\n"
    assert [q.name for q in tmp_path.iterdir()] == ["stiffness.csv"]   # no temporary left behind


def _interrupt_on_call(monkeypatch, n_ok):
    """Let ``n_ok`` chunk solves finish, then raise KeyboardInterrupt (as Ctrl-C inside the solver)."""
    real = sweep_execution.solve_chunk
    calls = []

    def chunk(*a, **k):
        calls.append(1)
        if len(calls) > n_ok:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(sweep_execution, "solve_chunk", chunk)
    return calls


def test_interrupt_keeps_previous_output_and_writes_partial(tmp_path, monkeypatch):
    out = tmp_path / "o"
    args = ["run", MODEL_DEFS / "II.yaml", "--method", "rk4gl", "--points-per-period", "32", "--freqs", "2:12:1",
            "--amplitudes", "0.1,1", "--chunk-rows", "5", "--out", out, "--no-plot"]
    first = cli(*args)
    assert first.exit_code == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    _interrupt_on_call(monkeypatch, 2)
    res = cli(*args)
    assert res.exit_code == 130, res.output
    assert "interrupted" in res.output and "stiffness.partial.csv" in res.output
    for name, data in before.items():          # the previous complete results are untouched
        assert (out / name).read_bytes() == data
    rows = _csv_rows(out / "stiffness.partial.csv")
    assert 0 < len(rows) < 22 and len(rows) == 10   # two whole chunks of 5 rows
    for r in rows:
        assert list(r) == list(CSV_COLUMNS) and r["converged"] == "true" and float(r["k_real_n_per_m"]) > 0
    rec = json.loads((out / "run.partial.json").read_text())
    assert rec["complete"] is False and rec["n_points"] == 10 and rec["n_points_requested"] == 22
    assert len(rec["points"]) == 10
    # the partial rows equal the complete run's rows
    full = {(r["amplitude_pp_mm"], r["frequency_hz"]): r for r in _csv_rows(out / "stiffness.csv")}
    for r in rows:
        assert r == full[(r["amplitude_pp_mm"], r["frequency_hz"])]
    # a later complete run removes the partial files
    monkeypatch.undo()
    assert cli(*args).exit_code == 0
    assert not (out / "stiffness.partial.csv").exists() and not (out / "run.partial.json").exists()


def test_interrupt_from_progress_callback_api(monkeypatch):
    """KeyboardInterrupt raised from the progress callback: SweepInterrupted keeping every finished row.

    Three chunks of three rows: whole chunks are kept, and so are the rows
    the interrupted chunk had finished (tests/test_interrupt.py checks the
    values against an uninterrupted run).
    """
    m = load_model(MODEL_DEFS / "II.yaml")
    with pytest.raises(SweepInterrupted) as exc:
        run(m, [1e-3], np.arange(2.0, 14.0), "rk4gl", RK4GLSettings(points_per_period=32),
            progress=interrupt_after(6), chunk_rows=3)
    p = exc.value.partial
    assert not p.complete and 6 <= len(p.done_rows) < 12
    assert np.all(p.converged[p.done_rows]) and not np.any(p.converged[~p.done])
    assert np.all(np.isfinite(p.K[p.done_rows])) and np.all(np.isnan(p.K[~p.done]))


def test_interrupt_before_first_chunk_writes_nothing(tmp_path, monkeypatch):
    out = tmp_path / "o"
    _interrupt_on_call(monkeypatch, 0)
    res = cli("run", MODEL_DEFS / "II.yaml", "--method", "rk4gl", "--points-per-period", "32", "--freqs", "5",
              "--out", out)
    assert res.exit_code == 130 and "before any point" in res.output
    assert not any(out.iterdir())


def test_run_json_records_provenance(tmp_path):
    out = tmp_path / "o"
    res = cli("run", MODEL_DEFS / "IV-1.yaml", "--method", "rk4gl", "--points-per-period", "32", "--freqs", "5",
              "--amplitudes", "1", "--tolerance", "0.01", "--set", "mu_c=6 N", "--out", out, "--no-plot")
    assert res.exit_code == 0, res.output
    rec = json.loads((out / "run.json").read_text())
    import hashlib

    import bushframe
    assert rec["bushframe_version"] == bushframe.__version__
    assert rec["model"]["sha256"] == hashlib.sha256((MODEL_DEFS / "IV-1.yaml").read_bytes()).hexdigest()
    s = rec["solver"]
    assert (s["method"], s["points_per_period"], s["max_periods"], s["tolerance"]) == ("rk4gl", 32, 400, 0.01)
    assert s["jobs"] == 1 and s["chunks"] == 1 and s["memory_estimate_bytes"] > 0
    assert s["vapour_pressure_pa"] == 2300.0
    assert rec["overrides_si"] == {"mu_c": 6.0}
    assert rec["command_settings"]["freqs"] == "5" and rec["complete"] is True
    assert rec["outputs"]["stiffness.csv"] == hashlib.sha256((out / "stiffness.csv").read_bytes()).hexdigest()


#: Tries of a real-signal test before it skips; each retry makes the run slower (finer steps), so the window
#: between the first finished chunk and the end of the run widens.
SIGNAL_TRIES = (32, 64, 128)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_real_sigint_with_worker_processes(tmp_path, record_property):
    """Ctrl-C (SIGINT to the process group) during a --jobs 2 run: exit 130, no traceback, partial kept.

    The signal goes once the first chunk has been written. A run that
    finished before the signal arrived missed the window and is retried at
    finer steps (SIGNAL_TRIES) before the test skips; the ``signal_tries``
    property and the skip message count the tries.
    """
    missed = []
    for points in SIGNAL_TRIES:
        out = tmp_path / f"o{points}"
        cmd = [sys.executable, "-m", "bushframe.cli", "run", str(MODEL_DEFS / "IV-1.yaml"), "--points-per-period",
               str(points), "--freqs", "1:40:1", "--amplitudes", "0.1,2", "--tolerance", "1e-4", "--chunk-rows", "4",
               "--jobs", "2", "--out", str(out), "--no-plot"]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # as in a terminal
        deadline = time.time() + 60
        while time.time() < deadline and not (out / "stiffness.partial.csv").exists() and proc.poll() is None:
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
        if proc.returncode == 0:  # finished before the signal arrived: the window was missed
            missed.append(f"--points-per-period {points}")
            continue
        record_property("signal_tries", len(missed) + 1)
        assert proc.returncode == 130, stderr
        assert "Traceback" not in stderr and "interrupted" in stderr
        rows = _csv_rows(out / "stiffness.partial.csv")
        assert rows and all(len(r) == len(CSV_COLUMNS) and r["converged"] in ("true", "false") for r in rows)
        assert json.loads((out / "run.partial.json").read_text())["complete"] is False
        assert not (out / "stiffness.csv").exists()
        return
    record_property("signal_tries", len(missed))
    pytest.skip(f"the sweep finished before the interrupt in all {len(missed)} tries ({', '.join(missed)})")
