"""Pumping-area coupling between a mechanical and a hydraulic port."""
from __future__ import annotations

from bushframe.element import ParamSpec, TransformerElement

__all__ = ["PumpingArea"]


class PumpingArea(TransformerElement):
    """Area coupling: flow ``A v`` into ``h_a`` (out of ``h_b``), force ``A (p_a - p_b)``.

    The inner sleeve's pumping area ``A_x`` couples ``[sleeve, ground]`` to
    ``[chamber1, chamber2]``; a chamber wall's area ``A_c`` couples
    ``[wall, ground]`` to ``[ground, chamber]`` (the wall moving out takes
    volume from the chamber).
    """

    type_name = "pumping_area"
    summary = "Mechanical-hydraulic coupling through an effective area (A_x, A_c)."
    law = r"q = A\,(\dot u_a - \dot u_b),\quad F = A\,(p_a - p_b)"
    parameters = (ParamSpec("A", "m^2", "effective area", min=0.0, min_inclusive=False),)

    def area(self, p):
        return p["A"]
