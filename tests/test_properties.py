"""Property-based tests (hypothesis) with a fixed, derandomised budget.

* Random valid networks built from the shipped elements assemble, are
  passive, and their small-amplitude steady state equals the transfer
  function: harmonic balance to 1e-4, RK4/GL within its Grünwald-Letnikov
  error (see :func:`test_random_network_rk4gl_matches_transfer_function`:
  the cases are drawn where RK4's step resolves the network, and the share
  that reaches the comparison is asserted and printed, ``-rP``); at a step
  that does not, RK4/GL refuses or warns.
* Random mutations of the shipped model files and of the data file never
  produce a traceback: the result is valid or one located
  :class:`~bushframe.errors.BushframeError`.

Budget (``max_examples``, all ``derandomize=True`` so CI is reproducible):
networks 100 (HB) + 60 (RK4/GL) + 20 (RK4/GL, coarse steps), model-file mutations 1000
(API) + 150 (CLI), data-file mutations 800: 2130 inputs, about 35 s on the 2-core CI machine.
"""
from __future__ import annotations

import re
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, event, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from bushframe.cli import app
from bushframe.data import load_measured
from bushframe.errors import BushframeError, InputError
from bushframe.gl import gl_symbol
from bushframe.model import Model, load_model
from bushframe.schema import network_from_data
from bushframe.solvers.rk4gl import RK4GLSettings
from bushframe.solvers.rk4gl.stability import linear_stability
from bushframe.sweep import run
from bushframe.yamlio import load_yaml

from conftest import DATA_CSV, MODEL_DEFS, MODEL_NAMES

FAST = dict(deadline=None, derandomize=True, suppress_health_check=list(HealthCheck), database=None,
            phases=[Phase.explicit, Phase.generate, Phase.shrink])


# ---------------------------------------------------------------------------
# random valid networks
# ---------------------------------------------------------------------------

def _log(draw, lo, hi):
    return float(10 ** draw(st.floats(np.log10(lo), np.log10(hi))))


