"""Generic assembler: reduced states, transfer functions against the paper, variants, invalid networks."""
from __future__ import annotations

import numpy as np
import pytest

from bushframe.errors import BushframeError, InputError
from bushframe.model import load_model
from bushframe.schema import network_from_data
from bushframe.yamlio import load_yaml
from bushframe.model import Model
from bushframe.sweep import run

from conftest import MODEL_DEFS


def model_from_text(text: str, name: str = "test.yaml") -> Model:
    data, loc = load_yaml(name, text=text)
    return Model(network_from_data(data, loc), name)


def eq12_stiffness(p: dict, s: np.ndarray) -> np.ndarray:
    """Paper eq. (12a) with B1..B13 of eq. (12b-n), coded independently of the assembler."""
    k_c, eta_c, a_c = p["k_c"], p["eta_c"], p["alpha_c"]
    k_r, eta_r, a_r = p["k_r"], p["eta_r"], p["alpha_r"]
    I, R, Ax, Ac = p["I_i"], p["R_i"], p["A_x"], p["A_c"]
    B1 = 2 * k_c * k_r / (I * Ac**2)
    B2 = 2 * eta_c * k_r / (I * Ac**2)
    B3 = 2 * k_c * eta_r / (I * Ac**2)
    B4 = 2 * eta_c * eta_r / (I * Ac**2)
    B5 = R / I * (k_r + 2 * Ax**2 * k_c / Ac**2)
    B6 = 2 * R * Ax**2 * eta_c / (I * Ac**2)
    B7 = R * eta_r / I
    B8 = k_r + 2 * Ax**2 * k_c / Ac**2
    B9 = 2 * eta_c * Ax**2 / Ac**2
    B10 = eta_r
    B11 = 2 * k_c / (I * Ac**2)
    B12 = 2 * eta_c / (I * Ac**2)
    B13 = R / I
    num = (B10 * s**(2 + a_r) + B9 * s**(2 + a_c) + B8 * s**2 + B7 * s**(1 + a_r) + B6 * s**(1 + a_c)
           + B5 * s + B4 * s**(a_c + a_r) + B3 * s**a_r + B2 * s**a_c + B1)
    den = s**2 + B13 * s + B12 * s**a_c + B11
    return num / den


@pytest.mark.parametrize("override", [{}, {"alpha_c": 0.7, "alpha_r": 0.45, "eta_c": 4e4, "R_i": 2e9},
                                      {"A_x": 2.5e-3, "A_c": 4e-3, "k_c": 5e5, "I_i": 8e6}])
def test_model_II_transfer_function_equals_eq12(override):
    m = load_model(MODEL_DEFS / "II.yaml", override)
    f = np.linspace(0.5, 80, 160)
    s = 2j * np.pi * f
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.full(f.shape, 1e-3)), len(f))
    K = asm.stiffness(prep, s)
    p = {k: float(v.value) for k, v in m.parameters.items()}
    K_ref = eq12_stiffness(p, s)
    assert np.max(np.abs(K / K_ref - 1)) < 1e-10
    # also at a general complex s (not only on the imaginary axis)
    s2 = np.array([3.0 + 40j, 50 - 7j, 0.2 + 0.1j])
    prep2 = asm.prepare(m.parameters.evaluate(np.full(3, 1e-3)), 3)
    assert np.max(np.abs(asm.stiffness(prep2, s2) / eq12_stiffness(p, s2) - 1)) < 1e-10


def test_reduced_states_are_the_papers():
    """Massless walls and no fluid compliance: state {y1, y2, q} (eq. 24); model III keeps pressures."""
    asm = load_model(MODEL_DEFS / "IV-1.yaml").assembly()
    assert asm.layout.state_names == ["u[wall1]", "u[wall2]", "q[track_inertance]"]
    asm3 = load_model(MODEL_DEFS / "III.yaml").assembly()
    assert sorted(asm3.layout.state_names) == ["dp[compliance1]", "dp[compliance2]", "q[track_inertance]"]


