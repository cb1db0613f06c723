"""The element plugin contract.

An element is one class that declares, as class attributes,

* its **role** in the network, which fixes its ports and how the assembler
  treats it (see the base classes below),
* its **parameters** (:class:`ParamSpec`: name, SI unit, bounds),
* its **fractional order** (the name of the parameter holding it, if any),
* its internal **states** (if any),

and implements a **time-domain face** (a force law, a pressure-drop law, ...)
and a **frequency-domain face** (:meth:`impedance`, the small-signal
impedance about rest at a complex Laplace variable ``s``).

Every method is vectorised: parameter values arrive as a mapping of name to
an array of shape ``(B,)`` (one value per batch row: frequency, amplitude,
parameter set) and port variables as arrays of the same shape.

Roles
-----
:class:`MechanicalElement`
    Between two mechanical nodes ``a`` and ``b``. Gives the force ``F`` [N]
    it transmits as a function of the relative displacement ``u = u_a - u_b``
    [m], velocity ``v`` [m/s], the fractional derivative ``d = D^alpha u``
    [m/s^alpha] (fractional elements only) and its internal states.
    ``F`` acts on node ``a`` as ``-F`` and on node ``b`` as ``+F``.
:class:`ResistanceElement`
    Between two hydraulic nodes; algebraic flow ``q`` [m^3/s] from ``a`` to
    ``b`` with ``p_a - p_b = pressure_drop(q)``.
:class:`InertanceElement`
    Between two hydraulic nodes; its flow ``q`` is a state with
    ``dq/dt = flow_derivative(p_a - p_b, q)``.
:class:`ComplianceElement`
    Between two hydraulic nodes; its pressure difference ``p_a - p_b`` is a
    state that rises with the volume flowing in: ``d(dp)/dt = q / C(dp)``.
:class:`TransformerElement`
    Couples a mechanical port (``m_a``, ``m_b``) to a hydraulic port
    (``h_a``, ``h_b``) through an area ``A`` [m^2]: the relative velocity
    ``v`` of the mechanical port pushes the flow ``A v`` out of ``h_b`` into
    ``h_a``, and the port needs the force ``A (p_a - p_b)``.

Optional hooks
--------------
Every optional hook is declared on the base classes with a working default;
a plugin overrides it when it can do better:

* :meth:`MechanicalElement.partials`, :meth:`ResistanceElement.dpressure_drop`,
  :meth:`InertanceElement.flow_partials`: exact derivatives (default: central
  differences of the law);
* :meth:`MechanicalElement.uses_velocity`: whether the force depends on the
  velocity for these parameter values (default: ``"v" in depends_on``);
* :meth:`Element.diagnose`: per-row diagnostics and warnings from the
  element's signals over the converged period (default: none), for example
  the friction element's "never slides" check;
* :attr:`Element.group_key`: elements of one class with equal keys are
  evaluated in one stacked call (default ``None``: all of the class together).

The contract is versioned by :data:`CONTRACT_VERSION`; a plugin states the
version it was written for in ``contract_version``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping

import numpy as np

__all__ = [
    "CONTRACT_VERSION",
    "ParamSpec",
    "Element",
    "MechanicalElement",
    "ResistanceElement",
    "InertanceElement",
    "ComplianceElement",
    "TransformerElement",
    "ElementDiagnosis",
    "SIGNALS",
    "ROLES",
]

#: Version of the element plugin contract implemented by this bushframe.
CONTRACT_VERSION = 1

Params = Mapping[str, np.ndarray]


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one element parameter.

    Parameters
    ----------
    name : str
        Key used in model files (``k``, ``eta``, ``alpha`` ...).
    unit : str
        SI unit of the value, as a unit string (``"N/m"``, ``"N*s^a/m"``, ``"-"``).
    description : str
        One line for the element catalogue.
    min, max : float, optional
        Bounds of the physically admissible range.
    min_inclusive, max_inclusive : bool
        Whether the bounds themselves are admissible.
    default : float, optional
        Value used when the model file omits the parameter.
    """

    name: str
    unit: str
    description: str = ""
    min: float | None = None
    max: float | None = None
    min_inclusive: bool = True
    max_inclusive: bool = True
    default: float | None = None

    def allowed(self) -> str:
        """Human-readable admissible range, e.g. ``"0 < alpha <= 1"``."""
        lo = "" if self.min is None else f"{self.min:g} {'<=' if self.min_inclusive else '<'} "
        hi = "" if self.max is None else f" {'<=' if self.max_inclusive else '<'} {self.max:g}"
        if not lo and not hi:
            return f"any finite {self.name}"
        return f"{lo}{self.name}{hi}"

    def violations(self, value: np.ndarray) -> np.ndarray:
        """Boolean mask of the entries of ``value`` outside the admissible range."""
        value = np.asarray(value, dtype=float)
        bad = ~np.isfinite(value)
        if self.min is not None:
            bad |= (value < self.min) if self.min_inclusive else (value <= self.min)
        if self.max is not None:
            bad |= (value > self.max) if self.max_inclusive else (value >= self.max)
        return bad


