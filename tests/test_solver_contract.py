"""The steady-state solver contract: discovery through entry points, one result type, a third-party solver.

The third-party solver lives in ``tests/plugins/bushframe-tinysolver`` (a real
package with a ``pyproject.toml``). The test makes it importable the way an
installed distribution is: a ``*.dist-info`` folder with its entry points on
``sys.path``, so ``importlib.metadata`` finds it as it finds bushframe's own
solvers; no code path knows it is a test.
"""
from __future__ import annotations

import importlib
import importlib.metadata as md
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bushframe.errors import InputError
from bushframe.model import load_model
from bushframe.registry import solvers as solver_registry
from bushframe.solvers import Reason, Solver, SteadyState, get_solver
from bushframe.solvers.base import SolverSettings
from bushframe.sweep import run

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "plugins" / "bushframe-tinysolver"
IV1 = ROOT / "model_defs" / "IV-1.yaml"


def _site_with_tinysolver(site: Path) -> Path:
    """A site folder holding the tiny solver package and its dist-info (as pip would install it)."""
    meta = tomllib.loads((TINY / "pyproject.toml").read_text())["project"]
    dist = site / f"bushframe_tinysolver-{meta['version']}.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {meta['name']}\nVersion: {meta['version']}\n")
    eps = meta["entry-points"]["bushframe.solvers"]
    (dist / "entry_points.txt").write_text("[bushframe.solvers]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()))
    pkg = site / "bushframe_tinysolver"
    pkg.mkdir()
    (pkg / "__init__.py").write_text((TINY / "bushframe_tinysolver" / "__init__.py").read_text())
    return site


@pytest.fixture
def tinysolver(tmp_path, monkeypatch):
    site = _site_with_tinysolver(tmp_path / "site")
    monkeypatch.syspath_prepend(str(site))
    importlib.invalidate_caches()
    solver_registry.refresh()
    yield site
    solver_registry.refresh()


def test_builtin_solvers_are_entry_points():
    names = {ep.name for ep in md.entry_points(group="bushframe.solvers")}
    assert {"tf", "rk4gl", "hb", "reference"} <= names
    for name in ("tf", "rk4gl", "hb", "reference"):
        cls = get_solver(name)
        assert issubclass(cls, Solver) and cls.name == name
        assert issubclass(cls.Settings, SolverSettings)


def test_unknown_method_is_an_input_error_listing_the_solvers():
    with pytest.raises(InputError) as exc:
        get_solver("rk4")
    assert "rk4gl" in exc.value.hint and "did you mean" in exc.value.hint


@pytest.mark.parametrize("method", ["tf", "rk4gl", "hb"])
def test_every_builtin_returns_a_steady_state(method):
    """One result type: K, converged, a reason code per row and typed diagnostics of the declared names."""
    model = load_model(IV1)
    asm = model.assembly()
    amp = np.array([1e-4, 2e-3])
    prep = asm.prepare(model.parameters.evaluate(amp), 2)
    cls = get_solver(method)
    settings = cls.Settings(points_per_period=64) if method == "rk4gl" else None
    res = cls(settings).solve(asm, prep, np.array([5.0, 20.0]), amp)
    assert isinstance(res, SteadyState) and res.method == method
    assert res.K.shape == (2,) and res.converged.all()
    assert np.all(res.reason == Reason.OK) and list(res.message) == ["", ""]
    declared = {d.name for d in cls.diagnostics}
    assert set(res.diagnostics) <= declared
    for spec in cls.diagnostics:
        if spec.name in res.diagnostics:
            v = np.asarray(res.diagnostics[spec.name])
            assert v.shape == (2,) + spec.shape, spec.name


def test_settings_are_validated_with_the_setting_named():
    cls = get_solver("rk4gl")
    with pytest.raises(InputError) as exc:
        cls(cls.Settings(points_per_period=8))
    assert "--points-per-period" in str(exc.value) and "16 <= value" in str(exc.value)
    with pytest.raises(InputError):
        cls.Settings(tolerance=1.5).validate()
    with pytest.raises(InputError) as exc:
        cls.Settings.from_mapping({"points_per_periods": 64})
    assert "did you mean 'points_per_period'" in exc.value.hint


def test_third_party_solver_is_discovered_and_runs(tinysolver):
    assert "scaledtf" in solver_registry.names()
    model = load_model(IV1)
    cls = get_solver("scaledtf")
    ref = run(model, [1e-3], [2.0, 10.0], method="tf")
    res = run(model, [1e-3], [2.0, 10.0], method="scaledtf", settings=cls.Settings(gain=2.0))
    np.testing.assert_allclose(res.K, 2.0 * ref.K, rtol=1e-14)
    assert res.method == "scaledtf" and res.settings["gain"] == 2.0


def test_third_party_solver_in_the_model_file_and_the_docs(tinysolver, tmp_path):
    text = IV1.read_text().replace("solver: {method: rk4gl}", "solver: {method: scaledtf, scaledtf: {gain: 3.0}}")
    path = tmp_path / "IV-1-scaled.yaml"
    path.write_text(text)
    model = load_model(path)
    assert model.default_method() == "scaledtf"
    res = run(model, [1e-3], [5.0])
    ref = run(model, [1e-3], [5.0], method="tf")
    np.testing.assert_allclose(res.K, 3.0 * ref.K, rtol=1e-14)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("gain: 3.0", "gain: 30.0"))
    with pytest.raises(InputError) as exc:
        load_model(bad)
    assert exc.value.line is not None and "gain" in str(exc.value)
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        gen = importlib.import_module("gen_docs")
        page = gen.render_solvers()
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    assert "scaledtf" in page and "factor applied to K(i w)" in page


def test_third_party_solver_on_the_command_line(tinysolver, tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tinysolver), os.environ.get("PYTHONPATH", "")]))
    out = tmp_path / "o"
    proc = subprocess.run([sys.executable, "-m", "bushframe.cli", "run", str(IV1), "--method", "scaledtf",
                           "--amplitudes", "1", "--freqs", "5,10", "--out", str(out), "--no-plot", "-q"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (out / "stiffness.csv").read_text().count("\n") == 3
    listed = subprocess.run([sys.executable, "-m", "bushframe.cli", "solvers"], capture_output=True, text=True,
                            env=env, timeout=120)
    assert listed.returncode == 0 and "scaledtf" in listed.stdout, listed.stderr


def test_solver_setting_on_the_command_line_reads_numbers_like_1e_minus_4(tmp_path):
    """--solver-setting NAME=VALUE: '1e-4' is a number (YAML 1.1 alone would read it as a string)."""
    from typer.testing import CliRunner

    from bushframe.cli import app

    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["run", str(IV1), "--method", "hb", "--solver-setting", "k_tol=1e-4",
                                   "--solver-setting", "continuation=false", "--amplitudes", "1", "--freqs", "5",
                                   "--out", str(out), "--no-plot", "-q"])
    assert res.exit_code == 0, res.output
    import json
    solver = json.loads((out / "run.json").read_text())["solver"]
    assert solver["k_tol"] == 1e-4 and solver["continuation"] is False
    bad = CliRunner().invoke(app, ["run", str(IV1), "--method", "hb", "--solver-setting", "k_tl=1e-4",
                                   "--out", str(out), "--no-plot"])
    assert bad.exit_code == 2 and "did you mean 'k_tol'" in bad.output
