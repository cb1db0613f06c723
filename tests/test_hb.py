"""Harmonic balance (``bushframe.solvers.hb``): linear exactness, RK4/GL agreement, III = IV-0, failures.

The default run stays well under a minute; the 200-point RK4/GL comparisons
(baseline and far from it) are marked ``slow``.
"""
from __future__ import annotations

import numpy as np
import pytest

from bushframe.element import MechanicalElement, ParamSpec
from bushframe.model import Model, load_model
from bushframe.registry import registry
from bushframe.schema import network_from_data
from bushframe.solvers import Reason, SteadyState
from bushframe.solvers.hb import HBSettings, solve_hb
from bushframe.solvers.rk4gl import RK4GLSettings, solve_rk4gl
from bushframe.sweep import batch_grid, run
from bushframe.yamlio import load_yaml

from conftest import MODEL_DEFS, interrupt_after

#: HB resolution for the accuracy comparisons (the solver default k_tol = 1e-3 is tuned for speed)
ACCURATE = HBSettings(k_tol=1e-5)

AMPS_M = np.array([0.1, 0.5, 1.0, 2.0]) * 1e-3      # default sweep, peak-to-peak [m]
FREQS_HZ = np.arange(1.0, 51.0)                    # [Hz]


def _model_from_text(text: str, name: str = "test.yaml") -> Model:
    data, loc = load_yaml(name, text=text)
    return Model(network_from_data(data, loc), name)


def _batch(model: Model, amps=AMPS_M, freqs=FREQS_HZ):
    amp, freq = batch_grid(amps, freqs)
    asm = model.assembly()
    return asm, asm.prepare(model.parameters.evaluate(amp), len(amp)), freq, amp


def _rel(a, b):
    return np.abs(a - b) / np.abs(b)


def _loss_deg(K):
    return np.degrees(np.angle(K))


# ---------------------------------------------------------------------------
# networks built in the tests
# ---------------------------------------------------------------------------

#: Model II with a second inertia track (own inertance and resistance) in parallel.
TWO_TRACKS = """
bushframe: 1
name: II-two-tracks
pressure_datum: gauge
parameters:
  k_r:     {value: 1000 N/mm}
  eta_r:   {value: 8.0e4, unit: N*s^a/m}
  alpha_r: {value: 0.25}
  A_x:     {value: 3.0e-3, unit: m^2}
  A_c:     {value: 3.0e-3, unit: m^2}
  k_c:     {value: 3.0e5, unit: N/m}
  eta_c:   {value: 1.5e4, unit: N*s^a/m}
  alpha_c: {value: 0.3}
  I_i:     {value: 1.2e7, unit: kg/m^4}
  R_i:     {value: 6.0e8, unit: N*s/m^5}
  I_2:     {value: 3.0e7, unit: kg/m^4}
  R_2:     {value: 2.0e9, unit: N*s/m^5}
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
  - {name: pumping, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [chamber1, chamber2], A: A_x}
  - {name: wall1_area, type: pumping_area, mechanical: [wall1, ground], hydraulic: [ground, chamber1], A: A_c}
  - {name: wall1_spring, type: spring, between: [wall1, ground], k: k_c}
  - {name: wall1_damper, type: fractional_damper, between: [wall1, ground], eta: eta_c, alpha: alpha_c}
  - {name: wall2_area, type: pumping_area, mechanical: [wall2, ground], hydraulic: [ground, chamber2], A: A_c}
  - {name: wall2_spring, type: spring, between: [wall2, ground], k: k_c}
  - {name: wall2_damper, type: fractional_damper, between: [wall2, ground], eta: eta_c, alpha: alpha_c}
  - {name: track_inertance, type: inertance, between: [chamber1, track], I: I_i}
  - {name: track_resistance, type: resistor, between: [track, chamber2], R: R_i}
  - {name: track2_inertance, type: inertance, between: [chamber1, track2], I: I_2}
  - {name: track2_resistance, type: resistor, between: [track2, chamber2], R: R_2}
excitation: {node: sleeve}
"""

