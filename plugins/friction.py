"""Smoothed (tanh) dry friction ``F = mu tanh(sigma v)``, eq. (20)."""
from __future__ import annotations

import numpy as np

from bushframe.element import ElementDiagnosis, MechanicalElement, ParamSpec

__all__ = ["TanhFriction", "SLIDE_THRESHOLD"]

#: ``|sigma v|`` below which tanh friction stays in its viscous (pre-sliding) range [-].
SLIDE_THRESHOLD = 1.0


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

    def force_and_partials(self, p, u, v, d, z):
        """Force and its velocity slope from one ``tanh``."""
        t = np.tanh(p["sigma"] * v)
        return p["mu"] * t, (0.0, p["mu"] * p["sigma"] * (1.0 - t * t), 0.0)

    def impedance(self, p, s):
        return p["mu"] * p["sigma"] * np.asarray(s, dtype=complex)

    def diagnose(self, p, signals):
        """``friction_max_sigma_v``: the largest ``|sigma v|`` over the period (NaN where ``mu = 0``),
        and a warning where it stays below 1: the friction never slides and acts as a viscous
        damper ``mu sigma``."""
        mu = np.asarray(p["mu"], dtype=float)
        sv = np.max(np.abs(np.asarray(p["sigma"], dtype=float)[:, None] * signals["v"]), axis=1)
        sv = np.where(mu > 0, sv, np.nan)
        warnings = np.full(sv.shape, "", dtype=object)
        for i in np.flatnonzero(sv < SLIDE_THRESHOLD):
            warnings[i] = (f"friction never slides: element {self.name!r} keeps |sigma v| <= {sv[i]:.3g} < 1 "
                           "over the period (it acts as a viscous damper mu*sigma)")
        return ElementDiagnosis({"friction_max_sigma_v": sv}, warnings)
