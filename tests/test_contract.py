"""The element contract: every built-in element's time face agrees with its frequency face.

Runs :func:`bushframe.testing.check_element` on every built-in element with
the baseline parameters of ``shared/spec/conventions.md``, shows that the
suite catches deliberately broken elements, and checks that broken plugins
(incompatible contract version, failing import, ...) get a clear
:class:`~bushframe.errors.PluginError` naming them without breaking the
other elements.
"""
from __future__ import annotations

import importlib.metadata as md
import textwrap

import numpy as np
import pytest

import bushframe.registry as registry_mod
from bushframe.element import (CONTRACT_VERSION, ElementDiagnosis, InertanceElement, MechanicalElement, ParamSpec,
                               ResistanceElement, TransformerElement)
from bushframe.errors import PluginError
from bushframe.registry import Registry, registry
from bushframe.testing import CHECKS, ContractError, ElementContractTests, check_element

# Baseline (nominal) parameters, shared/spec/conventions.md, SI.
CUBIC = dict(beta_C1=3.45218e-11, beta_C2=-2.2278e-17, beta_C3=2.0e-23)
BASELINE: dict[str, list[tuple[str, dict[str, float]]]] = {
    "spring": [("k_r", {"k": 1.0e6}), ("k_c", {"k": 3.0e5})],
    "cubic_compliance_spring": [("chamber wall", dict(A_c=3.0e-3, V_c0=1.0e-5, beta_C0=6.1046e-6, **CUBIC))],
    "fractional_damper": [("rubber", {"eta": 8.0e4, "alpha": 0.25}),
                          ("chamber wall", {"eta": 1.5e4, "alpha": 0.3}),
                          ("viscous, model I", {"eta": 2.0e3, "alpha": 1.0})],
    "tanh_friction": [("chamber wall", {"mu": 4.0, "sigma": 1000.0})],
    "inertance": [("track", {"I": 1.2e7})],
    "resistor": [("track", {"R": 6.0e8})],
    "turbulent_resistor": [("track", {"xi": 2.0, "beta": 1.52e11})],
    "compliance": [("chamber, model I", {"C": 3.0e-11})],
    "cubic_compliance": [("chamber, model III", dict(p0=1.213e5, **CUBIC))],
    "pumping_area": [("A_x", {"A": 3.0e-3})],
}
CASES = [(name, label, p) for name, sets in BASELINE.items() for label, p in sets]


def builtin_names() -> list[str]:
    return [n for n in registry.names() if registry.info(n).distribution == "bushframe"]


def test_every_builtin_element_has_baseline_parameters():
    assert sorted(builtin_names()) == sorted(BASELINE), "add the new element's baseline parameters here"


@pytest.mark.parametrize("check", CHECKS)
@pytest.mark.parametrize("name,label,params", CASES, ids=[f"{n}[{lab}]" for n, lab, _ in CASES])
def test_builtin_element_contract(name, label, params, check):
    """Time face and frequency face agree (check='time_vs_frequency'), and the rest of the contract."""
    report = check_element(registry.get(name), params, checks=("metadata", check))
    assert report.passed


def test_time_vs_frequency_reaches_the_small_amplitude_limit():
    """Nonlinear elements are compared at an amplitude where their law is linear to rtol."""
    report = check_element(registry.get("tanh_friction"), {"mu": 4.0, "sigma": 1000.0},
                           checks=("time_vs_frequency",))
    notes = " ".join(report["time_vs_frequency"].notes)
    assert "relative difference" in notes
    report = check_element(registry.get("turbulent_resistor"), {"xi": 2.0, "beta": 1.52e11},
                           checks=("time_vs_frequency",))
    assert "vanishes with the amplitude" in " ".join(report["time_vs_frequency"].notes)


class TestMixinOnTheLinearSpring(ElementContractTests):
    """The pytest mixin a plugin author uses, applied to a built-in element."""

    element = registry.get("spring")
    params = {"k": 1.0e6}


# ---------------------------------------------------------------------------
# deliberately broken elements: the suite must catch each
# ---------------------------------------------------------------------------

