"""Physical and mathematical properties of the built-in elements that the contract suite cannot know.

Written for the surviving mutants of ``scripts/mutation_test.py plugins/``: every test states a
property of the physics (an admissible range, a limit, an identity of the cubic volume law) and
checks it against an independent evaluation, never against the line a mutant changed.
"""
from __future__ import annotations

import textwrap
from fractions import Fraction

import numpy as np
import pytest

from bushframe.errors import BushframeError
from bushframe.model import load_model
from bushframe.registry import registry
from bushframe_plugins.cubic_spring import cubic_compliance, cubic_volume, monotonicity_problem

CUBIC = dict(beta_C0=6.1046e-6, beta_C1=3.45218e-11, beta_C2=-2.2278e-17, beta_C3=2.0e-23)
WALL = dict(A_c=3.0e-3, V_c0=1.0e-5, **CUBIC)
P0 = 1.213e5


def arr(d, n=1):
    return {k: np.full(n, float(v)) for k, v in d.items()}


# ---------------------------------------------------------------------------
# admissible ranges: what physics forbids is refused when a model is loaded
# ---------------------------------------------------------------------------

#: (element type, its other parameters, parameter, values physics forbids, values physics allows).
RANGES = [
    ("spring", {}, "k", [-1.0], [0.0, 1e6]),                       # a missing spring is k = 0
    ("fractional_damper", {"eta": 1e4}, "alpha", [0.0, -0.2, 1.01], [1e-3, 0.5, 1.0]),
    ("fractional_damper", {"alpha": 0.3}, "eta", [-1.0], [0.0]),
    ("tanh_friction", {"sigma": 1e3}, "mu", [-1.0], [0.0]),
    ("tanh_friction", {"mu": 4.0}, "sigma", [0.0, -1.0], [1e-3]),  # tanh(sigma v)/sigma: sigma > 0
    ("inertance", {}, "I", [0.0, -1.0], [0.5, 1e3]),               # dq/dt = dp / I
    ("resistor", {}, "R", [-1.0], [0.0]),                          # R = 0: a short, still passive
    ("turbulent_resistor", {"beta": 1.52e11}, "xi", [0.0, -1.0], [1e-3]),
    ("turbulent_resistor", {"xi": 2.0}, "beta", [-1.0], [0.0]),
    ("turbulent_resistor", {"xi": 2.0, "beta": 1.52e11}, "n", [-0.5], [0.0, 0.75]),
    ("compliance", {}, "C", [0.0, -1e-12], [1e-15]),               # d(dp)/dt = q / C
    ("cubic_compliance", {k: CUBIC[k] for k in ("beta_C1", "beta_C2", "beta_C3")}, "p0", [-1.0], [0.0, P0]),
    ("cubic_compliance", {"beta_C2": 0.0, "beta_C3": 2e-23, "p0": P0}, "beta_C1", [0.0, -1e-12], [3e-11]),
    ("cubic_compliance", {"beta_C1": 3e-11, "beta_C2": 0.0, "p0": P0}, "beta_C3", [0.0, -1e-23], [2e-23]),
    ("cubic_compliance_spring", {k: v for k, v in WALL.items() if k != "A_c"}, "A_c", [0.0, -1e-3], [3e-3]),
    ("cubic_compliance_spring", {k: v for k, v in WALL.items() if k != "V_c0"}, "V_c0", [0.0, -1e-5], [1e-5]),
    ("cubic_compliance_spring", dict(WALL, beta_C2=0.0, beta_C3=2e-23) | {"beta_C1": None}, "beta_C1",
     [0.0, -1e-12], [3e-11]),
    ("cubic_compliance_spring", dict(WALL, beta_C2=0.0, beta_C1=3e-11) | {"beta_C3": None}, "beta_C3",
     [0.0, -1e-23], [2e-23]),
    ("pumping_area", {}, "A", [0.0, -1e-3], [3e-3]),               # Q = A v, F = A dp
]