def test_rest_state_has_absolute_rest_pressure():
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.array([1e-3])), 1)
    y = asm.rest_unknowns(prep)
    P = asm.layout.pressures(y)
    # V_c(p0) = V_c0 with the baseline cubic, so both chambers rest at p0 = 121.3 kPa
    for node in ("chamber1", "chamber2"):
        assert P[0, asm.layout.hyd_column[node]] == pytest.approx(1.213e5, rel=1e-4)


def test_model_I_linear_limit_closed_form():
    """Model I: K = k_r + eta_r s + 2 A_x^2 ... (closed form from eq. 1-3 with C_f = C)."""
    m = load_model(MODEL_DEFS / "I.yaml")
    f = np.linspace(1, 50, 50)
    s = 2j * np.pi * f
    p = {k: float(v.value) for k, v in m.parameters.items()}
    # continuity with compliances: C s P1 = A_x s X - Q, C s P2 = -A_x s X + Q, I s Q = P1 - P2 - R Q
    Zt = p["I_i"] * s + p["R_i"]
    Q = 2 * p["A_x"] * s * p["C"] ** -1 / (Zt * s + 2 / p["C"]) * 1  # from the three equations
    P1 = (p["A_x"] * s - Q) / (p["C"] * s)
    K_ref = p["k_r"] + p["eta_r"] * s + 2 * p["A_x"] * P1
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.full(f.shape, 1e-3)), len(f))
    assert np.max(np.abs(asm.stiffness(prep, s) / K_ref - 1)) < 1e-12


TWO_TRACKS = """
bushframe: 1
name: two-tracks
parameters:
  k_r: 1000 N/mm
  eta_r: {value: 8.0e4, unit: N*s^a/m}
  alpha_r: 0.25
  A_x: 3.0e-3 m^2
  A_c: 3.0e-3 m^2
  k_c: 3.0e5 N/m
  eta_c: {value: 1.5e4, unit: N*s^a/m}
  alpha_c: 0.3
  I_i: 1.2e7 kg/m^4
  R_i: 6.0e8 N*s/m^5
  I_2: 3.0e7 kg/m^4
  R_2: 1.0e9 N*s/m^5
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
  - {name: pumping, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [c1, c2], A: A_x}
  - {name: w1a, type: pumping_area, mechanical: [w1, ground], hydraulic: [ground, c1], A: A_c}
  - {name: w1k, type: spring, between: [w1, ground], k: k_c}
  - {name: w1d, type: fractional_damper, between: [w1, ground], eta: eta_c, alpha: alpha_c}
  - {name: w2a, type: pumping_area, mechanical: [w2, ground], hydraulic: [ground, c2], A: A_c}
  - {name: w2k, type: spring, between: [w2, ground], k: k_c}
  - {name: w2d, type: fractional_damper, between: [w2, ground], eta: eta_c, alpha: alpha_c}
  - {name: t1I, type: inertance, between: [c1, n1], I: I_i}
  - {name: t1R, type: resistor, between: [n1, c2], R: R_i}
  - {name: t2I, type: inertance, between: [c1, n2], I: I_2}
  - {name: t2R, type: resistor, between: [n2, c2], R: R_2}
excitation: {node: sleeve}
"""


def _two_track_closed_form(p, s):
    """Eq. (8) with two parallel tracks: admittance of the tracks adds."""
    Zc = p["k_c"] + p["eta_c"] * s ** p["alpha_c"]          # wall impedance (force/displacement)
    Cw = p["A_c"] ** 2 / Zc                                   # wall compliance seen by the chamber
    Y = 1 / (p["I_i"] * s + p["R_i"]) + 1 / (p["I_2"] * s + p["R_2"])
    # Cw s P1 = A_x s X - Q, Cw s P2 = -A_x s X + Q, Q = Y (P1 - P2)  ->  P1 = -P2
    P1 = p["A_x"] * s / (Cw * s + 2 * Y)
    return p["k_r"] + p["eta_r"] * s ** p["alpha_r"] + 2 * p["A_x"] * P1


