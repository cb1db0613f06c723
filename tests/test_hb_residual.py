"""The HB residual's Newton system against central differences of the residual itself.

At states ``Z`` (Fourier coefficients) the algebraic unknowns are eliminated instant by instant:
``F(Z) = Rs(Z, Y*(Z))`` with ``r(Z, Y*(Z)) = 0``. The Jacobian the residual module builds (dense, or the
partials ``hz``, ``hd``, ``gp`` of the matrix-free product) must be ``dF/dZ``, the eliminated residual
``Reff`` must be ``Rs`` where ``r = 0``, and the unknowns' Newton update must follow ``Y*(Z)`` to first
order. Checked for the kernel path and the path through the assembler, away from any solution.
"""
from __future__ import annotations

import numpy as np
import pytest

from test_hb import MAXWELL_NET, TWO_TRACKS, _Maxwell, _model_from_text  # the internal-state element of the HB tests

from bushframe.element import MechanicalElement, ParamSpec
from bushframe.model import load_model
from bushframe.registry import registry
from bushframe.solvers.hb import HBSettings
from bushframe.solvers.hb.linalg import _SplitJacobian
from bushframe.solvers.hb.machinery import _HB
from bushframe.solvers.hb.structure import _Rows
from conftest import MODEL_DEFS

H, M = 4, 16


@pytest.fixture(autouse=True)
def _maxwell_registered():
    registry.add(_Maxwell, origin="tests/test_hb_residual.py")
    registry.add(_LaggedDamper, origin="tests/test_hb_residual.py")
    registry.add(_FractionalLag, origin="tests/test_hb_residual.py")
    try:
        yield
    finally:
        registry.remove(_Maxwell.type_name)
        registry.remove(_LaggedDamper.type_name)
        registry.remove(_FractionalLag.type_name)


class _LaggedDamper(MechanicalElement):
    """Test element whose internal state follows the relative velocity, nonlinearly: ``F = c w + c0 v``,
    ``dw/dt = (v - w) / tau - g w^3`` (its force depends on the velocity too)."""

    type_name = "hb_test_lagged_damper"
    summary = law = "damper with a nonlinear first-order lag (test)"
    parameters = (ParamSpec("c", "N*s/m", min=0.0), ParamSpec("tau", "s", min=0.0, min_inclusive=False),
                  ParamSpec("c0", "N*s/m", min=0.0), ParamSpec("g", "s/m^2", min=0.0))
    states = ("w",)
    depends_on = ("v",)

    def force(self, p, u, v, d, z):
        return p["c"] * z[0] + p["c0"] * v

    def state_rhs(self, p, u, v, d, z):
        return ((v - z[0]) / p["tau"] - p["g"] * z[0] ** 3)[None]

    def impedance(self, p, s):                  # the linearisation at rest
        s = np.asarray(s, dtype=complex)
        return p["c"] * s / (1.0 + p["tau"] * s) + p["c0"] * s


class _FractionalLag(MechanicalElement):
    """Test element whose internal state follows a fractional derivative: ``F = c w``,
    ``dw/dt = (D^alpha u - w) / tau``."""

    type_name = "hb_test_fractional_lag"
    summary = law = "fractional derivative with a first-order lag (test)"
    parameters = (ParamSpec("c", "N*s^a/m", min=0.0), ParamSpec("tau", "s", min=0.0, min_inclusive=False),
                  ParamSpec("alpha", "-", min=0.0, max=1.0, min_inclusive=False))
    fractional = "alpha"
    states = ("w",)
    depends_on = ("d",)

    def force(self, p, u, v, d, z):
        return p["c"] * z[0]

    def state_rhs(self, p, u, v, d, z):
        return ((d - z[0]) / p["tau"])[None]

    def impedance(self, p, s):
        s = np.asarray(s, dtype=complex)
        return p["c"] * s ** p["alpha"] / (1.0 + p["tau"] * s)


#: the internal-state network with a lagged damper between two moving walls (its state depends on the
#: velocities of two unknowns, not of a wall and the ground), one on the excited sleeve and a state driven
#: by a fractional derivative
LAGGED_LINK = MAXWELL_NET.replace(
    "excitation:", "  - {name: wall_link, type: hb_test_lagged_damper, between: [wall1, wall2], c: 2.0e3, tau: 0.01, c0: 50.0,"
                   " g: 1.0e5}\n"
                   "  - {name: rubber_lag, type: hb_test_lagged_damper, between: [sleeve, ground], c: 1.0e3, tau: 0.005,"
                   " c0: 20.0, g: 3.0e5}\n"
                   "  - {name: wall_lag, type: hb_test_fractional_lag, between: [wall1, ground], c: 5.0e3, tau: 0.02,"
                   " alpha: 0.4}\n"
                   "excitation:")
