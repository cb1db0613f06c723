"""The yardstick of the harmonic-balance benchmarks: a plain-numpy batched HB written for model IV-1 only.

Nothing of bushframe's solvers is used: the equations of IV-1 (massless walls,
no fluid compliance, the reduced state ``{y1, y2, q}`` of the paper's eq. 24)
are written out by hand, the Jacobian is exact, ``H`` and ``M`` are fixed
(no adaptivity), all rows are solved together by plain Newton with dense
batched LU. Only the parameter values are read from the model file (through
``bushframe.model``), outside the timed solve.

Equations (``x = (x_a/2) sin(w t)``, ``C(p) = dV_c/dp``, ``p_c(y)`` the root
of ``V_c(p) = V_c0 + A_c y``, ``v1 = (A_x x' - q)/A_c = -v2``)::

    y1' = (A_x x' - q) / A_c
    y2' = -(A_x x' - q) / A_c
    I q' = p1 - p2 - xi beta |q|^n q
    p_k = p_c(y_k) + (eta_c D^alpha_c y_k + mu tanh(sigma v_k)) / A_c
    F_T = k_r x + eta_r D^alpha_r x + A_x (p1 - p2)

The mean of the ``y2`` equation (``-q_0 = 0``, the same as the mean of the
``y1`` equation) is replaced by the volume balance ``y1_0 + y2_0 = 0`` (the
value time marching from rest keeps). The fractional derivative of harmonic
``k`` is ``(i k w)^alpha`` exactly. Unknowns: the real coefficients
``[a_0, a_1..a_H, b_1..b_H]`` of ``y1, y2, q``, ``3 (2H + 1)`` per row.
Synthesis and analysis are explicit DFT matrices ``E`` (M, N1) and ``P``
(N1, M), so that a product with a time-varying factor ``g(t)`` is
``P diag(g) E``.

Run as a script for the accuracy against a converged reference (``H = 64``,
``M = 2048``) and the time of the default sweep::

    python benchmarks/hb_numpy_iv1.py
"""
from __future__ import annotations

import time

import numpy as np

__all__ = ["iv1_parameters", "solve_iv1", "IV1Result"]


def iv1_parameters(model_file, amplitudes_pp_m) -> dict:
    """Per-row parameter arrays (SI) of the IV-1 model file for the given amplitudes [m]."""
    from bushframe.model import load_model  # noqa: PLC0415 - only to read the numbers

    m = load_model(model_file)
    vals = m.parameters.evaluate(np.asarray(amplitudes_pp_m, dtype=float))
    return {k: np.asarray(v, dtype=float) * np.ones(len(amplitudes_pp_m)) for k, v in vals.items()}


class IV1Result:
    """``K`` [N/m] (R,), ``converged`` (R,), Newton ``iterations`` (R,), min ``pressure`` [Pa] (R,),
    harmonic ratios ``|F_k|/|F_1|``, k = 2..5 (R, 4), largest ``|sigma v|`` (R,), ``Z`` (R, 3, 2H+1)."""

    def __init__(self, K, converged, iterations, pmin, ratios, sigma_v, Z):
        self.K, self.converged, self.iterations = K, converged, iterations
        self.pmin, self.ratios, self.sigma_v, self.Z = pmin, ratios, sigma_v, Z


def _bases(H: int, M: int):
    """Synthesis E (M, N1), analysis P (N1, M) and the harmonic numbers k (H,)."""
    th = 2 * np.pi * np.arange(M) / M
    k = np.arange(1, H + 1)
    E = np.concatenate([np.ones((M, 1)), np.cos(np.outer(th, k)), np.sin(np.outer(th, k))], axis=1)
    P = E.T * (2.0 / M)
    P[0] *= 0.5
    return E, P, k


def _pressure_of_volume(y, par):
    """Absolute chamber pressure ``p_c(y)`` [Pa] and ``dp_c/dy`` [Pa/m] of the cubic volume law."""
    b0, b1, b2, b3 = (par[k][:, None] for k in ("beta_C0", "beta_C1", "beta_C2", "beta_C3"))
    A, V0 = par["A_c"][:, None], par["V_c0"][:, None]
    c0 = b0 - V0 - A * y
    # Cardano: p = t - b2/(3 b3), t^3 + P t + Q = 0, one real root (the law is monotone)
    s = b2 / (3 * b3)
    Pd = (b1 - b2 * s) / b3
    Qd = 2 * s ** 3 - b1 * s / b3 + c0 / b3
    D = np.sqrt(0.25 * Qd * Qd + Pd ** 3 / 27.0)
    G = np.cbrt(0.5 * np.abs(Qd) + D)
    G = np.where(Qd > 0, -G, G)
    p = G - Pd / (3 * G) - s
    C = (3 * b3 * p + 2 * b2) * p + b1
    p = p - (((b3 * p + b2) * p + b1) * p + c0) / C       # one Newton polish
    C = (3 * b3 * p + 2 * b2) * p + b1
    return p, A / C


