"""A loaded model: network, parameters, file provenance, parameter overrides."""
from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

from .assembler import Assembly
from .errors import InputError
from .network import Network
from .schema import check_parameter_bounds, load_network
from .units import parse_quantity
from .yamlio import did_you_mean

__all__ = ["Model", "load_model", "parse_assignment"]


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
    """

    network: Network
    path: str = "<python>"
    sha256: str = ""
    overrides: dict | None = None

    @property
    def name(self) -> str:
        return self.network.name

    @property
    def parameters(self):
        return self.network.parameters

    @property
    def solver_options(self) -> dict:
        return dict(self.network.options.get("solver", {}))

    @property
    def pressure_datum(self) -> str:
        return self.network.options.get("pressure_datum", "gauge")

    def is_linear(self) -> bool:
        return self.network.is_linear()

    def default_method(self) -> str:
        m = self.solver_options.get("method", "auto")
        if m == "auto":
            return "tf" if self.is_linear() else "rk4gl"
        return m

    def assembly(self) -> Assembly:
        if getattr(self, "_asm", None) is None:
            self._asm = Assembly(self.network)
        return self._asm

    def copy(self) -> "Model":
        net = copy.copy(self.network)
        net.parameters = self.network.parameters.copy()
        m = Model(net, self.path, self.sha256, dict(self.overrides or {}))
        m._asm = None
        if getattr(self, "_asm", None) is not None:
            m._asm = copy.copy(self._asm)
            m._asm.network = net
        return m

    def with_values(self, values: dict[str, float], origin: str = "override") -> "Model":
        """A copy with parameters (or table entries ``A_x@0.1mm``) set to SI values, bounds checked."""
        m = self.copy()
        for key, val in values.items():
            name = key.partition("@")[0]
            if name not in m.parameters:
                sugg = did_you_mean(name, list(m.parameters))
                raise InputError(f"model {self.name!r} has no parameter {name!r} ({origin})", file=self.path,
                                 hint=f"its parameters: {', '.join(m.parameters)}"
                                      + (f"; did you mean {sugg!r}?" if sugg else ""))
            try:
                m.parameters.set_entry(key, float(val))
            except KeyError as exc:
                raise InputError(f"{exc.args[0]} ({origin})", file=self.path) from None
            m.overrides[key] = float(val)
        check_parameter_bounds(m.network, origin=origin)
        return m


def parse_assignment(text: str) -> tuple[str, float]:
    """Parse ``NAME=VALUE`` (VALUE a number in SI or ``"number unit"``) from ``--set``."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name or not value.strip():
        raise InputError(f"--set {text!r}: expected NAME=VALUE", file="command line",
                         hint="for example --set eta_c=3e4 or --set 'k_r=1.2 kN/mm'")
    try:
        v = parse_quantity(value.strip(), file="command line")
    except InputError as exc:
        raise InputError(f"--set {text!r}: {exc.message}", file="command line", hint=exc.hint) from None
    return name, v


def load_model(path: str | Path, overrides: dict[str, float] | None = None) -> Model:
    """Load and validate a model file; apply parameter overrides (SI values).

    Parameters
    ----------
    path : str or Path
        Model file (``model_defs/IV-1.yaml``).
    overrides : dict, optional
        Parameter name -> SI value, e.g. ``{"eta_c": 3e4}``.
    """
    net, digest = load_network(path)
    m = Model(net, str(path), digest, {})
    if overrides:
        m = m.with_values(overrides, origin="--set")
    return m
