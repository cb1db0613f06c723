"""A loaded model: network, parameters, file provenance, parameter overrides."""
from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .assembler import Assembly
from .errors import InputError
from .network import Network
from .resources import Resolved, resolve_model
from .schema import check_parameter_bounds, load_network
from .units import parse_quantity, split_quantity
from .yamlio import did_you_mean

__all__ = ["Model", "load_model", "parse_assignment", "parse_assignment_text", "DEFAULT_VAPOUR_PRESSURE_PA"]

#: Vapour pressure of the working fluid when the model file gives none [Pa]
#: (water-glycol at room temperature, about 2.3 kPa): the cavitation warning threshold.
DEFAULT_VAPOUR_PRESSURE_PA = 2.3e3

_log = logging.getLogger("bushframe")


@dataclass
class Model:
    """A bushing model ready to run.

    Attributes
    ----------
    network : Network
    path : str
        Model file path (or ``<python>``).
    sha256 : str
        Hash of the model file's text.
    overrides : dict of str to float
        Parameters set after loading (``--set``), SI.
    source : Resolved or None
        How :func:`load_model` found the file (``source.note`` says so when a
        bare name was resolved to a shipped model, or a file here won over one).
    """

    network: Network
    path: str = "<python>"
    sha256: str = ""
    overrides: dict | None = None
    source: Resolved | None = None

    @property
    def name(self) -> str:
        """The model name (``name:`` of the model file)."""
        return self.network.name

    @property
    def parameters(self):
        """The model's :class:`~bushframe.parameters.Parameters` (SI values)."""
        return self.network.parameters

    @property
    def solver_options(self) -> dict:
        """The ``solver:`` section of the model file (defaults filled in)."""
        return dict(self.network.options.get("solver", {}))

    @property
    def pressure_datum(self) -> str:
        """``absolute`` or ``gauge``: what the node pressures mean (cavitation check for absolute)."""
        return self.network.options.get("pressure_datum", "gauge")

    @property
    def vapour_pressure_pa(self) -> float:
        """The fluid's vapour pressure [Pa]: the model file's ``vapour_pressure``, else 2.3 kPa.

        Absolute-pressure models warn where a chamber pressure falls below it
        (cavitation is not modelled).
        """
        v = self.network.options.get("vapour_pressure_pa")
        return DEFAULT_VAPOUR_PRESSURE_PA if v is None else float(v)

    def is_linear(self) -> bool:
        """Whether every element's time law is linear (then ``tf`` is exact)."""
        return self.network.is_linear()

    def default_method(self) -> str:
        """The solver the model file asks for (``auto``: tf for linear networks, else rk4gl)."""
        m = self.solver_options.get("method", "auto")
        if m == "auto":
            return "tf" if self.is_linear() else "rk4gl"
        return m

    def assembly(self) -> Assembly:
        """The assembled network (built once, cached)."""
        if getattr(self, "_asm", None) is None:
            self._asm = Assembly(self.network)
        return self._asm

    def copy(self) -> "Model":
        """A copy whose parameters can be changed without touching this model."""
        net = copy.copy(self.network)
        net.parameters = self.network.parameters.copy()
        m = Model(net, self.path, self.sha256, dict(self.overrides or {}), self.source)
        m._asm = None
        if getattr(self, "_asm", None) is not None:
            m._asm = copy.copy(self._asm)
            m._asm.network = net
        return m

    def with_values(self, values: dict[str, float], origin: str = "override") -> "Model":
        """A copy with parameters (or table entries ``A_x@0.1mm``) set to SI values, bounds checked.

        Parameters
        ----------
        values : dict
            Parameter name (or table entry key) -> SI value.
        origin : str
            Where the values come from, for error messages (``--set``, ``fit``).

        Raises
        ------
        InputError
            Unknown parameter (with a did-you-mean), a table entry of a
            parameter that has no table, or a value outside the admissible
            range of an element that uses it.
        """
        m = self.copy()
        for key, val in values.items():
            name, _, entry = str(key).partition("@")
            if name not in m.parameters:
                sugg = did_you_mean(name, list(m.parameters))
                raise InputError(f"model {self.name!r} has no parameter {name!r} ({origin})", file=self.path,
                                 hint=f"its parameters: {', '.join(m.parameters)}"
                                      + (f"; did you mean {sugg!r}?" if sugg else ""))
            par = m.parameters[name]
            if entry and not par.is_table:
                raise InputError(f"parameter {name!r} is a single value, not an amplitude table, so it has no "
                                 f"entry {entry!r} ({origin})", file=self.path,
                                 hint=f"set it as a whole: {name}=VALUE")
            try:
                fval = float(val)
            except (TypeError, ValueError):
                raise InputError(f"value {val!r} of {key!r} is not a number ({origin})", file=self.path) from None
            if not math.isfinite(fval):
                raise InputError(f"value {val!r} of {key!r} is not finite ({origin})", file=self.path,
                                 hint="give a finite number")
            try:
                m.parameters.set_entry(key, fval)
            except KeyError as exc:
                raise InputError(f"{exc.args[0]} ({origin})", file=self.path) from None
            m.overrides[key] = fval
        check_parameter_bounds(m.network, origin=origin)
        return m

    def parameter_unit(self, name: str) -> str | None:
        """The SI unit a parameter must have: that of the element parameter it is bound to.

        Falls back to the unit the model file gave; None when neither is known.
        """
        for el in self.network.elements:
            for spec in type(el.element).parameters:
                if el.bindings.get(spec.name) == name:
                    return spec.unit
        return self.parameters[name].unit if name in self.parameters else None

    def check_rest(self, amplitudes_m=None) -> None:
        """Refuse a model that is not in equilibrium at rest (``x = 0``, every state at its rest value).

        The transfer function linearises about rest and time marching starts
        there; if a state still moves at rest (typically a track between two
        chambers whose rest pressures differ: a preloaded chamber at ``p0``
        next to one closed by an unloaded linear wall), the steady state drifts
        away from what the transfer function describes. Raises InputError
        naming the state and the pressures at its ends.

        Parameters
        ----------
        amplitudes_m : array_like, optional
            Amplitudes at which to check (tables of parameters over amplitude);
            default 1 mm and the table amplitudes.
        """
        asm = self.assembly()
        if asm.layout.n_states == 0:
            return
        amps = amplitudes_m
        if amps is None:
            amps = sorted({1e-3} | {float(a) for p in self.parameters.values() if p.is_table
                                    for a in p.table_amplitudes})
        amps = np.unique(np.asarray(amps, dtype=float))
        try:
            prep = asm.prepare(self.parameters.evaluate(amps), len(amps))
            z = asm.rest_state(prep)
            y = asm.rest_unknowns(prep)
            zero = np.zeros(len(amps))
            d = {i: zero for i in asm.layout.frac}
            with np.errstate(all="ignore"):
                dz0 = asm.derivatives(prep, z, y, zero, zero, d)
                # reference rates: the same derivatives after a 1 mm step of the excitation
                x1 = np.full(len(amps), 1e-3)
                y1, ok, _ = asm.solve(prep, z, x1, zero, d, y)
                dz1 = asm.derivatives(prep, z, y1, x1, zero, d) - dz0
        except (AttributeError, TypeError, NotImplementedError):  # assembler API changed: skip this check
            return
        scale = np.max(np.abs(dz1), axis=0)
        bad = np.abs(dz0) > 1e-6 * scale[None, :] + 1e-20  # absolute floor: rounding at rest
        bad &= np.isfinite(dz0)
        if not np.any(bad):
            return
        k = int(np.flatnonzero(np.any(bad, axis=0))[0])
        name = asm.layout.state_names[k] if k < len(asm.layout.state_names) else f"state {k}"
        P = asm.layout.pressures(y)
        detail = ""
        els = self.network.elements
        for j, i in enumerate(asm.layout.ine):
            if asm.layout.z_ine_flow[j] == k:
                a, b = els[i].ports["between"]
                pa, pb = P[0, asm.layout.hyd_column[a]], P[0, asm.layout.hyd_column[b]]
                detail = (f": at rest node {a!r} is at {pa:.6g} Pa and node {b!r} at {pb:.6g} Pa, so the flow "
                          f"through {els[i].name!r} accelerates")
        el_path = ()
        for el in els:
            if el.name in name:
                el_path = el.path
                break
        raise self.network.error(el_path, f"the model is not in equilibrium at rest: {name} changes at "
                                 f"x = 0{detail}",
                                 "make the rest pressures of connected chambers equal (p0 of compliances, the "
                                 "preload of chamber walls: a cubic-volume wall spring rests at p0, a linear spring "
                                 "at 0), or use gauge pressures throughout")

    def check_file_bounds(self, keys, origin: str) -> None:
        """Refuse values of ``keys`` outside the min/max the model file declares for them."""
        for key in keys:
            name = str(key).partition("@")[0]
            p = self.parameters[name]
            for v in p.values():
                if (p.min is not None and v < p.min) or (p.max is not None and v > p.max):
                    raise InputError(f"{key} = {v:g} ({origin}) is outside the bounds [{p.min}, {p.max}] "
                                     f"that the model file declares for {name!r}", file=self.path,
                                     hint="give a value within the bounds, or change min/max in the model file")


