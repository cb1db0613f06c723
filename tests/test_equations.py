"""The time-domain equations of an assembled network (bushframe.assembler.equations).

Written for the surviving mutants of ``scripts/mutation_test.py bushframe/assembler/equations.py``;
each test checks a mathematical or physical property against something independent:

* the exact Jacobian of the residual against its central differences, the Newton solution against the
  residual it zeroes, and :meth:`Assembly.solve` + :meth:`Assembly.derivatives` against the
  block-triangular :class:`~bushframe.assembler.Stepper` (a second implementation), for every shipped
  model and a port-reversed variant at random instants;
* reversing the ports of odd elements changes nothing (symmetry of the conventions);
* small networks with closed forms: a spring and a damper alone, a Kelvin chain (a massless node fixed
  by a damper), a Maxwell element with an internal state between two moving nodes;
* the structural and numerical refusals name what is wrong.
"""
from __future__ import annotations

import re
import textwrap

import numpy as np
import pytest

from bushframe.element import MechanicalElement, ParamSpec, ResistanceElement
from bushframe.errors import BushframeError
from bushframe.model import Model, load_model
from bushframe.registry import registry
from bushframe.schema import network_from_data
from bushframe.yamlio import load_yaml

from conftest import EXAMPLES, MODEL_DEFS, MODEL_NAMES


def _model_text(text: str, name: str = "m.yaml") -> Model:
    data, loc = load_yaml(name, text=text)
    return Model(network_from_data(data, loc), name)


def _reversed_iv1() -> Model:
    """IV-1 with every odd mechanical element and every wall area written port-reversed.

    A linear spring, a fractional damper and tanh friction are odd in (u, v, d): between [ground, w] they
    act on w exactly as between [w, ground]; a pumping area reversed in both ports is the same coupling.
    The cubic wall spring (rest preload, not odd) keeps its ports.
    """
    text = (MODEL_DEFS / "IV-1.yaml").read_text(encoding="utf-8")
    for kind in ("spring", "fractional_damper", "tanh_friction"):
        text = re.sub(rf"(type: {kind}, between: )\[(\w+), ground\]", r"\1[ground, \2]", text)
    text = re.sub(r"(type: pumping_area, mechanical: )\[(wall\d), ground\], hydraulic: \[ground, (chamber\d)\]",
                  r"\1[ground, \2], hydraulic: [\3, ground]", text)
    assert text.count("[ground, wall") == 6 and "between: [ground, sleeve]" in text
    return _model_text(text, "IV-1-reversed.yaml")


def _models():
    out = [(n, load_model(MODEL_DEFS / f"{n}.yaml")) for n in MODEL_NAMES]
    out.append(("IV-1-reversed", _reversed_iv1()))
    dual = EXAMPLES / "tutorials" / "IV-1-dual-track.yaml"    # two inertances; a file of the clone only
    if dual.is_file():
        out.append(("IV-1-dual-track", load_model(dual)))
    return out


MODELS = _models()


def _instant(asm, prep, rng, scale=1.0):
    """A random instant near rest: states, excitation, fractional derivatives."""
    B, lay = prep.B, asm.layout
    z = asm.rest_state(prep) + scale * rng.normal(size=(B, lay.n_states)) * _state_scale(lay)
    x = scale * 1e-4 * rng.normal(size=B)
    xdot = scale * 2e-2 * rng.normal(size=B)
    d = {i: scale * 1e-3 * rng.normal(size=B) for i in lay.frac}
    return z, x, xdot, d


def _state_scale(lay):
    """Typical magnitude of each state: displacements 1e-4 m, flows 1e-6 m^3/s, pressures 1e3 Pa."""
    s = np.ones(lay.n_states)
    s[lay.z_displacement] = 1e-4
    s[lay.z_ine_flow] = 1e-6
    s[lay.z_com_pressure] = 1e3
    return s


