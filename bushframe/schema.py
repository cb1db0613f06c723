"""The versioned YAML model-file format (``bushframe: 1``), validated with pydantic.

A model file has these top-level keys::

    bushframe: 1                 # format version (required)
    name: IV-1                   # model name (required)
    description: ...             # free text
    pressure_datum: absolute     # absolute | gauge: what node pressures mean
    vapour_pressure: 2.3 kPa     # cavitation warning threshold (absolute datum)
    parameters:                  # named values, referred to by the network
      k_r: 1000 N/mm             # a quantity: number (SI) or "number unit"
      eta_r: {value: 8.0e4, unit: N*s^a/m, min: 0, vary: true}
      A_x:                       # a table over peak-to-peak amplitude
        unit: m^2
        by_amplitude: {0.1 mm: 3.0e-3, 2.0 mm: 3.57e-3}
    network:                     # typed elements between named nodes
      - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
    excitation: {node: sleeve}   # the driven mechanical node
    solver: {method: auto, points_per_period: 256, hb: {k_tol: 1.0e-4}}

``solver:`` names the default method (``auto`` or any installed solver),
the RK4/GL settings as top-level keys (format version 1), and a mapping of
settings per solver under the solver's name. Every error names the file,
the line and what is allowed.
"""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .errors import InputError, PluginError
from .network import ElementInstance, Network
from .parameters import Parameter, Parameters
from .registry import registry
from .units import parse_quantity, parse_unit
from .yamlio import Locator, did_you_mean, load_yaml

__all__ = ["FORMAT_VERSION", "ModelFile", "ParameterModel", "SolverModel", "ExcitationModel", "PatchFile",
           "NetworkPatch", "ParametersPatch", "load_network", "network_from_data", "check_parameter_bounds",
           "units_compatible"]

#: The model-file format version this bushframe reads.
FORMAT_VERSION = 1

Quantity = float | int | str


class ParameterModel(BaseModel):
    """A parameter given as a mapping."""

    model_config = ConfigDict(extra="forbid")
    value: Quantity | None = Field(None, description="value: a number in SI or a string 'number unit'")
    unit: str | None = Field(None, description="unit of value, min, max and table values when they are bare numbers")
    min: Quantity | None = Field(None, description="lower bound (fitting, validation)")
    max: Quantity | None = Field(None, description="upper bound (fitting, validation)")
    vary: bool = Field(False, description="whether `bushframe fit` may change it")
    description: str = Field("", description="free text")
    by_amplitude: dict[str, Quantity] | None = Field(
        None, description="table over peak-to-peak amplitude: {'0.1 mm': value, ...}; "
                          "linear between points, end values held outside")


class SolverModel(BaseModel):
    """Solver defaults for this model (CLI flags override them).

    Keys beyond the ones below must be installed solver names, each with a
    mapping of that solver's settings (checked against its settings type).
    """

    model_config = ConfigDict(extra="allow")
    method: str = Field(
        "auto", description="auto (tf when every element is linear, else rk4gl) or any installed solver")
    points_per_period: int = Field(512, ge=16, le=1 << 16, description="RK4/GL steps per period N_h")
    max_periods: int = Field(400, ge=2, le=100000, description="RK4/GL periods before giving up")
    tolerance: float = Field(1e-3, gt=0, lt=1, description="steady state: RMS change between periods / peak-to-peak F_T")
    history: int | None = Field(None, ge=1, description="GL history length N_j in steps (default: all from rest)")


class ExcitationModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    node: str = Field(..., description="the mechanical node driven by x(t) = (x_a/2) sin(2 pi f t)")


class ModelFile(BaseModel):
    """Top level of a model file."""

    model_config = ConfigDict(extra="forbid")
    bushframe: Literal[1] = Field(..., description="model-file format version")
    name: str = Field(..., min_length=1, description="model name")
    description: str = Field("", description="free text")
    pressure_datum: Literal["absolute", "gauge"] = Field(
        "gauge", description="absolute: node pressures are absolute (cubic laws); gauge: dynamic pressures")
    vapour_pressure: Quantity | None = Field(
        None, description="vapour pressure of the fluid, the threshold of the cavitation warning (default 2.3 kPa)")
    parameters: dict[str, Quantity | ParameterModel] = Field(default_factory=dict)
    network: list[dict[str, Any]] = Field(..., min_length=1, description="elements")
    excitation: ExcitationModel
    solver: SolverModel = Field(default_factory=SolverModel)