def _split_assignment(text: str) -> tuple[str, str]:
    name, sep, value = str(text).partition("=")
    name = name.strip()
    if not sep or not name or not value.strip():
        raise InputError(f"--set {text!r}: expected NAME=VALUE", file="command line",
                         hint="for example --set eta_c=3e4 or --set 'k_r=1.2 kN/mm'")
    return name, value.strip()


def parse_assignment(text: str) -> tuple[str, float]:
    """Parse ``NAME=VALUE`` (VALUE a number in SI or ``"number unit"``) from ``--set``.

    The unit is only checked for being a unit here; :func:`load_model` checks
    it against the parameter when given the text (:func:`parse_assignment_text`).
    """
    name, value = _split_assignment(text)
    try:
        v = parse_quantity(value, file="command line")
    except InputError as exc:
        raise InputError(f"--set {text!r}: {exc.message}", file="command line", hint=exc.hint) from None
    return name, v


def parse_assignment_text(text: str) -> tuple[str, str]:
    """Split ``NAME=VALUE`` from ``--set`` keeping VALUE as text (for unit checks in :func:`load_model`)."""
    name, value = _split_assignment(text)
    parse_assignment(text)  # syntax and unit errors now, with the --set text in the message
    return name, value


def _override_si(model: Model, key: str, value, origin: str) -> float:
    """An override value in SI; a ``"number unit"`` string must have the parameter's dimension."""
    if isinstance(value, bool):
        raise InputError(f"{origin} {key}: expected a number, got {value!r}", file="command line")
    if not isinstance(value, str):
        try:
            return float(value)
        except (TypeError, ValueError):
            raise InputError(f"{origin} {key}: expected a number, got {value!r}", file="command line") from None
    name = key.partition("@")[0]
    try:
        number, unit = split_quantity(value)
    except InputError as exc:
        raise InputError(f"{origin} {key}={value}: {exc.message}", file="command line", hint=exc.hint) from None
    if unit and name in model.parameters:
        needed = model.parameter_unit(name)
        if needed:
            from .schema import units_compatible  # noqa: PLC0415
            try:
                ok = units_compatible(unit, needed)
            except InputError as exc:
                raise InputError(f"{origin} {key}={value}: {exc.message}", file="command line",
                                 hint=exc.hint) from None
            if not ok:
                raise InputError(f"{origin} {key}={value}: unit {unit!r} does not fit parameter {name!r}, "
                                 f"which needs the dimension of {needed!r}", file="command line",
                                 hint=f"give {name} in {needed} or a compatible unit (or a bare SI number)")
    try:
        return parse_quantity(value, file="command line")
    except InputError as exc:
        raise InputError(f"{origin} {key}={value}: {exc.message}", file="command line", hint=exc.hint) from None