#: one algebraic unknown (the velocity of the node between a spring and a spring with a viscous damper)
SERIES = """
bushframe: 1
name: series
parameters:
  k_r:     {value: 1000 N/mm}
  c:       {value: 2.0e3, unit: N*s/m}
network:
  - {name: s1, type: spring, between: [sleeve, mid], k: k_r}
  - {name: s2, type: spring, between: [mid, ground], k: 3.0e5}
  - {name: d2, type: fractional_damper, between: [mid, ground], eta: c, alpha: 1.0}
excitation: {node: sleeve}
"""
#: model II with the sleeve pumping into chamber 1 only: the closed region's volume balance has an
#: excitation term
ONE_SIDED = (MODEL_DEFS / "II.yaml").read_text(encoding="utf-8").replace(
    "hydraulic: [chamber1, chamber2], A: A_x", "hydraulic: [chamber1, ground], A: A_x")
NETWORKS = {"maxwell": MAXWELL_NET, "lagged-link": LAGGED_LINK, "series": SERIES, "one-sided": ONE_SIDED,
            "two-tracks": TWO_TRACKS}


def _setup(name: str, kernel: bool, settings: HBSettings = HBSettings(), exact: bool = False):
    """HB machinery, rows, states ``Z`` and unknowns ``Y = Y*(Z)``: perturbed from the linear start, or
    (``exact``) the linear start itself."""
    model = (_model_from_text(NETWORKS[name]) if name in NETWORKS else load_model(MODEL_DEFS / f"{name}.yaml"))
    amp = np.array([3e-4, 2e-3])
    freq = np.array([4.0, 27.0])
    asm = model.assembly()
    prep = asm.prepare(model.parameters.evaluate(amp), len(amp))
    hb = _HB(asm, settings)
    hb.use_block_plan(prep)
    assert hb.kernel is not None or not kernel          # the kernel path is the one the case names
    if not kernel:
        hb.kernel = None
    rows = _Rows(hb.structure, prep, 2 * np.pi * freq, amp, asm.rest_state(prep),
                 asm.rest_unknowns(prep) if hb.structure.m else np.zeros((len(freq), 0)))
    Z, Y = hb.linear_start(rows, H, M)
    if exact:
        return hb, rows, Z, Y
    rng = np.random.default_rng(1)                      # away from the solution, all harmonics excited
    Z = Z * (1 + 0.3 * rng.standard_normal(Z.shape)) + 0.05 * rng.standard_normal(Z.shape) * np.max(
        np.abs(Z), axis=2, keepdims=True)
    Y = hb.algebraic(rows, Z, Y, H)
    return hb, rows, Z, Y


def _eliminated(hb, rows, Z, Y0):
    """F(Z) = Rs(Z, Y*(Z)) and Y*(Z)."""
    Y = hb.algebraic(rows, Z, Y0, H)
    return hb.evaluate(rows, Z, Y, H, jac=False)["Rs"], Y


#: linear, nonlinear compliance, friction (IV-1, IV-2), internal states (finite-difference partials) and a
#: network of one algebraic unknown
MODELS = ["II", "III", "IV-1", "IV-2", "maxwell", "lagged-link", "series"]
#: relative agreement with central differences: rounding, or the partials' own differences for internal states
TOL = {"maxwell": 1e-5, "lagged-link": 1e-5}
#: (model, kernel path): the internal-state element has no kernel (the assembler path only)
CASES = [pytest.param(n, k, id=f"{n}-{'kernel' if k else 'assembler'}") for n in MODELS for k in (True, False)
         if not (n in NETWORKS and k)]


@pytest.mark.parametrize("name, kernel", CASES)
def test_residual_jacobian_equals_central_differences(name, kernel):
    hb, rows, Z, Y = _setup(name, kernel)
    ev = hb.evaluate(rows, Z, Y, H, jac=True)
    R, n_s, N1 = Z.shape
    # at Y*(Z) the algebraic residual vanishes and the eliminated residual is the residual
    assert np.max(np.abs(ev["r"] / rows.rscale[:, None, :])) < 1e-9
    np.testing.assert_allclose(ev["Reff"], ev["Rs"], rtol=0, atol=1e-9 * np.max(np.abs(ev["Rs"])))
    rng = np.random.default_rng(2)
    for _ in range(2):
        dZ = rng.standard_normal(Z.shape) * np.max(np.abs(Z), axis=2, keepdims=True)
        eps = 1e-6
        Fp, _ = _eliminated(hb, rows, Z + eps * dZ, Y)
        Fm, _ = _eliminated(hb, rows, Z - eps * dZ, Y)
        fd = (Fp - Fm) / (2 * eps)
        Jd = np.einsum("rij,rj->ri", ev["J"], dZ.reshape(R, -1)).reshape(R, n_s, N1)
        scale = np.max(np.abs(fd), axis=2, keepdims=True) + 1e-30      # per state equation
        assert np.max(np.abs(Jd - fd) / scale) < TOL.get(name, 1e-7)


