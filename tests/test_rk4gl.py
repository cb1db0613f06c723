"""RK4/GL steady-state solver: fast batched solver against the plain reference,
history engines and truncation, failing rows, agreement with the transfer function."""
from __future__ import annotations

import numpy as np
import pytest

from bushframe.model import Model, load_model
from bushframe.schema import network_from_data
from bushframe.solvers.reference import solve_reference
from bushframe.solvers.rk4gl import RK4GLSettings, history_tail_weight, solve_rk4gl
from bushframe.yamlio import load_yaml

from conftest import MODEL_DEFS


def _model(name: str) -> Model:
    return load_model(MODEL_DEFS / f"{name}.yaml")


def _batch(m: Model, amp, freq, values=None):
    asm = m.assembly()
    amp = np.asarray(amp, dtype=float)
    vals = m.parameters.evaluate(amp) if values is None else values
    return asm, asm.prepare(vals, len(amp)), np.asarray(freq, dtype=float), amp


def _model_from_text(text: str) -> Model:
    data, loc = load_yaml("test.yaml", text=text)
    return Model(network_from_data(data, loc), "test.yaml")


# ---------------------------------------------------------------------------
# Stepper (block-triangular solve) == Newton solve of the assembler
# ---------------------------------------------------------------------------

def _random_instant(asm, prep, seed=0):
    rng = np.random.default_rng(seed)
    B = prep.B
    z0 = asm.rest_state(prep)
    y0 = asm.rest_unknowns(prep)
    z = z0 + rng.standard_normal(z0.shape) * np.maximum(np.abs(z0), 1e-4) * 0.01
    x = rng.uniform(-1e-3, 1e-3, B)
    xd = rng.uniform(-0.2, 0.2, B)
    d = rng.standard_normal((len(asm.layout.frac), B)) * 1e-3
    return z, y0, x, xd, d


@pytest.mark.parametrize("name", ["I", "II", "III", "IV-0", "IV-1", "IV-2"])
def test_stepper_equals_newton_solve(name):
    m = _model(name)
    asm, prep, _, _ = _batch(m, [1e-4, 5e-4, 1e-3, 2e-3], [1, 2, 3, 4])
    st = asm.stepper(prep)
    assert st.fallback == ""
    z, y0, x, xd, d = _random_instant(asm, prep)
    dd = {i: d[j] for j, i in enumerate(asm.layout.frac)}
    yb, okb, (F, Rm) = asm.solve(prep, z, x, xd, dd, y0, forces=True)
    dzb = asm.derivatives(prep, z, yb, x, xd, dd)
    zt = np.ascontiguousarray(z.T)
    y, ok, dz, (FT, P, Fm) = st.stage(zt, x, xd, st.displacements(zt, x), d, y0.T.copy(), forces="all")
    assert ok.all() and okb.all()
    # scale of each unknown: largest value of its kind (velocities, pressures, flows) in the batch
    kinds = np.array([nm[0] for nm in asm.layout.unknown_names])
    scale = np.array([np.max(np.abs(yb[:, kinds == k])) for k in kinds]) + 1e-300
    assert np.max(np.abs(y.T - yb) / scale) < 1e-10
    np.testing.assert_allclose(dz.T, dzb, rtol=1e-9, atol=1e-12 * np.max(np.abs(dzb)))
    np.testing.assert_allclose(FT, Rm[:, 1], rtol=1e-12)
    np.testing.assert_allclose(Fm.T, F, rtol=1e-12, atol=1e-12 * np.max(np.abs(F)))
    np.testing.assert_allclose(P.T, asm.layout.pressures(yb)[:, 1:], rtol=1e-10, atol=1e-10 * np.max(np.abs(P)))


def test_block_plan_of_model_IV1_needs_no_newton_iteration():
    m = _model("IV-1")
    asm, prep, _, _ = _batch(m, [1e-3], [1])
    plan = asm.block_plan(prep)
    assert plan.n_blocks == asm.layout.m          # all blocks 1 x 1
    assert plan.nonlinear_blocks == 0      # friction and turbulent track enter with known arguments
    text = "\n".join(plan.describe(asm))
    assert "newton" not in text and "v[wall1]" in text