class _Batch:
    """Per-row constants of IV-1 at fixed ``(H, M)``: parameters, excitation, ``D`` and ``D^alpha_c`` operators."""

    def __init__(self, par: dict, w, a, H: int, M: int):
        self.H, self.M, self.N1 = H, M, 2 * H + 1
        self.E, self.P, k = _bases(H, M)
        th = 2 * np.pi * np.arange(M) / M
        R, N1 = len(w), self.N1
        self.par = par
        self.xd = 0.5 * (a * w)[:, None] * np.cos(th)
        self.Ax, self.Ac, self.I = par["A_x"][:, None], par["A_c"][:, None], par["I_i"][:, None]
        self.mu, self.sg, self.ec = par["mu_c"][:, None], par["sigma_c"][:, None], par["eta_c"][:, None]
        self.xb = par["xi_R"][:, None] * par["beta_R"][:, None]
        kw = w[:, None] * k                                         # (R, H)
        ia, ib = 1 + np.arange(H), H + 1 + np.arange(H)
        D = np.zeros((R, N1, N1))
        D[:, ia, ib] = kw
        D[:, ib, ia] = -kw
        mag = kw ** par["alpha_c"][:, None]
        ang = 0.5 * np.pi * par["alpha_c"][:, None]
        lc, ls = mag * np.cos(ang), mag * np.sin(ang)
        L = np.zeros((R, N1, N1))                                   # (i k w)^alpha on [a0, a_k, b_k]
        L[:, ia, ia] = lc
        L[:, ia, ib] = ls
        L[:, ib, ia] = -ls
        L[:, ib, ib] = lc
        self.D, self.L = D, L
        self.LE = np.einsum("mj,rji->rmi", self.E, L)                # (R, M, N1): samples of D^alpha per coefficient
        self.Xd = np.zeros((R, N1))
        self.Xd[:, 1] = 0.5 * a * w                                 # x' = (a w / 2) cos(w t)

    def take(self, rows) -> "_Batch":
        """The same batch restricted to ``rows``."""
        new = object.__new__(_Batch)
        for name, v in self.__dict__.items():
            if name in ("E", "P") or not isinstance(v, (np.ndarray, dict)):
                setattr(new, name, v)
            elif isinstance(v, dict):
                setattr(new, name, {kk: vv[rows] for kk, vv in v.items()})
            else:
                setattr(new, name, v[rows])
        return new

    def pressures(self, Z):
        """Chamber pressures p1, p2 [Pa] (R, M) and what the Jacobian needs of the instants."""
        E = self.E
        y1, y2, q = Z[:, 0] @ E.T, Z[:, 1] @ E.T, Z[:, 2] @ E.T        # (R, M)
        d1 = np.einsum("rmn,rn->rm", self.LE, Z[:, 0])
        d2 = np.einsum("rmn,rn->rm", self.LE, Z[:, 1])
        v1 = (self.Ax * self.xd - q) / self.Ac
        t1 = np.tanh(self.sg * v1)
        pc1, dpc1 = _pressure_of_volume(y1, self.par)
        pc2, dpc2 = _pressure_of_volume(y2, self.par)
        p1 = pc1 + (self.ec * d1 + self.mu * t1) / self.Ac
        p2 = pc2 + (self.ec * d2 - self.mu * t1) / self.Ac
        return p1, p2, q, t1, dpc1, dpc2, v1

    def residual(self, Z, jac: bool):
        """State residual (R, 3, N1) and, with ``jac``, the exact Jacobian (R, 3 N1, 3 N1)."""
        R, N1, E, P, D = Z.shape[0], self.N1, self.E, self.P, self.D
        Ac, I = self.Ac, self.I
        p1, p2, q, t1, dpc1, dpc2, _ = self.pressures(Z)
        aq = np.abs(q) ** 0.75
        g = (p1 - p2 - self.xb * aq * q) / I
        Rz = np.empty((R, 3, N1))
        Rz[:, 0] = np.einsum("rij,rj->ri", D, Z[:, 0]) + (Z[:, 2] - self.Ax * self.Xd) / Ac
        Rz[:, 1] = np.einsum("rij,rj->ri", D, Z[:, 1]) - (Z[:, 2] - self.Ax * self.Xd) / Ac
        Rz[:, 1, 0] = Z[:, 0, 0] + Z[:, 1, 0]                                # volume balance
        Rz[:, 2] = np.einsum("rij,rj->ri", D, Z[:, 2]) - g @ P.T
        if not jac:
            return Rz, None
        eye = np.eye(N1)
        J = np.zeros((R, 3, N1, 3, N1))
        J[:, 0, :, 0] = D
        J[:, 0, :, 2] = eye / Ac[:, :, None]
        J[:, 1, :, 1] = D
        J[:, 1, :, 2] = -eye / Ac[:, :, None]
        J[:, 1, 0] = 0.0
        J[:, 1, 0, 0, 0] = J[:, 1, 0, 1, 0] = 1.0
        # dg/dy_k = +-(dp_c/dy(t) + eta_c/A_c D^alpha) / I; dg/dq = -(friction and resistance slopes) / I
        fq = 2 * self.mu * self.sg * (1 - t1 * t1) / (Ac * Ac)
        gq = -(fq + self.xb * 1.75 * aq) / I
        frac = (self.ec / (Ac * I))[:, :, None] * self.L
        J[:, 2, :, 0] = -(P @ ((dpc1 / I)[:, :, None] * E) + frac)
        J[:, 2, :, 1] = P @ ((dpc2 / I)[:, :, None] * E) + frac
        J[:, 2, :, 2] = D - P @ (gq[:, :, None] * E)
        return Rz, J.reshape(R, 3 * N1, 3 * N1)


