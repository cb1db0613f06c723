"""Linear fluid resistance ``p_a - p_b = R q``."""
from __future__ import annotations

import numpy as np

from bushframe.element import ParamSpec, ResistanceElement

__all__ = ["LinearResistor"]


class LinearResistor(ResistanceElement):
    """Linear (laminar) fluid resistance of a track or orifice."""

    type_name = "resistor"
    summary = "Linear fluid resistance (R_i of models I and II)."
    law = r"p_a - p_b = R\,q"
    parameters = (ParamSpec("R", "N*s/m^5", "fluid resistance", min=0.0),)

    def pressure_drop(self, p, q):
        return p["R"] * q

    def dpressure_drop(self, p, q):
        return p["R"] + 0 * q

    def impedance(self, p, s):
        return p["R"] + 0 * np.asarray(s, dtype=complex)