WALL_FRICTION_ONLY = """
bushframe: 1
name: friction-wall
pressure_datum: gauge
parameters:
  k_r:   {value: 1.0e6, unit: N/m}
  eta_r: {value: 8.0e4, unit: N*s^a/m}
  alpha_r: {value: 0.25}
  k_w:   {value: 2.0e5, unit: N/m}
  mu:    {value: 40.0, unit: N}
  sigma: {value: 300.0, unit: s/m}
  eta_w: {value: 500.0, unit: N*s/m}
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
  - {name: link, type: spring, between: [sleeve, wall], k: k_w}
  - {name: wall_friction, type: tanh_friction, between: [wall, ground], mu: mu, sigma: sigma}
  - {name: wall_damper, type: fractional_damper, between: [wall, ground], eta: eta_w, alpha: 1}
excitation: {node: sleeve}
solver: {method: rk4gl}
"""


def test_nonlinear_block_iterates_and_matches_reference():
    """A wall whose velocity is fixed by friction + viscous damping: a nonlinear 1x1 block (Newton)."""
    m = _model_from_text(WALL_FRICTION_ONLY)
    asm, prep, f, amp = _batch(m, [5e-4, 2e-3], [5.0, 20.0])
    plan = asm.block_plan(prep)
    assert plan.nonlinear_blocks == 1
    z, y0, x, xd, d = _random_instant(asm, prep, seed=3)
    dd = {i: d[j] for j, i in enumerate(asm.layout.frac)}
    yb, _, _ = asm.solve(prep, z, x, xd, dd, y0)
    st = asm.stepper(prep)
    zt = np.ascontiguousarray(z.T)
    y, ok, _, _ = st.stage(zt, x, xd, st.displacements(zt, x), d, y0.T.copy())
    assert ok.all()
    np.testing.assert_allclose(y.T, yb, rtol=1e-10)
    s = RK4GLSettings(points_per_period=64, max_periods=60)
    r = solve_rk4gl(asm, prep, f, amp, s)
    ref = solve_reference(asm, prep, f, amp, s)
    assert r.converged.all() and ref.converged.all()
    np.testing.assert_array_equal(r.diagnostics["periods"], ref.diagnostics["periods"])
    assert np.max(np.abs(r.K / ref.K - 1)) < 1e-9


# ---------------------------------------------------------------------------
# fast solver == plain reference, == direct history
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("name, amp, freq", [
    ("II", [1e-3, 2e-3, 1e-4], [3.0, 12.0, 40.0]),
    ("IV-1", [1e-3, 2e-3, 1e-4], [2.0, 12.0, 45.0]),
])
def test_fast_equals_reference(name, amp, freq):
    asm, prep, f, a = _batch(_model(name), amp, freq)
    s = RK4GLSettings(points_per_period=64)
    r = solve_rk4gl(asm, prep, f, a, s)
    ref = solve_reference(asm, prep, f, a, s)
    assert r.converged.all() and ref.converged.all()
    np.testing.assert_array_equal(r.diagnostics["periods"], ref.diagnostics["periods"])
    assert r.stats["row_steps"] == ref.stats["row_steps"]
    assert np.max(np.abs(r.K / ref.K - 1)) < 1e-9
    np.testing.assert_allclose(r.diagnostics["change"], ref.diagnostics["change"], rtol=1e-6)
    np.testing.assert_allclose(r.diagnostics["harmonic_ratio_2_5"], ref.diagnostics["harmonic_ratio_2_5"], rtol=1e-6, atol=1e-12)
    if name == "IV-1":
        np.testing.assert_allclose(r.diagnostics["min_pressure_pa"], ref.diagnostics["min_pressure_pa"], rtol=1e-9)


def test_fast_history_equals_direct_history():
    m = _model("IV-1")
    amp = np.repeat([1e-4, 2e-3], 4)
    freq = np.tile([1.0, 7.0, 20.0, 50.0], 2)
    asm, prep, f, a = _batch(m, amp, freq)
    r_auto = solve_rk4gl(asm, prep, f, a, RK4GLSettings(points_per_period=128))
    r_dir = solve_rk4gl(asm, prep, f, a, RK4GLSettings(points_per_period=128, engine="direct"))
    assert r_auto.stats["history_engine"] == "FastHistory"     # auto picks block FFT for the full history
    assert r_dir.stats["history_engine"] == "DirectHistory"
    assert r_auto.converged.all()
    np.testing.assert_array_equal(r_auto.diagnostics["periods"], r_dir.diagnostics["periods"])
    assert np.max(np.abs(r_auto.K / r_dir.K - 1)) < 1e-10


# ---------------------------------------------------------------------------
# truncated history
# ---------------------------------------------------------------------------

