"""Equivalent nonlinear chamber spring of the cubic volume law, eq. (15)-(19)."""
from __future__ import annotations

import numpy as np

from bushframe.element import MechanicalElement, ParamSpec

__all__ = ["CubicComplianceSpring", "cubic_volume", "cubic_compliance", "monotonicity_problem"]


def cubic_volume(p, b0, b1, b2, b3):
    """Chamber volume ``V_c(p) = b3 p^3 + b2 p^2 + b1 p + b0`` [m^3] at absolute pressure p [Pa]."""
    return ((b3 * p + b2) * p + b1) * p + b0


def cubic_compliance(p, b1, b2, b3):
    """Chamber compliance ``C(p) = dV_c/dp = 3 b3 p^2 + 2 b2 p + b1`` [m^5/N]."""
    return (3.0 * b3 * p + 2.0 * b2) * p + b1


def monotonicity_problem(b1, b2, b3) -> str | None:
    """Message when the cubic volume law is not strictly increasing, else None.

    ``V_c`` is monotone for every p (so eq. 17 has one real root for every y)
    exactly when ``b3 > 0`` and ``3 b1 b3 > b2^2``.
    """
    b1, b2, b3 = (np.asarray(x, dtype=float) for x in (b1, b2, b3))
    if np.any(b3 <= 0):
        return f"beta_C3 must be > 0 (got {np.min(b3):g})"
    disc = 3.0 * b1 * b3 - b2 * b2
    if np.any(disc <= 0):
        return (f"the cubic volume law is not monotone: 3*beta_C1*beta_C3 - beta_C2^2 = "
                f"{np.min(disc):.4g} must be > 0 (C(p) = 3 b3 p^2 + 2 b2 p + b1 changes sign)")
    return None


def _single(x):
    """A parameter array that holds one value (a stride-0 view, as the solvers pass uniform parameters) as
    its first entry, so that arithmetic among parameters costs one operation, not one per instant."""
    if isinstance(x, np.ndarray) and x.ndim == 1 and x.size and x.strides[0] == 0:
        return x[:1]
    return x


class CubicComplianceSpring(MechanicalElement):
    """Chamber wall spring equivalent to the cubic volume law (model IV).

    The force is the real (Cardano) root ``F_c(y) = A_c p`` of
    ``V_c(F_c/A_c) = V_c0 + A_c y`` (eq. 16-17); at rest ``F_c(0) = A_c p0``
    with ``V_c(p0) = V_c0``. The product ``k_c(y) y`` of eq. (18) is this force
    itself, so there is no singularity at ``y = 0``. The root is evaluated in a
    cancellation-free form, with the tangent stiffness ``A_c^2 / C(p)``.
    """

    type_name = "cubic_compliance_spring"
    summary = ("Nonlinear chamber-wall spring equivalent to the cubic volume law V_c(p) "
               "(eq. 15-19). Force includes the rest load A_c p0.")
    law = r"V_c\!\left(F/A_c\right) = V_{c0} + A_c u,\quad V_c(p)=\beta_{C3}p^3+\beta_{C2}p^2+\beta_{C1}p+\beta_{C0}"
    parameters = (
        ParamSpec("A_c", "m^2", "chamber wall piston area", min=0.0, min_inclusive=False),
        ParamSpec("V_c0", "m^3", "chamber volume at rest", min=0.0, min_inclusive=False),
        ParamSpec("beta_C0", "m^3", "cubic volume law, constant term"),
        ParamSpec("beta_C1", "m^3/Pa", "cubic volume law, linear term", min=0.0, min_inclusive=False),
        ParamSpec("beta_C2", "m^3/Pa^2", "cubic volume law, quadratic term"),
        ParamSpec("beta_C3", "m^3/Pa^3", "cubic volume law, cubic term", min=0.0, min_inclusive=False),
    )
    linear = False
    depends_on = ("u",)

    def check(self, p):
        msg = monotonicity_problem(p["beta_C1"], p["beta_C2"], p["beta_C3"])
        return [msg] if msg else []

    def pressure(self, p, u):
        """Absolute chamber pressure [Pa] at wall displacement u [m] (real root of eq. 16)."""
        b3, b2, b1 = _single(p["beta_C3"]), _single(p["beta_C2"]), _single(p["beta_C1"])
        c0 = _single(p["beta_C0"]) - _single(p["V_c0"]) - _single(p["A_c"]) * u
        # depressed cubic t^3 + P t + Q = 0 with p = t - b2/(3 b3); powers written as products (hot path)
        i3 = 1.0 / (3.0 * b3)
        shift = b2 * i3
        P = (b1 - b2 * shift) / b3
        Q = (2.0 * shift * shift * shift - b1 * shift / b3 + c0 / b3)
        D = np.sqrt(0.25 * Q * Q + P * P * P * (1.0 / 27.0))
        # choose the cube-root branch without cancellation; G != 0 because P > 0
        G = np.cbrt(0.5 * np.abs(Q) + D)
        G = np.where(Q > 0, -G, G)
        t = G - P / (3.0 * G)
        # one Newton polish on the full cubic (removes residual rounding)
        pr = t - shift
        f = ((b3 * pr + b2) * pr + b1) * pr + c0
        return pr - f / cubic_compliance(pr, b1, b2, b3)

    def force(self, p, u, v, d, z):
        return p["A_c"] * self.pressure(p, u)

    @staticmethod
    def _tangent(p, pr):
        """Tangent stiffness ``A_c^2 / C(p)`` [N/m] at chamber pressure pr [Pa]."""
        return p["A_c"] ** 2 / cubic_compliance(pr, p["beta_C1"], p["beta_C2"], p["beta_C3"])

    def partials(self, p, u, v, d, z):
        return self._tangent(p, self.pressure(p, u)), 0.0, 0.0

    def force_and_partials(self, p, u, v, d, z):
        """Force and tangent stiffness from one root of the cubic."""
        pr = self.pressure(p, u)
        return p["A_c"] * pr, (self._tangent(p, pr), 0.0, 0.0)

    def impedance(self, p, s):
        u0 = 0.0 * p["A_c"]
        ku, _, _ = self.partials(p, u0, u0, None, None)
        return ku + 0 * np.asarray(s, dtype=complex)