#: Rubber path only: no states, no algebraic unknowns.
RUBBER_ONLY = """
bushframe: 1
name: rubber
parameters:
  k_r:     {value: 1000 N/mm}
  eta_r:   {value: 8.0e4, unit: N*s^a/m}
  alpha_r: {value: 0.25}
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
excitation: {node: sleeve}
"""


class _Maxwell(MechanicalElement):
    """Test element with an internal state: spring k in series with a dashpot c.

    State ``w`` is the dashpot stroke; ``F = k (u - w)``, ``dw/dt = F / c``;
    only the time law (finite-difference partials of the contract) is given.
    """

    type_name = "hb_test_maxwell"
    summary = law = "Maxwell element (test)"
    parameters = (ParamSpec("k", "N/m", min=0.0), ParamSpec("c", "N*s/m", min=0.0, min_inclusive=False))
    states = ("w",)
    depends_on = ("u",)

    def force(self, p, u, v, d, z):
        return p["k"] * (u - z[0])

    def state_rhs(self, p, u, v, d, z):
        return (p["k"] * (u - z[0]) / p["c"])[None]

    def impedance(self, p, s):
        s = np.asarray(s, dtype=complex)
        return p["k"] * p["c"] * s / (p["k"] + p["c"] * s)


MAXWELL_NET = """
bushframe: 1
name: maxwell
parameters:
  k_r: {value: 1000 N/mm}
  A_x: {value: 3.0e-3, unit: m^2}
  A_c: {value: 3.0e-3, unit: m^2}
  k_c: {value: 3.0e5, unit: N/m}
  I_i: {value: 1.2e7, unit: kg/m^4}
  R_i: {value: 6.0e8, unit: N*s/m^5}
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_maxwell, type: hb_test_maxwell, between: [sleeve, ground], k: 4.0e5, c: 3.0e3}
  - {name: pumping, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [chamber1, chamber2], A: A_x}
  - {name: wall1_area, type: pumping_area, mechanical: [wall1, ground], hydraulic: [ground, chamber1], A: A_c}
  - {name: wall1_spring, type: spring, between: [wall1, ground], k: k_c}
  - {name: wall1_maxwell, type: hb_test_maxwell, between: [wall1, ground], k: 2.0e5, c: 1.0e3}
  - {name: wall2_area, type: pumping_area, mechanical: [wall2, ground], hydraulic: [ground, chamber2], A: A_c}
  - {name: wall2_spring, type: spring, between: [wall2, ground], k: k_c}
  - {name: wall2_maxwell, type: hb_test_maxwell, between: [wall2, ground], k: 2.0e5, c: 1.0e3}
  - {name: track_inertance, type: inertance, between: [chamber1, track], I: I_i}
  - {name: track_resistance, type: resistor, between: [track, chamber2], R: R_i}
excitation: {node: sleeve}
"""


@pytest.fixture
def maxwell_model():
    registry.add(_Maxwell, origin="tests/test_hb.py")
    try:
        yield _model_from_text(MAXWELL_NET)
    finally:
        registry.remove(_Maxwell.type_name)


# ---------------------------------------------------------------------------
# 1. linear networks: HB == K(i w) of the transfer function, all 200 points
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("source", ["I", "II", "two-tracks", "rubber-only"])
def test_linear_network_equals_transfer_function(source):
    if source in ("I", "II"):
        model = load_model(MODEL_DEFS / f"{source}.yaml")
    else:
        model = _model_from_text(TWO_TRACKS if source == "two-tracks" else RUBBER_ONLY)
    asm, prep, freq, amp = _batch(model)
    res = solve_hb(asm, prep, freq, amp)
    assert isinstance(res, SteadyState) and res.method == "hb"
    assert res.K.shape == (200,) and res.converged.all()
    K_tf = asm.stiffness(prep, 2j * np.pi * freq)
    assert np.max(_rel(res.K, K_tf)) < 1e-9
    d = res.diagnostics
    assert np.all(res.message == "") and np.all(res.reason == Reason.OK)
    assert d["harmonics"].dtype.kind == "i" and np.all(d["harmonics"] >= 8)
    assert d["harmonic_ratio_2_5"].shape == (200, 4)
    assert np.nanmax(d["harmonic_ratio_2_5"]) < 1e-10        # a linear network makes no harmonics
    assert np.all(d["residual"] < 1e-8)