def test_variant_two_parallel_tracks_matches_closed_form():
    m = model_from_text(TWO_TRACKS)
    asm = m.assembly()
    assert asm.layout.state_names == ["u[w1]", "u[w2]", "q[t1I]", "q[t2I]"]
    f = np.linspace(1, 50, 50)
    s = 2j * np.pi * f
    prep = asm.prepare(m.parameters.evaluate(np.full(f.shape, 1e-3)), len(f))
    p = {k: float(v.value) for k, v in m.parameters.items()}
    assert np.max(np.abs(asm.stiffness(prep, s) / _two_track_closed_form(p, s) - 1)) < 1e-10


def test_variant_resistor_only_track_runs_in_time_domain():
    """A track with a resistor and no inertance: no flow state; RK4/GL agrees with the TF."""
    text = TWO_TRACKS.replace("""  - {name: t1I, type: inertance, between: [c1, n1], I: I_i}
  - {name: t1R, type: resistor, between: [n1, c2], R: R_i}
""", "").replace("between: [c1, n2], I: I_2}", "between: [c1, n2], I: I_2}").replace(
        "  - {name: t2I, type: inertance, between: [c1, n2], I: I_2}\n  - {name: t2R, type: resistor, between: [n2, c2], R: R_2}\n",
        "  - {name: orifice, type: resistor, between: [c1, c2], R: R_2}\n")
    m = model_from_text(text)
    asm = m.assembly()
    assert asm.layout.state_names == ["u[w1]", "u[w2]"]
    from bushframe.solvers.rk4gl import RK4GLSettings
    r = run(m, [1e-3], [2.0, 10.0, 40.0], method="rk4gl", settings=RK4GLSettings(points_per_period=256))
    rt = run(m, [1e-3], [2.0, 10.0, 40.0], method="tf")
    assert np.all(r.converged)
    assert np.max(np.abs(np.abs(r.K) / np.abs(rt.K) - 1)) < 2e-3
    assert np.max(np.abs(r.loss_angle_deg - rt.loss_angle_deg)) < 0.1


@pytest.mark.parametrize("mutation, needle", [
    # a node joined only to inertances has no defined pressure
    (("  - {name: t1R, type: resistor, between: [n1, c2], R: R_i}\n",
      "  - {name: t1R, type: inertance, between: [n1, c2], I: I_2}\n"), "pressure is not determined"),
    # a wall with a spring only and a compliance chamber: its velocity is not fixed
    (("  - {name: w1a, type: pumping_area, mechanical: [w1, ground], hydraulic: [ground, c1], A: A_c}\n", ""),
     "cannot be assembled"),
])
def test_unassemblable_networks_are_refused(mutation, needle):
    text = TWO_TRACKS.replace(*mutation)
    with pytest.raises(BushframeError) as exc:
        model_from_text(text).assembly()
    assert needle in str(exc.value)
    assert "test.yaml" in str(exc.value)


def test_floating_node_is_refused():
    bad = TWO_TRACKS.replace("network:\n", "network:\n  - {name: stray, type: spring, between: [island1, island2], k: k_c}\n")
    with pytest.raises(InputError) as exc:
        model_from_text(bad)
    msg = str(exc.value)
    assert "floating" in msg and "island1" in msg and "test.yaml:" in msg


def test_node_in_two_domains_is_refused():
    bad = TWO_TRACKS.replace("between: [c1, n1], I: I_i}", "between: [w1, n1], I: I_i}")
    with pytest.raises(InputError) as exc:
        model_from_text(bad)
    assert "w1" in str(exc.value) and "domain" in str(exc.value)