class NetworkPatch(BaseModel):
    """``network:`` of a variant: what changes in the base's network (applied as remove, replace, add)."""

    model_config = ConfigDict(extra="forbid")
    remove: list[str] = Field(default_factory=list, description="names of base elements to drop")
    replace: list[dict[str, Any]] = Field(
        default_factory=list, description="complete element definitions, each taking the place (and the position) "
                                          "of the base element of its name")
    add: list[dict[str, Any]] = Field(
        default_factory=list, description="new elements, each written as in a full file, appended in this order; "
                                          "their names must not be in the network left after remove")


class ParametersPatch(BaseModel):
    """``parameters:`` of a variant: what changes in the base's parameters (applied as remove, change, add)."""

    model_config = ConfigDict(extra="forbid")
    remove: list[str] = Field(default_factory=list,
                              description="names of base parameters to drop (no element may still use them)")
    change: dict[str, Quantity | dict[str, Any]] = Field(
        default_factory=dict, description="base parameters to change: a mapping sets only the keys it gives (value, "
                                          "unit, min, max, vary, description, by_amplitude) and keeps the base's "
                                          "others; a number or quantity string sets the value")
    add: dict[str, Quantity | dict[str, Any]] = Field(
        default_factory=dict, description="new parameters, each written as in a full file; their names must not be "
                                          "parameters of the base (unless removed)")


class PatchFile(BaseModel):
    """Top level of a variant: a model file with ``extends:``, a base model plus a patch.

    Keys that are not given are the base's (``description`` excepted);
    ``solver:`` is merged key by key.
    """

    model_config = ConfigDict(extra="forbid")
    bushframe: Literal[1] = Field(..., description="model-file format version")
    name: str = Field(..., min_length=1, description="the variant's own name (not the base's)")
    extends: str = Field(..., min_length=1, description="the base: a model file (path relative to this file) or a "
                                                       "shipped model's name (IV-2); a base may itself extend one")
    description: str = Field("", description="free text (not inherited: describe the variant)")
    pressure_datum: Literal["absolute", "gauge"] | None = Field(None, description="replaces the base's")
    vapour_pressure: Quantity | None = Field(None, description="replaces the base's")
    parameters: ParametersPatch = Field(default_factory=ParametersPatch,
                                        description="parameters to add, change or remove")
    network: NetworkPatch = Field(default_factory=NetworkPatch, description="elements to add, replace or remove")
    excitation: ExcitationModel | None = Field(None, description="replaces the base's")
    solver: dict[str, Any] | None = Field(
        None, description="solver keys to change, merged key by key into the base's (a solver's settings mapping "
                          "too)")


_ELEMENT_KEYS = ("name", "type", "description")


def _pydantic_error(exc: ValidationError, loc: Locator) -> InputError:
    err = exc.errors()[0]
    path = tuple(p for p in err["loc"] if not (isinstance(p, str) and p in (
        "float", "int", "str", "ParameterModel", "function-after[check()]")))
    kind = err["type"]
    if kind == "extra_forbidden":
        key = path[-1]
        allowed = _allowed_keys(path[:-1])
        sugg = did_you_mean(str(key), allowed)
        hint = f"allowed keys here: {', '.join(allowed)}" + (f"; did you mean {sugg!r}?" if sugg else "")
        return loc.error(path, f"unknown key {key!r}", hint)
    if kind == "missing":
        return loc.error(path[:-1], f"missing required key {path[-1]!r}",
                         f"add '{path[-1]}:' here; allowed keys: {', '.join(_allowed_keys(path[:-1]))}")
    where = ".".join(str(p) for p in path) or "top level"
    val = err.get("input")
    return loc.error(path, f"{where}: {err['msg']} (got {val!r})" if not isinstance(val, dict) else f"{where}: {err['msg']}",
                     _hint_for(path))


def _allowed_keys(path: tuple) -> list[str]:
    if path == ():
        return list(ModelFile.model_fields) + ["extends"]
    if path[0] == "solver":
        return list(SolverModel.model_fields)
    if path[0] == "excitation":
        return list(ExcitationModel.model_fields)
    if path[0] == "parameters":
        return list(ParameterModel.model_fields)
    return []


def _hint_for(path: tuple) -> str | None:
    if path and path[0] == "bushframe":
        return f"this bushframe reads model-file format version {FORMAT_VERSION}: write 'bushframe: 1'"
    if path and path[0] == "parameters":
        return "a parameter is a number (SI), a string 'number unit' such as '1.2 kN/mm', or a mapping with value/unit/min/max/vary"
    if path and path[0] == "solver":
        return "see docs/reference/model-file.md for the solver keys and their ranges"
    return None