@st.composite
def networks(draw):
    """YAML text of a random valid bushing network and the largest fractional order in it.

    Rubber path (spring, optional viscous or fractional damper), a pumping
    area into two chambers, each closed by a wall (area, spring, optional
    fractional damper, optional tanh friction) or by a linear or cubic
    compliance, and one or two tracks between the chambers: an inertance in
    series with a linear resistor (optionally also a turbulent one), or a
    resistor alone. Every track has a linear resistance, so the linearised
    network is damped (a purely turbulent track has zero small-signal
    resistance and its resonance is then set by the amplitude, never by the
    transfer function).
    """
    P, E = {}, []
    alphas = [0.0]

    def par(name, value, unit):
        P[name] = f"{{value: {value!r}, unit: '{unit}'}}"
        return name

    E.append(f"{{name: rubber_spring, type: spring, between: [sleeve, ground], k: {par('k_r', _log(draw, 3e5, 3e6), 'N/m')}}}")
    damp = draw(st.sampled_from(["none", "viscous", "fractional"]))
    if damp != "none":
        a = 1.0 if damp == "viscous" else draw(st.floats(0.2, 0.9))
        alphas.append(a if a < 1 else 0.0)
        E.append(f"{{name: rubber_damper, type: fractional_damper, between: [sleeve, ground], "
                 f"eta: {par('eta_r', _log(draw, 1e3, 1e5), 'N*s^a/m')}, alpha: {a!r}}}")
    E.append(f"{{name: pumping, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [c1, c2], "
             f"A: {par('A_x', _log(draw, 1e-3, 5e-3), 'm^2')}}}")
    kinds = [draw(st.sampled_from(["wall", "wall", "compliance", "cubic"])) for _ in range(2)]
    absolute = "cubic" in kinds
    if absolute:  # chambers joined by a track must rest at the same pressure: p0 (absolute) for both
        kinds = [k if k != "wall" else "cubic" for k in kinds]
    for c, kind in zip(("c1", "c2"), kinds):
        if kind == "wall":
            w = f"w{c[1]}"
            E.append(f"{{name: {w}_area, type: pumping_area, mechanical: [{w}, ground], hydraulic: [ground, {c}], "
                     f"A: {par(f'A_{w}', _log(draw, 1e-3, 5e-3), 'm^2')}}}")
            E.append(f"{{name: {w}_spring, type: spring, between: [{w}, ground], k: {par(f'k_{w}', _log(draw, 1e5, 1e6), 'N/m')}}}")
            if draw(st.booleans()):
                a = draw(st.floats(0.2, 0.9))
                alphas.append(a)
                E.append(f"{{name: {w}_damper, type: fractional_damper, between: [{w}, ground], "
                         f"eta: {par(f'eta_{w}', _log(draw, 3e3, 5e4), 'N*s^a/m')}, alpha: {a!r}}}")
            if draw(st.booleans()):
                E.append(f"{{name: {w}_friction, type: tanh_friction, between: [{w}, ground], "
                         f"mu: {par(f'mu_{w}', _log(draw, 1.0, 10.0), 'N')}, sigma: {par(f'sigma_{w}', _log(draw, 100, 3000), 's/m')}}}")
        elif kind == "compliance":
            E.append(f"{{name: {c}_compliance, type: compliance, between: [{c}, ground], "
                     f"C: {par(f'C_{c}', _log(draw, 1e-11, 1e-10), 'm^5/N')}" + (", p0: 1.213e5}" if absolute else "}"))
        else:
            E.append(f"{{name: {c}_compliance, type: cubic_compliance, between: [{c}, ground], beta_C1: 3.45218e-11, "
                     f"beta_C2: -2.2278e-17, beta_C3: 2.0e-23, p0: 1.213e5}}")
    n_tracks = draw(st.integers(1, 2))
    for t in range(n_tracks):
        kind = draw(st.sampled_from(["inertance", "inertance", "inertance_turbulent", "orifice"]))
        R = par(f"R_{t}", _log(draw, 2e8, 5e9), "N*s/m^5")
        if kind == "orifice":
            E.append(f"{{name: orifice{t}, type: resistor, between: [c1, c2], R: {R}}}")
            continue
        E.append(f"{{name: track{t}_I, type: inertance, between: [c1, n{t}], I: {par(f'I_{t}', _log(draw, 5e6, 3e7), 'kg/m^4')}}}")
        if kind == "inertance_turbulent":
            E.append(f"{{name: track{t}_T, type: turbulent_resistor, between: [n{t}, m{t}], xi: 2.0, beta: 1.52e11}}")
            E.append(f"{{name: track{t}_R, type: resistor, between: [m{t}, c2], R: {R}}}")
        else:
            E.append(f"{{name: track{t}_R, type: resistor, between: [n{t}, c2], R: {R}}}")
    text = (f"bushframe: 1\nname: random\npressure_datum: {'absolute' if absolute else 'gauge'}\nparameters:\n"
            + "".join(f"  {k}: {v}\n" for k, v in P.items())
            + "network:\n" + "".join(f"  - {e}\n" for e in E) + "excitation: {node: sleeve}\n")
    return text, max(alphas)


def _model(text: str) -> Model:
    data, loc = load_yaml("random.yaml", text=text)
    m = Model(network_from_data(data, loc), "random.yaml")
    m.check_rest()
    return m


def _k_gl(m: Model, freqs, amp, n_h: int) -> np.ndarray:
    """Transfer function with each fractional impedance ``eta (i w)^a`` replaced by its GL counterpart.

    The periodic GL derivative of ``exp(i w t)`` with step ``h`` is
    ``h^-a (1 - exp(-i w h))^a``: the first-order GL error of RK4/GL, made exact.
    """
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.full(len(freqs), amp)), len(freqs))
    th = 2 * np.pi / n_h
    for i in asm.layout.frac:
        ep = prep.eparams[i]
        a = np.asarray(ep["alpha"], dtype=float)
        ep["eta"] = ep["eta"] * np.where(a == 1.0, 1.0, gl_symbol(a, th) / (1j * th) ** a)
    return asm.stiffness(prep, 2j * np.pi * np.asarray(freqs))