def test_one_nonfinite_row_does_not_spoil_the_batch_newton():
    """Batched Newton: a diverged row (NaN state) is reported alone; the other rows converge."""
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    asm = m.assembly()
    B = 4
    prep = asm.prepare(m.parameters.evaluate(np.full(B, 1e-3)), B)
    z = asm.rest_state(prep)
    z[:, 0] = [1e-5, np.nan, -2e-5, 3e-5]
    y0 = asm.rest_unknowns(prep)
    xdot = np.full(B, 0.01)
    d = {i: np.zeros(B) for i in asm.layout.frac}
    y, ok, _ = asm.solve(prep, z, np.zeros(B), xdot, d, y0)
    assert ok.tolist() == [True, False, True, True]
    fz = asm.frozen(prep, z, np.zeros(B), xdot, d)
    r0 = asm.evaluate(prep, fz, y0, jac=False)[0]
    r = asm.evaluate(prep, fz, y, jac=False)[0]
    good = [0, 2, 3]
    assert np.all(np.isfinite(y[good]))
    assert np.all(np.abs(r[good]) <= 1e-9 * np.abs(r0[good]).max(axis=1, keepdims=True) + 1e-12)


# ---------------------------------------------------------------------------
# the assembler's graph algorithms (pure Python, no scipy.sparse at start-up)
# ---------------------------------------------------------------------------

def _brute_matching_size(inc):
    import itertools

    n, m = inc.shape
    best = 0
    for k in range(min(n, m), 0, -1):
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                if all(inc[r, c] for r, c in zip(rows, cols)):
                    return k
    return best


def test_maximum_matching_is_a_valid_maximum_matching():
    from bushframe.assembler.graph import maximum_matching

    rng = np.random.default_rng(4)
    for _ in range(300):
        n, m = rng.integers(1, 6), rng.integers(1, 6)
        inc = rng.random((n, m)) < rng.uniform(0.15, 0.7)
        match = maximum_matching(inc)
        used = match[match >= 0]
        assert len(set(used.tolist())) == len(used)                       # a column at most once
        assert all(inc[r, c] for r, c in enumerate(match) if c >= 0)      # only edges
        assert len(used) == _brute_matching_size(inc)                     # maximum


def test_strong_components_partition_by_mutual_reachability():
    from bushframe.assembler.graph import strong_components

    rng = np.random.default_rng(5)
    for _ in range(300):
        n = int(rng.integers(1, 9))
        adj = rng.random((n, n)) < rng.uniform(0.05, 0.5)
        reach = adj | np.eye(n, dtype=bool)
        for k in range(n):                                                # transitive closure
            reach |= reach[:, [k]] & reach[[k], :]
        ncomp, labels = strong_components(adj)
        assert ncomp == len(set(labels.tolist())) and labels.min() >= 0
        same = reach & reach.T
        assert np.array_equal(labels[:, None] == labels[None, :], same)


@pytest.mark.parametrize("name", ["I", "II", "III", "IV-0", "IV-1", "IV-2"])
def test_shipped_models_have_a_unique_matching(name):
    """Every block of the shipped models is 1 x 1: the perfect matching is unique, so the block plan
    (and every number of the time-marching solvers) does not depend on the matching algorithm."""
    m = load_model(MODEL_DEFS / f"{name}.yaml")
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.full(2, 1e-3)), 2)
    plan = asm.block_plan(prep)
    assert all(len(br) == 1 for lv in plan.levels for br, _ in lv.blocks)


def test_rest_unknowns_are_solved_once_per_parameter_set_and_equal_the_rows_alone():
    # IV-2's parameters depend on the amplitude: a sweep repeats 4 parameter sets over its frequencies; the
    # chamber volumes at rest differ here too, so that the rest pressures differ between the sets
    m = load_model(MODEL_DEFS / "IV-2.yaml")
    asm = m.assembly()
    amp = np.repeat([1e-4, 5e-4, 1e-3, 2e-3], 5)
    values = m.parameters.evaluate(amp)
    values["V_c0"] = values["V_c0"] * (1.0 + 1e-3 * np.repeat(np.arange(4), 5))
    prep = asm.prepare(values, len(amp))
    first, inverse = prep.distinct()
    assert len(first) == 4 and np.array_equal(first[inverse], np.repeat([0, 5, 10, 15], 5))   # each row's set
    y = asm.rest_unknowns(prep)
    for b in range(len(amp)):
        alone = asm.rest_unknowns(prep.take(np.array([b])))[0]
        np.testing.assert_array_equal(y[b], alone)
    assert not np.allclose(y[0], y[-1])          # the sets differ at rest (the chamber pressures)