class _Spring(MechanicalElement):
    """A correct linear spring, base of the broken variants below."""

    type_name = "test_spring"
    summary = "test spring"
    law = r"F = k u"
    parameters = (ParamSpec("k", "N/m", "stiffness", min=0.0),)
    depends_on = ("u",)

    def force(self, p, u, v, d, z):
        return p["k"] * u

    def partials(self, p, u, v, d, z):
        return p["k"] + 0 * u, 0.0, 0.0

    def impedance(self, p, s):
        return p["k"] + 0 * np.asarray(s, dtype=complex)


class ImpedanceLies(_Spring):
    """Frequency face claims a damper the time law does not have."""

    def impedance(self, p, s):
        return p["k"] + 1e3 * np.asarray(s, dtype=complex)


class WrongPartials(_Spring):
    """Hand-written derivative off by a factor 2."""

    def partials(self, p, u, v, d, z):
        return 2 * p["k"] + 0 * u, 0.0, 0.0


class ScalarOnly(_Spring):
    """Not vectorised: uses the first row's parameter for every row."""

    def force(self, p, u, v, d, z):
        return float(np.asarray(p["k"]).flat[0]) * u


class LinearInName(_Spring):
    """Declares linear = True but has a cubic term."""

    def force(self, p, u, v, d, z):
        return p["k"] * u * (1 + 1e8 * u * u)

    def partials(self, p, u, v, d, z):
        return p["k"] * (1 + 3e8 * u * u), 0.0, 0.0


class HiddenVelocity(_Spring):
    """Uses the velocity without listing it in depends_on."""

    def force(self, p, u, v, d, z):
        return p["k"] * u + (0.0 if v is None else 10.0 * v)

    def impedance(self, p, s):
        return p["k"] + 10.0 * np.asarray(s, dtype=complex)


class BadMetadata(_Spring):
    """Engineering unit, unbounded fractional order, wrong contract version, no law."""

    contract_version = 999
    law = ""
    parameters = (ParamSpec("k", "N/mm", "stiffness"), ParamSpec("a", "-", "order"))
    fractional = "a"


class StateWithoutImpedance(_Spring):
    """Internal state but the default impedance (which cannot know the state dynamics)."""

    states = ("z",)
    impedance = MechanicalElement.impedance

    def state_rhs(self, p, u, v, d, z):
        return np.asarray(v)[None, :] + 0 * z


class WrongStateSign(MechanicalElement):
    """Dahl-like element whose state runs the wrong way: the RK4 steady state exposes it."""

    type_name = "test_wrong_state"
    summary = "broken state element"
    law = r"F = z"
    parameters = (ParamSpec("sigma0", "N/m", "stiffness", min=0.0, min_inclusive=False),
                  ParamSpec("F_c", "N", "friction force", min=0.0, min_inclusive=False))
    states = ("z",)
    linear = False
    depends_on = ()

    def force(self, p, u, v, d, z):
        return z[0] + 0 * p["sigma0"]

    def state_rhs(self, p, u, v, d, z):
        return (-p["sigma0"] * (v - np.abs(v) * z[0] / p["F_c"]))[None, :]

    def impedance(self, p, s):
        return p["sigma0"] + 0 * np.asarray(s, dtype=complex)


class NonlinearResistorLies(ResistanceElement):
    """Quadratic orifice whose impedance claims a finite linear resistance."""

    type_name = "test_orifice"
    summary = "broken orifice"
    law = r"\Delta p = \beta |q| q"
    parameters = (ParamSpec("beta", "Pa*s^2/m^6", "coefficient", min=0.0),)
    linear = False

    def pressure_drop(self, p, q):
        return p["beta"] * np.abs(q) * q

    def impedance(self, p, s):
        return 1e8 + 0 * p["beta"] + 0 * np.asarray(s, dtype=complex)


class DiagnosisOfOneRow(_Spring):
    """diagnose() returns one value for the whole batch instead of one per row."""

    def diagnose(self, p, signals):
        sv = np.max(np.abs(signals["u"]))
        return ElementDiagnosis({"max_u": np.array([sv])}, np.full(len(p["k"]), "", dtype=object))


class WarningWithoutKind(_Spring):
    """diagnose() warnings not of the form 'kind: details'."""

    def diagnose(self, p, signals):
        big = np.max(np.abs(signals["u"]), axis=1) > 1e-6
        return ElementDiagnosis({"max_u": np.max(np.abs(signals["u"]), axis=1)},
                                np.where(big, "the spring is stretched far", "").astype(object))


