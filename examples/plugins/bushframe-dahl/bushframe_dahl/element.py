r"""The Dahl friction element.

Dahl's friction model (P. R. Dahl, 1968/1976) describes dry friction with a
*pre-sliding* regime: before a contact slides, it deflects elastically with
stiffness ``sigma0``; as the deflection grows the force saturates at the
Coulomb level ``F_c``. Written with the friction force itself as the state
``z`` [N]:

.. math::

    F = z, \qquad \dot z = \sigma_0 \left(\dot u - |\dot u| \frac{z}{F_c}\right)

The law is rate independent (scaling time does not change the hysteresis
loop). Two limits matter for a bushing:

* small amplitude (``|u| << F_c / sigma0``): ``z = sigma0 u``, a spring; the
  linearised impedance about rest is ``Z(s) = sigma0``;
* large amplitude: ``z -> F_c sign(v)``, Coulomb friction, dissipating
  ``4 F_c X`` per cycle of amplitude ``X``.

Compared with the smoothed friction ``mu tanh(sigma v)`` of the paper (eq. 20),
which is a viscous damper ``mu sigma`` at small amplitude, the Dahl element
stiffens the chamber wall at small amplitude instead of damping it.
"""
from __future__ import annotations

import numpy as np

from bushframe.element import MechanicalElement, ParamSpec

__all__ = ["DahlFriction"]


class DahlFriction(MechanicalElement):
    """Dahl friction between two mechanical nodes: pre-sliding spring, Coulomb sliding.

    Internal state ``z`` is the friction force [N], zero at rest. The force
    does not depend on ``u``, ``v`` or ``d`` directly (``depends_on = ()``):
    the velocity drives the state only, so the element never makes the
    algebraic equations nonlinear.
    """

    contract_version = 1
    type_name = "dahl_friction"
    summary = ("Dahl friction: a spring sigma0 before sliding, Coulomb friction F_c when "
               "sliding; rate independent hysteresis (third-party example plugin).")
    law = r"F = z,\quad \dot z = \sigma_0\left(\dot u - |\dot u|\,\frac{z}{F_c}\right)"
    parameters = (
        ParamSpec("sigma0", "N/m", "pre-sliding (rest) stiffness", min=0.0, min_inclusive=False),
        ParamSpec("F_c", "N", "Coulomb (sliding) friction force", min=0.0, min_inclusive=False),
    )
    states = ("z",)
    linear = False
    depends_on = ()

    def force(self, p, u, v, d, z):
        """The friction force is the state itself [N]."""
        return np.asarray(z[0], dtype=float) + 0.0 * p["sigma0"]

    def partials(self, p, u, v, d, z):
        """``(dF/du, dF/dv, dF/dd)``: all zero, the force is a state."""
        zero = np.zeros(np.shape(z[0]))
        return zero, zero, zero

    def state_rhs(self, p, u, v, d, z):
        """``dz/dt = sigma0 (v - |v| z / F_c)``, shape ``(1, B)``."""
        v = np.asarray(v, dtype=float)
        return (p["sigma0"] * (v - np.abs(v) * z[0] / p["F_c"]))[None, :]

    def rest_state(self, p):
        """``z = 0`` at rest, shape ``(1, B)``."""
        return np.zeros((1,) + np.shape(p["sigma0"]))

    def impedance(self, p, s):
        """Linearised about rest the ``|v| z`` term is of second order: ``Z(s) = sigma0``."""
        return p["sigma0"] + 0.0 * np.asarray(s, dtype=complex)

    def check(self, p):
        """No cross-parameter conditions beyond the bounds."""
        return []