@pytest.mark.parametrize("name, kernel", CASES)
def test_matrix_free_partials_equal_the_dense_jacobian(name, kernel):
    # above dense_max unknowns the residual hands out hz, hd, gp instead of J: their product is J dZ
    hb, rows, Z, Y = _setup(name, kernel)
    J = hb.evaluate(rows, Z, Y, H, jac=True)["J"]
    hb_mf, rows_mf, _, _ = _setup(name, kernel, HBSettings(dense_max=1))
    ev = hb_mf.evaluate(rows_mf, Z, Y, H, jac=True)
    assert "J" not in ev
    R, n_s, N1 = Z.shape
    dZ = np.random.default_rng(3).standard_normal(Z.shape)
    Jd = np.einsum("rij,rj->ri", J, dZ.reshape(R, -1)).reshape(R, n_s, N1)
    mv = hb_mf.matvec(rows_mf, ev, H, M, dZ)
    np.testing.assert_allclose(mv, Jd, rtol=0, atol=1e-11 * np.max(np.abs(Jd)))


@pytest.mark.parametrize("name, kernel", [c for c in CASES if c.values[0] in ("II", "IV-1", "maxwell", "lagged-link")])
def test_unknowns_update_follows_the_algebraic_solution(name, kernel):
    # the Newton update of the unknowns is the linearisation of Y*(Z) along the state update
    hb, rows, Z, Y = _setup(name, kernel)
    ev = hb.evaluate(rows, Z, Y, H, jac=True)
    dZ, dY, good = hb.step(rows, ev, H, M)
    assert good.all()
    eps = 1e-6
    _, Yp = _eliminated(hb, rows, Z + eps * dZ, Y)
    _, Ym = _eliminated(hb, rows, Z - eps * dZ, Y)
    fd = (Yp - Ym) / (2 * eps)
    scale = np.max(np.abs(fd), axis=1, keepdims=True) + 1e-30
    assert np.max(np.abs(dY - fd) / scale) < TOL.get(name, 1e-7)


@pytest.mark.parametrize("name", ["I", "II", "III", "IV-1"])
def test_full_evaluation_is_the_same_on_both_paths(name):
    # the element forces, node pressures and states at the instants (what traces and diagnostics read)
    hb, rows, Z, Y = _setup(name, True)
    ek = hb.evaluate(rows, Z, Y, H, jac=False, full=True)
    hb.kernel = None
    eg = hb.evaluate(rows, Z, Y, H, jac=False, full=True)
    np.testing.assert_allclose(ek["r"] / rows.rscale[:, None, :], eg["r"] / rows.rscale[:, None, :], rtol=0,
                               atol=1e-12)                  # r = 0 at Y*(Z): rounding, on the equations' scale
    for key in ("F", "P", "z", "Rs", "FT", "Pmin", "phi"):
        a, b = np.asarray(ek[key]), np.asarray(eg[key])
        assert a.shape == b.shape, key
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(np.max(np.abs(b)), 1e-300), err_msg=key)


@pytest.mark.parametrize("kernel", [True, False], ids=["kernel", "assembler"])
@pytest.mark.parametrize("name", ["II", "two-tracks", "one-sided", "series"])
def test_residual_vanishes_at_the_transfer_function_response(name, kernel):
    # for a linear network the harmonic response of its transfer function is the HB solution: every state and
    # algebraic residual, the invariants (a region pumped from the sleeve included) and the merit vanish
    hb, rows, Z, Y = _setup(name, kernel, exact=True)
    assert np.max(np.abs(Z)) > 0
    ev = hb.evaluate(rows, Z, Y, H, jac=True)
    scale = rows.omega[:, None, None] * rows.gscale[:, :, None]
    assert np.max(np.abs(ev["Rs"] / scale)) < 1e-12
    assert np.max(np.abs(ev["r"] / rows.rscale[:, None, :])) < 1e-12
    assert np.all(ev["phi"] < 1e-24)
    Z2 = Z * 1.01                                      # off the solution the merit is not zero
    assert np.all(hb.evaluate(rows, Z2, hb.algebraic(rows, Z2, Y, H), H, jac=False)["phi"] > 1e-10)


#: models whose state Jacobian has states to eliminate first (the wall displacements of II, IV-1 and IV-2; the
#: internal-state network goes through the assembler path)
SPLIT_CASES = [pytest.param(n, k, id=f"{n}-{'kernel' if k else 'assembler'}") for n in ("II", "IV-1", "IV-2")
               for k in (True, False)] + [pytest.param("maxwell", False, id="maxwell-assembler")]


