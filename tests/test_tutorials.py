"""Every tutorial of the documentation is backed by a script that runs here.

The scripts live in ``examples/tutorials/`` and are included verbatim in the
tutorial pages, so what a reader copies is what CI runs.
"""
from __future__ import annotations

import importlib.metadata as md
import os
import shutil
import subprocess
import textwrap
import venv
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TUT = ROOT / "examples" / "tutorials"
PLUGIN = ROOT / "examples" / "plugins" / "bushframe-dahl"

needs_bash = pytest.mark.skipif(shutil.which("bash") is None, reason="the tutorial scripts are bash scripts")
needs_cli = pytest.mark.skipif(shutil.which("bushframe") is None,
                               reason="the bushframe command is not on PATH (pip install -e .)")


def _run(script: str, out: Path, env: dict | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    e = dict(os.environ, OUT=str(out), MPLBACKEND="Agg", **(env or {}))
    res = subprocess.run(["bash", str(TUT / script)], cwd=ROOT, env=e, capture_output=True, text=True,
                         timeout=timeout)
    assert res.returncode == 0, f"{script} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    return res


def _load(path: Path):
    from bushframe.data import load_measured

    return load_measured(path)


@needs_bash
@needs_cli
def test_tutorial_1_dual_track(tmp_path):
    res = _run("01_dual_track.sh", tmp_path)
    assert "q[track2_inertance]" in res.stdout.replace("\n", " ")
    assert "IV-1-dual-track" in res.stdout
    assert (tmp_path / "compare-tf.png").is_file()
    # the physics the page describes: the second track lowers the high-frequency stiffness ...
    base, dual = _load(tmp_path / "IV-1-tf" / "stiffness.csv"), _load(tmp_path / "dual-tf" / "stiffness.csv")
    assert abs(dual.K[-1]) < 0.8 * abs(base.K[-1])
    # ... and damps the first track's resonance at 0.1 mm in the time domain
    base, dual = (_load(tmp_path / "IV-1-rk4gl" / "stiffness.csv"),
                  _load(tmp_path / "IV-1-dual-track-rk4gl" / "stiffness.csv"))
    assert len(base) == len(dual) == 6
    b, d = base.at_amplitude(0.1e-3), dual.at_amplitude(0.1e-3)
    i12 = int(np.flatnonzero(b.frequency_hz == 12.0)[0])
    assert d.loss_angle_deg[i12] < 0.7 * b.loss_angle_deg[i12]


def _plugin_installed() -> bool:
    try:
        md.distribution("bushframe-dahl")
    except md.PackageNotFoundError:
        return False
    return True


@needs_bash
@needs_cli
@pytest.mark.skipif(not _plugin_installed(),
                    reason="bushframe-dahl is not installed: pip install ./examples/plugins/bushframe-dahl "
                           "(CI does); the slow test installs it into a scratch venv")
def test_tutorial_2_plugin_installed(tmp_path):
    res = _run("02_plugin.sh", tmp_path, env={"SKIP_INSTALL": "1"})
    assert "dahl_friction" in res.stdout
    assert "passed" in res.stdout
    assert len(_load(tmp_path / "IV-1-dahl" / "stiffness.csv")) == 6


@pytest.mark.slow
@needs_bash
def test_tutorial_2_plugin_from_a_clean_install(tmp_path):
    """The whole tutorial, pip install included, in a scratch venv (non-editable plugin install)."""
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(system_site_packages=True, with_pip=True).create(env_dir)
    bindir = env_dir / "bin"
    py = bindir / "python"
    # the venv's own `bushframe` (the system one would run the system interpreter)
    shim = bindir / "bushframe"
    shim.write_text(f"#!{py}\nimport sys\nfrom bushframe.cli import main\nsys.exit(main())\n")
    shim.chmod(0o755)
    env = {"PATH": f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}", "VIRTUAL_ENV": str(env_dir),
           "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    res = _run("02_plugin.sh", tmp_path / "out", env=env, timeout=900)
    assert "dahl_friction" in res.stdout
    show = subprocess.run([str(py), "-m", "pip", "show", "-f", "bushframe-dahl"], capture_output=True, text=True)
    assert "Editable project location" not in show.stdout          # a real, non-editable install
    assert str(env_dir) in show.stdout
    # the installed copy is the one bushframe loads
    where = subprocess.run([str(py), "-c", textwrap.dedent("""
        from bushframe.registry import registry
        import bushframe_dahl
        print(registry.info("dahl_friction").distribution, bushframe_dahl.__file__)""")],
        capture_output=True, text=True, cwd=tmp_path)
    assert where.returncode == 0, where.stderr
    assert where.stdout.startswith("bushframe-dahl ") and str(env_dir) in where.stdout


def _fit_available() -> bool:
    if shutil.which("bushframe") is None:
        return False
    res = subprocess.run(["bushframe", "fit", "--help"], capture_output=True, text=True)
    return res.returncode == 0


@needs_bash
@pytest.mark.skipif(not _fit_available(), reason="`bushframe fit --help` does not work: the fit command "
                                                 "(bushframe/cli_fit.py) is not installed")
def test_tutorial_3_fit(tmp_path):
    res = _run("03_fit.sh", tmp_path, env={"NONLINEAR": "1"})   # the nonlinear step too (about 10 s)
    assert "RMS error (eq. 13)" in res.stdout
    import json

    fit = json.loads((tmp_path / "II" / "fit.json").read_text())
    assert set(fit["rms_error"]) == {"0.1mm", "0.5mm", "1mm", "2mm"}
    assert all(eps < 0.1 for eps in fit["rms_error"].values())       # model II fits within 10 %
    assert (tmp_path / "II-0.1mm" / "stiffness.csv").is_file()
    nl = json.loads((tmp_path / "IV-1" / "fit.json").read_text())
    assert nl["success"] and set(nl["rms_error"]) == {"0.1mm", "2mm"}
    assert set(nl["parameters"]) == {"k_r", "eta_c", "mu_c", "xi_R"}
    assert all(p["stderr"] is not None and p["stderr"] > 0 for p in nl["parameters"].values())


def test_tutorial_pages_include_their_scripts():
    pages = {"dual-track.md": "01_dual_track.sh", "plugin.md": "02_plugin.sh", "fitting.md": "03_fit.sh"}
    for page, script in pages.items():
        text = (ROOT / "docs" / "tutorials" / page).read_text(encoding="utf-8")
        assert f'--8<-- "examples/tutorials/{script}"' in text
        assert (TUT / script).is_file()


def test_tutorial_model_file_is_valid():
    from bushframe.model import load_model

    m = load_model(TUT / "IV-1-dual-track.yaml")
    assert "q[track2_inertance]" in m.assembly().layout.state_names


def test_decoupler_orifice_between_the_chambers(tmp_path):
    from bushframe.model import load_model

    text = (ROOT / "model_defs" / "IV-1.yaml").read_text(encoding="utf-8")
    text = text.replace("excitation:", "  - {name: decoupler, type: resistor, between: [chamber1, chamber2], "
                                       "R: 3.0e9}\nexcitation:")
    path = tmp_path / "decoupler.yaml"
    path.write_text(text)
    m = load_model(path)
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.array([1e-3])), 1)
    asm.rest_unknowns(prep)                    # what `bushframe validate` and every time solver do