@pytest.mark.parametrize("name, model", MODELS, ids=[n for n, _ in MODELS])
def test_jacobian_is_the_derivative_of_the_residual(name, model):
    asm = model.assembly()
    B = 3
    prep = asm.prepare(model.parameters.evaluate(np.array([1e-4, 1e-3, 2e-3])), B)
    rng = np.random.default_rng(7)
    z, x, xdot, d = _instant(asm, prep, rng, scale=0.1)    # friction |sigma v| ~ 1: curved, not saturated
    inst = asm.frozen(prep, z, x, xdot, d)
    y, ok, _ = asm.solve(prep, z, x, xdot, d, np.zeros((B, asm.layout.m)))
    y = y * (1 + 0.1 * rng.normal(size=y.shape))        # off the solution: the nonlinear terms matter
    _, J, _, _ = asm.evaluate(prep, inst, y)
    for c in range(asm.layout.m):
        # two steps: 1e-4 is accurate where the law is curved (friction), 1e-2 where rounding of the absolute
        # pressures swamps a small term (turbulent |q|^0.75 q at tiny q); a wrong Jacobian matches neither
        err = None
        for rel in (1e-4, 1e-2):
            h = rel * (np.abs(y[:, c]) + 1e-6 * np.max(np.abs(y[:, c])) + 1e-15)
            yp, ym = y.copy(), y.copy()
            yp[:, c] += h
            ym[:, c] -= h
            rp, rm = asm.evaluate(prep, inst, yp, jac=False)[0], asm.evaluate(prep, inst, ym, jac=False)[0]
            fd = (rp - rm) / (2 * h[:, None])
            scale = np.max(np.abs(fd), axis=1, keepdims=True) + np.max(np.abs(J[:, :, c]), axis=1, keepdims=True)
            e = np.abs(J[:, :, c] - fd) / (1e-5 * np.abs(fd) + 1e-7 * np.max(scale) + 1e-300)
            err = e if err is None else np.minimum(err, e)
        assert np.all(err <= 1), f"{name}: column {asm.layout.unknown_names[c]}: {J[:, :, c]} vs {fd}"


@pytest.mark.parametrize("name, model", MODELS, ids=[n for n, _ in MODELS])
def test_newton_solution_zeroes_the_residual_and_equals_the_block_solve(name, model):
    """Assembly.solve + derivatives (Newton on the full system) against the Stepper (block-triangular,
    a second implementation), and the residual at the solution."""
    asm = model.assembly()
    B = 4
    prep = asm.prepare(model.parameters.evaluate(np.array([1e-4, 5e-4, 1e-3, 2e-3])), B)
    rng = np.random.default_rng(11)
    z, x, xdot, d = _instant(asm, prep, rng)
    y, ok, (F, Rm) = asm.solve(prep, z, x, xdot, d, np.zeros((B, asm.layout.m)), tol=1e-12, forces=True)
    assert ok.all()
    r, J, _, _ = asm.evaluate(prep, asm.frozen(prep, z, x, xdot, d), y)
    # residual small against the size of its terms (J y)
    assert np.all(np.abs(r) <= 1e-9 * (np.abs(J) @ np.abs(y)[..., None])[..., 0] + 1e-300)
    dz = asm.derivatives(prep, z, y, x, xdot, d)
    st = asm.stepper(prep)
    dmat = np.array([d[i] for i in asm.layout.frac]).reshape(len(asm.layout.frac), B)
    ys, oks, dzs, (FT, _, _) = st.stage(z.T.copy(), x, xdot, st.displacements(z.T, x), dmat,
                                        np.zeros((asm.layout.m, B)), forces=True)
    assert oks.all()
    np.testing.assert_allclose(ys.T, y, rtol=1e-6, atol=1e-9 * np.max(np.abs(y)))
    np.testing.assert_allclose(dzs.T, dz, rtol=1e-6, atol=1e-9 * np.max(np.abs(dz)))
    np.testing.assert_allclose(FT, Rm[:, 1], rtol=1e-6, atol=1e-9 * np.max(np.abs(FT)))