def _split_of(name, kernel):
    """The split form of the state Jacobian and, assembled without the split, the dense one."""
    hb, rows, Z, Y = _setup(name, kernel)
    system = hb.evaluate(rows, Z, Y, H, jac=True)["J_system"]
    hb.state_system = lambda H, hz, hd: None           # the same evaluation, assembled dense
    ev = hb.evaluate(rows, Z, Y, H, jac=True)
    assert "J_system" not in ev
    return system, ev["J"], system.split, Z.shape


@pytest.mark.parametrize("name, kernel", SPLIT_CASES)
def test_split_assembly_is_the_dense_jacobian(name, kernel):
    # the rows of the states eliminated first are written as 2 x 2 blocks, the others whole: together the
    # same matrix as the dense assembly
    system, J, split, _ = _split_of(name, kernel)
    np.testing.assert_allclose(system.dense(), J, rtol=0, atol=1e-14 * np.max(np.abs(J)))


@pytest.mark.parametrize("name, kernel", SPLIT_CASES)
def test_split_states_couple_each_harmonic_to_itself_and_not_to_one_another(name, kernel):
    # the structure the split solve relies on, read off the assembled Jacobian: a row of a chosen state at
    # harmonic k (cosine or sine) has entries in the columns of harmonic k only, and none in the columns of
    # another chosen state
    system, J, split, (R, n_s, N1) = _split_of(name, kernel)
    chosen = sorted(set((split.ca // N1).reshape(-1).tolist()))
    assert chosen
    for l in chosen:
        for k in range(1, H + 1):
            for row in (l * N1 + k, l * N1 + H + k):
                allowed = np.zeros(n_s * N1, dtype=bool)
                for s in range(n_s):
                    if s == l or s not in chosen:
                        allowed[[s * N1 + k, s * N1 + H + k]] = True
                assert np.all(J[:, row, ~allowed] == 0.0), (l, k, row)
                assert np.any(J[:, row, allowed] != 0.0)


@pytest.mark.parametrize("name, kernel", SPLIT_CASES)
def test_split_solve_equals_the_dense_solve(name, kernel):
    system, J, split, (R, n_s, N1) = _split_of(name, kernel)
    b = np.random.default_rng(4).standard_normal((R, n_s * N1, 3))
    want = np.linalg.solve(J, b)
    for got in (system.solve(b), _SplitJacobian.from_dense(split, J).solve(b)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * np.max(np.abs(want)))


def test_split_solve_falls_back_to_the_whole_system_where_a_block_is_singular():
    # a zero 2 x 2 block (the row then reads only the other states) leaves J regular but the elimination
    # impossible: that row is solved whole, the other rows still by the split
    system, J, split, (R, n_s, N1) = _split_of("IV-1", True)
    J = J.copy()
    r0, c = split.ca[0, 0], split.cb[0, 0]
    J[0, r0, r0] = J[0, r0, c] = J[0, c, r0] = J[0, c, c] = 0.0
    b = np.random.default_rng(5).standard_normal((R, n_s * N1, 1))
    want = np.linalg.solve(J, b)
    got = _SplitJacobian.from_dense(split, J).solve(b)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * np.max(np.abs(want)))


def _iv1_step():
    """IV-1's machinery, rows, evaluation (split Jacobian) and Newton step ``(dZ, dY, good)`` there."""
    hb, rows, Z, Y = _setup("IV-1", True)
    ev = hb.evaluate(rows, Z, Y, H, jac=True)
    return hb, rows, ev, hb.step(rows, ev, H, M)


def test_newton_steps_are_the_same_with_and_without_the_split():
    hb, rows, ev, (dZ, dY, good) = _iv1_step()
    whole = dict(ev)
    whole["J"] = whole.pop("J_system").dense()
    dZw, dYw, goodw = hb.step(rows, whole, H, M)
    assert good.all() and goodw.all()
    np.testing.assert_allclose(dZ, dZw, rtol=0, atol=1e-10 * np.max(np.abs(dZw)))
    np.testing.assert_allclose(dY, dYw, rtol=0, atol=1e-10 * np.max(np.abs(dYw)))


def test_a_row_with_a_non_finite_split_jacobian_gets_no_step_and_the_others_theirs():
    hb, rows, ev, (dZ, _, good) = _iv1_step()
    bad = dict(ev)
    system = ev["J_system"].take(np.arange(rows.R))
    system.a = system.a.copy()
    system.a[0, 0, 0] = np.nan
    bad["J_system"] = system
    dZb, dYb, goodb = hb.step(rows, bad, H, M)
    assert good.all() and not goodb[0] and goodb[1:].all()
    assert np.all(dZb[0] == 0.0)
    np.testing.assert_allclose(dZb[1:], dZ[1:], rtol=0, atol=1e-12 * np.max(np.abs(dZ)))