def test_internal_state_element_with_time_law_only(maxwell_model):
    """Internal states and finite-difference partials: still K(i w) of the network."""
    asm, prep, freq, amp = _batch(maxwell_model, amps=AMPS_M[[0, 3]], freqs=np.array([1.0, 7.0, 12.0, 30.0]))
    res = solve_hb(asm, prep, freq, amp)
    assert res.converged.all()
    assert np.max(_rel(res.K, asm.stiffness(prep, 2j * np.pi * freq))) < 1e-9


def test_linear_traces_are_the_harmonic_response():
    model = load_model(MODEL_DEFS / "II.yaml")
    asm, prep, freq, amp = _batch(model, amps=AMPS_M[[1]], freqs=np.array([5.0, 12.0, 40.0]))
    res = solve_hb(asm, prep, freq, amp, HBSettings(traces=True, trace_points=64))
    tr = res.traces
    K = asm.stiffness(prep, 2j * np.pi * freq)
    th = 2 * np.pi * np.arange(64) / 64
    x = 0.5 * amp[:, None] * np.sin(th)
    np.testing.assert_allclose(tr["x"], x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(tr["t"][:, 1], 1.0 / (64 * freq), rtol=1e-12)
    # F_T(t) = Re(K X e^{i w t}) with X the e^{i w t} amplitude of x
    FT = np.real(K[:, None] * (-0.5j * amp[:, None]) * np.exp(1j * th))
    np.testing.assert_allclose(tr["F_T"], FT, rtol=0, atol=1e-9 * np.abs(FT).max())
    for name in ("force[rubber_spring]", "force[pumping]", "p[chamber1]", "u[wall1]", "q[track_inertance]"):
        assert tr[name].shape == (3, 64) and np.all(np.isfinite(tr[name]))
    # F_T is the sum of the element forces at the excitation node, with their signs
    tot = sum(s * tr[f"force[{n}]"] for n, s in tr["excitation_contribution"].items())
    np.testing.assert_allclose(tot, tr["F_T"], rtol=0, atol=1e-9 * np.abs(FT).max())


# ---------------------------------------------------------------------------
# 2. nonlinear IV-1 against RK4/GL
# ---------------------------------------------------------------------------

def _iv1(values=None):
    model = load_model(MODEL_DEFS / "IV-1.yaml")
    return model.with_values(values) if values else model


def test_IV1_agrees_with_rk4gl_and_gl_refinement_converges_to_hb():
    """Subset 2 amplitudes x 6 frequencies; N_h = 128 and 256 (RK4/GL error is first order in 1/N_h).

    Measured: N_h = 256 differs from HB by 3.8e-4 in |K| and 0.045 deg (N_h = 128: 7.6e-4,
    0.090 deg); the extrapolation 2 K(256) - K(128) by 1.3e-4 (complex) and 0.001 deg.
    """
    model = _iv1()
    asm, prep, freq, amp = _batch(model, amps=np.array([0.5, 2.0]) * 1e-3,
                                  freqs=np.array([3.0, 8.0, 12.0, 20.0, 35.0, 50.0]))
    hb = solve_hb(asm, prep, freq, amp, ACCURATE)
    assert hb.converged.all()
    K = {}
    for N in (128, 256):
        r = solve_rk4gl(asm, prep, freq, amp, RK4GLSettings(points_per_period=N, tolerance=1e-5))
        assert r.converged.all()
        K[N] = r.K
    err = {N: _rel(np.abs(K[N]), np.abs(hb.K)) for N in K}
    dphi = {N: np.abs(_loss_deg(K[N]) - _loss_deg(hb.K)) for N in K}
    # the finer RK4/GL is within 0.2 % in |K| and 0.1 deg of HB
    assert np.max(err[256]) < 2e-3 and np.max(dphi[256]) < 0.1
    # first-order convergence of RK4/GL towards HB: halving h halves the difference ...
    assert np.max(err[256]) < 0.65 * np.max(err[128]) and np.max(dphi[256]) < 0.65 * np.max(dphi[128])
    # ... and the Richardson extrapolation 2 K(2N) - K(N) lands on HB (to the steady-state
    # tolerance of RK4/GL; measured 1.3e-4 complex, 0.001 deg)
    KR = 2 * K[256] - K[128]
    assert np.max(_rel(KR, hb.K)) < 3e-4
    assert np.max(np.abs(_loss_deg(KR) - _loss_deg(hb.K))) < 5e-3


FAR = {"eta_c": 3 * 1.5e4, "mu_c": 5 * 4.0, "alpha_c": 0.6}


@pytest.mark.slow
@pytest.mark.parametrize("values", [None, FAR], ids=["baseline", "far"])
def test_IV1_full_sweep_agrees_with_rk4gl(values):
    """All 200 points; RK4/GL at N_h = 256 and 512 (tolerance 1e-6) and their Richardson extrapolation.

    Measured (this machine): baseline, N_h = 512: 6.8e-4 in |K|, 0.032 deg; Richardson 2.9e-5,
    0.0008 deg. Far from it (eta_c x3, mu_c x5, alpha_c = 0.6) the first-order GL error is larger
    (N_h = 512: 3.0e-3, 0.15 deg; halving with N_h), Richardson 8.9e-5, 0.0044 deg.
    """
    model = _iv1(values)
    asm, prep, freq, amp = _batch(model)
    # far from the baseline four rows (0.5 mm, 23-26 Hz) settle to 1e-5 only at H = 160: room for them
    hb = solve_hb(asm, prep, freq, amp, ACCURATE.replace(max_harmonics=256))
    assert hb.converged.all()
    K = {}
    for N in (256, 512):
        r = solve_rk4gl(asm, prep, freq, amp, RK4GLSettings(points_per_period=N, tolerance=1e-6))
        assert r.converged.all()
        K[N] = r.K
    err = {N: np.max(_rel(np.abs(K[N]), np.abs(hb.K))) for N in K}
    dphi = {N: np.max(np.abs(_loss_deg(K[N]) - _loss_deg(hb.K))) for N in K}
    if values is None:
        assert err[512] < 2e-3 and dphi[512] < 0.1
    # the GL error is first order: it halves from N_h = 256 to 512 ...
    assert 0.4 < err[512] / err[256] < 0.6 and 0.4 < dphi[512] / dphi[256] < 0.6
    # ... and the extrapolated RK4/GL is within 0.02 % and 0.01 deg of HB everywhere
    KR = 2 * K[512] - K[256]
    assert np.max(_rel(np.abs(KR), np.abs(hb.K))) < 2e-4
    assert np.max(np.abs(_loss_deg(KR) - _loss_deg(hb.K))) < 1e-2


def test_IV1_volume_balance_and_odd_symmetry():
    """Incompressible chambers from rest: y2 = -y1 at every instant (the invariant HB imposes on the mean)."""
    model = _iv1()
    asm, prep, freq, amp = _batch(model, amps=np.array([2.0e-3]), freqs=np.array([10.0, 30.0]))
    res = solve_hb(asm, prep, freq, amp, HBSettings(traces=True))
    assert res.converged.all()
    tr = res.traces
    scale = np.max(np.abs(tr["u[wall1]"]))
    np.testing.assert_allclose(tr["u[wall1]"] + tr["u[wall2]"], 0.0, atol=1e-9 * scale)
    # traces are consistent with K: first harmonic of F_T over x's (exactly where the traces are
    # the solution's own instants; the sharp friction force makes the DFT of fewer instants differ)
    F1 = np.fft.rfft(tr["F_T"], axis=1)[:, 1]
    X1 = np.fft.rfft(tr["x"], axis=1)[:, 1]
    own = res.diagnostics["samples"] == tr["t"].shape[1]
    assert np.all(_rel(F1 / X1, res.K)[own] < 1e-9) and np.all(_rel(F1 / X1, res.K) < 1e-4)
    # the symmetric bushing makes odd harmonics only; friction makes a visible 3rd harmonic
    ratio = res.diagnostics["harmonic_ratio_2_5"]
    assert np.all(ratio[:, [0, 2]] < 1e-8) and np.all(ratio[:, 1] > 1e-4)


def test_k_tol_controls_the_resolution():
    model = _iv1()
    asm, prep, freq, amp = _batch(model, amps=np.array([2.0e-3]), freqs=np.array([30.0]))
    loose = solve_hb(asm, prep, freq, amp, HBSettings(k_tol=1e-3))
    tight = solve_hb(asm, prep, freq, amp, HBSettings(k_tol=1e-7, max_samples=8192))
    assert loose.converged.all() and tight.converged.all()
    assert tight.diagnostics["samples"][0] > loose.diagnostics["samples"][0]
    assert _rel(loose.K, tight.K)[0] < 3e-3
    assert tight.diagnostics["k_change"][0] < 1e-7


# ---------------------------------------------------------------------------
# 3. IV-0 and III are the same physics
# ---------------------------------------------------------------------------

def test_IV0_equals_III():
    K = {}
    for name in ("III", "IV-0"):
        asm, prep, freq, amp = _batch(load_model(MODEL_DEFS / f"{name}.yaml"))
        res = solve_hb(asm, prep, freq, amp, ACCURATE)
        assert res.converged.all()
        K[name] = res.K
    assert np.max(_rel(K["IV-0"], K["III"])) < 1e-6


# ---------------------------------------------------------------------------
# 4. failures are reported, not hidden
# ---------------------------------------------------------------------------

def test_non_convergence_is_reported():
    asm, prep, freq, amp = _batch(_iv1(), amps=np.array([2.0e-3]), freqs=np.array([8.0, 12.0, 30.0]))
    res = solve_hb(asm, prep, freq, amp, HBSettings(max_iterations=1, continuation=False))
    assert not res.converged.any()
    assert np.all(np.isnan(res.K))
    assert all("Newton did not converge" in r for r in res.message)


def test_continuation_rescues_rows_the_linear_start_cannot_reach():
    """With 3 Newton iterations per level some 2 mm rows fail from the linearised start, not from a neighbour.

    (The limit applies to the refinement levels too, where continuation does
    not act: some rows still fail there; those it rescued give the same K.)
    """
    asm, prep, freq, amp = _batch(_iv1(), amps=np.array([0.1e-3, 2.0e-3]), freqs=np.arange(1.0, 51.0, 2.0))
    ref = solve_hb(asm, prep, freq, amp, ACCURATE)
    bare = solve_hb(asm, prep, freq, amp, HBSettings(k_tol=1e-5, max_iterations=3, continuation=False))
    cont = solve_hb(asm, prep, freq, amp, HBSettings(k_tol=1e-5, max_iterations=3))
    assert ref.converged.all() and not bare.converged.all()
    assert np.all(cont.converged[bare.converged]) and cont.converged.sum() > bare.converged.sum()
    assert np.max(_rel(cont.K[cont.converged], ref.K[cont.converged])) < 1e-9


def test_unresolved_harmonics_are_reported():
    asm, prep, freq, amp = _batch(_iv1(), amps=np.array([2.0e-3]), freqs=np.array([30.0]))
    res = solve_hb(asm, prep, freq, amp, HBSettings(k_tol=1e-5, max_samples=64))
    assert not res.converged[0] and np.isnan(res.K[0])
    assert "not resolved" in res.message[0] and "max_samples" in res.message[0]
    assert np.isfinite(res.diagnostics["K_last"][0])


# ---------------------------------------------------------------------------
# sweep integration
# ---------------------------------------------------------------------------

def test_sweep_run_with_hb():
    model = _iv1()
    r = run(model, [0.5e-3, 2.0e-3], [5.0, 12.0, 40.0], method="hb")
    assert r.method == "hb" and r.converged.all()
    for key in ("harmonics", "samples", "residual", "reason", "harmonic_ratio_2_5", "k_change"):
        assert key in r.diagnostics
    assert r.settings["k_tol"] == HBSettings().k_tol
    asm, prep, freq, amp = _batch(model, amps=np.array([0.5e-3, 2.0e-3]), freqs=np.array([5.0, 12.0, 40.0]))
    np.testing.assert_allclose(r.K, solve_hb(asm, prep, freq, amp).K, rtol=1e-12)


def test_batch_is_solved_in_parts_with_the_same_result():
    """HBSettings.batch_rows splits a batch into parts (memory, speed): same K, states, traces, interrupts."""
    from bushframe.errors import SolverInterrupted

    m = load_model(MODEL_DEFS / "IV-1.yaml")
    asm = m.assembly()
    amp, freq = batch_grid([1e-4, 2e-3], np.arange(2.0, 22.0, 2.0))
    prep = asm.prepare(m.parameters.evaluate(amp), len(amp))
    whole = solve_hb(asm, prep, freq, amp, HBSettings(k_tol=1e-5, batch_rows=None, traces=True))
    parts = solve_hb(asm, prep, freq, amp, HBSettings(k_tol=1e-5, batch_rows=7, traces=True))
    assert whole.converged.all() and parts.converged.all()
    np.testing.assert_allclose(parts.K, whole.K, rtol=1e-9)
    for k in ("harmonics", "samples"):
        assert np.array_equal(parts.diagnostics[k], whole.diagnostics[k])
    assert parts.message.shape == (20,)
    np.testing.assert_allclose(parts.traces["F_T"], whole.traces["F_T"], rtol=1e-7, atol=1e-9)
    assert len(parts.state) == 20 and parts.state.has.all()
    # a warm start through the parts
    warm = solve_hb(asm, prep, freq, amp, HBSettings(k_tol=1e-5, batch_rows=7), start=parts.state, refine=False)
    np.testing.assert_allclose(warm.K, parts.K, rtol=1e-10)
    # Ctrl-C in the third part: the first two parts are kept whole
    with pytest.raises(SolverInterrupted) as exc:
        solve_hb(asm, prep, freq, amp, HBSettings(k_tol=1e-5, batch_rows=7), progress=interrupt_after(15))
    done, p = exc.value.done, exc.value.partial
    assert done[:14].all() and not done[-1] and p.K.shape == (20,)
    np.testing.assert_allclose(p.K[done], whole.K[done], rtol=1e-9)
    assert np.isnan(p.K[~done]).all() and not p.converged[~done].any()


# ---------------------------------------------------------------------------
# the instants-last kernel and the element diagnostics
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["I", "II", "III", "IV-0", "IV-1", "IV-2"])
def test_kernel_equals_the_assembler_instant_by_instant(name):
    """The kernel's residuals, eliminated partials and Jacobian equal the path through Assembly.evaluate."""
    from bushframe.solvers.hb.machinery import _HB
    from bushframe.solvers.hb.structure import _Rows

    model = load_model(MODEL_DEFS / f"{name}.yaml")
    asm, prep, freq, amp = _batch(model, amps=np.array([1e-4, 2e-3]), freqs=np.array([1.0, 13.0, 40.0]))
    hb = _HB(asm, HBSettings())
    hb.use_block_plan(prep)
    assert hb.kernel is not None
    H, M = 6, 32
    rows = _Rows(hb.structure, prep, 2 * np.pi * freq, amp, asm.rest_state(prep),
                 asm.rest_unknowns(prep) if hb.structure.m else np.zeros((len(freq), 0)))
    Z, Y = hb.linear_start(rows, H, M)
    rng = np.random.default_rng(0)                       # away from any solution
    Z = Z * (1 + 0.3 * rng.standard_normal(Z.shape))
    Y = Y * (1 + 0.1 * rng.standard_normal(Y.shape))
    r_kernel, r_generic = rows.take(np.arange(rows.R)), rows.take(np.arange(rows.R))
    ek = hb.evaluate(r_kernel, Z, Y, H, jac=True)
    kernel, hb.kernel = hb.kernel, None
    eg = hb.evaluate(r_generic, Z, Y, H, jac=True)
    hb.kernel = kernel
    for key in ("Rs", "r", "FT", "Pmin", "phi", "Reff", "Gt", "J"):
        a, b = np.asarray(ek[key]), np.asarray(eg[key])
        assert a.shape == b.shape, key
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(np.max(np.abs(b)), 1e-300), err_msg=key)
    np.testing.assert_allclose(r_kernel.rscale, r_generic.rscale, rtol=1e-12)