def _one_element_model(tmp_path, etype: str, params: dict):
    """A model file with the element alone, in a network that assembles for its role."""
    role = registry.get(etype).role
    values = ", ".join(f"{k}: {v!r}" for k, v in params.items() if v is not None)
    if role == "mechanical":
        net = f"  - {{name: e, type: {etype}, between: [sleeve, ground], {values}}}\n"
        extra = "  - {name: d, type: fractional_damper, between: [sleeve, ground], eta: 1.0, alpha: 1.0}\n"
    elif role == "transformer":
        net = f"  - {{name: e, type: {etype}, mechanical: [sleeve, ground], hydraulic: [c, ground], {values}}}\n"
        extra = "  - {name: r, type: resistor, between: [c, ground], R: 1.0e9}\n"
    else:   # a chamber c driven through a pumping area; a resistance to ground fixes p_c unless a compliance does
        net = f"  - {{name: e, type: {etype}, between: [c, ground], {values}}}\n"
        if role != "compliance":
            net += "  - {name: r, type: resistor, between: [c, ground], R: 1.0e9}\n"
        extra = "  - {name: a, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [c, ground], A: 3.0e-3}\n"
    datum = "absolute" if etype == "cubic_compliance" else "gauge"
    path = tmp_path / f"{etype}.yaml"
    path.write_text(f"bushframe: 1\nname: one\npressure_datum: {datum}\nnetwork:\n{net}{extra}"
                    "excitation: {node: sleeve}\n")
    return path


@pytest.mark.parametrize("etype, others, name, forbidden, allowed", RANGES,
                         ids=[f"{t}.{n}" for t, _, n, _, _ in RANGES])
def test_physically_inadmissible_parameters_are_refused(tmp_path, etype, others, name, forbidden, allowed):
    for value in allowed:
        load_model(_one_element_model(tmp_path, etype, others | {name: value}))
    for value in forbidden:
        with pytest.raises(BushframeError, match=name):
            load_model(_one_element_model(tmp_path, etype, others | {name: value}))


def test_turbulent_exponent_defaults_to_the_papers_075():
    spec = registry.get("turbulent_resistor").spec("n")
    el = registry.get("turbulent_resistor")("t")
    q = np.array([1e-4])
    p = arr({"xi": 2.0, "beta": 1.52e11, "n": spec.default})
    # eq. (14): R_i(q) = xi beta |q|^0.75
    assert el.pressure_drop(p, q)[0] == pytest.approx(2.0 * 1.52e11 * 1e-4 ** 1.75, rel=1e-12)


# ---------------------------------------------------------------------------
# rest states
# ---------------------------------------------------------------------------

def test_linear_compliance_rests_at_its_p0(tmp_path):
    """A chamber whose linear compliance is preloaded to p0 rests at p0 (absolute datum)."""
    path = tmp_path / "preloaded.yaml"
    path.write_text(textwrap.dedent("""\
        bushframe: 1
        name: preloaded
        pressure_datum: absolute
        network:
          - {name: k, type: spring, between: [sleeve, ground], k: 1.0e6}
          - {name: a, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [c, ground], A: 3.0e-3}
          - {name: c, type: compliance, between: [c, ground], C: 3.0e-11, p0: 1.5e5}
        excitation: {node: sleeve}
        """))
    m = load_model(path)
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.array([1e-3, 2e-3])), 2)
    z = asm.rest_state(prep)
    names = asm.layout.state_names
    np.testing.assert_array_equal(z[:, names.index("dp[c]")], [1.5e5, 1.5e5])
    el = registry.get("compliance")("c")
    assert el.rest_pressure(arr({"C": 3e-11, "p0": 1.5e5}, 3)).tolist() == [1.5e5] * 3


# ---------------------------------------------------------------------------
# the cubic volume law (eq. 15-19)
# ---------------------------------------------------------------------------

def test_cubic_volume_is_the_papers_polynomial_and_its_derivative_the_compliance():
    p = np.array([0.0, 2e4, P0, 5e5, 1e6])
    b = CUBIC
    V = cubic_volume(p, b["beta_C0"], b["beta_C1"], b["beta_C2"], b["beta_C3"])
    np.testing.assert_allclose(V, np.polyval([b["beta_C3"], b["beta_C2"], b["beta_C1"], b["beta_C0"]], p),
                               rtol=1e-14)
    assert cubic_volume(P0, b["beta_C0"], b["beta_C1"], b["beta_C2"], b["beta_C3"]) == pytest.approx(1.0e-5,
                                                                                                    rel=1e-4)
    h = 1.0
    dV = (cubic_volume(p + h, *(b[k] for k in ("beta_C0", "beta_C1", "beta_C2", "beta_C3")))
          - cubic_volume(p - h, *(b[k] for k in ("beta_C0", "beta_C1", "beta_C2", "beta_C3")))) / (2 * h)
    np.testing.assert_allclose(cubic_compliance(p, b["beta_C1"], b["beta_C2"], b["beta_C3"]), dV, rtol=1e-8)


