"""The ``metadata`` check: class attributes, parameter specifications, structure and test parameters."""
from __future__ import annotations

import inspect
import keyword
import math

import numpy as np

from ..element import CONTRACT_VERSION, ROLES, Element, MechanicalElement, ParamSpec
from ..errors import BushframeError, PluginError
from ..units import parse_unit
from .context import _Ctx, _call, _overrides
from .report import CheckResult

_RESERVED_KEYS = ("name", "type", "description")


def _check_metadata(ctx: _Ctx) -> CheckResult:
    """Role, version, names, units, bounds, ports, states and the test parameters of ``ctx.cls``."""
    cls = ctx.cls
    problems: list[str] = []
    notes: list[str] = []
    if not (isinstance(cls, type) and issubclass(cls, Element)):
        return CheckResult("metadata", False, [f"{cls!r} is not a subclass of bushframe.element.Element"])
    role = cls.role
    _check_class_attributes(cls, role, problems, notes)
    specs = _check_parameter_specs(cls, problems, notes)
    names = [s.name for s in specs]
    _check_fractional(cls, names, problems)
    _check_structure(cls, role, problems)
    # what the registry checks on load
    if not problems:
        from ..registry import _check_class  # noqa: PLC0415 - same checks as loading through an entry point
        try:
            _check_class(cls, cls.type_name, "the contract test")
        except PluginError as exc:
            problems.append(str(exc))
    _check_test_parameters(ctx, specs, names, problems)
    return CheckResult("metadata", not problems, problems, notes)


def _check_class_attributes(cls, role, problems: list[str], notes: list[str]) -> None:
    """Role and its base class, contract version, ``type_name``, ``summary``, ``law``, docstring, ``linear``."""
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


def _check_parameter_specs(cls, problems: list[str], notes: list[str]) -> tuple:
    """Names, units, bounds, defaults and descriptions of the ParamSpecs; returns the valid ones."""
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
    return specs


def _check_fractional(cls, names: list[str], problems: list[str]) -> None:
    """The fractional-order parameter, if any: a parameter, bounded inside [0, 1], dimensionless."""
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


def _check_structure(cls, role, problems: list[str]) -> None:
    """Ports, internal states, ``depends_on`` and the methods the role requires."""
    frac = cls.fractional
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


def _check_test_parameters(ctx: _Ctx, specs, names: list[str], problems: list[str]) -> None:
    """The test parameters: complete, known, admissible, and accepted by ``check()``."""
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