def units_compatible(given: str, needed: str) -> bool:
    """Whether a parameter's unit fits an element parameter's SI unit.

    A unit with the symbolic fractional exponent (``N*s^a/m``) also accepts a
    numeric time exponent (``N*s/m`` for alpha = 1, ``N*s^0.25/m``).
    """
    g, n = parse_unit(given), parse_unit(needed)
    if g.same_dimension(n):
        return True
    return bool(n.symbolic) and not g.symbolic and g.dims[:2] == n.dims[:2]


def _qty(value, unit, loc: Locator, path: tuple, expected: str | None = None) -> float:
    """A number (in ``unit`` if given, else SI) or a 'number unit' string, in SI."""
    file, line, col = loc.place(path)
    if isinstance(value, bool):
        raise loc.error(path, f"expected a number, got {value!r}")
    if isinstance(value, (int, float)):
        v = float(value)
        if not np.isfinite(v):
            raise loc.error(path, f"value {value!r} is not finite", "give a finite number")
        if unit:
            return parse_quantity(f"{v!r} {unit}", expected=expected, file=file, line=line, column=col)
        return v
    return parse_quantity(str(value), expected=expected, file=file, line=line, column=col)


def _parameters(raw: dict, loc: Locator) -> tuple[Parameters, dict[str, str | None]]:
    pars = Parameters()
    units: dict[str, str | None] = {}
    for name, spec in raw.items():
        path = ("parameters", name)
        if not name.isidentifier():
            raise loc.error(path, f"parameter name {name!r} is not a valid identifier",
                            "use letters, digits and underscores, e.g. eta_c")
        if not isinstance(spec, ParameterModel):
            text = str(spec)
            v = _qty(spec, None, loc, path)
            unit = text.split(None, 1)[1] if isinstance(spec, str) and len(text.split(None, 1)) > 1 else None
            pars[name] = Parameter(name, v, unit)
            units[name] = unit
            continue
        unit = spec.unit
        if unit:
            try:
                parse_unit(unit)
            except InputError as exc:
                raise loc.error(path + ("unit",), exc.message, exc.hint)
        lo = None if spec.min is None else _qty(spec.min, unit, loc, path + ("min",))
        hi = None if spec.max is None else _qty(spec.max, unit, loc, path + ("max",))
        if lo is not None and hi is not None and lo > hi:
            raise loc.error(path, f"min {lo:g} is larger than max {hi:g}", "swap them")
        if spec.by_amplitude is not None:
            if spec.value is not None:
                raise loc.error(path, "give either value or by_amplitude, not both")
            if not spec.by_amplitude:
                raise loc.error(path + ("by_amplitude",), "empty amplitude table", "give at least one 'amplitude: value' pair")
            amps, vals = [], []
            for key, val in spec.by_amplitude.items():
                kp = path + ("by_amplitude", key)
                a = _qty(key, None, loc, kp, expected="m")
                if a <= 0:
                    raise loc.error(kp, f"table amplitude {key!r} must be positive")
                amps.append(a)
                vals.append(_qty(val, unit, loc, kp))
            order = np.argsort(amps)
            amps_a = np.asarray(amps)[order]
            if np.any(np.diff(amps_a) <= 0):
                raise loc.error(path + ("by_amplitude",), "duplicate amplitude in table")
            pars[name] = Parameter(name, None, unit, lo, hi, spec.vary, spec.description,
                                   amps_a, np.asarray(vals, dtype=float)[order])
        else:
            if spec.value is None:
                raise loc.error(path, f"parameter {name!r} has no value", "add 'value:' (or 'by_amplitude:')")
            v = _qty(spec.value, unit, loc, path + ("value",))
            if isinstance(spec.value, str) and unit is None and len(spec.value.split(None, 1)) > 1:
                unit = spec.value.split(None, 1)[1]
            pars[name] = Parameter(name, v, unit, lo, hi, spec.vary, spec.description)
        units[name] = unit
        p = pars[name]
        for v in p.values():
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise loc.error(path, f"value {v:g} of {name!r} is outside its bounds [{lo}, {hi}]",
                                "change the value or the bounds")
    return pars, units


