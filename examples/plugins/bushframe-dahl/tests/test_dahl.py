"""Tests of the Dahl friction element, using bushframe's contract test suite."""
from __future__ import annotations

import importlib.metadata as md
import os
import re
from pathlib import Path

import numpy as np
import pytest

from bushframe.registry import registry
from bushframe.testing import ElementContractTests, first_harmonic
from bushframe_dahl import DahlFriction

PARAMS = {"sigma0": 1.0e5, "F_c": 4.0}
MODEL = Path(__file__).resolve().parents[1] / "models" / "IV-1-dahl.yaml"


class TestDahlContract(ElementContractTests):
    """Metadata, vectorisation, partials, and time law vs impedance (with RK4 on the state)."""

    element = DahlFriction
    params = PARAMS


def _steady_loop(amplitude_m: float, f_hz: float = 10.0, n: int = 2000, periods: int = 4):
    """Force over the last period of u = X sin(wt), state integrated with RK4."""
    el = DahlFriction("f")
    p = {k: np.array([v]) for k, v in PARAMS.items()}
    w = 2 * np.pi * f_hz
    h = 2 * np.pi / (w * n)
    z = el.rest_state(p)

    def rhs(t, z):
        return el.state_rhs(p, None, amplitude_m * w * np.cos(w * t) * np.ones(1), None, z)

    F, U = [], []
    for k in range(periods * n):
        t = k * h
        if k >= (periods - 1) * n:
            F.append(el.force(p, None, None, None, z)[0])
            U.append(amplitude_m * np.sin(w * t))
        k1 = rhs(t, z)
        k2 = rhs(t + h / 2, z + h / 2 * k1)
        k3 = rhs(t + h / 2, z + h / 2 * k2)
        k4 = rhs(t + h, z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(U), np.array(F)


def test_large_amplitude_is_coulomb_friction():
    """Far beyond the pre-sliding range the force saturates at F_c; loss per cycle -> 4 F_c X."""
    X = 2e-3                                    # 50 times F_c / sigma0
    u, F = _steady_loop(X)
    assert np.max(np.abs(F)) == pytest.approx(PARAMS["F_c"], rel=1e-3)
    K1 = first_harmonic(F) / first_harmonic(u)
    loss = np.pi * X * X * K1.imag              # energy dissipated per cycle
    assert loss == pytest.approx(4 * PARAMS["F_c"] * X, rel=0.03)


def test_rate_independent():
    """The hysteresis loop does not depend on the frequency."""
    u1, F1 = _steady_loop(1e-4, f_hz=2.0)
    u2, F2 = _steady_loop(1e-4, f_hz=40.0)
    np.testing.assert_allclose(F1, F2, rtol=1e-6, atol=1e-9)


def _installed() -> bool:
    try:
        md.distribution("bushframe-dahl")
    except md.PackageNotFoundError:
        return False
    return True


#: Set by bushframe's CI once the plugin is installed: a missing install then fails instead of skipping.
REQUIRE_INSTALLED = os.environ.get("BUSHFRAME_REQUIRE_DAHL", "") not in ("", "0")


def test_found_through_the_entry_point():
    if not _installed():
        if REQUIRE_INSTALLED:
            pytest.fail("bushframe-dahl is not installed but BUSHFRAME_REQUIRE_DAHL is set")
        pytest.skip("bushframe-dahl is not installed (pip install .)")
    registry.refresh()
    assert "dahl_friction" in registry.names()
    assert registry.info("dahl_friction").distribution == "bushframe-dahl"
    assert registry.get("dahl_friction").__name__ == "DahlFriction"


@pytest.fixture
def dahl_registered():
    if "dahl_friction" not in registry.names():
        registry.add(DahlFriction, origin="bushframe-dahl (source tree)")
    yield
    registry.refresh()


def _variant(tmp_path, name: str, replacement: str):
    """The example model with each wall's Dahl friction replaced (``\\1`` is the wall node)."""
    from bushframe.model import load_model

    text, n = re.subn(r"type: dahl_friction, between: \[(wall\d), ground\], sigma0: sigma_c0, F_c: F_c",
                      replacement, MODEL.read_text(encoding="utf-8"))
    assert n == 2
    path = tmp_path / f"{name}.yaml"
    path.write_text(text, encoding="utf-8")
    return load_model(path)


def test_example_model_runs(dahl_registered, tmp_path):
    """The example model in its two limits, against the same network with the friction replaced.

    Small amplitude (the walls move far less than F_c / sigma0 = 40 um): Dahl
    friction is a spring sigma0 in parallel with each wall, so the transfer
    function equals that of the network with a ``spring`` k = sigma_c0 in its
    place, and so does harmonic balance at 0.1 um, to 1e-3 off the track
    resonance, and closer the smaller the amplitude (the ``|v| z / F_c`` term
    is of first order in it). The rubber path alone, or the tanh friction of
    IV-1 in place of Dahl, differ by more than 0.5 % at 5 Hz and 50 % at 30 Hz.
    Large amplitude (2 mm): the contact slides at the Coulomb level F_c, as
    the tanh friction of IV-1 with ``mu = F_c`` does.
    """
    from bushframe.model import load_model
    from bushframe.solvers.rk4gl import RK4GLSettings
    from bushframe.sweep import run

    model = load_model(MODEL)
    assert "wall1_friction.z" in model.assembly().layout.state_names   # the internal state of the element
    spring = _variant(tmp_path, "spring", r"type: spring, between: [\1, ground], k: sigma_c0")
    tanh = _variant(tmp_path, "tanh", r"type: tanh_friction, between: [\1, ground], mu: F_c, sigma: 1000.0")
    f = [5.0, 30.0]
    tf = run(model, [0.1e-3], f, "tf")
    assert np.all(tf.converged)
    K_spring = run(spring, [0.1e-3], f, "tf").K
    np.testing.assert_allclose(tf.K, K_spring, rtol=1e-12)
    err = {}
    for amp in (1e-7, 1e-6):
        hb = run(model, [amp], f, "hb")
        assert hb.converged.all(), hb.diagnostics["reason"]
        err[amp] = np.abs(hb.K / K_spring - 1)
    assert np.all(err[1e-7] < 1e-3), err
    assert np.all(err[1e-7] < err[1e-6] / 3), err
    # what the check tells apart: the rubber path alone, or tanh friction (a damper mu sigma at rest)
    rubber = np.abs(1.0e6 / K_spring - 1)
    other = np.abs(run(tanh, [0.1e-3], f, "tf").K / K_spring - 1)
    assert np.all(rubber > 5e-3) and np.all(other > 5e-3), (rubber, other)
    # sliding: Dahl saturates at F_c and matches the tanh friction with mu = F_c
    settings = RK4GLSettings(points_per_period=64)
    td = run(model, [2.0e-3], [5.0], "rk4gl", settings)
    assert td.converged.all()
    np.testing.assert_allclose(td.K, run(tanh, [2.0e-3], [5.0], "rk4gl", settings).K, rtol=1e-2)