def test_reversed_ports_change_nothing_in_the_time_domain():
    a, b = load_model(MODEL_DEFS / "IV-1.yaml"), _reversed_iv1()
    asm_a, asm_b = a.assembly(), b.assembly()
    assert asm_a.layout.state_names == asm_b.layout.state_names
    B = 3
    pa = asm_a.prepare(a.parameters.evaluate(np.full(B, 1e-3)), B)
    pb = asm_b.prepare(b.parameters.evaluate(np.full(B, 1e-3)), B)
    z, x, xdot, d = _instant(asm_a, pa, np.random.default_rng(3), scale=3.0)
    ya, _, (_, Ra) = asm_a.solve(pa, z, x, xdot, d, np.zeros((B, asm_a.layout.m)), tol=1e-12, forces=True)
    # every fractional damper is reversed: D^alpha of u_ground - u_node is minus that of u_node - u_ground
    assert all(asm_b.network.elements[i].ports["between"][0] == "ground" for i in d)
    db = {i: -d[i] for i in d}
    yb, _, (_, Rb) = asm_b.solve(pb, z, x, xdot, db, np.zeros((B, asm_b.layout.m)), tol=1e-12, forces=True)
    np.testing.assert_allclose(yb, ya, rtol=1e-9, atol=1e-12 * np.max(np.abs(ya)))
    np.testing.assert_allclose(Rb[:, 1], Ra[:, 1], rtol=1e-9)
    np.testing.assert_allclose(asm_b.derivatives(pb, z, yb, x, xdot, db), asm_a.derivatives(pa, z, ya, x, xdot, d),
                               rtol=1e-9, atol=1e-15)


# ---------------------------------------------------------------------------
# small networks with closed forms
# ---------------------------------------------------------------------------

def test_spring_and_damper_alone_in_time_and_frequency():
    """No transformer, no hydraulics: F_T = k x + c xdot at every instant, K(s) = k + c s."""
    m = _model_text(textwrap.dedent("""\
        bushframe: 1
        name: kelvin
        network:
          - {name: k, type: spring, between: [sleeve, ground], k: 2.0e5}
          - {name: c, type: fractional_damper, between: [sleeve, ground], eta: 3.0e3, alpha: 1.0}
        excitation: {node: sleeve}
        """))
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.full(3, 1e-3)), 3)
    x, xdot = np.array([1e-4, -2e-4, 0.0]), np.array([0.1, 0.0, -0.3])
    _, ok, (_, Rm) = asm.solve(prep, np.zeros((3, 0)), x, xdot, {}, np.zeros((3, 0)), forces=True)
    assert ok.all()
    np.testing.assert_allclose(Rm[:, 1], 2.0e5 * x + 3.0e3 * xdot, rtol=1e-12)
    s = 2j * np.pi * np.array([1.0, 10.0, 50.0])
    np.testing.assert_allclose(asm.stiffness(prep, s), 2.0e5 + 3.0e3 * s, rtol=1e-12)


KELVIN_CHAIN = textwrap.dedent("""\
    bushframe: 1
    name: chain
    network:
      - {name: k, type: spring, between: [sleeve, n], k: 2.0e5}
      - {name: c, type: fractional_damper, between: [n, ground], eta: 3.0e3, alpha: 1.0}
    excitation: {node: sleeve}
    """)


def test_massless_node_fixed_by_a_damper():
    """Spring k then damper c in series through a massless node n: the damper fixes v_n,
    k (x - u_n) = c v_n at every instant and K(s) = k c s / (k + c s)."""
    m = _model_text(KELVIN_CHAIN)
    asm = m.assembly()
    assert asm.layout.unknown_names == ["v[n]"]
    B = 3
    prep = asm.prepare(m.parameters.evaluate(np.full(B, 1e-3)), B)
    z = np.array([[1e-5], [-3e-5], [0.0]])
    x, xdot = np.array([1e-4, 0.0, -5e-5]), np.array([0.2, -0.1, 0.0])
    y, ok, (_, Rm) = asm.solve(prep, z, x, xdot, {}, np.zeros((B, 1)), forces=True)
    assert ok.all()
    np.testing.assert_allclose(y[:, 0], 2.0e5 * (x - z[:, 0]) / 3.0e3, rtol=1e-12)
    np.testing.assert_allclose(Rm[:, 1], 2.0e5 * (x - z[:, 0]), rtol=1e-12)
    np.testing.assert_allclose(asm.derivatives(prep, z, y, x, xdot, {})[:, 0], y[:, 0], rtol=1e-12)
    s = 2j * np.pi * np.array([1.0, 10.0, 100.0])
    np.testing.assert_allclose(asm.stiffness(prep, s), 2.0e5 * 3.0e3 * s / (2.0e5 + 3.0e3 * s), rtol=1e-12)