def network_from_data(data: dict, loc: Locator) -> Network:
    """Validate a parsed model-file mapping and build its :class:`Network`."""
    try:
        mf = ModelFile.model_validate(data)
    except ValidationError as exc:
        raise _pydantic_error(exc, loc) from None
    pars, units = _parameters(mf.parameters, loc)
    elements: list[ElementInstance] = []
    names: dict[str, int] = {}
    known = registry.names()
    for i, raw in enumerate(mf.network):
        path = ("network", i)
        if not isinstance(raw, dict):
            raise loc.error(path, "an element is a mapping with name, type, ports and parameters")
        for key in ("name", "type"):
            if key not in raw:
                raise loc.error(path, f"element #{i + 1} has no {key!r}",
                                "every element needs 'name:' and 'type:'")
        ename, etype = raw["name"], raw["type"]
        if not isinstance(ename, str) or not ename:
            raise loc.error(path + ("name",), f"element name must be a non-empty string, got {ename!r}")
        if ename in names:
            raise loc.error(path + ("name",), f"duplicate element name {ename!r} (also element #{names[ename] + 1})",
                            "element names must be unique")
        names[ename] = i
        if not isinstance(etype, str) or etype not in known:
            sugg = did_you_mean(str(etype), known)
            raise loc.error(path + ("type",), f"unknown element type {etype!r}",
                            f"installed element types: {', '.join(known)}" + (f"; did you mean {sugg!r}?" if sugg else ""))
        try:
            cls = registry.get(etype)
        except PluginError as exc:
            # stays a PluginError (CLI exit code 4), located in the model file
            located = loc.error(path + ("type",), str(exc), "reinstall or fix the plugin; other elements are unaffected")
            raise PluginError(str(located)) from None
        groups = cls.port_groups
        pnames = [p.name for p in cls.parameters]
        allowed = list(_ELEMENT_KEYS) + list(groups) + pnames
        for key in raw:
            if key not in allowed:
                sugg = did_you_mean(str(key), allowed)
                raise loc.error(path + (key,), f"unknown key {key!r} for element type {etype!r}",
                                f"allowed keys: {', '.join(allowed)}" + (f"; did you mean {sugg!r}?" if sugg else ""))
        ports = {}
        for g, dom in groups.items():
            if g not in raw:
                raise loc.error(path, f"element {ename!r} ({etype}) has no {g!r} port list",
                                f"add '{g}: [node_a, node_b]' with two {dom} node names")
            pair = raw[g]
            if (not isinstance(pair, list) or len(pair) != 2
                    or not all(isinstance(n, str) and n for n in pair)):
                raise loc.error(path + (g,), f"{g!r} of element {ename!r} must be a list of two node names, got {pair!r}",
                                f"e.g. {g}: [sleeve, ground]")
            ports[g] = (pair[0], pair[1])
        bindings: dict[str, str | float] = {}
        for spec in cls.parameters:
            pp = path + (spec.name,)
            if spec.name not in raw:
                if spec.default is not None:
                    bindings[spec.name] = spec.default
                    continue
                raise loc.error(path, f"element {ename!r} ({etype}) is missing parameter {spec.name!r} [{spec.unit}]",
                                f"add '{spec.name}: <parameter name or value>'; its parameters: "
                                + ", ".join(f"{p.name} [{p.unit}]" for p in cls.parameters))
            val = raw[spec.name]
            if isinstance(val, str) and val.strip().isidentifier():
                ref = val.strip()
                if ref not in pars:
                    sugg = did_you_mean(ref, list(pars))
                    raise loc.error(pp, f"element {ename!r} refers to unknown parameter {ref!r}",
                                    "define it under 'parameters:'" + (f"; did you mean {sugg!r}?" if sugg else ""))
                u = units.get(ref)
                if u and not units_compatible(u, spec.unit):
                    raise loc.error(("parameters", ref),
                                    f"parameter {ref!r} has unit {u!r}, but element {ename!r} uses it as "
                                    f"{spec.name!r}, which needs a unit of the dimension of {spec.unit!r}",
                                    f"give {ref} in {spec.unit} or a compatible unit")
                bindings[spec.name] = ref
            else:
                bindings[spec.name] = _qty(val, None, loc, pp, expected=spec.unit if isinstance(val, str) else None)
        elements.append(ElementInstance(ename, cls(ename), ports, bindings, path))
    net = Network(mf.name, elements, pars, mf.excitation.node, mf.description,
                  {"pressure_datum": mf.pressure_datum, "solver": _solver_options(mf.solver, loc),
                   "vapour_pressure_pa": _vapour_pressure(mf.vapour_pressure, loc)},
                  loc.file, loc.error)
    net.node_domains()
    net.validate()
    check_parameter_bounds(net)
    return net


def _vapour_pressure(value, loc: Locator) -> float | None:
    """The model file's ``vapour_pressure`` in Pa (None when not given)."""
    if value is None:
        return None
    v = _qty(value, None, loc, ("vapour_pressure",), expected="Pa")
    if not (np.isfinite(v) and v >= 0):
        raise loc.error(("vapour_pressure",), f"vapour_pressure must be a finite pressure >= 0, got {value!r}",
                        "give it as a pressure, e.g. 'vapour_pressure: 2.3 kPa'")
    return v