class UnhashableGroupKey(_Spring):
    """group_key that cannot be a dictionary key."""

    group_key = ["springs"]


class VelocityFlagPerRow(_Spring):
    """uses_velocity() answers per row (an array), not once per batch."""

    def uses_velocity(self, p):
        return np.asarray(p["k"]) > 0


class VelocityClaimedNotListed(_Spring):
    """uses_velocity() is True although depends_on does not list 'v'."""

    def uses_velocity(self, p):
        return True


class VelocityDenied(MechanicalElement):
    """A spring-damper that lists 'v' but says it does not use the velocity."""

    type_name = "test_denied_velocity"
    summary = "broken spring-damper"
    law = r"F = k u + c v"
    parameters = (ParamSpec("k", "N/m", "stiffness", min=0.0), ParamSpec("c", "N*s/m", "damping", min=0.0))
    depends_on = ("u", "v")

    def uses_velocity(self, p):
        return False

    def force(self, p, u, v, d, z):
        return p["k"] * u + p["c"] * (0.0 if v is None else v)

    def partials(self, p, u, v, d, z):
        return p["k"] + 0 * u, p["c"] + 0 * u, 0.0

    def impedance(self, p, s):
        return p["k"] + p["c"] * np.asarray(s, dtype=complex)


class BatchMeanSpring(_Spring):
    """Uses the batch mean of k: stacking elements of one class (group_key) mixes their parameters."""

    def force(self, p, u, v, d, z):
        return np.mean(p["k"]) * u

    def partials(self, p, u, v, d, z):
        return np.mean(p["k"]) + 0 * u, 0.0, 0.0


class WrongFlowPartials(InertanceElement):
    """Inertance whose hand-written flow_partials is off by a factor 2."""

    type_name = "test_inertance"
    summary = "broken inertance"
    law = r"p_a - p_b = I \dot q"
    parameters = (ParamSpec("I", "kg/m^4", "inertance", min=0.0, min_inclusive=False),)

    def flow_derivative(self, p, dp, q):
        return dp / p["I"]

    def flow_partials(self, p, dp, q):
        return 2.0 / p["I"], 0.0

    def impedance(self, p, s):
        return p["I"] * np.asarray(s, dtype=complex)


class DriftingArea(TransformerElement):
    """A transformer whose area changes from call to call (state kept in the plugin)."""

    type_name = "test_drifting_area"
    summary = "broken transformer"
    law = r"q = A v,\quad F = A (p_a - p_b)"
    parameters = (ParamSpec("A", "m^2", "area", min=0.0, min_inclusive=False),)
    calls = [0]

    def area(self, p):
        self.calls[0] += 1
        return p["A"] * (1.0 + 0.01 * (self.calls[0] % 7))


class NegativeArea(DriftingArea):
    """A transformer with a negative area (the flow would run backwards)."""

    def area(self, p):
        return -p["A"]


BROKEN = [
    (ImpedanceLies, {"k": 1e6}, "time_vs_frequency", "impedance"),
    (WrongPartials, {"k": 1e6}, "partials", "dF/du"),
    (ScalarOnly, {"k": 1e6}, "vectorisation", "row"),
    (LinearInName, {"k": 1e6}, "linearity", "not scale"),
    (HiddenVelocity, {"k": 1e6}, "vectorisation", "depends_on"),
    (BadMetadata, {"k": 1.0, "a": 0.5}, "metadata", "contract_version"),
    (StateWithoutImpedance, {"k": 1e6}, "metadata", "impedance"),
    (WrongStateSign, {"sigma0": 1e5, "F_c": 4.0}, "time_vs_frequency", "first-harmonic"),
    (NonlinearResistorLies, {"beta": 1e15}, "time_vs_frequency", "impedance"),
    (DiagnosisOfOneRow, {"k": 1e6}, "hooks", "one per row"),
    (WarningWithoutKind, {"k": 1e6}, "hooks", "'kind: details'"),
    (UnhashableGroupKey, {"k": 1e6}, "hooks", "not hashable"),
    (VelocityFlagPerRow, {"k": 1e6}, "hooks", "expected a bool"),
    (VelocityClaimedNotListed, {"k": 1e6}, "hooks", "depends_on does not list 'v'"),
    (VelocityDenied, {"k": 1e6, "c": 2e3}, "hooks", "force differs when v is given"),
    (BatchMeanSpring, {"k": 1e6}, "hooks", "stacked call"),
    (WrongFlowPartials, {"I": 1.2e7}, "partials", "d(qdot)/d(dp)"),
    (DriftingArea, {"A": 3e-3}, "partials", "dQ/dv"),
    (DriftingArea, {"A": 3e-3}, "time_vs_frequency", "A^2 i omega R"),
    (NegativeArea, {"A": 3e-3}, "time_vs_frequency", "must be positive"),
]