@settings(max_examples=100, **FAST)
@given(net=networks(), f1=st.floats(1.0, 15.0), f2=st.floats(15.0, 60.0))
def test_random_network_assembles_is_passive_and_hb_matches_tf(net, f1, f2):
    text, _ = net
    m = _model(text)
    asm = m.assembly()
    prep = asm.prepare(m.parameters.evaluate(np.array([1e-3])), 1)
    asm.rest_unknowns(prep)
    fr = np.array([f1, f2])
    a = 1e-8   # small enough for every nonlinearity (friction |sigma v| < 6e-3), large enough for HB's scaling
    tf = run(m, [a], fr, "tf")
    assert np.all(tf.converged), tf.diagnostics["reason"]
    K = tf.K
    assert np.all(np.isfinite(K))
    assert np.all(K.imag >= -1e-9 * np.abs(K)), "a passive network has a non-negative loss angle"
    # the static stiffness is positive (above the track resonance Re K may be negative: fluid mass)
    assert run(m, [a], [1e-3], "tf").K[0].real > 0
    hb = run(m, [a], fr, "hb")
    # HB may fail to converge (reported to the HB owner: absolute-pressure compliance chambers at 10 nm and
    # 1 Hz); the reliability contract is that it then says so with a reason, never gives a number
    for i in np.flatnonzero(~hb.converged):
        assert hb.diagnostics["reason"][i] and np.isnan(hb.K[i])
        event("hb: not converged, reported with a reason")
    if not np.any(hb.converged):
        return
    K = K[hb.converged]
    hb_K = hb.K[hb.converged]
    # HB is exact for the linear network; what is left is the nonlinearity at 10 nm: a turbulent track adds
    # xi beta |q|^0.75 <= 3e5 N s/m^5 (|q| <= A_x w x_a/2 < 1e-8 m^3/s) to R >= 2e8, a relative 1.5e-3
    tol = 2e-3 if "turbulent_resistor" in text else 1e-4
    assert np.max(np.abs(hb_K / K - 1)) < tol
    event("hb: compared with the transfer function")


N_H = 32
RK_SETTINGS = RK4GLSettings(points_per_period=N_H, tolerance=1e-6, max_periods=800)
#: Candidate excitation frequencies [Hz] of the RK4/GL cases (log-spaced; 0.5-2 Hz only for coarse steps).
F_CANDIDATES = np.geomspace(0.5, 40.0, 25)
#: |lambda h| up to which a case is compared: RK4 resolves the fastest mode (RK4_ACCURACY_LIMIT is 1.5; at
#: 1.16 a friction wall already shows an RK4 error of 1.9e-3).
LAMBDA_H_COMPARABLE = 1.0
#: Smallest share of the generated RK4/GL cases that must reach the comparison with the transfer function.
MIN_COMPARED_SHARE = 0.9
#: RK4/GL's error left at a resolved step without fractional elements (RK4's own error, the steady-state
#: tolerance 1e-6): measured at most 4e-4 over 750 random cases at |lambda h| <= 1 (one friction wall at
#: |lambda h| = 1.16 reached 1.9e-3, hence LAMBDA_H_COMPARABLE = 1).
RK4_FLOOR = 2e-3


def _step_stability(m: Model, freqs) -> tuple[np.ndarray, np.ndarray]:
    """(|lambda h|, |R(lambda h)|) of the linearised network at N_H steps per period, per frequency."""
    asm = m.assembly()
    f = np.asarray(freqs, dtype=float)
    prep = asm.prepare(m.parameters.evaluate(np.full(f.size, 1e-9)), f.size)
    with np.errstate(all="ignore"):
        return linear_stability(asm, prep, 1.0 / (f * N_H))


