"""The model's static stiffness ``K(0)`` from the assembler's transfer function.

At ``s = 0`` the modified nodal analysis of
:func:`~bushframe.assembler.transfer.transfer_matrix` degenerates: the
continuity rows read ``A s U + sum Q = 0`` and a compliance's impedance
``1/(C s)`` is infinite. In volumes ``V = Q / s`` instead of flows (continuity
rows divided by ``s``, flow columns multiplied by ``s``) the system is regular
at ``s = 0``: continuity becomes the volume balance ``A U + sum V = 0`` and a
branch law ``P_a - P_b = (s Z(s)) V`` keeps ``1/C`` for a compliance and 0 for
an inertance (``I s^2``) or a resistance (``R s``). :func:`static_stiffness_of`
assembles that limit from the transfer matrix at ``s = 0`` (mechanical
impedances: springs keep ``k``, fractional and viscous dampers vanish) and at a
small ``s`` (the terms linear in ``s`` and the branch terms ``s Z(s)``), and
solves it: ``K(0)`` of every row, exactly for the shipped elements.
"""
from __future__ import annotations

import numpy as np

__all__ = ["static_stiffness_of", "static_sensitivities", "StaticTerm"]

#: The small Laplace variable of the terms linear in s and of s Z(s) of the branches [1/s].
_S_SMALL = 1e-12j


def static_stiffness_of(asm, prep) -> np.ndarray:
    """``K(0)`` [N/m] of every row of ``prep`` (NaN where the static system is singular).

    Parameters
    ----------
    asm : Assembly
    prep : Prepared
        ``B`` rows.
    """
    B = prep.B
    lay = asm.layout
    nmf, nhf = len(lay.mech_free), len(lay.hyd_free)
    with np.errstate(all="ignore"):
        M0, rhs0, out0, outx0 = asm.transfer_matrix(prep, np.zeros(B, dtype=complex))
        M1, rhs1, _, _ = asm.transfer_matrix(prep, np.full(B, _S_SMALL))
    n = M0.shape[1]
    if n == 0:
        return outx0.real.copy()
    mech, cont, law = slice(0, nmf), slice(nmf, nmf + nhf), slice(nmf + nhf, n)
    U, Pc, Q = mech, cont, law     # column blocks: displacements, pressures, flows -> volumes
    A = np.zeros_like(M0)
    A[:, mech, U] = M0[:, mech, U]
    A[:, mech, Pc] = M0[:, mech, Pc]
    A[:, cont, U] = M1[:, cont, U] / _S_SMALL             # A s / s
    A[:, cont, Q] = M1[:, cont, Q]                          # +-1 (s Q / s)
    A[:, law, Pc] = M0[:, law, Pc]                          # +-1
    A[:, law, Q] = M1[:, law, Q] * _S_SMALL                 # -s Z(s) -> -1/C, 0 for I s and R
    b = np.zeros_like(rhs0)
    b[:, mech] = rhs0[:, mech]
    b[:, cont] = rhs1[:, cont] / _S_SMALL
    K = np.full(B, np.nan)
    finite = np.all(np.isfinite(A.reshape(B, -1)), axis=1) & np.all(np.isfinite(b), axis=1)
    for rows in (np.flatnonzero(finite),):
        if not len(rows):
            continue
        try:
            w = np.linalg.solve(A[rows], b[rows][..., None])[..., 0]
            K[rows] = (np.einsum("bi,bi->b", out0[rows][:, :nmf + nhf], w[:, :nmf + nhf]) + outx0[rows]).real
        except np.linalg.LinAlgError:
            for r in rows:
                try:
                    w = np.linalg.solve(A[r], b[r])
                    K[r] = (out0[r][:nmf + nhf] @ w[:nmf + nhf] + outx0[r]).real
                except np.linalg.LinAlgError:
                    pass
    return K


def static_sensitivities(asm, prep, targets: dict, rel_step: float = 1e-6) -> dict[str, np.ndarray]:
    """``dK(0)/dtheta`` [N/m per SI unit] per requested parameter, central differences of the exact solve.

    ``targets`` as for :meth:`Solver.solve <bushframe.solvers.base.Solver.solve>` (name ->
    ``{element index: element parameter}``); ``K(0)`` is a closed linear solve, smooth in theta.
    """
    from ..solvers.perturbation import check_targets, sensitivity_steps, stacked_perturbation  # noqa: PLC0415

    targets = check_targets(asm, targets)
    P, B = len(targets), prep.B
    if not P:
        return {}
    steps = sensitivity_steps(prep, targets, rel_step)
    K = static_stiffness_of(asm, stacked_perturbation(asm, prep, targets, steps, signs=(1.0, -1.0)))
    d = (K[:P * B] - K[P * B:]) / (2.0 * steps.reshape(P * B))
    return {name: d[p * B:(p + 1) * B] for p, name in enumerate(targets)}