def solve_iv1(par: dict, freq_hz, amp_pp_m, H: int = 11, M: int = 128, tol: float = 1e-10,
              maxit: int = 30) -> IV1Result:
    """Periodic steady state of IV-1 by HB at fixed ``(H, M)`` for all rows together.

    Parameters
    ----------
    par : dict
        Per-row parameter arrays (R,) [SI] (:func:`iv1_parameters`).
    freq_hz, amp_pp_m : ndarray (R,)
        Frequency [Hz] and peak-to-peak amplitude [m] of every row.
    H, M : int
        Harmonics and instants per period.
    tol : float
        Newton stops on a row when its largest update is below ``tol`` times
        its oscillation amplitude (track flow in wall-travel units).
    maxit : int
        Newton iterations at most.

    Returns
    -------
    IV1Result
    """
    f = np.asarray(freq_hz, dtype=float)
    a = np.asarray(amp_pp_m, dtype=float)
    R = f.size
    w = 2 * np.pi * f
    full = _Batch(par, w, a, H, M)
    unit = np.stack([np.ones(R), np.ones(R), par["A_c"]], axis=1)[:, :, None]
    Z = np.zeros((R, 3, full.N1))       # rest: the first Newton step is the linear response
    conv = np.zeros(R, dtype=bool)
    its = np.zeros(R, dtype=int)
    act = np.arange(R)
    for _ in range(maxit):
        if not len(act):
            break
        b = full if len(act) == R else full.take(act)
        Rz, J = b.residual(Z[act], True)
        dZ = -np.linalg.solve(J, Rz.reshape(len(act), -1, 1))[..., 0].reshape(Z[act].shape)
        Z[act] += dZ
        its[act] += 1
        size = np.max(np.abs(Z[act][:, :, 1:]) / unit[act], axis=(1, 2))
        step = np.max(np.abs(dZ) / unit[act], axis=(1, 2))
        done = step <= tol * size
        conv[act[done]] = True
        act = act[~done]
    p1, p2, _, _, _, _, v1 = full.pressures(Z)
    th = 2 * np.pi * np.arange(M) / M
    FT = (par["k_r"][:, None] * 0.5 * a[:, None] * np.sin(th) + _frac_x(a, w, par["eta_r"], par["alpha_r"], th)
          + full.Ax * (p1 - p2))
    spec = np.fft.rfft(FT, axis=1)
    K = spec[:, 1] / (-0.25j * a * M)
    ratios = np.abs(spec[:, 2:6]) / np.abs(spec[:, 1:2])
    sigma_v = np.max(np.abs(full.sg * v1), axis=1)
    pmin = np.minimum(p1.min(axis=1), p2.min(axis=1))
    return IV1Result(np.where(conv, K, np.nan), conv, its, pmin, ratios, sigma_v, Z)


def _frac_x(a, w, eta, alpha, th):
    """``eta D^alpha x`` [N] at the instants for ``x = (a/2) sin(w t)``: ``(a/2) eta w^alpha sin(w t + alpha pi/2)``."""
    return (0.5 * a * eta * w ** alpha)[:, None] * np.sin(th[None, :] + 0.5 * np.pi * alpha[:, None])


def _main() -> None:  # pragma: no cover - the script
    from pathlib import Path  # noqa: PLC0415

    root = Path(__file__).resolve().parents[1]
    amps = np.repeat([1e-4, 5e-4, 1e-3, 2e-3], 50)
    freqs = np.tile(np.arange(1.0, 51.0), 4)
    par = iv1_parameters(root / "model_defs" / "IV-1.yaml", amps)
    solve_iv1(par, freqs, amps)
    t0 = time.perf_counter()
    r = solve_iv1(par, freqs, amps)
    t = time.perf_counter() - t0
    ref = solve_iv1(par, freqs, amps, H=64, M=2048)
    err = np.abs(r.K / ref.K - 1)
    print(f"H = 11, M = 128: {t:.3f} s, converged {r.converged.sum()}/{len(r.K)}, iterations max "
          f"{r.iterations.max()}, max |K/K_ref - 1| = {err.max():.3g} (median {np.median(err):.3g})")


if __name__ == "__main__":  # pragma: no cover
    _main()