@pytest.mark.parametrize("b1, b2, b3", [
    (1.0, 0.0, 1.0), (1.0, 1.58, 1.0), (1.0, -1.7, 1.0),  # 3 b1 b3 > b2^2: C(p) > 0 everywhere
    (1.0, 3.0, 3.0),                                        # b2^2 = 3 b1 b3 exactly: C vanishes at one p
    (1.0, 1.8, 1.0), (1.0, -1.8, 1.0), (1.0, 2.9, 1.0),   # 3 b1 b3 < b2^2: C(p) < 0 on an interval
    (2.0, 4.4, 1.5), (1.0, 3.2, 1.0),
    (1.0, 0.0, 0.0), (1.0, 0.0, -1.0), (1.0, 1.0, -1e-9),  # b3 <= 0: C(p) -> -inf (or V quadratic)
    (-1.0, 0.0, -1.0),                                      # C(p) = -3 p^2 - 1 < 0 everywhere, 3 b1 b3 > 0
])
def test_monotonicity_check_agrees_with_the_roots_of_the_compliance(b1, b2, b3):
    """V_c is strictly increasing with a positive compliance everywhere exactly when C(p) = 3 b3 p^2 +
    2 b2 p + b1 opens upwards and is positive at its vertex p = -b2 / (3 b3) (evaluated exactly)."""
    B1, B2, B3 = (Fraction(x) for x in (b1, b2, b3))
    positive_everywhere = B3 > 0 and (3 * B3 * (-B2 / (3 * B3)) + 2 * B2) * (-B2 / (3 * B3)) + B1 > 0
    msg = monotonicity_problem(b1, b2, b3)
    assert (msg is None) == positive_everywhere, msg


def test_cubic_spring_solves_the_volume_law_over_the_working_range():
    """V_c(F/A_c) = V_c0 + A_c u (eq. 16) from 0.1 to 10 bar, where the Cardano root changes branch."""
    el = registry.get("cubic_compliance_spring")("wall")
    b = CUBIC
    p_true = np.geomspace(1e4, 1e6, 400)
    u = (np.polyval([b["beta_C3"], b["beta_C2"], b["beta_C1"], b["beta_C0"]], p_true) - WALL["V_c0"]) / WALL["A_c"]
    F = el.force(arr(WALL, u.size), u, None, None, None)
    np.testing.assert_allclose(F / WALL["A_c"], p_true, rtol=1e-11)


# ---------------------------------------------------------------------------
# the static limit s -> 0
# ---------------------------------------------------------------------------

STATIC = [
    ("spring", {"k": 1e6}, 1e6),
    ("cubic_compliance_spring", WALL, 3.0e5),      # A_c^2 / C(p0), theory page
    ("fractional_damper", {"eta": 8e4, "alpha": 0.25}, 0.0),
    ("fractional_damper", {"eta": 2e3, "alpha": 1.0}, 0.0),
    ("tanh_friction", {"mu": 4.0, "sigma": 1e3}, 0.0),
    ("resistor", {"R": 6e8}, 6e8),
    ("turbulent_resistor", {"xi": 2.0, "beta": 1.52e11, "n": 0.75}, 0.0),
    ("inertance", {"I": 1.2e7}, 0.0),
]


@pytest.mark.parametrize("etype, params, value", STATIC, ids=[f"{t}-{i}" for i, (t, _, _) in enumerate(STATIC)])
def test_impedance_at_zero_frequency_is_the_static_law(etype, params, value):
    """At s = 0 a spring's impedance is its tangent stiffness, a resistance its slope at q = 0, a damper,
    friction or inertance transmits nothing: finite everywhere (the static stiffness K(0) of a model)."""
    Z = registry.get(etype)("e").impedance(arr(params, 2), np.zeros(2, dtype=complex))
    assert np.all(np.isfinite(Z))
    np.testing.assert_allclose(Z, value, rtol=1e-3, atol=0)