@st.composite
def rk4gl_cases(draw, coarse: bool = False):
    """A random network and an excitation frequency for RK4/GL at ``N_H`` steps per period.

    ``coarse=False``: one of F_CANDIDATES in [2, 40] Hz at which RK4 resolves the fastest mode of the
    linearised network (|lambda h| <= LAMBDA_H_COMPARABLE, |R| <= 1), so the example reaches the
    comparison with the transfer function (a candidate itself, not a frequency between two: with a
    fractional element |lambda h| need not fall with the frequency, its GL stiffness eta h^-alpha grows
    as the step shrinks). A network with no such frequency gets 40 Hz and is not compared.
    ``coarse=True``: a frequency in [0.5, 40] Hz at which the step does not resolve that mode
    (|lambda h| > 1.6), or None when the network has none (it is then not a coarse case).

    Returns ``(yaml_text, largest fractional order, frequency or None, resolved)``.
    """
    text, a_max = draw(networks())
    lam_h, ampl = _step_stability(_model(text), F_CANDIDATES)
    if coarse:
        bad = F_CANDIDATES[lam_h > 1.6]
        return text, a_max, (float(draw(st.sampled_from(list(bad)))) if bad.size else None), False
    good = (lam_h <= LAMBDA_H_COMPARABLE) & (ampl <= 1 + 1e-9) & (F_CANDIDATES >= 2.0)
    if not np.any(good):
        return text, a_max, 40.0, False
    return text, a_max, float(draw(st.sampled_from(list(F_CANDIDATES[good])))), True


def _rk4gl_case(text: str, a_max: float, f: float, resolved: bool) -> str:
    """Run one RK4/GL case and check it; returns what happened ("compared", "warned", "refused",
    "unresolved").

    A point whose step is far beyond the RK4 stability limit of the
    linearised network (amplification ``|R(lambda h)| > 10`` per step) must
    be reported as not converged with that reason, one just beyond it must
    carry a warning, and so must one whose fastest mode the step does not
    resolve (``|lambda h| > 1.5``: RK4's error there is 1e-3 or more). A
    resolved point (``resolved``: |lambda h| <= LAMBDA_H_COMPARABLE) is
    compared with the transfer function, with the bounds of
    :func:`test_random_network_rk4gl_matches_transfer_function`.
    """
    m = _model(text)
    r = run(m, [1e-9], [f], "rk4gl", RK_SETTINGS)
    amplification = r.diagnostics["rk4_amplification"][0]
    if amplification > 10:
        # explicit RK4 cannot take this step (a stiff chamber or wall): the point must be refused, not guessed
        assert not r.converged[0] and "stability limit" in r.diagnostics["reason"][0]
        event("rk4gl: refused, step beyond the stability limit")
        return "refused"
    if amplification > 1 + 1e-6 or r.diagnostics["rk4_lambda_h"][0] > 1.5:
        # near or beyond the limit: the point may converge, but it must carry the coarse-step warning
        assert not r.converged[0] or any("coarse time step" in w for w in r.diagnostics["warnings"][0])
        event("rk4gl: coarse step, warned")
        return "warned"
    assert r.converged[0], r.diagnostics["reason"]
    assert not any("coarse time step" in w for w in r.diagnostics["warnings"][0])
    if not resolved:
        event("rk4gl: 1 < |lambda h| <= 1.5 at 40 Hz, not compared")
        return "unresolved"
    event("rk4gl: compared with the transfer function")
    assert r.diagnostics["rk4_lambda_h"][0] <= LAMBDA_H_COMPARABLE * (1 + 1e-9)
    tf = run(m, [1e-9], [f], "tf").K[0]
    assert abs(r.K[0] / tf - 1) <= max(np.pi * a_max / N_H, RK4_FLOOR)
    if "w1_damper" not in text and "w2_damper" not in text:   # fractional elements on the driven node only
        theta = 2 * np.pi / N_H
        assert abs(r.K[0] / _k_gl(m, [f], 1e-9, N_H)[0] - 1) <= RK4_FLOOR + a_max * theta ** 2 / 4
    return "compared"


