"""Fluid inertance of the inertia track ``p_a - p_b = I dq/dt``."""
from __future__ import annotations

import numpy as np

from bushframe.element import InertanceElement, ParamSpec

__all__ = ["Inertance"]


class Inertance(InertanceElement):
    """Fluid inertance; its flow is a state of the reduced equations."""

    type_name = "inertance"
    summary = "Fluid inertance of a track (I_i). Its volume flow is a state."
    law = r"p_a - p_b = I\,\dot q"
    parameters = (ParamSpec("I", "kg/m^4", "fluid inertance", min=0.0, min_inclusive=False),)

    def flow_derivative(self, p, dp, q):
        return dp / p["I"]

    def flow_partials(self, p, dp, q):
        """``(d qdot/d dp, d qdot/d q)``."""
        return 1.0 / p["I"], 0.0

    def impedance(self, p, s):
        return p["I"] * np.asarray(s, dtype=complex)