class _Maxwell(MechanicalElement):
    """Maxwell element (spring kM in series with damper cM); state: its force z, preloaded to F0 at rest."""

    type_name = "test_equations_maxwell"
    summary = "Maxwell element"
    law = r"F = z,\ \dot z = k_M (\dot u - z / c_M)"
    parameters = (ParamSpec("kM", "N/m", "spring", min=0.0), ParamSpec("cM", "N*s/m", "damper", min=0.0),
                  ParamSpec("F0", "N", "rest force"))
    states = ("z",)
    depends_on = ()

    def force(self, p, u, v, d, z):
        return z[0] + 0 * p["kM"]

    def state_rhs(self, p, u, v, d, z):
        return (p["kM"] * (v - (z[0] - p["F0"]) / p["cM"]))[None, :]

    def rest_state(self, p):
        return np.asarray(p["F0"], dtype=float)[None, :] + 0.0

    def impedance(self, p, s):
        s = np.asarray(s, dtype=complex)
        return p["kM"] * p["cM"] * s / (p["kM"] + p["cM"] * s)


@pytest.fixture
def maxwell_registered():
    registry.add(_Maxwell, origin="tests/test_equations.py")
    yield
    registry.remove(_Maxwell.type_name)


def test_internal_state_between_two_moving_nodes(maxwell_registered):
    """A Maxwell element between the driven node and a massless node n (damper c2 and spring k2 to ground):
    its state rate uses the relative motion of its own ports, u = x - u_n, v = xdot - v_n, and its rest
    state is its preload."""
    m = _model_text(textwrap.dedent("""\
        bushframe: 1
        name: maxwell
        network:
          - {name: mx, type: test_equations_maxwell, between: [sleeve, n], kM: 4.0e5, cM: 2.0e3, F0: 5.0}
          - {name: c2, type: fractional_damper, between: [n, ground], eta: 1.0e3, alpha: 1.0}
          - {name: k2, type: spring, between: [n, ground], k: 1.0e5}
        excitation: {node: sleeve}
        """))
    asm = m.assembly()
    lay = asm.layout
    B = 3
    prep = asm.prepare(m.parameters.evaluate(np.full(B, 1e-3)), B)
    z0 = asm.rest_state(prep)
    assert z0[:, lay.state_names.index("mx.z")].tolist() == [5.0] * B
    z = z0.copy()
    iu, iz = lay.state_names.index("u[n]"), lay.state_names.index("mx.z")
    z[:, iu] = [1e-5, -2e-5, 3e-5]
    z[:, iz] = [5.0, 12.0, -7.0]
    x, xdot = np.array([2e-4, 0.0, -1e-4]), np.array([0.05, -0.2, 0.1])
    y, ok, (_, Rm) = asm.solve(prep, z, x, xdot, {}, np.zeros((B, lay.m)), forces=True)
    assert ok.all()
    v_n = (z[:, iz] - 1.0e5 * z[:, iu]) / 1.0e3          # force balance at n: z = k2 u_n + c2 v_n
    np.testing.assert_allclose(y[:, lay.unknown_names.index("v[n]")], v_n, rtol=1e-12)
    dz = asm.derivatives(prep, z, y, x, xdot, {})
    np.testing.assert_allclose(dz[:, iz], 4.0e5 * ((xdot - v_n) - (z[:, iz] - 5.0) / 2.0e3), rtol=1e-12)
    np.testing.assert_allclose(Rm[:, 1], z[:, iz], rtol=1e-12)


# ---------------------------------------------------------------------------
# refusals
# ---------------------------------------------------------------------------