def test_the_correct_base_spring_passes():
    assert check_element(_Spring, {"k": 1e6}).passed


@pytest.mark.parametrize("cls,params,check,word", BROKEN, ids=[f"{c.__name__}-{k}" for c, _, k, _ in BROKEN])
def test_suite_catches_broken_element(cls, params, check, word):
    fast = {"max_periods": 8} if cls.states else {}      # a diverging state need not run long
    report = check_element(cls, params, raise_on_failure=False, **fast)
    assert not report.passed
    failed = {r.name for r in report.failures()}
    assert check in failed, str(report)
    assert any(word in p for p in report[check].problems), str(report)


def test_check_element_raises_contract_error_with_the_report():
    with pytest.raises(ContractError, match=r"(?s)FAIL\] time_vs_frequency.*impedance"):
        check_element(ImpedanceLies, {"k": 1e6})


def test_bad_metadata_lists_every_problem():
    report = check_element(BadMetadata, {"k": 1.0, "a": 0.5}, raise_on_failure=False)
    text = " ".join(report["metadata"].problems)
    for word in ("contract_version", "law is empty", "not SI", "fractional order 'a'"):
        assert word in text, text


def test_unknown_and_missing_test_parameters_are_reported():
    report = check_element(_Spring, {"kk": 1.0}, raise_on_failure=False)
    text = " ".join(report["metadata"].problems)
    assert "lack ['k']" in text and "'kk'" in text


def test_unknown_check_name():
    with pytest.raises(ValueError, match="unknown check"):
        check_element(_Spring, {"k": 1.0}, checks=("nope",))


# ---------------------------------------------------------------------------
# broken plugins: PluginError naming them, other elements unaffected
# ---------------------------------------------------------------------------

class Version999(_Spring):
    """Built for a future contract."""

    type_name = "future_spring"
    contract_version = 999


def test_registry_add_refuses_incompatible_contract_version():
    reg = Registry()
    with pytest.raises(PluginError, match=r"'future_spring'.*version 999.*implements version "
                                          rf"{CONTRACT_VERSION}"):
        reg.add(Version999)
    assert "future_spring" not in reg.names()
    assert reg.get("spring").type_name == "spring"