#: Signals an element receives in :meth:`Element.diagnose`, by role: name -> what it is [unit].
SIGNALS = {
    "mechanical": {"u": "relative displacement [m]", "v": "relative velocity [m/s]", "F": "force [N]"},
    "resistance": {"q": "flow from a to b [m^3/s]", "dp": "pressure difference p_a - p_b [Pa]"},
    "inertance": {"q": "flow from a to b [m^3/s]", "dp": "pressure difference p_a - p_b [Pa]"},
    "compliance": {"q": "flow into the element [m^3/s]", "dp": "pressure difference p_a - p_b [Pa]"},
    "transformer": {"v": "relative velocity of the mechanical port [m/s]",
                    "dp": "pressure difference of the hydraulic port [Pa]"},
}


@dataclass
class ElementDiagnosis:
    """What :meth:`Element.diagnose` found, per row of the batch.

    Attributes
    ----------
    values : dict of str to ndarray (B,)
        Named per-row numbers (run.json ``diagnostics[<key>][<element name>]``),
        NaN where they do not apply.
    warnings : object ndarray (B,)
        Per row ``''`` or one warning ``"kind: details"`` (the kind before the
        colon groups warnings in summaries).
    """

    values: dict
    warnings: np.ndarray


def _fd_step(x: np.ndarray) -> np.ndarray:
    return 1e-6 * np.maximum(np.abs(x), 1e-9) + 1e-12


class Element:
    """Base class of every element plugin.

    Subclasses set the class attributes below and derive from one of the role
    classes. One instance is created per network element; it holds nothing but
    its name, so all numerical state lives in the solvers' arrays.
    """

    #: Contract version the plugin was written for.
    contract_version: ClassVar[int] = CONTRACT_VERSION
    #: Name used as ``type:`` in model files.
    type_name: ClassVar[str] = ""
    #: Role, set by the role base classes.
    role: ClassVar[str] = ""
    #: Parameter declarations.
    parameters: ClassVar[tuple[ParamSpec, ...]] = ()
    #: Name of the parameter that holds the fractional order, or None.
    fractional: ClassVar[str | None] = None
    #: Names of internal states (mechanical elements only).
    states: ClassVar[tuple[str, ...]] = ()
    #: Whether the time law is linear (then tf and time marching agree exactly).
    linear: ClassVar[bool] = True
    #: Port groups: model-file key -> domain. Each key takes a ``[a, b]`` node pair.
    port_groups: ClassVar[dict[str, str]] = {}
    #: One-paragraph description for the element catalogue.
    summary: ClassVar[str] = ""
    #: The time-domain law in LaTeX, for the catalogue.
    law: ClassVar[str] = ""
    #: Elements of one class with equal ``group_key`` are evaluated in one stacked call.
    group_key: ClassVar[object] = None

    def __init__(self, name: str):
        self.name = name

    # -- metadata helpers -------------------------------------------------
    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        """Names of the declared parameters, in declaration order."""
        return tuple(p.name for p in cls.parameters)

    @classmethod
    def spec(cls, name: str) -> ParamSpec:
        """The :class:`ParamSpec` of parameter ``name`` (KeyError if undeclared)."""
        for p in cls.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def check(self, p: Params) -> list[str]:
        """Cross-parameter checks beyond the per-parameter bounds.

        Returns
        -------
        list of str
            One message per problem (empty when the parameters are valid).
        """
        return []

    def diagnose(self, p: Params, signals: Mapping[str, np.ndarray]) -> "ElementDiagnosis | None":
        """Diagnostics of the converged periodic state (optional hook; default: none).

        Parameters
        ----------
        p : mapping of str to ndarray
            Parameter values in SI, shape ``(B,)`` each.
        signals : mapping of str to ndarray
            The element's signals over one period, shape ``(B, N)`` each
            (the names of :data:`SIGNALS` for its role), at the solver's own
            instants of the converged solution.

        Returns
        -------
        ElementDiagnosis or None
        """
        return None

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        return f"<{type(self).__name__} {self.name!r} ({self.type_name})>"