def load_model(path: str | Path, overrides: dict[str, float | str] | None = None) -> Model:
    """Load and validate a model file; apply parameter overrides.

    Parameters
    ----------
    path : str or Path
        Model file (``model_defs/IV-1.yaml``), or the bare name of a shipped
        model (``IV-1``: bushframe's own, or one a package registers in the
        ``bushframe.models`` entry-point group; see :mod:`bushframe.resources`).
        A file of that name (or with ``.yaml`` added) in the current folder
        wins; ``Model.source.note`` says which file was used and is logged
        (logger ``bushframe``, level INFO). Only plain YAML is read (no
        tags, no code); every problem raises one :class:`~bushframe.errors.InputError`
        with the file, line and column, the offending value and what is allowed.
    overrides : dict, optional
        Parameter name (or amplitude-table entry ``A_x@0.1mm``) -> value: a
        number in SI, or a string ``"number unit"`` whose unit must fit the
        parameter, e.g. ``{"eta_c": 3e4, "k_r": "1.2 kN/mm"}``. Values must
        respect the element ranges and the min/max of the model file.

    Returns
    -------
    Model
        Validated and assembled (topology checked); run it with
        :func:`bushframe.sweep.run`.

    Examples
    --------
    >>> from bushframe.model import load_model
    >>> m = load_model("model_defs/IV-1.yaml", {"mu_c": "8 N"})
    >>> m = load_model("IV-1")   # the shipped model, from any folder
    """
    source = resolve_model(path)
    if source.note:
        _log.info(source.note)
    net, digest = load_network(source.path)
    shown = str(path) if source.path == Path(path) else str(source.path)
    m = Model(net, shown, digest, {}, source)
    m.assembly()  # topology and structural checks now, located in the file
    if overrides:
        si = {str(k): _override_si(m, str(k), v, "--set") for k, v in overrides.items()}
        m = m.with_values(si, origin="--set")
        m.check_file_bounds(si, "--set")
    m.check_rest()
    return m
