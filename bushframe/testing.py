"""Contract tests for element plugins.

An element has two faces, a time-domain law (``force``, ``pressure_drop``,
``flow_derivative``, ``compliance``) used by the time-marching solvers and a
frequency-domain face (``impedance``) used by the transfer-function solver.
This module checks that a plugin class keeps the contract of
:mod:`bushframe.element` and that its two faces agree. Run it on your own
element in one line::

    from bushframe.testing import check_element
    check_element(MyElement, {"k": 1e6, "c": 2e3})   # raises ContractError on failure

or let pytest collect one test per check::

    from bushframe.testing import ElementContractTests

    class TestMyElement(ElementContractTests):
        element = MyElement
        params = {"k": 1e6, "c": 2e3}

The checks (names usable in ``checks=``):

``metadata``
    Role, contract version, ``type_name``, ``summary`` and ``law``; every
    :class:`~bushframe.element.ParamSpec` has an SI unit that
    :func:`bushframe.units.parse_unit` accepts, sane bounds and a default
    inside them; the fractional-order parameter exists and is bounded to
    ``[0, 1]``; ports and internal states fit the role; the test parameters
    are complete, admissible and pass :meth:`~bushframe.element.Element.check`.
``vectorisation``
    Every method takes parameter arrays of shape ``(B,)`` (different values
    per row) and port variables of shape ``(B,)`` and returns shape ``(B,)``
    (internal states ``(n_states, B)``), equal to a row-by-row evaluation;
    inputs are not modified; a mechanical element's force does not change
    with an input it does not list in ``depends_on`` and accepts ``v=None``
    when :meth:`~bushframe.element.MechanicalElement.uses_velocity` is false.
``partials``
    Hand-written derivatives (``partials``, ``dpressure_drop``,
    ``flow_partials``) against central finite differences of the time law.
``linearity``
    An element that declares ``linear = True`` obeys superposition.
``time_vs_frequency``
    The element is driven in the time domain by a small sinusoid
    ``eps sin(omega t)`` of its through- or across-variable (for fractional
    elements with the periodic fractional derivative
    ``d = eps omega^alpha sin(omega t + alpha pi/2)``; internal states are
    integrated to the periodic steady state with RK4 at a fine step), and
    the ratio of the first harmonics is compared with
    ``impedance(p, 1j*omega)``. Nonlinear elements are tried at amplitudes
    ``eps, eps/10, ...`` until the relative difference is below ``rtol``; an
    element whose small-signal impedance is exactly zero (a turbulent
    resistance) must have a first-harmonic ratio that vanishes with the
    amplitude. Also checked: ``impedance(conj s) = conj impedance(s)``.

Drives per role (``eps`` defaults in :data:`DEFAULT_AMPLITUDE`):

=============  =======================================  ==============
role           drive and response                       ratio compared
=============  =======================================  ==============
mechanical     ``u = eps sin wt``, ``F = force(...)``   ``F1 / U1``
resistance     ``q = eps sin wt``, ``dp = pressure_drop``  ``DP1 / Q1``
inertance      ``q = eps sin wt``, ``dp`` solved from
               ``flow_derivative(dp, q) = dq/dt``       ``DP1 / Q1``
compliance     ``dp = rest + eps sin wt``,
               ``q = compliance(dp) d(dp)/dt``          ``DP1 / Q1``
transformer    (no impedance; the area is checked)      -
=============  =======================================  ==============
"""
from __future__ import annotations

import inspect
import keyword
import math
from dataclasses import dataclass, field
from typing import Callable, ClassVar, Iterable, Mapping

import numpy as np

from .element import (CONTRACT_VERSION, ROLES, ComplianceElement, Element, InertanceElement,
                      MechanicalElement, ParamSpec, ResistanceElement)
from .errors import BushframeError, PluginError
from .units import parse_unit

__all__ = [
    "CHECKS",
    "DEFAULT_AMPLITUDE",
    "DEFAULT_FREQUENCIES_HZ",
    "CheckResult",
    "ContractError",
    "ContractReport",
    "ElementContractTests",
    "check_element",
    "first_harmonic",
]

#: Names of the checks, in the order they run.
CHECKS = ("metadata", "vectorisation", "partials", "linearity", "time_vs_frequency")

#: Frequencies [Hz] of the time-vs-frequency check (the paper's band is 1-50 Hz).
DEFAULT_FREQUENCIES_HZ = (1.0, 12.0, 50.0)

#: Largest drive amplitude ``eps`` per role, in SI (m, m^3/s, m^3/s, Pa).
DEFAULT_AMPLITUDE = {"mechanical": 1e-5, "resistance": 1e-5, "inertance": 1e-5, "compliance": 1e3}

_RESERVED_KEYS = ("name", "type", "description")
_DECADES = 6          # amplitudes eps, eps/10, ... tried for nonlinear elements
_SAMPLES = 256        # samples per period of algebraic drives
_ROW_FACTORS = (1.0, 1.1, 0.93)


class ContractError(AssertionError):
    """An element breaks the plugin contract; the message lists every failed check."""


@dataclass
class CheckResult:
    """Outcome of one check.

    Attributes
    ----------
    name : str
        One of :data:`CHECKS`.
    passed : bool
        Whether the check passed (a check that does not apply passes).
    problems : list of str
        What is wrong, one line each (empty when passed).
    notes : list of str
        Informational lines (what was compared, skipped parts).
    """

    name: str
    passed: bool
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass
class ContractReport:
    """All check results for one element class and parameter set.

    Attributes
    ----------
    element : str
        ``type_name`` (or class name) of the element checked.
    results : list of CheckResult
    """

    element: str
    results: list[CheckResult] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        """Whether every check passed."""
        return all(r.passed for r in self.results)

    def failures(self) -> list[CheckResult]:
        """The checks that failed."""
        return [r for r in self.results if not r.passed]

    def __getitem__(self, name: str) -> CheckResult:
        for r in self.results:
            if r.name == name:
                return r
        raise KeyError(name)

    def __str__(self) -> str:
        lines = [f"element contract of {self.element}: "
                 + ("all checks passed" if self.passed else
                    f"{len(self.failures())} check(s) failed")]
        for r in self.results:
            lines.append(f"  [{'ok' if r.passed else 'FAIL'}] {r.name}")
            lines += [f"      - {p}" for p in r.problems]
            lines += [f"        {n}" for n in r.notes]
        return "\n".join(lines)