def test_structural_refusals_name_the_node_or_element():
    cases = [
        ("  - {name: k, type: spring, between: [sleeve, n], k: 1.0e5}\n"
         "  - {name: k2, type: spring, between: [n, ground], k: 1.0e5}\n",
         "mechanical node 'n': its velocity is not fixed", 1),
        ("  - {name: k, type: spring, between: [sleeve, ground], k: 1.0e5}\n"
         "  - {name: a, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [c, d], A: 1.0e-3}\n"
         "  - {name: i1, type: inertance, between: [c, d], I: 1.0e7}\n",
         "hydraulic node 'c': its pressure is not determined", 2),   # and 'd'
        # nodes a and b are fixed by dampers (velocity columns 0 and 1), n is not: n alone is named
        ("  - {name: ka, type: spring, between: [sleeve, a], k: 1.0e5}\n"
         "  - {name: ca, type: fractional_damper, between: [a, ground], eta: 1.0e3, alpha: 1.0}\n"
         "  - {name: kb, type: spring, between: [sleeve, b], k: 1.0e5}\n"
         "  - {name: cb, type: fractional_damper, between: [b, ground], eta: 1.0e3, alpha: 1.0}\n"
         "  - {name: kn, type: spring, between: [sleeve, n], k: 1.0e5}\n"
         "  - {name: kn2, type: spring, between: [n, ground], k: 1.0e5}\n",
         "mechanical node 'n': its velocity is not fixed", 1),

    ]
    for net, needle, n_problems in cases:
        with pytest.raises(BushframeError) as exc:
            _model_text(f"bushframe: 1\nname: bad\nnetwork:\n{net}excitation: {{node: sleeve}}\n").assembly()
        msg = str(exc.value)
        assert "cannot be assembled" in msg and needle in msg, msg
        assert msg.count(": its ") == n_problems, msg       # those problems alone
        assert "m.yaml:4:" in msg, msg                      # placed at the first element of the network


@pytest.mark.parametrize("a2", [1.0e-3])
def test_numerically_singular_rest_is_refused(a2):
    """Two pumping areas of one wall into one chamber, in opposite senses, cancel: the wall's force balance
    row vanishes (structurally it is coupled, numerically it is not)."""
    text = textwrap.dedent(f"""\
        bushframe: 1
        name: cancel
        network:
          - {{name: k, type: spring, between: [sleeve, w], k: 1.0e5}}
          - {{name: a1, type: pumping_area, mechanical: [w, ground], hydraulic: [c, ground], A: 1.0e-3}}
          - {{name: a2, type: pumping_area, mechanical: [w, ground], hydraulic: [ground, c], A: {a2!r}}}
          - {{name: r, type: resistor, between: [c, ground], R: 1.0e9}}
        excitation: {{node: sleeve}}
        """)
    m = _model_text(text)
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.array([1e-3])), 1)
    with pytest.raises(BushframeError, match="singular at rest"):
        asm.rest_unknowns(prep)


def test_element_check_failure_is_a_located_error(tmp_path):
    text = (MODEL_DEFS / "IV-1.yaml").read_text(encoding="utf-8")
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    asm = m.assembly()
    values = m.parameters.evaluate(np.array([1e-3]))
    values["beta_C2"] = np.array([-1e-15])          # 3 b1 b3 < b2^2: the volume law is not monotone
    with pytest.raises(BushframeError) as exc:
        asm.prepare(values, 1)
    assert "wall1_spring" in str(exc.value) and "not monotone" in str(exc.value)
    assert "IV-1" in text


def test_prepare_gives_every_element_parameter_arrays_of_the_batch():
    m = load_model(MODEL_DEFS / "II.yaml")
    asm = m.assembly()
    values = {k: float(v[0]) for k, v in m.parameters.evaluate(np.array([1e-3])).items()}   # scalars
    prep = asm.prepare(values, 4)
    assert all(np.shape(v) == (4,) for ep in prep.eparams for v in ep.values())
    assert prep.areas.shape == (4, len(asm.layout.tr))


class _CubeRootResistance(ResistanceElement):
    """p_a - p_b = beta cbrt(q): Newton's method diverges on it from any start but the root."""

    type_name = "test_equations_cube_root"
    summary = "cube-root resistance"
    law = r"p_a - p_b = \beta q^{1/3}"
    parameters = (ParamSpec("beta", "Pa", "coefficient", min=0.0),)
    linear = False

    def pressure_drop(self, p, q):
        return p["beta"] * np.cbrt(q)


@pytest.fixture
def cube_root_registered():
    registry.add(_CubeRootResistance, origin="tests/test_equations.py")
    yield
    registry.remove(_CubeRootResistance.type_name)


