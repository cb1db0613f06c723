"""Stability of the explicit RK4 step for the network linearised at rest.

Classical RK4 is stable for ``|R(lambda h)| <= 1`` with
``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``. A fractional element makes the
state equations stiff through its instantaneous GL term ``h^-alpha u``;
:func:`linear_stability` estimates the eigenvalues of the linearised state
equations with that term, per row. The RK4/GL solver warns of coarse steps
and refuses rows far beyond the limit (:func:`rk4_refusal`).
"""
from __future__ import annotations

import numpy as np

from ...errors import BushframeError
from .settings import RK4GLSettings

__all__ = ["RK4_STABILITY_LIMIT", "RK4_REFUSE_AMPLIFICATION", "RK4_ACCURACY_LIMIT", "rk4_amplification",
           "linear_stability", "step_stability", "rk4_refusal", "rk4_stability", "refusal_reason",
           "points_needed"]


#: |lambda h| where classical RK4 stops being stable on the negative real axis.
RK4_STABILITY_LIMIT = 2.78

#: Per-step amplification |R(lambda h)| of the linearised network above which a point is refused:
#: a solution that still "converges" then owes its bound to a nonlinearity, not to the physics.
RK4_REFUSE_AMPLIFICATION = 10.0


#: |lambda h| above which RK4 resolves the fastest mode too coarsely for 1e-3 accuracy (error ~ (lambda h)^5 / 120).
RK4_ACCURACY_LIMIT = 1.5


def rk4_amplification(z: np.ndarray) -> np.ndarray:
    """|R(z)| of classical RK4, ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``."""
    return np.abs(1 + z * (1 + z * (0.5 + z * (1 / 6 + z / 24))))


def linear_stability(asm, prep, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: largest ``|lambda| h`` and largest RK4 amplification ``|R(lambda h)|``.

    ``lambda`` are the eigenvalues of the state equations linearised at rest.

    The algebraic unknowns are eliminated by the assembler's own solve; a
    fractional element contributes its instantaneous GL term ``h^-alpha u``
    (the ``j = 0`` weight), which is what makes it stiff. Finite differences,
    ``n_states + 1`` batched solves. NaN where it cannot be evaluated.
    """
    B, n = prep.B, asm.layout.n_states
    if n == 0:
        return np.zeros(B), np.ones(B)
    z0 = asm.rest_state(prep)
    y0 = asm.rest_unknowns(prep)
    zero = np.zeros(B)
    els = asm.network.elements
    alphas = {i: np.asarray(prep.eparams[i][type(els[i].element).fractional], dtype=float) for i in asm.layout.frac}
    fpos = {i: asm.layout.frac_position[i] for i in asm.layout.frac}
    u0 = asm.layout.element_displacements(z0, zero)

    def f(z):
        u = asm.layout.element_displacements(z, zero)
        d = {i: h ** (-alphas[i]) * (u[:, k] - u0[:, k]) for i, k in fpos.items()}
        y, ok, _ = asm.solve(prep, z, zero, zero, d, y0, tol=1e-12)
        return asm.derivatives(prep, z, y, zero, zero, d)
    f0 = f(z0)
    J = np.empty((B, n, n))
    for k in range(n):
        e = np.maximum(np.abs(z0[:, k]) * 1e-7, 1e-9)
        zp = z0.copy()
        zp[:, k] += e
        J[:, :, k] = (f(zp) - f0) / e[:, None]
    ok = np.all(np.isfinite(J.reshape(B, -1)), axis=1)
    lam_h = np.full(B, np.nan)
    amp = np.full(B, np.nan)
    if np.any(ok):
        z = np.linalg.eigvals(J[ok]) * h[ok, None]
        lam_h[ok] = np.max(np.abs(z), axis=1)
        amp[ok] = np.max(rk4_amplification(z), axis=1)
    return lam_h, amp


def refusal_reason(settings, lh: float, am: float) -> str:
    return (f"time step beyond the RK4 stability limit: the fastest mode of the linearised network grows "
            f"{am:.3g}x per step (|lambda h| = {lh:.3g}); use --points-per-period "
            f"{points_needed(settings, lh)} or more")


def rk4_refusal(asm, prep, freq_hz, settings: RK4GLSettings) -> tuple[np.ndarray, np.ndarray]:
    """Rows of a prepared batch whose RK4 step is far beyond the stability limit.

    RK4/GL results of such rows are not to be trusted even when they settle
    (a nonlinearity such as friction can bound a numerically unstable
    solution); the RK4/GL solver refuses them.

    Parameters
    ----------
    asm : Assembly
    prep : Prepared
        Batch of ``B`` rows.
    freq_hz : array_like (B,)
        Excitation frequency [Hz].
    settings : RK4GLSettings

    Returns
    -------
    refuse : bool ndarray (B,)
        Rows whose linearised fastest mode grows more than
        :data:`RK4_REFUSE_AMPLIFICATION` times per step.
    reason : object ndarray (B,)
        Why, with the ``--points-per-period`` that would do ('' elsewhere).
    """
    reason = np.full(prep.B, "", dtype=object)
    lh, am = step_stability(asm, prep, freq_hz, settings)
    refuse = np.asarray(am, dtype=float) > RK4_REFUSE_AMPLIFICATION   # False where the estimate is NaN
    for r in np.flatnonzero(refuse):
        reason[r] = refusal_reason(settings, lh[r], am[r])
    return refuse, reason


def rk4_stability(model, amplitudes_m, freqs_hz, settings: RK4GLSettings) -> np.ndarray:
    """RK4 amplification ``|R(lambda h)|`` of every grid row (amplitude-major), linearised at rest.

    Above 1 the step is beyond the stability limit of the linearised network
    (the point gets a warning); above :data:`RK4_REFUSE_AMPLIFICATION` it will
    be reported as not converged.
    """
    a = np.asarray(amplitudes_m, dtype=float).ravel()
    f = np.asarray(freqs_hz, dtype=float).ravel()
    amp, freq = np.repeat(a, len(f)), np.tile(f, len(a))
    asm = model.assembly()
    prep = asm.prepare(model.parameters.evaluate(amp), len(amp))
    with np.errstate(all="ignore"):
        return linear_stability(asm, prep, 1.0 / (freq * int(settings.points_per_period)))[1]



def step_stability(asm, prep, freq_hz, settings) -> tuple[np.ndarray, np.ndarray]:
    """``(|lambda h|, |R(lambda h)|)`` of the RK4 step per row (:func:`linear_stability`); NaN if the
    estimate fails (it is advisory)."""
    f = np.asarray(freq_hz, dtype=float) * np.ones(prep.B)
    try:
        with np.errstate(all="ignore"):
            return linear_stability(asm, prep, 1.0 / (f * int(settings.points_per_period)))
    except (BushframeError, KeyboardInterrupt, MemoryError):
        raise
    except Exception:  # noqa: BLE001 - the estimate is advisory
        return np.full(prep.B, np.nan), np.full(prep.B, np.nan)



def points_needed(settings, lam_h: float) -> int:
    """Steps per period that bring |lambda h| to 90 % of :data:`RK4_ACCURACY_LIMIT` (stable and resolved)."""
    return int(np.ceil(int(settings.points_per_period) * lam_h / (0.9 * RK4_ACCURACY_LIMIT)))


