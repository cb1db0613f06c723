"""Every tutorial of the documentation is backed by a script that runs here.

The scripts live in ``examples/tutorials/`` and are included verbatim in the
tutorial pages, so what a reader copies is what CI runs.
"""
from __future__ import annotations

import importlib.metadata as md
import os
import re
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


#: Set by .ci/run for its run after installing the plugin: a missing plugin then fails instead of skipping.
REQUIRE_DAHL = os.environ.get("BUSHFRAME_REQUIRE_DAHL", "") not in ("", "0")


@needs_bash
@needs_cli
def test_tutorial_2_plugin_installed(tmp_path):
    """Tutorial 2 with the plugin installed already (.ci/run installs it, then runs this test with
    BUSHFRAME_REQUIRE_DAHL=1 so that it cannot skip there)."""
    if not _plugin_installed():
        msg = ("bushframe-dahl is not installed: pip install ./examples/plugins/bushframe-dahl "
               "(.ci/run does, then runs this test again); the slow test installs it into a scratch venv")
        if REQUIRE_DAHL:
            pytest.fail(msg + " [BUSHFRAME_REQUIRE_DAHL is set]")
        pytest.skip(msg)
    res = _run("02_plugin.sh", tmp_path, env={"SKIP_INSTALL": "1"})
    assert "dahl_friction" in res.stdout
    assert re.search(r"\b\d+ passed\b", res.stdout) and " failed" not in res.stdout, res.stdout
    base, dahl = _load(tmp_path / "IV-1" / "stiffness.csv"), _load(tmp_path / "IV-1-dahl" / "stiffness.csv")
    assert len(base) == len(dahl) == 6
    # what the tutorial page says: at 2 mm both frictions slide at the Coulomb level and the models agree;
    # at 0.1 mm the Dahl contact partly sticks: stiffer above the track resonance (20 Hz), a sharper
    # loss-angle peak at it (12 Hz)
    b2, d2 = base.at_amplitude(2e-3), dahl.at_amplitude(2e-3)
    np.testing.assert_allclose(np.abs(d2.K), np.abs(b2.K), rtol=1e-2)
    b, d = base.at_amplitude(0.1e-3), dahl.at_amplitude(0.1e-3)
    i12, i20 = (int(np.flatnonzero(b.frequency_hz == f)[0]) for f in (12.0, 20.0))
    assert abs(d.K[i20]) > 1.05 * abs(b.K[i20])
    assert d.loss_angle_deg[i12] > b.loss_angle_deg[i12] + 5.0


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


@needs_bash
@needs_cli
def test_tutorial_3_fit(tmp_path):
    """The fit tutorial; a broken `bushframe fit` fails here (it is not a reason to skip)."""
    helped = subprocess.run(["bushframe", "fit", "--help"], capture_output=True, text=True)
    assert helped.returncode == 0, f"`bushframe fit --help` failed:\n{helped.stdout}\n{helped.stderr}"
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


@pytest.mark.slow
@needs_bash
@needs_cli
def test_tutorial_4_which_physics(tmp_path):
    """The comparison tutorial (QUICK: IV-1 against the linear-track variant, a few minutes on a busy machine)."""
    import csv

    res = _run("04_which_physics.sh", tmp_path, env={"QUICK": "1"}, timeout=1500)
    assert "model IV-2-linear-track is valid" in res.stdout + res.stderr
    full = (tmp_path / "IV-2-linear-track.full.yaml").read_text()
    assert "extends" not in full.split("\n", 2)[2] and "track_laminar" in full
    rows = list(csv.DictReader(open(tmp_path / "compare" / "ranking.csv", newline="")))
    assert [r["model"] for r in rows] == ["IV-2-linear-track", "IV-1"]   # what the page reports
    assert float(rows[0]["cv_rms_percent"]) < float(rows[1]["cv_rms_percent"])
    for r in rows:
        assert (tmp_path / "compare" / r["model"] / "fitted.yaml").is_file()
    assert "cross-validated" in res.stdout