def test_element_diagnostics_are_those_of_the_reported_solution():
    """The friction's max |sigma v| equals the one of the final state's own instants (no second solve)."""
    from bushframe.solvers.hb.machinery import _HB
    from bushframe.solvers.hb.structure import _Rows

    model = _iv1()
    asm, prep, freq, amp = _batch(model, amps=np.array([1e-4, 2e-3]), freqs=np.array([2.0, 12.0, 45.0]))
    res = solve_hb(asm, prep, freq, amp, HBSettings())
    assert res.converged.all()
    got = res.element_diagnostics["wall1_friction"]["friction_max_sigma_v"]
    hb = _HB(asm, HBSettings())
    hb.use_block_plan(prep)
    i = next(k for k, e in enumerate(asm.network.elements) if e.name == "wall1_friction")
    sigma = prep.eparams[i]["sigma"]
    for b in range(prep.B):
        Zb, Yb = res.state.Z[b], res.state.Y[b]
        H = (Zb.shape[-1] - 1) // 2
        one = prep.take(np.array([b]))
        rows = _Rows(hb.structure, one, 2 * np.pi * freq[b:b + 1], amp[b:b + 1], asm.rest_state(one),
                     asm.rest_unknowns(one))
        hb.linear_start(rows, H, Yb.shape[0])
        ev = hb.evaluate(rows, Zb[None], Yb[None], H, jac=True)
        v = hb.element_signals(ev)[i]["v"]
        assert got[b] == pytest.approx(np.max(np.abs(sigma[b] * v)), rel=1e-12)