def test_newton_that_does_not_converge_is_not_reported_converged(cube_root_registered):
    """At zero chamber pressure the root of beta cbrt(q) = 0 is q = 0, and Newton's map is q -> -2 q: row 0,
    started at q = 1e-6, doubles every step (finite, never settling), row 1 starts at the root. After
    maxiter only row 1 is ok."""
    m = _model_text(textwrap.dedent("""\
        bushframe: 1
        name: cube-root
        network:
          - {name: a, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [c, ground], A: 1.0e-3}
          - {name: k, type: compliance, between: [c, ground], C: 1.0e-11}
          - {name: q3, type: test_equations_cube_root, between: [c, ground], beta: 1.0e5}
        excitation: {node: sleeve}
        """))
    asm = m.assembly()
    lay = asm.layout
    prep = asm.prepare(m.parameters.evaluate(np.full(2, 1e-3)), 2)
    y0 = np.zeros((2, lay.m))
    y0[:, lay.unknown_names.index("q[q3]")] = [1.0e-6, 0.0]
    zero = np.zeros(2)
    y, ok, _ = asm.solve(prep, np.zeros((2, 1)), zero, zero, {}, y0)
    assert ok.tolist() == [False, True]
    assert np.all(np.isfinite(y))
    q = y[:, lay.unknown_names.index("q[q3]")]
    assert abs(q[0]) == pytest.approx(1.0e-6 * 2.0 ** 40, rel=1e-6) and q[1] == 0.0


def test_chambers_rest_at_their_absolute_p0():
    """Model III: both chamber compliances rest at the absolute p0 = 121.3 kPa of the model file."""
    m = load_model(MODEL_DEFS / "III.yaml")
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.full(2, 1e-3)), 2)
    z = asm.rest_state(prep)
    cols = [asm.layout.state_names.index(n) for n in asm.layout.state_names if n.startswith("dp[")]
    assert len(cols) == 2
    np.testing.assert_array_equal(z[:, cols], np.full((2, 2), 1.213e5))


class _LaggedSpring(MechanicalElement):
    """A spring whose force lags: dz/dt = (k u - z) / tau, F = z."""

    type_name = "test_equations_lagged_spring"
    summary = "lagged spring"
    law = r"F = z,\ \dot z = (k u - z) / \tau"
    parameters = (ParamSpec("k", "N/m", "stiffness", min=0.0), ParamSpec("tau", "s", "lag", min=0.0))
    states = ("z",)
    depends_on = ()

    def force(self, p, u, v, d, z):
        return z[0] + 0 * p["k"]

    def state_rhs(self, p, u, v, d, z):
        return ((p["k"] * u - z[0]) / p["tau"])[None, :]

    def impedance(self, p, s):
        return p["k"] / (1 + p["tau"] * np.asarray(s, dtype=complex))


def test_internal_state_sees_the_relative_displacement_of_its_ports():
    registry.add(_LaggedSpring, origin="tests/test_equations.py")
    try:
        m = _model_text(textwrap.dedent("""\
            bushframe: 1
            name: lagged
            network:
              - {name: ls, type: test_equations_lagged_spring, between: [sleeve, n], k: 4.0e5, tau: 1.0e-3}
              - {name: c2, type: fractional_damper, between: [n, ground], eta: 1.0e3, alpha: 1.0}
            excitation: {node: sleeve}
            """))
        asm = m.assembly()
        lay = asm.layout
        prep = asm.prepare(m.parameters.evaluate(np.full(3, 1e-3)), 3)
        z = np.zeros((3, lay.n_states))
        iu, iz = lay.state_names.index("u[n]"), lay.state_names.index("ls.z")
        z[:, iu] = [1e-5, -2e-5, 3e-5]
        z[:, iz] = [5.0, 12.0, -7.0]
        x, xdot = np.array([2e-4, 0.0, -1e-4]), np.zeros(3)
        y, ok, _ = asm.solve(prep, z, x, xdot, {}, np.zeros((3, lay.m)))
        dz = asm.derivatives(prep, z, y, x, xdot, {})
        np.testing.assert_allclose(dz[:, iz], (4.0e5 * (x - z[:, iu]) - z[:, iz]) / 1.0e-3, rtol=1e-12)
    finally:
        registry.remove(_LaggedSpring.type_name)
