"""Linear spring ``F = k u``."""
from __future__ import annotations

import numpy as np

from bushframe.element import MechanicalElement, ParamSpec

__all__ = ["LinearSpring"]


class LinearSpring(MechanicalElement):
    """Linear spring between two mechanical nodes."""

    type_name = "spring"
    summary = "Linear elastic spring (rubber path k_r, linear chamber wall k_c)."
    law = r"F = k\,u"
    parameters = (ParamSpec("k", "N/m", "stiffness", min=0.0),)
    depends_on = ("u",)

    def force(self, p, u, v, d, z):
        return p["k"] * u

    def partials(self, p, u, v, d, z):
        return p["k"] + 0 * u, 0.0, 0.0

    def impedance(self, p, s):
        return p["k"] + 0 * np.asarray(s, dtype=complex)