def test_tutorial_pages_include_their_scripts():
    pages = {"dual-track.md": "01_dual_track.sh", "plugin.md": "02_plugin.sh", "fitting.md": "03_fit.sh",
             "which-physics.md": "04_which_physics.sh"}
    for page, script in pages.items():
        text = (ROOT / "docs" / "tutorials" / page).read_text(encoding="utf-8")
        assert f'--8<-- "examples/tutorials/{script}"' in text
        assert (TUT / script).is_file()


def test_tutorial_model_file_is_valid():
    from bushframe.model import load_model

    m = load_model(TUT / "IV-1-dual-track.yaml")
    assert "q[track2_inertance]" in m.assembly().layout.state_names


def _iv1_with_decoupler(tmp_path, R: float):
    from bushframe.model import load_model

    text = (ROOT / "model_defs" / "IV-1.yaml").read_text(encoding="utf-8")
    text = text.replace("excitation:", "  - {name: decoupler, type: resistor, between: [chamber1, chamber2], "
                                       f"R: {R!r}}}\nexcitation:")
    path = tmp_path / f"decoupler-{R:g}.yaml"
    path.write_text(text)
    return load_model(path)


def test_decoupler_orifice_between_the_chambers(tmp_path):
    """A decoupler orifice R between the chambers of IV-1 (in parallel with the track).

    At rest no fluid flows and both chambers stay at p0. Its two limits are
    known in closed form: a shorting orifice (R -> 0) equalises the chamber
    pressures, so the pumping area transmits no force and K is the rubber
    path alone, ``k_r + eta_r s^alpha_r``; a closed one (R -> inf) leaves
    IV-1 unchanged. In between (R = 3e9) HB at a small amplitude agrees with
    the transfer function (the turbulent track is linear there).
    """
    from bushframe.model import load_model
    from bushframe.sweep import run

    m = _iv1_with_decoupler(tmp_path, 3.0e9)
    asm = m.assembly()
    names = asm.layout.unknown_names
    assert "q[decoupler]" in names
    prep = asm.prepare(m.parameters.evaluate(np.array([1e-3])), 1)
    y = dict(zip(names, asm.rest_unknowns(prep)[0]))      # what `bushframe validate` and every time solver do
    # no flow at rest, to rounding (-5e-46 m^3/s seen on an AMD EPYC; a sweep's flows are 1e-6 m^3/s and more)
    assert abs(y["q[decoupler]"]) < 1e-20
    assert y["p[chamber1]"] == pytest.approx(1.213e5, rel=1e-6) and y["p[chamber2]"] == y["p[chamber1]"]
    f = np.array([1.0, 5.0, 12.0, 30.0, 50.0])
    s = 2j * np.pi * f
    K = run(m, [1e-4], f, "tf").K
    rubber = 1.0e6 + 8.0e4 * s ** 0.25
    iv1 = run(load_model(ROOT / "model_defs" / "IV-1.yaml"), [1e-4], f, "tf").K
    np.testing.assert_allclose(run(_iv1_with_decoupler(tmp_path, 1.0e3), [1e-4], f, "tf").K, rubber, rtol=1e-5)
    np.testing.assert_allclose(run(_iv1_with_decoupler(tmp_path, 1.0e18), [1e-4], f, "tf").K, iv1, rtol=1e-8)
    # R = 3e9 is neither limit from 5 Hz on (at 1 Hz both limits are close to the rubber path)
    assert np.all(np.abs(K / iv1 - 1)[1:] > 1e-2) and np.all(np.abs(K / rubber - 1)[1:] > 1e-2)
    hb = run(m, [1e-7], f[1:4], "hb")
    assert hb.converged.all(), hb.diagnostics["reason"]
    np.testing.assert_allclose(hb.K, run(m, [1e-7], f[1:4], "tf").K, rtol=1e-3)
