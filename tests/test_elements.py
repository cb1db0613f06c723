"""Element laws against independent formulas: cubic spring (eq. 15-19), friction, turbulence."""
from __future__ import annotations

import numpy as np
import pytest

from bushframe.registry import registry

BASE = dict(A_c=3.0e-3, V_c0=1.0e-5, beta_C0=6.1046e-6, beta_C1=3.45218e-11, beta_C2=-2.2278e-17,
            beta_C3=2.0e-23)
P0 = 1.213e5


def arr(d, n=1):
    return {k: np.full(n, v) for k, v in d.items()}


def volume(p, b):
    return b["beta_C3"] * p**3 + b["beta_C2"] * p**2 + b["beta_C1"] * p + b["beta_C0"]


def eq17_force(y, b):
    """Paper eq. (17a-g) transcribed literally (G0..G5), as an independent check."""
    Ac, b0, b1, b2, b3, V0 = b["A_c"], b["beta_C0"], b["beta_C1"], b["beta_C2"], b["beta_C3"], b["V_c0"]
    G0 = (b0 - V0) * Ac**3 / (2 * b3)
    G1 = b1 * Ac**2 / (3 * b3)
    G2 = b2 * Ac / (3 * b3)
    G3 = b1 * b2 * Ac**3 / (6 * b3**2)
    G4 = G0 + G2**3 - G3 - Ac**4 / (2 * b3) * y
    G5 = np.cbrt(np.sqrt(G4**2 + (G1 - G2**2) ** 3) - G4)
    return G5 - (G1 - G2**2) / G5 - G2


@pytest.fixture
def spring():
    return registry.get("cubic_compliance_spring")("wall")


def test_cubic_spring_volume_identity_eq19(spring):
    y = np.linspace(-2e-3, 2e-3, 2001)
    p = arr(BASE, y.size)
    F = spring.force(p, y, None, None, None)
    resid = volume(F / BASE["A_c"], BASE) - BASE["V_c0"] - BASE["A_c"] * y
    assert np.max(np.abs(resid)) < 1e-12 * BASE["V_c0"]


def test_cubic_spring_equals_papers_cardano_root(spring):
    y = np.linspace(-1e-3, 1e-3, 201)
    F = spring.force(arr(BASE, y.size), y, None, None, None)
    F17 = eq17_force(y, BASE)
    assert np.max(np.abs(F / F17 - 1)) < 1e-9


def test_cubic_spring_rest_force_is_Ac_p0_without_singularity(spring):
    F0 = spring.force(arr(BASE), np.zeros(1), None, None, None)
    assert F0[0] == pytest.approx(BASE["A_c"] * P0, rel=1e-4)
    # k_c(y) y is continuous through y = 0 (no 0/0): values just beside 0 approach F(0)
    Fe = spring.force(arr(BASE, 2), np.array([-1e-15, 1e-15]), None, None, None)
    assert np.all(np.isfinite(Fe)) and np.allclose(Fe, F0[0], rtol=1e-9)


def test_cubic_spring_tangent_stiffness(spring):
    p = arr(BASE)
    ku, kv, kd = spring.partials(p, np.zeros(1), None, None, None)
    C0 = 3 * BASE["beta_C3"] * P0**2 + 2 * BASE["beta_C2"] * P0 + BASE["beta_C1"]
    assert ku[0] == pytest.approx(BASE["A_c"] ** 2 / C0, rel=1e-4)
    assert ku[0] == pytest.approx(3.0e5, rel=1e-3)  # conventions: same as the linear k_c
    y = np.array([-8e-4, 3e-4, 1.5e-3])
    h = 1e-9
    fd = (spring.force(arr(BASE, 3), y + h, None, None, None) - spring.force(arr(BASE, 3), y - h, None, None, None)) / (2 * h)
    assert np.allclose(spring.partials(arr(BASE, 3), y, None, None, None)[0], fd, rtol=1e-6)


def test_cubic_spring_monotonicity_check(spring):
    bad = dict(BASE, beta_C2=-2 * np.sqrt(3 * BASE["beta_C1"] * BASE["beta_C3"]))
    msgs = spring.check(arr(bad))
    assert msgs and "3*beta_C1*beta_C3" in msgs[0]
    assert spring.check(arr(BASE)) == []


def test_cubic_compliance_matches_volume_derivative():
    el = registry.get("cubic_compliance")("c")
    p = arr({k: BASE[k] for k in ("beta_C1", "beta_C2", "beta_C3")} | {"p0": P0}, 4)
    pr = np.array([2e4, 1e5, 1.213e5, 3e5])
    h = 1.0
    dV = (volume(pr + h, BASE) - volume(pr - h, BASE)) / (2 * h)
    assert np.allclose(el.compliance(p, pr), dV, rtol=1e-9)
    assert el.compliance(p, np.array([P0]))[0] == pytest.approx(3.0e-11, rel=1e-4)


def test_friction_law_and_partials():
    el = registry.get("tanh_friction")("f")
    p = arr({"mu": 4.0, "sigma": 1000.0}, 5)
    v = np.array([-1e-2, -1e-4, 0.0, 2e-4, 5e-2])
    assert np.allclose(el.force(p, 0 * v, v, None, None), 4.0 * np.tanh(1000 * v))
    fv = el.partials(p, 0 * v, v, None, None)[1]
    h = 1e-8
    assert np.allclose(fv, (el.force(p, 0, v + h, None, None) - el.force(p, 0, v - h, None, None)) / (2 * h), rtol=1e-5, atol=1e-2)


def test_turbulent_resistor_eq14():
    el = registry.get("turbulent_resistor")("r")
    p = arr({"xi": 2.0, "beta": 1.52e11, "n": 0.75}, 3)
    q = np.array([-3e-4, 0.0, 1e-4])
    assert np.allclose(el.pressure_drop(p, q), 2.0 * 1.52e11 * np.abs(q) ** 0.75 * q)
    assert el.impedance(arr({"xi": 2.0, "beta": 1.52e11, "n": 0.75}), 1j)[0] == 0


def test_fractional_damper_is_viscous_at_alpha_one():
    el = registry.get("fractional_damper")("d")
    p = arr({"eta": 2e3, "alpha": 1.0}, 2)
    v = np.array([0.01, -0.02])
    assert np.allclose(el.force(p, 0 * v, v, np.array([9.0, 9.0]), None), 2e3 * v)
    s = np.array([3j, 10 + 2j])
    assert np.allclose(el.impedance(p, s), 2e3 * s)
    p2 = arr({"eta": 8e4, "alpha": 0.25}, 2)
    assert np.allclose(el.impedance(p2, s), 8e4 * s**0.25)


def test_unknown_element_lists_known_types():
    with pytest.raises(KeyError) as exc:
        registry.get("no_such_element")
    assert "cubic_compliance_spring" in str(exc.value) and "tanh_friction" in str(exc.value)


def test_builtins_come_from_the_entry_point_group():
    import importlib.metadata as md

    eps = {ep.name: ep.value for ep in md.entry_points(group="bushframe.elements")}
    for name in ("spring", "cubic_compliance_spring", "fractional_damper", "tanh_friction", "turbulent_resistor",
                 "inertance", "resistor", "compliance", "cubic_compliance", "pumping_area"):
        assert name in eps and eps[name].startswith("bushframe_plugins.")
        assert registry.info(name).distribution == "bushframe"