def test_history_tail_weight():
    a = np.array([0.25, 0.5])
    assert np.all(history_tail_weight(a, None, 1000) == 0)
    assert np.all(history_tail_weight(a, 1000, 500) == 0)
    # for 0 < alpha < 1, sum_{j>=1} |w_j| = 1: the tail is 1 - sum_{j=1}^{n_j} |w_j|
    from bushframe.gl import gl_weights
    for al in a:
        w = np.abs(gl_weights(al, 4001))
        assert np.isclose(history_tail_weight([al], 100, 4000)[0], w[101:].sum(), rtol=1e-12)


@pytest.mark.parametrize("start", ["rest", "periodic"])
def test_truncated_history_error_decreases_with_length(start):
    m = _model("II")
    asm, prep, f, a = _batch(m, [1e-3, 1e-3], [5.0, 30.0])
    s = dict(points_per_period=64, tolerance=1e-5, start=start)
    full = solve_rk4gl(asm, prep, f, a, RK4GLSettings(**s))
    assert np.all(full.diagnostics["history_truncation_error"] == 0)
    errs, est = [], []
    for nj in (16, 64, 256):
        r = solve_rk4gl(asm, prep, f, a, RK4GLSettings(history=nj, **s))
        assert r.converged.all()
        errs.append(np.max(np.abs(r.K / full.K - 1)))
        est.append(np.max(r.diagnostics["history_truncation_error"]))
    assert all(e2 < e1 for e1, e2 in zip(errs, errs[1:])), errs
    assert all(e2 < e1 for e1, e2 in zip(est, est[1:])), est
    # the estimate (relative error bound of the GL derivatives) is not smaller than the K error
    assert all(k <= e for k, e in zip(errs, est)), (errs, est)
    if start == "periodic":
        return          # the periodic past is unlimited: no history of the run's length holds all of it
    # from rest, a history at least as long as the run is the full history
    r = solve_rk4gl(asm, prep, f, a, RK4GLSettings(history=full.stats["steps"], **s))
    assert np.all(r.diagnostics["history_truncation_error"] == 0)
    assert np.max(np.abs(r.K / full.K - 1)) < 1e-13


# ---------------------------------------------------------------------------
# failing rows are reported, the others complete
# ---------------------------------------------------------------------------

def test_diverging_and_unconverged_rows_are_reported():
    m = _model("II")
    amp = np.full(3, 1e-3)
    vals = {k: np.array(v, dtype=float, copy=True) for k, v in m.parameters.evaluate(amp).items()}
    vals["I_i"][1] = 1.0       # track time constant I/R << h: explicit RK4 blows up in this row
    asm, prep, f, a = _batch(m, amp, [5.0, 5.0, 5.0], values=vals)
    r = solve_rk4gl(asm, prep, f, a, RK4GLSettings(points_per_period=32, max_periods=40))
    assert r.converged[0] and r.converged[2]
    assert not r.converged[1] and np.isnan(r.K[1]) and r.message[1].startswith("diverged")
    assert r.message[0] == r.message[2] == ""
    ref = solve_rk4gl(asm, prep.take(np.array([0])), f[:1], a[:1], RK4GLSettings(points_per_period=32))
    assert np.isclose(r.K[0], ref.K[0], rtol=1e-12)
    # not converged within max_periods
    r2 = solve_rk4gl(asm, prep.take(np.array([0, 2])), f[[0, 2]], a[[0, 2]],
                     RK4GLSettings(points_per_period=32, max_periods=2, tolerance=1e-12))
    assert not r2.converged.any() and np.all(np.isnan(r2.K))
    assert all("no steady state within 2 periods" in s for s in r2.message)
    assert np.all(r2.diagnostics["periods"] == 2)


def test_traces_of_the_last_period():
    m = _model("IV-1")
    asm, prep, f, a = _batch(m, [1e-3, 2e-3], [10.0, 30.0])
    r = solve_rk4gl(asm, prep, f, a, RK4GLSettings(points_per_period=64, traces=True))
    tr = r.traces
    N = 64
    assert tr["F_T"].shape == (2, N) and np.all(np.isfinite(tr["F_T"]))
    # F_T is the sum of the forces at the excitation node with their signs
    els = asm.network.elements
    tot = sum(s * tr[f"force[{els[i].name}]"] for i, s in asm.layout.excitation_signs().items())
    np.testing.assert_allclose(tot, tr["F_T"], rtol=1e-9, atol=1e-9 * np.abs(tr["F_T"]).max())
    np.testing.assert_allclose(tr["x"], (a[:, None] / 2) * np.sin(2 * np.pi * np.arange(N) / N), atol=1e-15)


