"""Smoothed (tanh) dry friction ``F = mu tanh(sigma v)``, eq. (20)."""
from __future__ import annotations

import numpy as np

from bushframe.element import MechanicalElement, ParamSpec

__all__ = ["TanhFriction"]


class TanhFriction(MechanicalElement):
    """Smoothed kinetic friction of the chamber walls (paper eq. 20)."""

    type_name = "tanh_friction"
    summary = ("Smoothed dry friction mu tanh(sigma v). Its small-signal limit is a "
               "viscous damper mu*sigma.")
    law = r"F = \mu \tanh(\sigma \dot u)"
    parameters = (
        ParamSpec("mu", "N", "friction force level", min=0.0),
        ParamSpec("sigma", "s/m", "smoothing factor", min=0.0, min_inclusive=False),
    )
    linear = False
    depends_on = ("v",)

    def force(self, p, u, v, d, z):
        return p["mu"] * np.tanh(p["sigma"] * v)

    def partials(self, p, u, v, d, z):
        t = np.tanh(p["sigma"] * v)
        return 0.0, p["mu"] * p["sigma"] * (1.0 - t * t), 0.0

    def impedance(self, p, s):
        return p["mu"] * p["sigma"] * np.asarray(s, dtype=complex)