def _report(name: str, outcomes: Counter, record_property) -> str:
    total = sum(outcomes.values())
    line = f"{name}: {total} examples, " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items()))
    record_property("outcomes", dict(outcomes))
    print(line)   # shown with -rP
    return line


def test_random_network_rk4gl_matches_transfer_function(record_property):
    """RK4/GL at N_h = 32 against the transfer function, with a tolerance from the GL error.

    The cases (:func:`rk4gl_cases`) are drawn at frequencies where RK4
    resolves the network's fastest mode, so at least MIN_COMPARED_SHARE of
    them reach the comparison (the count is asserted and printed; the cases
    that do not are checked as in :func:`_rk4gl_case`).

    GL is first order: on ``exp(i w t)`` it gives ``h^-a (1 - e^{-i w h})^a
    = (i w)^a (1 - i a w h / 2 + O(h^2))``, a relative error of about
    ``a w h / 2 = a pi / N_h`` in each fractional impedance (0.088 for
    a = 0.9, N_h = 32), so ``|K / K_tf - 1| <= max(pi a_max / N_h, 2e-3)``
    (2e-3: RK4_FLOOR, the error left without fractional elements). Measured
    over 750 random cases: at most 0.88 pi a_max / N_h; the tighter
    ``a_max / N_h`` (0.028 at a = 0.9) does not hold (up to 2.75 a_max / N_h).

    When every fractional element sits on the driven node (its displacement
    is the prescribed sinusoid), replacing ``(i w)^a`` by the GL symbol
    (``_k_gl``) removes the first-order term; what remains is of second order
    (the half-step history averages of stages 2 and 3, about
    ``a theta^2 / 4`` with ``theta = 2 pi / N_h``; RK4's own ``O(h^4)``; the
    steady-state tolerance), bounded by ``2e-3 + a theta^2 / 4`` (measured:
    at most 0.07 a theta^2 / 4 above the floor). Not so for a fractional
    element on a free node (a chamber wall damper): there the remainder is of
    first order too, up to 2.7 a theta^2 / 4 (2.2e-2 at a = 0.9), so only the
    first bound applies.
    """
    outcomes: Counter = Counter()

    @settings(max_examples=60, **FAST)
    @given(case=rk4gl_cases())
    def body(case):
        outcomes[_rk4gl_case(*case)] += 1

    body()
    line = _report("rk4gl vs tf", outcomes, record_property)
    assert outcomes["compared"] >= MIN_COMPARED_SHARE * sum(outcomes.values()), line


def test_random_network_rk4gl_coarse_step_is_refused_or_warned(record_property):
    """At a step that does not resolve the fastest mode (|lambda h| > 1.6) every point is refused
    (amplification > 10) or carries the coarse-step warning; none is silently compared."""
    outcomes: Counter = Counter()

    @settings(max_examples=20, **FAST)
    @given(case=rk4gl_cases(coarse=True))
    def body(case):
        text, a_max, f, _ = case
        if f is None:
            outcomes["no coarse frequency"] += 1
            return
        outcomes[_rk4gl_case(text, a_max, f, False)] += 1

    body()
    line = _report("rk4gl coarse steps", outcomes, record_property)
    assert outcomes["compared"] == 0, line
    assert outcomes["refused"] >= 3 and outcomes["warned"] >= 3, line


# ---------------------------------------------------------------------------
# mutations of the shipped model files
# ---------------------------------------------------------------------------

TEXTS = {n: (MODEL_DEFS / f"{n}.yaml").read_text() for n in MODEL_NAMES}
NODES = ["sleeve", "ground", "chamber1", "chamber2", "track", "wall1", "wall2"]
BAD_VALUES = ["abc", "-1", "-1e30", "1e308", "1e400", ".nan", ".inf", "-.inf", "0", "-0.0", "[1, 2]", "{a: 1}",
              "null", "true", "''", "1e-300", "'3 foo'", "'1 m^2'", "'nan m'", "'1 kN/mm'", "123456789012345678901234",
              "!!python/name:os.system", "&a x", "*a", "'\u00b5m'", "\t1", "1:2", "0x1F", "{value: }", "[", "'"]