class MechanicalElement(Element):
    """Element between two mechanical nodes, giving a force law.

    Implement :meth:`force`; override :meth:`partials` with exact derivatives
    when you can (the default uses central differences) and :meth:`impedance`
    when the element has internal states (the default linearises the force
    law about rest: ``F_u + F_v s + F_d s^alpha``).
    """

    role: ClassVar[str] = "mechanical"
    port_groups: ClassVar[dict[str, str]] = {"between": "mechanical"}
    #: Which inputs the force depends on, among "u", "v", "d" (structural analysis).
    depends_on: ClassVar[tuple[str, ...]] = ("u", "v", "d")

    def uses_velocity(self, p: Params) -> bool:
        """Whether the force depends on the velocity for these parameter values.

        Default: ``"v" in depends_on``. Elements whose velocity dependence is
        parameter-dependent (the fractional damper is viscous only at
        ``alpha = 1``) override this; the answer lets the solver evaluate
        velocity-independent forces once per instant.
        """
        return "v" in self.depends_on

    def force(self, p: Params, u, v, d, z):
        """Force transmitted [N].

        Parameters
        ----------
        p : mapping of str to ndarray
            Parameter values in SI, shape ``(B,)`` each.
        u : ndarray
            Relative displacement ``u_a - u_b`` [m].
        v : ndarray
            Relative velocity [m/s].
        d : ndarray or None
            Fractional derivative ``D^alpha u`` [m/s^alpha] (None when the
            element is not fractional).
        z : ndarray or None
            Internal states, shape ``(n_states, B)`` (None when there are none).
        """
        raise NotImplementedError

    def partials(self, p: Params, u, v, d, z):
        """Derivatives ``(dF/du, dF/dv, dF/dd)`` of :meth:`force`.

        The default uses central differences; entries for inputs the force does
        not depend on may be returned as 0.
        """
        out = []
        for k, x in enumerate((u, v, d)):
            if x is None:
                out.append(0.0)
                continue
            hstep = _fd_step(np.asarray(x, dtype=float))
            args_p = [u, v, d]
            args_m = [u, v, d]
            args_p[k] = x + hstep
            args_m[k] = x - hstep
            out.append((self.force(p, *args_p, z) - self.force(p, *args_m, z)) / (2 * hstep))
        return tuple(out)

    def force_and_partials(self, p: Params, u, v, d, z):
        """``(force, (dF/du, dF/dv, dF/dd))`` at the same inputs, for solvers that need both.

        The default calls :meth:`force` and :meth:`partials`. Override it when
        the two share work (the cubic-compliance spring solves one cubic for
        both); the result must equal theirs (the ``hooks`` check of
        :func:`bushframe.testing.check_element` compares them). ``v`` is given
        even when the force does not depend on it.
        """
        return self.force(p, u, v, d, z), self.partials(p, u, v, d, z)

    def state_rhs(self, p: Params, u, v, d, z):
        """Time derivative of the internal states, shape ``(n_states, B)``."""
        raise NotImplementedError(f"{self.type_name} declares states but no state_rhs")

    def rest_state(self, p: Params):
        """Internal states at rest, shape ``(n_states, B)`` (default zeros)."""
        b = np.broadcast(*[np.asarray(v) for v in p.values()]).shape if p else (1,)
        return np.zeros((len(self.states),) + tuple(b))

    def impedance(self, p: Params, s):
        """Small-signal impedance ``F(s)/U(s)`` [N/m] about rest.

        Parameters
        ----------
        p : mapping of str to ndarray
            Parameter values, shape ``(B,)``; broadcast against ``s``.
        s : complex ndarray
            Laplace variable [1/s].
        """
        if self.states:
            raise NotImplementedError(f"{self.type_name} has internal states: override impedance()")
        shape = np.broadcast(*[np.asarray(v) for v in p.values()]).shape if p else ()
        zero = np.zeros(shape)
        d0 = zero if self.fractional else None
        fu, fv, fd = self.partials(p, zero, zero, d0, None)
        s = np.asarray(s, dtype=complex)
        out = fu + fv * s
        if self.fractional:
            out = out + fd * s ** p[self.fractional]
        return out