class StaticTerm:
    """The measured static stiffness ``K0`` as one more datum of a fit.

    Adds the residual ``sqrt(weight) (K_model(0) - K0_meas) / K0_norm`` to the
    fit, so that the static stiffness counts as ``weight`` measured points.
    ``K_model(0)`` is :func:`static_stiffness_of` of the model at the trial
    parameters (tables at amplitude 0, i.e. their smallest-amplitude entry).

    Parameters
    ----------
    model : Model
        The start model (its other parameters are held).
    keys : list of str
        The free entry keys, in the fit's order.
    K0_meas : float
        Measured static stiffness [N/m].
    weight : float
        How many measured points it counts as [-].
    source : str
        Where ``K0_meas`` comes from (``data set``, ``--k0``), for the report.
    """

    def __init__(self, model, keys, K0_meas: float, weight: float, source: str):
        from .evaluator import Evaluator  # noqa: PLC0415
        from .problem import _table_weights  # noqa: PLC0415

        self.K0_meas, self.weight, self.source = float(K0_meas), float(weight), source
        self.keys = list(keys)
        self._ev = Evaluator(model, np.zeros(1), np.zeros(1), "tf")
        self.names = list(dict.fromkeys(k.partition("@")[0] for k in self.keys))
        self.targets = self._ev.sensitivity_targets(self.names)
        self.at_zero = np.array([_table_weights(model, k, np.zeros(1))[0] if "@" in k else 1.0 for k in self.keys])
        self.last: float | None = None

    def scaled(self, factor: float) -> "StaticTerm":
        """The same datum with its weight times ``factor`` (a fit on a subset of the points)."""
        import copy  # noqa: PLC0415

        out = copy.copy(self)
        out.weight = self.weight * factor
        return out

    def model_value(self, values: dict, with_sensitivities: bool = False):
        """``K_model(0)`` [N/m] at the entry values ``values`` (and ``dK(0)/dtheta`` per name)."""
        from ..errors import BushframeError  # noqa: PLC0415

        asm = self._ev.asm
        try:
            prep = asm.prepare(self._ev.values_for(values), 1)
        except BushframeError:
            return np.nan, {n: 0.0 for n in self.names}
        if not with_sensitivities:
            return float(static_stiffness_of(asm, prep)[0]), None
        from ..solvers.perturbation import sensitivity_steps, stacked_perturbation  # noqa: PLC0415

        P = len(self.targets)
        steps = sensitivity_steps(prep, self.targets, 1e-6)
        K = static_stiffness_of(asm, stacked_perturbation(asm, prep, self.targets, steps, signs=(1.0, -1.0),
                                                          include_base=True))
        d = (K[1:1 + P] - K[1 + P:]) / (2.0 * steps[:, 0])
        return float(K[0]), {n: float(d[p]) for p, n in enumerate(self.targets)}

    def residual(self, prob, u, with_jacobian: bool = False):
        """The residual (1,) and, with ``with_jacobian``, its row (1, n) of ``d/du`` for problem ``prob``."""
        from .problem import PENALTY  # noqa: PLC0415

        x = prob.scl.to_x(u)
        K, dK = self.model_value(dict(zip(self.keys, x)), with_jacobian)
        self.last = K
        w = np.sqrt(self.weight) / prob.K0
        if not np.isfinite(K):
            return np.array([PENALTY]), np.zeros((1, u.size))
        r = np.array([w * (K - self.K0_meas)])
        if not with_jacobian:
            return r, None
        dxdu = prob.scl.dx_du(u)
        J = np.array([[w * dK[k.partition("@")[0]] * dxdu[j] * self.at_zero[j] for j, k in enumerate(self.keys)]])
        return r, J

    def record(self, K_fit: float | None) -> dict:
        """What the report shows: measured and fitted K(0), the weight, the source."""
        return {"K0_measured_n_per_m": self.K0_meas, "K0_model_n_per_m": K_fit, "weight_points": self.weight,
                "source": self.source,
                "relative_error": None if K_fit is None or not np.isfinite(K_fit)
                else (K_fit - self.K0_meas) / self.K0_meas}