# ---------------------------------------------------------------------------
# linear laws have operating-point independent derivatives
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("alpha", [0.25, 1.0])
def test_fractional_damper_derivatives_do_not_depend_on_the_motion(alpha):
    """F = eta D^alpha u is linear: (dF/du, dF/dv, dF/dd) = (0, 0, eta) for alpha < 1 and (0, eta, 0) at
    alpha = 1 exactly, at rest and at any velocity."""
    el = registry.get("fractional_damper")("d")
    p = arr({"eta": 8e4, "alpha": alpha}, 4)
    v = np.array([0.0, 1e-3, -2.0, 1e3])
    fu, fv, fd = (np.broadcast_to(x, (4,)) for x in el.partials(p, 0 * v, v, 3 * v, None))
    viscous = alpha == 1.0
    assert np.all(fu == 0)
    np.testing.assert_array_equal(fv, np.full(4, 8e4 if viscous else 0.0))
    np.testing.assert_array_equal(fd, np.full(4, 0.0 if viscous else 8e4))


# ---------------------------------------------------------------------------
# the friction element's diagnosis
# ---------------------------------------------------------------------------

def test_friction_diagnosis_is_the_largest_sigma_v_and_warns_below_sliding():
    """For v = V cos(wt) the largest |sigma v| of the period is sigma V; the friction slides (tanh leaves
    its linear range) only where it reaches 1, so exactly the rows below 1 are warned; mu = 0 is no friction:
    no value, no warning."""
    el = registry.get("tanh_friction")("wall_friction")
    sigma = 1000.0
    V = np.array([0.5, 0.99, 1.01, 5.0, 2.0]) / sigma          # sigma V = 0.5, 0.99, 1.01, 5, 2
    mu = np.array([4.0, 4.0, 0.5, 4.0, 0.0])                    # a weak friction (0.5 N) is friction too
    t = np.arange(64) / 64
    v = V[:, None] * np.cos(2 * np.pi * t)[None, :]
    found = el.diagnose({"mu": mu, "sigma": np.full(5, sigma)}, {"u": 0 * v, "v": v, "F": 0 * v})
    sv = found.values["friction_max_sigma_v"]
    np.testing.assert_allclose(sv[:4], sigma * V[:4], rtol=1e-12)
    assert np.isnan(sv[4])
    warned = [bool(w) for w in found.warnings]
    assert warned == [True, True, False, False, False]
    assert all(w.startswith("friction never slides: element 'wall_friction'") for w in found.warnings[:2])


LINEAR_SLOPES = [
    # (type, params, method, arguments at an operating point x, slope(s) expected whatever x)
    ("spring", {"k": 1e6}, "partials", lambda x: (x, x, None, None), (1e6, 0.0)),
    ("resistor", {"R": 6e8}, "dpressure_drop", lambda x: (x,), (6e8,)),
    ("inertance", {"I": 1.2e7}, "flow_partials", lambda x: (1e5 * x, x), (1 / 1.2e7, 0.0)),
    ("compliance", {"C": 3e-11, "p0": 0.0}, "compliance", lambda x: (1e5 * x,), (3e-11,)),
]


@pytest.mark.parametrize("etype, params, method, args, slopes", LINEAR_SLOPES, ids=[r[0] for r in LINEAR_SLOPES])
def test_linear_laws_have_the_same_slope_at_every_operating_point(etype, params, method, args, slopes):
    """A linear element's derivative (its stiffness, resistance, 1/I, compliance) is a constant: exactly the
    same at rest and far from it."""
    el = registry.get(etype)("e")
    x = np.array([0.0, 1e-6, -3e-3, 2.0, -50.0])
    out = getattr(el, method)(arr(params, 5), *args(x))
    out = out if isinstance(out, tuple) else (out,)
    for got, want in zip(out, slopes):
        np.testing.assert_array_equal(np.broadcast_to(got, (5,)), np.full(5, want))