@pytest.fixture
def fake_plugins(tmp_path, monkeypatch):
    """Add broken entry points to the installed ones (and to the global registry)."""
    mod = tmp_path / "bf_fake_plugins.py"
    mod.write_text(textwrap.dedent('''
        from bushframe.element import MechanicalElement, ParamSpec

        class Future(MechanicalElement):
            """Written for contract version 999."""
            contract_version = 999
            type_name = "fake_future"
            summary = law = "x"
            parameters = (ParamSpec("k", "N/m"),)
            def force(self, p, u, v, d, z):
                return p["k"] * u

        class Misnamed(Future):
            """type_name does not match the entry point name."""
            contract_version = 1
            type_name = "something_else"

        def not_a_class():
            pass
        '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    fakes = [md.EntryPoint("fake_import_error", "bf_no_such_module_xyz:Element", registry_mod.GROUP),
             md.EntryPoint("fake_future", "bf_fake_plugins:Future", registry_mod.GROUP),
             md.EntryPoint("fake_misnamed", "bf_fake_plugins:Misnamed", registry_mod.GROUP),
             md.EntryPoint("fake_function", "bf_fake_plugins:not_a_class", registry_mod.GROUP)]
    real = md.entry_points

    def entry_points(**kw):
        eps = list(real(**kw))
        return eps + fakes if kw.get("group") == registry_mod.GROUP else eps

    monkeypatch.setattr(registry_mod.md, "entry_points", entry_points)
    registry.refresh()
    yield [ep.name for ep in fakes]
    monkeypatch.undo()
    registry.refresh()


@pytest.mark.parametrize("name,words", [
    ("fake_import_error", ["failed to import", "ModuleNotFoundError", "bf_no_such_module_xyz"]),
    ("fake_future", ["contract version 999", "upgrade the plugin"]),
    ("fake_misnamed", ["declares type_name 'something_else'"]),
    ("fake_function", ["not a bushframe Element subclass"]),
])
def test_broken_plugin_gets_a_clear_plugin_error(fake_plugins, name, words):
    reg = Registry()
    assert name in reg.names()                 # listed without importing anything
    with pytest.raises(PluginError) as exc:
        reg.get(name)
    msg = str(exc.value)
    assert repr(name) in msg
    for w in words:
        assert w in msg, msg
    with pytest.raises(PluginError):           # the error is remembered, not retried
        reg.get(name)


def test_broken_plugins_do_not_break_the_others(fake_plugins):
    reg = Registry()
    loaded = reg.load_all()
    for name in fake_plugins:
        assert isinstance(loaded[name], PluginError)
    good = [n for n in loaded if n not in fake_plugins]
    assert set(BASELINE) <= set(good)
    for name in good:
        assert not isinstance(loaded[name], PluginError), loaded[name]


def test_cli_elements_lists_broken_plugins_and_exits_4(fake_plugins):
    from typer.testing import CliRunner

    from bushframe.cli import app

    res = CliRunner().invoke(app, ["elements"])
    assert res.exit_code == 4, res.output
    for name in ("fake_future", "spring", "tanh_friction"):
        assert name in res.output


def _model_with(tmp_path, etype: str):
    path = tmp_path / "m.yaml"
    path.write_text(textwrap.dedent(f"""\
        bushframe: 1
        name: broken-plugin
        network:
          - {{name: s, type: spring, between: [sleeve, ground], k: 1e6}}
          - {{name: f, type: {etype}, between: [sleeve, ground], k: 1e6}}
        excitation: {{node: sleeve}}
        """))
    return path


def test_model_using_a_broken_plugin_names_it(fake_plugins, tmp_path):
    from typer.testing import CliRunner

    from bushframe.cli import app

    res = CliRunner().invoke(app, ["validate", str(_model_with(tmp_path, "fake_future"))])
    assert res.exit_code != 0
    assert "fake_future" in res.output and "999" in res.output
    # a model with only working elements is unaffected
    ok = tmp_path / "ok.yaml"
    ok.write_text("bushframe: 1\nname: ok\nnetwork:\n  - {name: s, type: spring, between: [sleeve, ground], k: 1e6}\n"
                  "excitation: {node: sleeve}\n")
    assert CliRunner().invoke(app, ["validate", str(ok)]).exit_code == 0


def test_model_using_a_broken_plugin_exits_4(fake_plugins, tmp_path):
    from typer.testing import CliRunner

    from bushframe.cli import app

    res = CliRunner().invoke(app, ["validate", str(_model_with(tmp_path, "fake_future"))])
    assert res.exit_code == 4, res.output


@pytest.mark.parametrize("name, slope", [("cubic_compliance_spring", "dF/du"), ("tanh_friction", "dF/dv")])
def test_force_and_partials_that_differ_from_force_and_partials_fail_the_hooks_check(name, slope):
    """An element whose joint force_and_partials disagrees with its own force() / partials() is caught (the
    built-ins that override it: the cubic spring's stiffness, the friction's velocity slope)."""
    base = registry.get(name)
    params = BASELINE[name][0][1]
    index = ("dF/du", "dF/dv").index(slope)

    class Stiffer(base):
        type_name = "stiffer_" + name

        def force_and_partials(self, p, u, v, d, z):
            F, parts = super().force_and_partials(p, u, v, d, z)
            parts = list(parts)
            parts[index] = 1.01 * parts[index]
            return F, tuple(parts)

    class Shifted(base):
        type_name = "shifted_" + name

        def force_and_partials(self, p, u, v, d, z):
            F, parts = super().force_and_partials(p, u, v, d, z)
            return F + 1e-3 * abs(F), parts

    assert check_element(base, params, checks=("hooks",)).passed
    for cls, what in ((Stiffer, slope), (Shifted, "its force")):
        report = check_element(cls, params, checks=("hooks",), raise_on_failure=False)
        assert not report.passed
        assert any(what in p and "force_and_partials" in p for p in report["hooks"].problems), report["hooks"].problems