mutation = st.one_of(
    st.tuples(st.just("delete_line"), st.integers(0, 10**6)),
    st.tuples(st.just("duplicate_line"), st.integers(0, 10**6)),
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("value"), st.integers(0, 10**6), st.sampled_from(BAD_VALUES)),
    st.tuples(st.just("value_text"), st.integers(0, 10**6), st.text(max_size=8)),
    st.tuples(st.just("rename_key"), st.integers(0, 10**6), st.sampled_from(["x", "_", "1", "-", " "])),
    st.tuples(st.just("swap_nodes"), st.sampled_from(NODES), st.sampled_from(NODES + ["nowhere"])),
    st.tuples(st.just("insert"), st.integers(0, 10**6), st.text(max_size=12)),
)


def mutate(text: str, op) -> str:
    lines = text.splitlines()
    kind = op[0]
    if kind == "truncate":
        return text[: int(op[1] * len(text))]
    if not lines:
        return text
    i = op[1] % len(lines) if isinstance(op[1], int) else 0
    if kind == "delete_line":
        del lines[i]
    elif kind == "duplicate_line":
        lines.insert(i, lines[i])
    elif kind in ("value", "value_text"):
        spots = [(j, m) for j, line in enumerate(lines) for m in re.finditer(r"(?<=: )[^,{}\[\]\n]+", line)]
        if spots:
            j, m = spots[op[1] % len(spots)]
            lines[j] = lines[j][:m.start()] + op[2] + lines[j][m.end():]
    elif kind == "rename_key":
        lines[i] = re.sub(r"(\w+):", lambda m: m.group(1) + op[2] + ":", lines[i], count=1)
    elif kind == "swap_nodes":
        return re.sub(rf"\b{op[1]}\b", op[2], text, count=1)
    elif kind == "insert":
        lines.insert(i, op[2])
    return "\n".join(lines) + "\n"


def _check_located(exc: BaseException, path) -> None:
    assert isinstance(exc, BushframeError), f"not a bushframe error: {type(exc).__name__}: {exc}"
    assert str(path) in str(exc) or "command line" in str(exc), f"error does not name the file: {exc}"
    if isinstance(exc, InputError):
        assert exc.message.strip()


@settings(max_examples=1000, **FAST)
@given(name=st.sampled_from(MODEL_NAMES), ops=st.lists(mutation, min_size=1, max_size=3))
def test_mutated_model_files_never_crash(tmp_path_factory, name, ops):
    text = TEXTS[name]
    for op in ops:
        text = mutate(text, op)
    p = tmp_path_factory.mktemp("mut") / f"{name}.yaml"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))
    try:
        with np.errstate(all="ignore"):
            m = load_model(p)
            asm = m.assembly()
            prep = asm.prepare(m.parameters.evaluate(np.array([1e-4, 2e-3])), 2)
            asm.rest_unknowns(prep)
            r = run(m, [1e-4, 2e-3], [5.0, 12.0], "tf")
    except BushframeError as exc:
        _check_located(exc, p)
        event(f"error: {type(exc).__name__}")
        return
    event("valid model")
    # a valid result: every value is either a finite number or marked as not converged
    assert np.all(np.isfinite(r.K[r.converged]))
    assert np.all(np.isnan(r.K[~r.converged]))


@settings(max_examples=150, **FAST)
@given(name=st.sampled_from(MODEL_NAMES), ops=st.lists(mutation, min_size=1, max_size=3))
def test_mutated_model_files_through_the_cli(tmp_path_factory, name, ops):
    text = TEXTS[name]
    for op in ops:
        text = mutate(text, op)
    d = tmp_path_factory.mktemp("cli")
    p = d / f"{name}.yaml"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))
    for cmd in (["validate", str(p)],
                ["run", str(p), "--method", "tf", "--freqs", "5,12", "--out", str(d / "o"), "--no-plot"]):
        res = CliRunner().invoke(app, cmd)
        assert res.exit_code in (0, 2, 3, 4), res.output
        assert "Traceback" not in res.output and not (res.exception and not isinstance(res.exception, SystemExit)), \
            res.output
        if res.exit_code == 2:
            assert str(p) in res.output or "command line" in res.output, res.output