def test_the_harmonics_limit_is_a_level_of_the_ladder():
    """max_harmonics = 128 is reached (not only 80 = 5 x 2^4): rows that need more than 80 harmonics at
    k_tol = 1e-7 converge at 128 and agree with a solve allowed 256; a row that does not settle there says
    between which levels K changed. A limit less than 1.5 times the last level is not used as a level."""
    model = load_model(MODEL_DEFS / "IV-1.yaml")
    amps, freqs = np.array([0.1e-3, 0.5e-3, 0.5e-3]), np.array([13.0, 9.0, 12.0])
    tight = HBSettings(k_tol=1e-7, max_harmonics=128)
    res = [run(model, np.array([a]), np.array([f]), "hb", tight) for a, f in zip(amps, freqs)]
    wide = [run(model, np.array([a]), np.array([f]), "hb", tight.replace(max_harmonics=256))
            for a, f in zip(amps[:2], freqs[:2])]
    for r, w in zip(res[:2], wide):
        assert r.converged[0] and r.diagnostics["harmonics"][0] == 128
        assert w.converged[0] and w.diagnostics["harmonics"][0] == 160
        assert abs(r.K[0] / w.K[0] - 1) < 1e-7
    assert not res[2].converged[0]
    assert "within max_harmonics = 128 (harmonics: K changed by" in res[2].reasons()[0]
    assert "between H = 80 and 128" in res[2].reasons()[0]
    near = run(model, amps[:1], freqs[:1], "hb", tight.replace(max_harmonics=100))   # 100 < 1.5 x 80
    assert not near.converged[0] and near.diagnostics["harmonics"][0] == 80
    assert "within max_harmonics = 100" in near.reasons()[0] and "between H = 40 and 80" in near.reasons()[0]