# ---------------------------------------------------------------------------
# accuracy: RK4/GL against the transfer function of the linear networks
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["II", "I"])
def test_rk4gl_matches_transfer_function(name):
    m = _model(name)
    f = np.arange(1.0, 51.0)
    amp = np.full(f.shape, 1e-3)
    asm, prep, f, a = _batch(m, amp, f)
    r = solve_rk4gl(asm, prep, f, a, RK4GLSettings(points_per_period=256, tolerance=1e-3))
    K_tf = asm.stiffness(prep, 2j * np.pi * f)
    assert r.converged.all()
    assert np.max(np.abs(np.abs(r.K) / np.abs(K_tf) - 1)) < 2e-3
    assert np.max(np.abs(np.degrees(np.angle(r.K) - np.angle(K_tf)))) < 0.1


@pytest.mark.slow
@pytest.mark.parametrize("name", ["IV-1", "III"])
def test_fast_equals_reference_more_rows(name):
    asm, prep, f, a = _batch(_model(name), [1e-4, 5e-4, 1e-3, 2e-3, 2e-3], [1.0, 8.0, 15.0, 33.0, 50.0])
    s = RK4GLSettings(points_per_period=128)
    r = solve_rk4gl(asm, prep, f, a, s)
    ref = solve_reference(asm, prep, f, a, s)
    np.testing.assert_array_equal(r.diagnostics["periods"], ref.diagnostics["periods"])
    assert np.max(np.abs(r.K / ref.K - 1)) < 1e-9


def test_newton_path_equals_block_path():
    """The original batched Newton solve (algebraic="newton") gives the same steady state."""
    asm, prep, f, a = _batch(_model("IV-1"), [1e-4, 2e-3, 2e-3], [3.0, 12.0, 45.0])
    s = dict(points_per_period=64)
    r = solve_rk4gl(asm, prep, f, a, RK4GLSettings(**s))
    rn = solve_rk4gl(asm, prep, f, a, RK4GLSettings(algebraic="newton", **s))
    assert asm.stepper(prep, newton=True).fallback
    np.testing.assert_array_equal(r.diagnostics["periods"], rn.diagnostics["periods"])
    assert np.max(np.abs(r.K / rn.K - 1)) < 1e-9


RUBBER_ONLY = """
bushframe: 1
name: rubber-only
pressure_datum: gauge
parameters:
  k_r:   {value: 1.0e6, unit: N/m}
  eta_r: {value: 8.0e4, unit: N*s^a/m}
  alpha_r: {value: 0.25}
  c_v:   {value: 300.0, unit: N*s/m}
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
  - {name: viscous, type: fractional_damper, between: [sleeve, ground], eta: c_v, alpha: 1}
excitation: {node: sleeve}
solver: {method: rk4gl}
"""


def test_network_without_algebraic_unknowns():
    """Only the excitation node: no unknowns, the viscous damper reads the excitation velocity."""
    m = _model_from_text(RUBBER_ONLY)
    asm, prep, f, a = _batch(m, [1e-3, 1e-3], [4.0, 25.0])
    assert asm.layout.m == 0 and asm.stepper(prep).fallback == ""
    s = RK4GLSettings(points_per_period=128)
    r = solve_rk4gl(asm, prep, f, a, s)
    ref = solve_reference(asm, prep, f, a, s)
    assert r.converged.all()
    assert np.max(np.abs(r.K / ref.K - 1)) < 1e-12
    K_tf = asm.stiffness(prep, 2j * np.pi * f)
    assert np.max(np.abs(r.K / K_tf - 1)) < 3e-3


def test_fallback_stepper_equals_block_stepper(monkeypatch):
    """Without a block plan (structurally singular for the batch) the stepper uses Newton."""
    asm, prep, f, a = _batch(_model("II"), [1e-3, 2e-3], [5.0, 20.0])
    s = RK4GLSettings(points_per_period=64)
    r = solve_rk4gl(asm, prep, f, a, s)
    monkeypatch.setattr(type(asm), "block_plan", lambda self, prep: None)
    assert asm.stepper(prep).fallback.startswith("equations structurally singular")
    r2 = solve_rk4gl(asm, prep, f, a, s)
    np.testing.assert_array_equal(r.diagnostics["periods"], r2.diagnostics["periods"])
    assert np.max(np.abs(r.K / r2.K - 1)) < 1e-9
