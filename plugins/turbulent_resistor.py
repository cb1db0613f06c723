"""Turbulent fluid resistance ``p_a - p_b = xi beta |q|^n q``, eq. (14)."""
from __future__ import annotations

import numpy as np

from bushframe.element import ParamSpec, ResistanceElement

__all__ = ["TurbulentResistor"]


class TurbulentResistor(ResistanceElement):
    """Turbulent inertia-track resistance ``R_i(q) q`` with ``R_i = xi beta |q|^n``.

    Its small-signal resistance about ``q = 0`` is zero (``n > 0``).
    """

    type_name = "turbulent_resistor"
    summary = "Turbulent track resistance xi*beta*|q|^n*q (eq. 14), n = 0.75 by default."
    law = r"p_a - p_b = \xi\,\beta\,|q|^{n} q"
    parameters = (
        ParamSpec("xi", "-", "empirical correction factor", min=0.0, min_inclusive=False),
        ParamSpec("beta", "Pa*s^1.75/m^5.25", "turbulent resistance coefficient", min=0.0),
        ParamSpec("n", "-", "flow exponent", min=0.0, default=0.75),
    )
    linear = False

    def pressure_drop(self, p, q):
        return p["xi"] * p["beta"] * np.abs(q) ** p["n"] * q

    def dpressure_drop(self, p, q):
        return p["xi"] * p["beta"] * (p["n"] + 1.0) * np.abs(q) ** p["n"]
