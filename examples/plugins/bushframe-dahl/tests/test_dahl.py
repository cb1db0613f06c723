"""Tests of the Dahl friction element, using bushframe's contract test suite."""
from __future__ import annotations

import importlib.metadata as md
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


@pytest.mark.skipif(not _installed(), reason="bushframe-dahl is not installed (pip install .)")
def test_found_through_the_entry_point():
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


def test_example_model_runs(dahl_registered):
    from bushframe.model import load_model
    from bushframe.solvers.rk4gl import RK4GLSettings
    from bushframe.sweep import run

    model = load_model(MODEL)
    assert "wall1_friction.z" in model.assembly().layout.state_names   # the internal state of the element
    tf = run(model, [0.1e-3], [5.0, 30.0], "tf")
    assert np.all(tf.converged)
    # small-amplitude limit: Dahl = spring sigma0 in parallel with each wall
    assert np.all((np.abs(tf.K) > 5e5) & (np.abs(tf.K) < 5e6))
    td = run(model, [2.0e-3], [5.0], "rk4gl", RK4GLSettings(points_per_period=64))
    assert td.converged.all()
    assert 5e5 < abs(td.K[0]) < 5e6