# ---------------------------------------------------------------------------
# mutations of the data file
# ---------------------------------------------------------------------------

DATA_LINES = DATA_CSV.read_text().splitlines()
CELL_VALUES = ["", "abc", "nan", "inf", "-1", "0", "1e400", "1,2", '"', "  ", "1e-320", "true", "\x00", "١٢"]

data_mutation = st.one_of(
    st.tuples(st.just("cell"), st.integers(0, 10**6), st.integers(0, 3), st.sampled_from(CELL_VALUES)),
    st.tuples(st.just("cell_text"), st.integers(0, 10**6), st.integers(0, 3), st.text(max_size=6)),
    st.tuples(st.just("delete_cell"), st.integers(0, 10**6), st.integers(0, 3)),
    st.tuples(st.just("duplicate_row"), st.integers(0, 10**6)),
    st.tuples(st.just("delete_row"), st.integers(0, 10**6)),
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("header"), st.integers(0, 3), st.sampled_from(["", "amplitude", "k_real_n_per_m", "frequency_hz",
                                                                      "loss_angle_rad", "model", "converged"])),
    st.tuples(st.just("comment"), st.sampled_from(["# K0: 1.2e6 N/m", "# K0: abc", "# K0: -1 N/m", "# K0: 3 mm",
                                                   "# x", "#"])),
)


def mutate_data(lines: list[str], op) -> str:
    lines = list(lines)
    kind = op[0]
    if not lines:
        lines = [""]
    if kind == "truncate":
        t = "\n".join(lines)
        return t[: int(op[1] * len(t))]
    if kind == "header":
        cells = lines[0].split(",")
        cells[op[1] % len(cells)] = op[2]
        lines[0] = ",".join(cells)
    elif kind == "comment":
        lines.insert(0, op[1])
    else:
        i = 1 + op[1] % (len(lines) - 1) if len(lines) > 1 else 0
        if kind in ("cell", "cell_text"):
            cells = lines[i].split(",")
            cells[op[2] % len(cells)] = op[3]
            lines[i] = ",".join(cells)
        elif kind == "delete_cell":
            cells = lines[i].split(",")
            del cells[op[2] % len(cells)]
            lines[i] = ",".join(cells)
        elif kind == "duplicate_row":
            lines.insert(i, lines[i])
        elif kind == "delete_row" and lines:
            del lines[i]
    return "\n".join(lines) + "\n"


@settings(max_examples=800, **FAST)
@given(ops=st.lists(data_mutation, min_size=1, max_size=3))
def test_mutated_data_files_never_crash(tmp_path_factory, ops):
    text = "\n".join(DATA_LINES)
    lines = DATA_LINES
    for op in ops:
        text = mutate_data(lines, op)
        lines = text.splitlines()
    p = tmp_path_factory.mktemp("data") / "data.csv"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))
    try:
        d = load_measured(p)
    except InputError as exc:
        assert exc.file == str(p), exc
        assert exc.message.strip()
        event("data: InputError" + (" with line" if exc.line else " (file level)"))
        return
    except BushframeError as exc:  # pragma: no cover - only InputError is expected here
        pytest.fail(f"unexpected error type {type(exc).__name__}: {exc}")
    event("data: valid")
    assert len(d) > 0
    assert np.all(np.isfinite(d.K)) and np.all(np.abs(d.K) > 0)
    assert np.all(d.frequency_hz > 0) and np.all(d.amplitude_pp_m > 0)
    keys = set(zip(d.amplitude_pp_m.round(15), d.frequency_hz.round(12)))
    assert len(keys) == len(d), "duplicate points must be refused"
