"""Fractional (Grünwald-Letnikov) damper ``F = eta D^alpha u``; viscous at alpha = 1."""
from __future__ import annotations

import numpy as np

from bushframe.element import MechanicalElement, ParamSpec

__all__ = ["FractionalDamper"]


class FractionalDamper(MechanicalElement):
    """Fractional-derivative damper (Caputo, evaluated by Grünwald-Letnikov).

    At ``alpha = 1`` exactly the element is a viscous damper ``F = eta v`` and
    the time law uses the exact velocity instead of the first-order GL
    backward difference (the limit of GL as the step goes to zero).
    """

    type_name = "fractional_damper"
    summary = ("Fractional-derivative viscoelastic damper (rubber path eta_r, alpha_r; "
               "chamber wall eta_c, alpha_c). alpha = 1 is a viscous damper.")
    law = r"F = \eta\, D_t^{\alpha} u"
    parameters = (
        ParamSpec("eta", "N*s^a/m", "fractional damping coefficient", min=0.0),
        ParamSpec("alpha", "-", "fractional order", min=0.0, max=1.0, min_inclusive=False),
    )
    fractional = "alpha"
    depends_on = ("v", "d")

    def uses_velocity(self, p):
        return bool(np.any(np.asarray(p["alpha"]) == 1.0))

    def force(self, p, u, v, d, z):
        if v is None:  # velocity-independent evaluation (no row has alpha = 1)
            return p["eta"] * d
        return p["eta"] * np.where(p["alpha"] == 1.0, v, d)

    def partials(self, p, u, v, d, z):
        viscous = p["alpha"] == 1.0
        eta = p["eta"] + 0 * np.asarray(v, dtype=float)
        return 0.0, np.where(viscous, eta, 0.0), np.where(viscous, 0.0, eta)

    def impedance(self, p, s):
        return p["eta"] * np.asarray(s, dtype=complex) ** p["alpha"]