def _solver_options(solver: SolverModel, loc: Locator) -> dict:
    """The ``solver:`` section as plain data; the method and per-solver settings checked.

    Per-solver mappings are validated by that solver's settings type, so an
    unknown or out-of-range setting is an error at its line.
    """
    from .registry import solvers
    from .solvers import available

    known = available()
    opts = solver.model_dump()
    if opts["method"] != "auto" and opts["method"] not in known:
        sugg = did_you_mean(str(opts["method"]), known)
        raise loc.error(("solver", "method"), f"unknown solver method {opts['method']!r}",
                        f"choose auto or one of the installed solvers: {', '.join(known)}"
                        + (f"; did you mean {sugg!r}?" if sugg else ""))
    for key, value in (solver.model_extra or {}).items():
        if key not in known:
            sugg = did_you_mean(str(key), known + list(SolverModel.model_fields))
            raise loc.error(("solver", key), f"unknown key {key!r} in solver:",
                            f"allowed keys here: {', '.join(SolverModel.model_fields)} or an installed solver's "
                            f"name with its settings ({', '.join(known)})" + (f"; did you mean {sugg!r}?" if sugg else ""))
        if not isinstance(value, dict):
            raise loc.error(("solver", key), f"solver: {key}: must be a mapping of {key} settings, got {value!r}",
                            f"e.g. 'solver: {{{key}: {{...}}}}'")
        try:
            cls = solvers.get(key)
        except PluginError as exc:
            raise PluginError(str(loc.error(("solver", key), str(exc)))) from None
        cls.Settings.from_mapping(value, origin=loc.place(("solver", key))[0],
                                  locate=lambda k, msg, hint, key=key: loc.error(("solver", key) + ((k,) if k else ()),
                                                                                 msg, hint))
    return opts


def check_parameter_bounds(net: Network, origin: str | None = None) -> None:
    """Check every bound element parameter against its element's admissible range.

    Parameters
    ----------
    origin : str, optional
        Where the values came from, when not the model file (e.g. ``--set eta_c=-1``).
    """
    for el in net.elements:
        cls = type(el.element)
        for spec in cls.parameters:
            b = el.bindings.get(spec.name)
            if isinstance(b, str):
                vals = net.parameters[b].values()
                path = ("parameters", b)
                label = f"parameter {b!r}"
            else:
                vals = np.atleast_1d(float(b))
                path = el.path + (spec.name,)
                label = f"value {float(b):g}"
            bad = spec.violations(vals)
            if np.any(bad):
                msg = (f"{label} = {vals[bad][0]:g} is not allowed as {spec.name!r} of element "
                       f"{el.name!r} ({cls.type_name})")
                hint = f"allowed: {spec.allowed()} [{spec.unit}]"
                if origin:
                    raise InputError(msg + f" (set by {origin})", file=net.source, hint=hint)
                raise net.error(path, msg, hint)
    # cross-parameter checks of each element (e.g. monotone cubic volume law)
    amps = sorted({float(a) for p in net.parameters.values() if p.is_table for a in p.table_amplitudes}) or [1e-3]
    values = net.parameters.evaluate(np.asarray(amps))
    for el in net.elements:
        problems = el.element.check(el.resolve(values, (len(amps),)))
        if problems:
            msg = f"element {el.name!r} ({el.type_name}): " + "; ".join(problems)
            hint = "change the parameters so that the element is physically admissible"
            if origin:
                raise InputError(msg + f" (set by {origin})", file=net.source, hint=hint)
            raise net.error(el.path, msg, hint)


def load_network(path: str | Path, *, text: str | None = None) -> tuple[Network, str]:
    """Read and validate a model file (a variant with ``extends:`` is resolved first).

    Returns
    -------
    network : Network
    sha256 : str
        Hash of the file's bytes (for run records); for a variant, of the
        hashes of the variant and of every base it extends.
    """
    path = Path(path)
    if text is None:
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise InputError(f"cannot read model file: {exc.strerror}", file=str(path),
                             hint="check the path") from None
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise InputError("model file is not UTF-8 text", file=str(path)) from None
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    data, loc = load_yaml(str(path), text=text)
    if "extends" in data:  # a variant: a base model plus a patch (bushframe.extends)
        from .extends import resolve_model_file

        resolved = resolve_model_file(path, text=text, loaded=(data, loc))
        return network_from_data(resolved.data, resolved.locator), resolved.sha256
    return network_from_data(data, loc), digest