def first_harmonic(signal: np.ndarray) -> np.ndarray:
    """First-harmonic DFT coefficient ``sum_n s[n] exp(-2 pi i n / N)`` over the last axis.

    The same convention as the solvers: ``K = F1 / X1`` with both signals
    sampled at ``t_n = n T / N`` over exactly one period.
    """
    sig = np.asarray(signal)
    n = sig.shape[-1]
    return sig @ np.exp(-2j * np.pi * np.arange(n) / n)


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------

class _Ctx:
    """What every check needs: class, instance, parameters, drive scales."""

    def __init__(self, cls, params, frequencies_hz, amplitude, rtol, steps_per_period, max_periods):
        self.cls = cls
        self.params = dict(params)
        self.freqs = np.asarray(frequencies_hz, dtype=float)
        self.rtol = float(rtol)
        self.steps = int(steps_per_period)
        self.max_periods = int(max_periods)
        self.role = getattr(cls, "role", "")
        self.amplitude = float(amplitude if amplitude is not None else DEFAULT_AMPLITUDE.get(self.role, 1e-5))
        self.el = None
        self.full: dict[str, float] = {}

    # parameter dictionaries ------------------------------------------------
    def p(self, B: int, rows: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Parameters as arrays of shape (B,) (rows: per-row factors)."""
        out = {}
        for k, v in self.full.items():
            arr = np.full(B, float(v))
            if rows is not None:
                arr = arr * rows[k]
            out[k] = arr
        return out

    def row_variants(self, B: int) -> dict[str, np.ndarray]:
        """Per-row parameter factors inside the admissible range (for broadcasting tests)."""
        factors = {}
        for spec in self.cls.parameters:
            f = np.array([_ROW_FACTORS[i % len(_ROW_FACTORS)] for i in range(B)])
            vals = float(self.full[spec.name]) * f
            if np.any(spec.violations(vals)):
                f = np.ones(B)
            factors[spec.name] = f
        for k in self.full:
            factors.setdefault(k, np.ones(B))
        try:
            if self.el.check(self.p(B, factors)):
                raise ValueError
        except Exception:  # noqa: BLE001 - fall back to identical rows
            factors = {k: np.ones(B) for k in self.full}
        return factors

    @property
    def fractional(self) -> str | None:
        return getattr(self.cls, "fractional", None)

    def alpha(self, p) -> np.ndarray | None:
        return None if self.fractional is None else np.asarray(p[self.fractional], dtype=float)

    def has_states(self) -> bool:
        return bool(getattr(self.cls, "states", ()))


def _overrides(cls, base, name: str) -> bool:
    """Whether ``cls`` overrides method ``name`` of ``base``."""
    return getattr(cls, name, None) is not getattr(base, name, None)


def _shape_problem(what: str, out, B: int, exact: bool = True) -> str | None:
    try:
        arr = np.asarray(out)
    except Exception as exc:  # noqa: BLE001
        return f"{what} returned {type(out).__name__} that is not an array ({exc})"
    if arr.dtype.kind not in "biufc":
        return f"{what} returned dtype {arr.dtype}, expected numbers"
    if exact and arr.shape != (B,):
        return f"{what} returned shape {arr.shape}, expected ({B},)"
    if not exact:
        try:
            np.broadcast_to(arr, (B,))
        except ValueError:
            return f"{what} returned shape {arr.shape}, which does not broadcast to ({B},)"
    if not np.all(np.isfinite(arr)):
        return f"{what} returned non-finite values {arr!r}"
    return None


def _call(problems: list[str], what: str, fn: Callable, *args):
    try:
        return fn(*args)
    except Exception as exc:  # noqa: BLE001 - any failure of plugin code is a finding
        problems.append(f"{what} raised {type(exc).__name__}: {exc}")
        return None


def _close(a, b, rtol: float, atol: float = 0.0) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return bool(np.all(np.abs(a - b) <= rtol * np.maximum(np.abs(a), np.abs(b)) + atol))


def _shape(B: int) -> np.ndarray:
    """B operating points in [-1, 1], none exactly 0 (laws may have a kink at rest)."""
    return np.linspace(-1.0, 1.0, B) * 0.93 + 0.07 if B > 1 else np.array([0.6])


def _mech_inputs(ctx: _Ctx, B: int, p, scale: float = 1.0):
    """Port variables (u, v, d) of B rows around a typical operating point."""
    w = 2 * np.pi * 10.0
    u0 = ctx.amplitude * scale
    shape = _shape(B)
    u = u0 * shape
    v = u0 * w * np.roll(shape, 1) * 0.7
    alpha = ctx.alpha(p)
    d = None if alpha is None else u0 * w ** alpha * np.roll(shape, 2) * 0.8
    return u, v, d


# ---------------------------------------------------------------------------
# metadata
# ---------------------------------------------------------------------------

def _check_metadata(ctx: _Ctx) -> CheckResult:
    cls = ctx.cls
    problems: list[str] = []
    notes: list[str] = []
    if not (isinstance(cls, type) and issubclass(cls, Element)):
        return CheckResult("metadata", False, [f"{cls!r} is not a subclass of bushframe.element.Element"])
    role = cls.role
    if role not in ROLES:
        problems.append(f"role {role!r} is not one of {', '.join(ROLES)}: derive from "
                        + ", ".join(c.__name__ for c in ROLES.values()))
    elif not issubclass(cls, ROLES[role]):
        problems.append(f"role {role!r} but the class does not derive from {ROLES[role].__name__}")
    if cls.contract_version != CONTRACT_VERSION:
        problems.append(f"contract_version = {cls.contract_version!r}, this bushframe implements "
                        f"version {CONTRACT_VERSION}")
    name = cls.type_name
    if not isinstance(name, str) or not name.isidentifier():
        problems.append(f"type_name {name!r} must be a non-empty identifier (letters, digits, _)")
    elif name != name.lower():
        notes.append(f"type_name {name!r}: lower case is the convention")
    for attr in ("summary", "law"):
        if not isinstance(getattr(cls, attr), str) or not getattr(cls, attr).strip():
            problems.append(f"{attr} is empty: the element catalogue needs it")
    if not inspect.getdoc(cls) or inspect.getdoc(cls) == inspect.getdoc(ROLES.get(role, Element)):
        problems.append("the class has no docstring of its own")
    if not isinstance(cls.linear, bool):
        problems.append(f"linear must be True or False, got {cls.linear!r}")

    # parameters
    specs = cls.parameters
    if not isinstance(specs, tuple) or not all(isinstance(s, ParamSpec) for s in specs):
        problems.append("parameters must be a tuple of ParamSpec")
        specs = tuple(s for s in (specs or ()) if isinstance(s, ParamSpec))
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        problems.append(f"a parameter name appears twice: {names}")
    reserved = set(_RESERVED_KEYS) | set(cls.port_groups)
    for s in specs:
        if not s.name.isidentifier() or keyword.iskeyword(s.name):
            problems.append(f"parameter name {s.name!r} is not a valid identifier")
        if s.name in reserved:
            problems.append(f"parameter name {s.name!r} clashes with a model-file key of the element")
        try:
            unit = parse_unit(s.unit)
        except BushframeError as exc:
            problems.append(f"parameter {s.name!r}: unit {s.unit!r} does not parse: {exc}")
        else:
            if unit.factor != 1.0:
                problems.append(f"parameter {s.name!r}: unit {s.unit!r} is not SI (factor {unit.factor:g}); "
                                f"values inside bushframe are SI")
        for bound in ("min", "max"):
            b = getattr(s, bound)
            if b is not None and not (isinstance(b, (int, float)) and math.isfinite(b)):
                problems.append(f"parameter {s.name!r}: {bound} = {b!r} must be a finite number or None")
        if s.min is not None and s.max is not None:
            if s.min > s.max:
                problems.append(f"parameter {s.name!r}: min {s.min:g} > max {s.max:g}")
            elif s.min == s.max and not (s.min_inclusive and s.max_inclusive):
                problems.append(f"parameter {s.name!r}: empty admissible range {s.allowed()}")
        if s.default is not None and np.any(s.violations(np.array([s.default]))):
            problems.append(f"parameter {s.name!r}: default {s.default!r} is outside {s.allowed()}")
        if not s.description:
            notes.append(f"parameter {s.name!r} has no description (the catalogue shows it)")
    frac = cls.fractional
    if frac is not None:
        if frac not in names:
            problems.append(f"fractional = {frac!r} is not among the parameters {names}")
        else:
            s = cls.spec(frac)
            if s.min is None or s.max is None or s.min < 0 or s.max > 1:
                problems.append(f"fractional order {frac!r} must declare bounds inside [0, 1], "
                                f"has {s.allowed()}")
            try:
                if not parse_unit(s.unit).same_dimension(parse_unit("-")):
                    problems.append(f"fractional order {frac!r} must be dimensionless, has unit {s.unit!r}")
            except BushframeError:
                pass
    # ports, states, structure
    base = ROLES.get(role)
    if base is not None and dict(cls.port_groups) != dict(base.port_groups):
        problems.append(f"port_groups {cls.port_groups} differ from the role's {base.port_groups}; "
                        f"the assembler relies on them")
    states = cls.states
    if not isinstance(states, tuple) or not all(isinstance(z, str) and z.isidentifier() for z in states):
        problems.append(f"states must be a tuple of identifiers, got {states!r}")
    elif len(set(states)) != len(states):
        problems.append(f"a state name appears twice: {states}")
    if states and role != "mechanical":
        problems.append("only mechanical elements may have internal states")
    if role == "mechanical":
        dep = getattr(cls, "depends_on", ())
        if not set(dep) <= {"u", "v", "d"}:
            problems.append(f"depends_on {dep!r} may only list 'u', 'v', 'd'")
        if "d" in dep and frac is None:
            problems.append("depends_on lists 'd' but the element is not fractional")
        if not _overrides(cls, MechanicalElement, "force"):
            problems.append("force() is not implemented")
        if states:
            if not _overrides(cls, MechanicalElement, "state_rhs"):
                problems.append("the element declares states but does not implement state_rhs()")
            if not _overrides(cls, MechanicalElement, "impedance"):
                problems.append("the element declares states but does not override impedance() "
                                "(its linearisation must include the state dynamics)")
    required = {"resistance": ("pressure_drop",), "inertance": ("flow_derivative", "impedance"),
                "compliance": ("compliance",), "transformer": ("area",)}
    for meth in required.get(role, ()):
        if base is not None and not _overrides(cls, base, meth):
            problems.append(f"{meth}() is not implemented")
    # what the registry checks on load
    if not problems:
        from .registry import _check_class  # noqa: PLC0415 - same checks as loading through an entry point
        try:
            _check_class(cls, name, "the contract test")
        except PluginError as exc:
            problems.append(str(exc))

    # test parameters
    missing = [s.name for s in specs if s.name not in ctx.params and s.default is None]
    unknown = [k for k in ctx.params if k not in names]
    if missing:
        problems.append(f"test parameters lack {missing} (no default)")
    if unknown:
        problems.append(f"test parameters {unknown} are not parameters of the element")
    for s in specs:
        if s.name in ctx.full and np.any(s.violations(np.array([ctx.full[s.name]]))):
            problems.append(f"test value {s.name} = {ctx.full[s.name]!r} is outside {s.allowed()}")
    if ctx.el is not None and not missing:
        msgs = _call(problems, "check()", ctx.el.check, ctx.p(1))
        if msgs is not None and not isinstance(msgs, list):
            problems.append(f"check() must return a list of messages, got {type(msgs).__name__}")
        elif msgs:
            problems.append(f"check() rejects the test parameters: {'; '.join(map(str, msgs))}")
    return CheckResult("metadata", not problems, problems, notes)


# ---------------------------------------------------------------------------
# vectorisation and broadcasting
# ---------------------------------------------------------------------------

def _methods(ctx: _Ctx, p, x):
    """(label, callable, args, exact-shape) of every method of the role, for inputs x."""
    el, role = ctx.el, ctx.role
    if role == "mechanical":
        u, v, d, z, s = x
        out = [("force(p, u, v, d, z)", el.force, (p, u, v, d, z), True),
               ("partials(p, u, v, d, z)", lambda *a: el.partials(*a), (p, u, v, d, z), None),
               ("impedance(p, s)", el.impedance, (p, x[4]), False)]
        if ctx.has_states():
            out += [("state_rhs(p, u, v, d, z)", el.state_rhs, (p, u, v, d, z), "states"),
                    ("rest_state(p)", el.rest_state, (p,), "states")]
        return out
    if role == "resistance":
        q, s = x
        return [("pressure_drop(p, q)", el.pressure_drop, (p, q), True),
                ("dpressure_drop(p, q)", el.dpressure_drop, (p, q), False),
                ("impedance(p, s)", el.impedance, (p, s), False)]
    if role == "inertance":
        dp, q, s = x
        out = [("flow_derivative(p, dp, q)", el.flow_derivative, (p, dp, q), True),
               ("impedance(p, s)", el.impedance, (p, s), False)]
        if hasattr(el, "flow_partials"):
            out.append(("flow_partials(p, dp, q)", lambda *a: el.flow_partials(*a), (p, dp, q), None))
        return out
    if role == "compliance":
        dp, s = x
        return [("compliance(p, dp)", el.compliance, (p, dp), True),
                ("rest_pressure(p)", el.rest_pressure, (p,), True),
                ("impedance(p, s)", el.impedance, (p, s), False)]
    if role == "transformer":
        return [("area(p)", el.area, (p,), False)]
    return []


def _inputs(ctx: _Ctx, p, B: int):
    s = 2j * np.pi * np.linspace(1.0, 50.0, B)
    if ctx.role == "mechanical":
        u, v, d = _mech_inputs(ctx, B, p)
        z = None
        if ctx.has_states():
            z = np.asarray(ctx.el.rest_state(p), dtype=float)
        return (u, v, d, z, s)
    a = ctx.amplitude
    shape = _shape(B)
    if ctx.role == "resistance":
        return (a * shape, s)
    if ctx.role == "inertance":
        return (1e4 * shape, a * np.roll(shape, 1), s)
    if ctx.role == "compliance":
        rest = np.broadcast_to(np.asarray(ctx.el.rest_pressure(p), dtype=float), (B,))
        return (rest + a * shape, s)
    return ()


def _take(x, i):
    if x is None:
        return None
    if isinstance(x, dict):
        return {k: np.asarray(v)[i:i + 1] for k, v in x.items()}
    arr = np.asarray(x)
    if arr.ndim == 2:
        return arr[:, i:i + 1]
    if arr.ndim == 1:
        return arr[i:i + 1]
    return arr


def _as_rows(out, B, kind):
    """Normalise a method result to a list of (B,)-arrays (or (n, B))."""
    if kind is None:  # tuple of partials
        return [np.broadcast_to(np.asarray(o, dtype=complex), (B,)) for o in out]
    arr = np.asarray(out)
    if kind == "states":
        return [arr]
    return [np.broadcast_to(arr, (B,))]


def _check_vectorisation(ctx: _Ctx) -> CheckResult:
    problems: list[str] = []
    notes: list[str] = []
    B = 5
    factors = ctx.row_variants(B)
    p = ctx.p(B, factors)
    x = _inputs(ctx, p, B)
    nstates = len(getattr(ctx.cls, "states", ()))
    for label, fn, args, kind in _methods(ctx, p, x):
        copies = [None if a is None else (dict((k, np.array(v, copy=True)) for k, v in a.items())
                                          if isinstance(a, dict) else np.array(a, copy=True)) for a in args]
        out = _call(problems, label, fn, *args)
        if out is None:
            if not problems or not problems[-1].startswith(label):
                problems.append(f"{label} returned None")
            continue
        for a, c in zip(args, copies):
            if a is None:
                continue
            same = (all(np.array_equal(a[k], c[k]) for k in a) if isinstance(a, dict)
                    else np.array_equal(np.asarray(a), c))
            if not same:
                problems.append(f"{label} modified one of its inputs in place")
        if kind is None:
            if not isinstance(out, tuple) or len(out) != (3 if ctx.role == "mechanical" else 2):
                problems.append(f"{label} must return a tuple of {3 if ctx.role == 'mechanical' else 2} arrays")
                continue
            for k, o in enumerate(out):
                msg = _shape_problem(f"{label}[{k}]", o, B, exact=False)
                if msg:
                    problems.append(msg)
        elif kind == "states":
            arr = np.asarray(out)
            if arr.shape != (nstates, B):
                problems.append(f"{label} returned shape {arr.shape}, expected ({nstates}, {B})")
                continue
            if not np.all(np.isfinite(arr)):
                problems.append(f"{label} returned non-finite values")
        else:
            msg = _shape_problem(label, out, B, exact=bool(kind))
            if msg:
                problems.append(msg)
                continue
        # row-by-row equality (broadcasting of per-row parameter values)
        try:
            full = _as_rows(out, B, kind)
            for i in range(B):
                ri = fn(*[_take(a, i) for a in args])
                rows = _as_rows(ri, 1, kind)
                for k, (f, r) in enumerate(zip(full, rows)):
                    fi = f[..., i]
                    if not _close(fi, np.asarray(r)[..., 0], 1e-10, 1e-300):
                        problems.append(f"{label}: row {i} of a batch differs from the same row evaluated "
                                        f"alone ({fi} vs {np.asarray(r)[..., 0]}); parameter arrays of "
                                        f"shape (B,) must act row by row")
                        raise StopIteration
        except StopIteration:
            pass
        except Exception as exc:  # noqa: BLE001
            problems.append(f"{label} fails on a batch of one row: {type(exc).__name__}: {exc}")
    if ctx.role == "mechanical" and not problems:
        _check_dependencies(ctx, p, x, problems, notes)
    return CheckResult("vectorisation", not problems, problems, notes)


def _check_dependencies(ctx: _Ctx, p, x, problems, notes):
    el = ctx.el
    u, v, d, z, _ = x
    F = el.force(p, u, v, d, z)
    dep = ctx.cls.depends_on
    for k, name in enumerate(("u", "v", "d")):
        arg = (u, v, d)[k]
        if name in dep or arg is None:
            continue
        args = [u, v, d]
        args[k] = arg * 1.37 + (ctx.amplitude if name == "u" else 1.0)
        F2 = el.force(p, *args, z)
        if not _close(F, F2, 1e-12, 1e-300):
            problems.append(f"force changes with {name!r}, which depends_on {dep!r} does not list; "
                            f"the solver would treat the force as independent of it")
    uses_v = _call(problems, "uses_velocity(p)", el.uses_velocity, p)
    if uses_v is False:
        F0 = _call(problems, "force(p, u, None, d, z)", el.force, p, u, None, d, z)
        if F0 is not None:
            if not _close(F, F0, 1e-12, 1e-300):
                problems.append("uses_velocity() is False but the force differs when v is given")
        else:
            problems.append("uses_velocity() is False but force() fails with v=None "
                            "(the solver passes None then)")
    elif uses_v and "v" not in dep:
        problems.append("uses_velocity() is True but depends_on does not list 'v'")


# ---------------------------------------------------------------------------
# partials
# ---------------------------------------------------------------------------

def _fd(fn, x, step):
    return (fn(x + step) - fn(x - step)) / (2 * step)


def _compare_partial(label, a, fd, problems, B):
    a = np.broadcast_to(np.asarray(a, dtype=float), (B,))
    fd = np.asarray(fd, dtype=float)
    scale = max(np.max(np.abs(a)), np.max(np.abs(fd)))
    if scale == 0:
        return
    if not _close(a, fd, 1e-4, 1e-6 * scale):
        i = int(np.argmax(np.abs(a - fd)))
        problems.append(f"{label}: analytic {a[i]:.6g} vs finite difference {fd[i]:.6g} (row {i})")


def _check_partials(ctx: _Ctx) -> CheckResult:
    problems: list[str] = []
    notes: list[str] = []
    el, role, cls = ctx.el, ctx.role, ctx.cls
    B = 5
    p = ctx.p(B, ctx.row_variants(B))
    if role == "mechanical":
        if not _overrides(cls, MechanicalElement, "partials"):
            notes.append("partials() not overridden: bushframe uses central differences")
            return CheckResult("partials", True, [], notes)
        u, v, d, z, _ = _inputs(ctx, p, B)
        w = 2 * np.pi * 10.0
        alpha = ctx.alpha(p)
        scales = (ctx.amplitude, ctx.amplitude * w,
                  None if alpha is None else ctx.amplitude * w ** alpha)
        an = _call(problems, "partials()", el.partials, p, u, v, d, z)
        if an is None:
            return CheckResult("partials", False, problems, notes)
        for k, name in enumerate(("u", "v", "d")):
            base = (u, v, d)[k]
            if base is None:
                continue
            step = 1e-6 * scales[k]

            def f(xk, k=k):
                args = [u, v, d]
                args[k] = xk
                return el.force(p, *args, z)

            _compare_partial(f"dF/d{name}", an[k], _fd(f, base, step), problems, B)
        notes.append(f"partials at u = +-{ctx.amplitude:g} m and matching v, d")
    elif role == "resistance":
        if not _overrides(cls, ResistanceElement, "dpressure_drop"):
            notes.append("dpressure_drop() not overridden: bushframe uses central differences")
            return CheckResult("partials", True, [], notes)
        q, _ = _inputs(ctx, p, B)
        an = _call(problems, "dpressure_drop()", el.dpressure_drop, p, q)
        if an is not None:
            _compare_partial("d(dp)/dq", an, _fd(lambda x: el.pressure_drop(p, x), q, 1e-6 * ctx.amplitude),
                             problems, B)
    elif role == "inertance":
        if not hasattr(el, "flow_partials"):
            notes.append("no flow_partials(): nothing to compare")
            return CheckResult("partials", True, [], notes)
        dp, q, _ = _inputs(ctx, p, B)
        an = _call(problems, "flow_partials()", el.flow_partials, p, dp, q)
        if an is not None:
            _compare_partial("d(qdot)/d(dp)", an[0], _fd(lambda x: el.flow_derivative(p, x, q), dp, 1e-2),
                             problems, B)
            _compare_partial("d(qdot)/dq", an[1],
                             _fd(lambda x: el.flow_derivative(p, dp, x), q, 1e-6 * ctx.amplitude), problems, B)
    else:
        notes.append(f"role {role}: no hand-written derivatives in the contract")
    return CheckResult("partials", not problems, problems, notes)


# ---------------------------------------------------------------------------
# linearity
# ---------------------------------------------------------------------------

def _check_linearity(ctx: _Ctx) -> CheckResult:
    problems: list[str] = []
    el, role = ctx.el, ctx.role
    if not ctx.cls.linear:
        return CheckResult("linearity", True, [], ["declared nonlinear: nothing to check"])
    B = 5
    p = ctx.p(B)
    x = _inputs(ctx, p, B)
    if role == "mechanical":
        u, v, d, z, _ = x
        if ctx.has_states():
            return CheckResult("linearity", True, [], ["internal states: superposition of the force "
                                                        "alone is not meaningful; skipped"])
        zero = np.zeros(B)
        dz = None if d is None else zero

        def law(a):
            return el.force(p, a * u, a * v, None if d is None else a * d, z)
        F0 = el.force(p, zero, zero, dz, z)
    elif role == "resistance":
        q, _ = x

        def law(a):
            return el.pressure_drop(p, a * q)
        F0 = el.pressure_drop(p, np.zeros(B))
    elif role == "inertance":
        dp, q, _ = x

        def law(a):
            return el.flow_derivative(p, a * dp, a * q)
        F0 = el.flow_derivative(p, np.zeros(B), np.zeros(B))
    elif role == "compliance":
        dp, _ = x
        c = np.broadcast_to(el.compliance(p, dp), (B,))
        c2 = np.broadcast_to(el.compliance(p, 3 * dp + 1e4), (B,))
        if not _close(c, c2, 1e-10):
            problems.append("declared linear but compliance(dp) depends on dp")
        return CheckResult("linearity", not problems, problems)
    else:
        return CheckResult("linearity", True, [], [f"role {role}: linear by construction"])
    try:
        F1 = law(1.0) - F0
        for a in (2.0, -3.0):
            if not _close(law(a) - F0, a * F1, 1e-9, 1e-12 * np.max(np.abs(F1)) + 1e-300):
                problems.append(f"declared linear (linear = True) but the law is not: "
                                f"scaling the inputs by {a:g} does not scale the output")
                break
    except Exception as exc:  # noqa: BLE001
        problems.append(f"time law raised {type(exc).__name__}: {exc}")
    return CheckResult("linearity", not problems, problems)


# ---------------------------------------------------------------------------
# time face vs frequency face
# ---------------------------------------------------------------------------

def _describing(ctx: _Ctx, p, omega: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """First-harmonic ratio of the time law, one value per row (frequency omega, amplitude eps)."""
    el, role = ctx.el, ctx.role
    B = omega.size
    if role == "mechanical" and ctx.has_states():
        return _describing_states(ctx, p, omega, eps)
    N = _SAMPLES
    ph = 2 * np.pi * np.arange(N) / N
    rep = {k: np.repeat(v, N) for k, v in p.items()}
    w = np.repeat(omega, N)
    phase = np.tile(ph, B)
    e = np.repeat(eps, N)
    drive = e * np.sin(phase)
    rate = e * w * np.cos(phase)
    if role == "mechanical":
        alpha = ctx.alpha(p)
        d = None
        if alpha is not None:
            a = np.repeat(alpha, N)
            d = e * w ** a * np.sin(phase + a * np.pi / 2)
        # the solvers pass v=None to a force that does not use the velocity
        v = rate if el.uses_velocity(rep) else None
        resp = np.asarray(el.force(rep, drive, v, d, None), dtype=float)
        resp = np.broadcast_to(resp, drive.shape)
        return first_harmonic(resp.reshape(B, N)) / first_harmonic(drive.reshape(B, N))
    if role == "resistance":
        dp = np.broadcast_to(el.pressure_drop(rep, drive), drive.shape)
        return first_harmonic(dp.reshape(B, N)) / first_harmonic(drive.reshape(B, N))
    if role == "inertance":
        dp = _solve_inertance(el, rep, drive, rate)
        return first_harmonic(dp.reshape(B, N)) / first_harmonic(drive.reshape(B, N))
    if role == "compliance":
        rest = np.broadcast_to(np.asarray(el.rest_pressure(rep), dtype=float), drive.shape)
        q = np.broadcast_to(el.compliance(rep, rest + drive), drive.shape) * rate
        return first_harmonic(drive.reshape(B, N)) / first_harmonic(q.reshape(B, N))
    raise ValueError(role)


def _solve_inertance(el, p, q, qdot):
    """Pressure difference dp with flow_derivative(p, dp, q) = qdot (Newton, vectorised)."""
    dp = np.zeros_like(q)
    scale = np.max(np.abs(qdot)) + 1e-300
    for _ in range(50):
        r = np.asarray(el.flow_derivative(p, dp, q), dtype=float) - qdot
        if hasattr(el, "flow_partials"):
            g = np.broadcast_to(np.asarray(el.flow_partials(p, dp, q)[0], dtype=float), dp.shape)
        else:
            h = 1e-6 * np.maximum(np.abs(dp), 1.0)
            g = (np.asarray(el.flow_derivative(p, dp + h, q)) - np.asarray(el.flow_derivative(p, dp - h, q))) / (2 * h)
        step = r / g
        dp = dp - step
        if np.max(np.abs(r)) < 1e-13 * scale:
            break
    return dp


def _describing_states(ctx: _Ctx, p, omega: np.ndarray, eps: float) -> np.ndarray:
    """Integrate the internal states with RK4 to the periodic steady state; F1/U1."""
    el = ctx.el
    N = ctx.steps
    B = omega.size
    h = 2 * np.pi / (omega * N)
    alpha = ctx.alpha(p)

    def drive(t):
        u = eps * np.sin(omega * t)
        v = eps * omega * np.cos(omega * t)
        d = None if alpha is None else eps * omega ** alpha * np.sin(omega * t + alpha * np.pi / 2)
        return u, v, d

    def rhs(t, z):
        u, v, d = drive(t)
        return np.asarray(el.state_rhs(p, u, v, d, z), dtype=float)

    z = np.array(el.rest_state(p), dtype=float)
    prev = None
    bad = np.zeros(B, dtype=bool)
    F = np.empty((B, N))
    U = np.empty((B, N))
    t0 = np.zeros(B)
    for period in range(ctx.max_periods):
        for n in range(N):
            z = np.where(bad[None, :], 0.0, z)   # diverged rows are parked at 0
            t = t0 + n * h
            u, v, d = drive(t)
            F[:, n] = el.force(p, u, v, d, z)
            U[:, n] = u
            k1 = rhs(t, z)
            k2 = rhs(t + h / 2, z + h / 2 * k1)
            k3 = rhs(t + h / 2, z + h / 2 * k2)
            k4 = rhs(t + h, z + h * k3)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t0 = t0 + N * h
        with np.errstate(all="ignore"):
            K = first_harmonic(F) / first_harmonic(U)
        bad = ~np.isfinite(K) | ~np.all(np.isfinite(z), axis=0)
        if prev is not None:
            steady = np.abs(K - prev) <= 1e-2 * ctx.rtol * np.abs(K)
            if np.all(steady | bad):
                break
        prev = K
    return np.where(bad, np.nan, K)


def _check_time_vs_frequency(ctx: _Ctx) -> CheckResult:
    problems: list[str] = []
    notes: list[str] = []
    el, role = ctx.el, ctx.role
    if role == "transformer":
        p = ctx.p(1)
        A = _call(problems, "area(p)", el.area, p)
        if A is not None and not np.all(np.asarray(A) > 0):
            problems.append(f"area(p) = {A!r} must be positive")
        notes.append("transformer: no impedance; the time and frequency faces are the same area")
        return CheckResult("time_vs_frequency", not problems, problems, notes)
    omega = 2 * np.pi * ctx.freqs
    B = omega.size
    p = ctx.p(B)
    s = 1j * omega
    Z = _call(problems, "impedance(p, s)", el.impedance, p, s)
    if Z is None:
        return CheckResult("time_vs_frequency", False, problems, notes)
    Z = np.broadcast_to(np.asarray(Z, dtype=complex), (B,))
    Zc = _call(problems, "impedance(p, conj(s))", el.impedance, p, np.conj(s))
    if Zc is not None and not _close(np.broadcast_to(Zc, (B,)), np.conj(Z), 1e-9, 1e-300):
        problems.append("impedance(p, conj(s)) != conj(impedance(p, s)): a real time law has a "
                        "conjugate-symmetric impedance")
    amps = ctx.amplitude * 10.0 ** -np.arange(1 if ctx.cls.linear else _DECADES)
    unit = {"mechanical": "m", "resistance": "m^3/s", "inertance": "m^3/s", "compliance": "Pa"}[role]
    ne = amps.size
    rows = np.repeat(np.arange(B), ne)          # frequency-major rows: (f0, eps0), (f0, eps1), ...
    try:
        Kall = _describing(ctx, {k: v[rows] for k, v in p.items()}, omega[rows], np.tile(amps, B))
    except Exception as exc:  # noqa: BLE001
        problems.append(f"time law raised {type(exc).__name__}: {exc}")
        return CheckResult("time_vs_frequency", False, problems, notes)
    Kall = np.asarray(Kall).reshape(B, ne)
    for i, f in enumerate(ctx.freqs):
        zi = Z[i]
        history = []
        ok = broken = False
        for eps, K in zip(amps, Kall[i]):
            history.append((eps, K))
            if not np.isfinite(K):
                problems.append(f"time law at {f:g} Hz, eps = {eps:g} {unit} gives a non-finite first harmonic")
                broken = True
                break
            if zi != 0:
                rel = abs(K - zi) / abs(zi)
                if rel <= ctx.rtol:
                    ok = True
                    notes.append(f"{f:g} Hz: time law {K:.6g} vs impedance {zi:.6g}, "
                                 f"relative difference {rel:.2e} at eps = {eps:g} {unit}")
                    break
            elif len(history) >= 3:
                mags = [abs(k) for _, k in history]
                if all(b <= a / math.sqrt(10.0) for a, b in zip(mags, mags[1:])):
                    ok = True
                    notes.append(f"{f:g} Hz: impedance 0 and the time law's first-harmonic ratio "
                                 f"vanishes with the amplitude ({mags[0]:.3g} -> {mags[-1]:.3g})")
                    break
        if not ok and not broken:
            tail = ", ".join(f"eps={e:g}: {k:.6g}" for e, k in history)
            if zi != 0:
                problems.append(f"{f:g} Hz: impedance(p, i omega) = {zi:.6g} but the time law's "
                                f"first-harmonic ratio is {tail} (relative tolerance {ctx.rtol:g})")
            else:
                problems.append(f"{f:g} Hz: impedance is 0 but the time law's first-harmonic ratio does "
                                f"not vanish with the amplitude: {tail}")
    return CheckResult("time_vs_frequency", not problems, problems, notes)


_RUNNERS = {"metadata": _check_metadata, "vectorisation": _check_vectorisation,
            "partials": _check_partials, "linearity": _check_linearity,
            "time_vs_frequency": _check_time_vs_frequency}


# ---------------------------------------------------------------------------
# public entry points
# ---------------------------------------------------------------------------

def check_element(cls: type[Element], params: Mapping[str, float], *,
                  checks: Iterable[str] = CHECKS,
                  frequencies_hz: Iterable[float] = DEFAULT_FREQUENCIES_HZ,
                  amplitude: float | None = None, rtol: float = 1e-3,
                  steps_per_period: int = 256, max_periods: int = 60,
                  raise_on_failure: bool = True) -> ContractReport:
    """Run the contract checks on an element class.

    Parameters
    ----------
    cls : type
        The element class (a subclass of one of the role classes of
        :mod:`bushframe.element`).
    params : mapping of str to float
        Parameter values in SI, a physically meaningful set (for example
        the baseline values of the model the element is meant for).
        Parameters with a default may be omitted.
    checks : iterable of str
        Which of :data:`CHECKS` to run (default: all). ``metadata`` always
        runs first; the others are skipped when it fails.
    frequencies_hz : iterable of float
        Frequencies of the time-vs-frequency check [Hz].
    amplitude : float, optional
        Largest drive amplitude ``eps`` in SI (default
        :data:`DEFAULT_AMPLITUDE` of the element's role); nonlinear elements
        are also tried at ``eps/10, eps/100, ...``.
    rtol : float
        Relative tolerance between the time law's first-harmonic ratio and
        the impedance.
    steps_per_period : int
        RK4 steps per period for elements with internal states.
    max_periods : int
        Periods integrated at most to reach the periodic steady state.
    raise_on_failure : bool
        Raise :class:`ContractError` when a check fails (default); otherwise
        just return the report.

    Returns
    -------
    ContractReport
        One :class:`CheckResult` per check that ran.

    Raises
    ------
    ContractError
        A check failed (with ``raise_on_failure``); the message is the
        whole report.
    ValueError
        An unknown check name.
    """
    checks = list(checks)
    bad = [c for c in checks if c not in _RUNNERS]
    if bad:
        raise ValueError(f"unknown check(s) {bad}; choose from {', '.join(CHECKS)}")
    ctx = _Ctx(cls, params, frequencies_hz, amplitude, rtol, steps_per_period, max_periods)
    label = getattr(cls, "type_name", "") or getattr(cls, "__name__", repr(cls))
    report = ContractReport(f"{label} ({getattr(cls, '__module__', '?')}.{getattr(cls, '__qualname__', '?')})")
    specs = getattr(cls, "parameters", ()) or ()
    ctx.full = {s.name: float(s.default) for s in specs if isinstance(s, ParamSpec) and s.default is not None}
    ctx.full.update({k: float(v) for k, v in params.items()})
    try:
        ctx.el = cls("contract_test")
    except Exception as exc:  # noqa: BLE001
        report.results.append(CheckResult("metadata", False,
                                          [f"cls('name') raised {type(exc).__name__}: {exc}"]))
        return _finish(report, raise_on_failure)
    meta = _check_metadata(ctx)
    report.results.append(meta)
    for name in CHECKS[1:]:
        if name not in checks:
            continue
        if not meta.passed:
            report.results.append(CheckResult(name, True, [], ["skipped: metadata check failed"]))
            continue
        try:
            report.results.append(_RUNNERS[name](ctx))
        except Exception as exc:  # noqa: BLE001 - a crash in plugin code is a failed check
            report.results.append(CheckResult(name, False, [f"the check crashed: {type(exc).__name__}: {exc}"]))
    if "metadata" not in checks and meta.passed:
        report.results.remove(meta)
    return _finish(report, raise_on_failure)


def _finish(report: ContractReport, raise_on_failure: bool) -> ContractReport:
    if raise_on_failure and not report.passed:
        raise ContractError(str(report))
    return report


class ElementContractTests:
    """Pytest mixin: one test per contract check.

    Subclass it in a module pytest collects, with a name starting with
    ``Test``, and set at least ``element`` and ``params``::

        class TestDahlFriction(ElementContractTests):
            element = DahlFriction
            params = {"sigma0": 1e5, "F_c": 4.0}

    Optional class attributes: ``frequencies_hz``, ``amplitude``, ``rtol``
    (see :func:`check_element`).
    """

    #: The element class under test.
    element: ClassVar[type[Element] | None] = None
    #: Parameter values in SI.
    params: ClassVar[dict[str, float]] = {}
    #: Frequencies of the time-vs-frequency check [Hz].
    frequencies_hz: ClassVar[tuple[float, ...]] = DEFAULT_FREQUENCIES_HZ
    #: Largest drive amplitude in SI (None: role default).
    amplitude: ClassVar[float | None] = None
    #: Relative tolerance of the time-vs-frequency check.
    rtol: ClassVar[float] = 1e-3

    def _contract(self, check: str) -> None:
        if self.element is None:
            raise ContractError(f"{type(self).__name__}: set the class attribute 'element'")
        check_element(self.element, self.params, checks=("metadata", check) if check != "metadata"
                      else ("metadata",), frequencies_hz=self.frequencies_hz,
                      amplitude=self.amplitude, rtol=self.rtol)

    def test_metadata(self) -> None:
        """Role, version, names, units, bounds, ports, states, test parameters."""
        self._contract("metadata")

    def test_vectorisation(self) -> None:
        """Batched arrays in, batched arrays out, row by row."""
        self._contract("vectorisation")

    def test_partials(self) -> None:
        """Hand-written derivatives against finite differences."""
        self._contract("partials")

    def test_linearity(self) -> None:
        """``linear = True`` really means linear."""
        self._contract("linearity")

    def test_time_vs_frequency(self) -> None:
        """The time law's small-signal first harmonic equals the impedance."""
        self._contract("time_vs_frequency")
