"""Fluid compliances: linear ``C`` and the cubic volume law ``C(p)`` of model III."""
from __future__ import annotations

import numpy as np

from bushframe.element import ComplianceElement, ParamSpec

from .cubic_spring import cubic_compliance, monotonicity_problem

__all__ = ["LinearCompliance", "CubicCompliance"]


class LinearCompliance(ComplianceElement):
    """Linear fluid compliance ``q = C d(p_a - p_b)/dt``."""

    type_name = "compliance"
    summary = "Linear fluid/chamber compliance C (model I). Its pressure is a state."
    law = r"q = C\,\dot{(p_a-p_b)}"
    parameters = (
        ParamSpec("C", "m^5/N", "compliance", min=0.0, min_inclusive=False),
        ParamSpec("p0", "Pa", "pressure difference at rest", default=0.0),
    )

    def compliance(self, p, dp):
        return p["C"] + 0 * dp

    def rest_pressure(self, p):
        return p["p0"] + 0 * p["C"]

    def impedance(self, p, s):
        return 1.0 / (p["C"] * np.asarray(s, dtype=complex))


class CubicCompliance(ComplianceElement):
    """Pressure-dependent chamber compliance ``C(p) = 3 b3 p^2 + 2 b2 p + b1`` (model III).

    ``p`` is the absolute chamber pressure (the element's ``b`` port is the
    zero-pressure datum ``ground``); at rest ``p = p0``.
    """

    type_name = "cubic_compliance"
    summary = "Nonlinear chamber compliance C(p) = dV_c/dp of the cubic volume law (model III)."
    law = r"q = C(p)\,\dot p,\quad C(p) = 3\beta_{C3}p^2 + 2\beta_{C2}p + \beta_{C1}"
    parameters = (
        ParamSpec("beta_C1", "m^3/Pa", "cubic volume law, linear term", min=0.0, min_inclusive=False),
        ParamSpec("beta_C2", "m^3/Pa^2", "cubic volume law, quadratic term"),
        ParamSpec("beta_C3", "m^3/Pa^3", "cubic volume law, cubic term", min=0.0, min_inclusive=False),
        ParamSpec("p0", "Pa", "absolute pressure at rest", min=0.0),
    )
    linear = False

    def check(self, p):
        msg = monotonicity_problem(p["beta_C1"], p["beta_C2"], p["beta_C3"])
        return [msg] if msg else []

    def compliance(self, p, dp):
        return cubic_compliance(dp, p["beta_C1"], p["beta_C2"], p["beta_C3"])

    def rest_pressure(self, p):
        return p["p0"] + 0 * p["beta_C1"]