class ResistanceElement(Element):
    """Hydraulic element with an algebraic flow: ``p_a - p_b = pressure_drop(q)``."""

    role: ClassVar[str] = "resistance"
    port_groups: ClassVar[dict[str, str]] = {"between": "hydraulic"}

    def pressure_drop(self, p: Params, q):
        """Pressure drop [Pa] at flow ``q`` [m^3/s] from ``a`` to ``b``."""
        raise NotImplementedError

    def dpressure_drop(self, p: Params, q):
        """Derivative of :meth:`pressure_drop` with respect to ``q`` [Pa s/m^3]."""
        hstep = _fd_step(np.asarray(q, dtype=float))
        return (self.pressure_drop(p, q + hstep) - self.pressure_drop(p, q - hstep)) / (2 * hstep)

    def impedance(self, p: Params, s):
        """Small-signal impedance ``dP/Q`` [Pa s/m^3] about ``q = 0``."""
        shape = np.broadcast(*[np.asarray(v) for v in p.values()]).shape if p else ()
        return self.dpressure_drop(p, np.zeros(shape)) + 0 * np.asarray(s, dtype=complex)


class InertanceElement(Element):
    """Hydraulic element whose flow is a state: ``dq/dt = flow_derivative(dp, q)``."""

    role: ClassVar[str] = "inertance"
    port_groups: ClassVar[dict[str, str]] = {"between": "hydraulic"}

    def flow_derivative(self, p: Params, dp, q):
        """``dq/dt`` [m^3/s^2] given the pressure difference ``dp`` [Pa] and flow ``q``."""
        raise NotImplementedError

    def flow_partials(self, p: Params, dp, q):
        """``(d qdot / d dp, d qdot / d q)`` of :meth:`flow_derivative` (default: central differences)."""
        dp = np.asarray(dp, dtype=float)
        q = np.asarray(q, dtype=float)
        h_dp, h_q = _fd_step(dp), _fd_step(q)
        d_dp = (self.flow_derivative(p, dp + h_dp, q) - self.flow_derivative(p, dp - h_dp, q)) / (2 * h_dp)
        d_q = (self.flow_derivative(p, dp, q + h_q) - self.flow_derivative(p, dp, q - h_q)) / (2 * h_q)
        return d_dp, d_q

    def impedance(self, p: Params, s):
        """Small-signal impedance ``dP/Q`` [Pa s/m^3]."""
        raise NotImplementedError


class ComplianceElement(Element):
    """Hydraulic element whose pressure difference is a state.

    ``d(dp)/dt = q / compliance(dp)`` with ``q`` the volume flow into the
    element from ``a`` towards ``b``; ``rest_pressure`` is the state at rest.
    """

    role: ClassVar[str] = "compliance"
    port_groups: ClassVar[dict[str, str]] = {"between": "hydraulic"}

    def compliance(self, p: Params, dp):
        """Compliance ``dV/dp`` [m^5/N] at pressure difference ``dp`` [Pa]."""
        raise NotImplementedError

    def rest_pressure(self, p: Params):
        """Pressure difference at rest [Pa] (default 0)."""
        shape = np.broadcast(*[np.asarray(v) for v in p.values()]).shape if p else ()
        return np.zeros(shape)

    def impedance(self, p: Params, s):
        """Small-signal impedance ``dP/Q = 1/(C s)`` [Pa s/m^3] about rest."""
        c0 = self.compliance(p, self.rest_pressure(p))
        return 1.0 / (c0 * np.asarray(s, dtype=complex))


class TransformerElement(Element):
    """Mechanical-hydraulic coupling through an area (pumping area)."""

    role: ClassVar[str] = "transformer"
    port_groups: ClassVar[dict[str, str]] = {"mechanical": "mechanical", "hydraulic": "hydraulic"}

    def area(self, p: Params):
        """Coupling area [m^2]."""
        raise NotImplementedError


#: Role name -> base class.
ROLES: dict[str, type[Element]] = {
    "mechanical": MechanicalElement,
    "resistance": ResistanceElement,
    "inertance": InertanceElement,
    "compliance": ComplianceElement,
    "transformer": TransformerElement,
}
