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
``hooks``
    The optional hooks of :mod:`bushframe.element`: ``group_key`` is
    hashable and the stacked call of elements of one class gives each its
    own result; ``uses_velocity`` is one bool per batch, consistent with
    ``depends_on`` and with ``v=None``; ``diagnose`` returns ``None`` or an
    :class:`~bushframe.element.ElementDiagnosis` of ``(B,)`` float values
    and ``(B,)`` warnings ``''`` or ``"kind: details"``, row by row.

A transformer's law ``Q = A v``, ``F = A (p_a - p_b)`` is applied by the
assembler from ``area(p)``; its ``partials``, ``linearity`` and
``time_vs_frequency`` checks read the law out of the assembled equations
of a bench network (:mod:`bushframe.testing.transformer`).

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
transformer    ``x = eps sin wt`` at ``m_a``, ``h``
               loaded by R and C (a bench network)      ``F1 / X1``
=============  =======================================  ==============
"""
from .context import CHECKS, DEFAULT_AMPLITUDE, DEFAULT_FREQUENCIES_HZ
from .report import ContractError, CheckResult, ContractReport  # noqa: I001 - the order of the API page
from .time_frequency import first_harmonic
from .runner import ElementContractTests, check_element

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
