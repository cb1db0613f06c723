"""The ``time_vs_frequency`` check: describing functions of the time law against the impedance."""
from __future__ import annotations

import math

import numpy as np

from .context import _Ctx, _call, _close
from .report import CheckResult
from .transformer import check_transformer_time_vs_frequency

__all__ = ["first_harmonic"]

_DECADES = 6          # amplitudes eps, eps/10, ... tried for nonlinear elements
_SAMPLES = 256        # samples per period of algebraic drives


def first_harmonic(signal: np.ndarray) -> np.ndarray:
    """First-harmonic DFT coefficient ``sum_n s[n] exp(-2 pi i n / N)`` over the last axis.

    The same convention as the solvers: ``K = F1 / X1`` with both signals
    sampled at ``t_n = n T / N`` over exactly one period.
    """
    sig = np.asarray(signal)
    n = sig.shape[-1]
    return sig @ np.exp(-2j * np.pi * np.arange(n) / n)


def _describing(ctx: _Ctx, p, omega: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """First-harmonic ratio of the time law, one value per row (frequency omega, amplitude eps)."""
    el, role = ctx.el, ctx.role
    B = omega.size
    if role == "mechanical" and ctx.has_states():
        return _describing_states(ctx, p, omega, eps)
    N = _SAMPLES
    ph = 2 * np.pi * np.arange(N) / N
    rep = {k: np.repeat(v, N) for k, v in p.items()}
    w = np.repeat(omega, N)
    phase = np.tile(ph, B)
    e = np.repeat(eps, N)
    drive = e * np.sin(phase)
    rate = e * w * np.cos(phase)
    if role == "mechanical":
        alpha = ctx.alpha(p)
        d = None
        if alpha is not None:
            a = np.repeat(alpha, N)
            d = e * w ** a * np.sin(phase + a * np.pi / 2)
        # the solvers pass v=None to a force that does not use the velocity
        v = rate if el.uses_velocity(rep) else None
        resp = np.asarray(el.force(rep, drive, v, d, None), dtype=float)
        resp = np.broadcast_to(resp, drive.shape)
        return first_harmonic(resp.reshape(B, N)) / first_harmonic(drive.reshape(B, N))
    if role == "resistance":
        dp = np.broadcast_to(el.pressure_drop(rep, drive), drive.shape)
        return first_harmonic(dp.reshape(B, N)) / first_harmonic(drive.reshape(B, N))
    if role == "inertance":
        dp = _solve_inertance(el, rep, drive, rate)
        return first_harmonic(dp.reshape(B, N)) / first_harmonic(drive.reshape(B, N))
    if role == "compliance":
        rest = np.broadcast_to(np.asarray(el.rest_pressure(rep), dtype=float), drive.shape)
        q = np.broadcast_to(el.compliance(rep, rest + drive), drive.shape) * rate
        return first_harmonic(drive.reshape(B, N)) / first_harmonic(q.reshape(B, N))
    raise ValueError(role)


def _solve_inertance(el, p, q, qdot):
    """Pressure difference dp with flow_derivative(p, dp, q) = qdot (Newton, vectorised)."""
    dp = np.zeros_like(q)
    scale = np.max(np.abs(qdot)) + 1e-300
    for _ in range(50):
        r = np.asarray(el.flow_derivative(p, dp, q), dtype=float) - qdot
        # central differences, not flow_partials: the law alone defines the time face
        h = 1e-6 * np.maximum(np.abs(dp), 1.0)
        g = (np.asarray(el.flow_derivative(p, dp + h, q)) - np.asarray(el.flow_derivative(p, dp - h, q))) / (2 * h)
        step = r / g
        dp = dp - step
        if np.max(np.abs(r)) < 1e-13 * scale:
            break
    return dp


def _describing_states(ctx: _Ctx, p, omega: np.ndarray, eps: float) -> np.ndarray:
    """Integrate the internal states with RK4 to the periodic steady state; F1/U1."""
    el = ctx.el
    N = ctx.steps
    B = omega.size
    h = 2 * np.pi / (omega * N)
    alpha = ctx.alpha(p)

    def drive(t):
        u = eps * np.sin(omega * t)
        v = eps * omega * np.cos(omega * t)
        d = None if alpha is None else eps * omega ** alpha * np.sin(omega * t + alpha * np.pi / 2)
        return u, v, d

    def rhs(t, z):
        u, v, d = drive(t)
        return np.asarray(el.state_rhs(p, u, v, d, z), dtype=float)

    z = np.array(el.rest_state(p), dtype=float)
    prev = None
    bad = np.zeros(B, dtype=bool)
    F = np.empty((B, N))
    U = np.empty((B, N))
    t0 = np.zeros(B)
    for period in range(ctx.max_periods):
        for n in range(N):
            z = np.where(bad[None, :], 0.0, z)   # diverged rows are parked at 0
            t = t0 + n * h
            u, v, d = drive(t)
            F[:, n] = el.force(p, u, v, d, z)
            U[:, n] = u
            k1 = rhs(t, z)
            k2 = rhs(t + h / 2, z + h / 2 * k1)
            k3 = rhs(t + h / 2, z + h / 2 * k2)
            k4 = rhs(t + h, z + h * k3)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t0 = t0 + N * h
        with np.errstate(all="ignore"):
            K = first_harmonic(F) / first_harmonic(U)
        bad = ~np.isfinite(K) | ~np.all(np.isfinite(z), axis=0)
        if prev is not None:
            steady = np.abs(K - prev) <= 1e-2 * ctx.rtol * np.abs(K)
            if np.all(steady | bad):
                break
        prev = K
    return np.where(bad, np.nan, K)


def _check_time_vs_frequency(ctx: _Ctx) -> CheckResult:
    problems: list[str] = []
    notes: list[str] = []
    el, role = ctx.el, ctx.role
    if role == "transformer":
        return check_transformer_time_vs_frequency(ctx)
    omega = 2 * np.pi * ctx.freqs
    B = omega.size
    p = ctx.p(B)
    s = 1j * omega
    Z = _call(problems, "impedance(p, s)", el.impedance, p, s)
    if Z is None:
        return CheckResult("time_vs_frequency", False, problems, notes)
    Z = np.broadcast_to(np.asarray(Z, dtype=complex), (B,))
    Zc = _call(problems, "impedance(p, conj(s))", el.impedance, p, np.conj(s))
    if Zc is not None and not _close(np.broadcast_to(Zc, (B,)), np.conj(Z), 1e-9, 1e-300):
        problems.append("impedance(p, conj(s)) != conj(impedance(p, s)): a real time law has a "
                        "conjugate-symmetric impedance")
    amps = ctx.amplitude * 10.0 ** -np.arange(1 if ctx.cls.linear else _DECADES)
    unit = {"mechanical": "m", "resistance": "m^3/s", "inertance": "m^3/s", "compliance": "Pa"}[role]
    ne = amps.size
    rows = np.repeat(np.arange(B), ne)          # frequency-major rows: (f0, eps0), (f0, eps1), ...
    try:
        Kall = _describing(ctx, {k: v[rows] for k, v in p.items()}, omega[rows], np.tile(amps, B))
    except Exception as exc:  # noqa: BLE001
        problems.append(f"time law raised {type(exc).__name__}: {exc}")
        return CheckResult("time_vs_frequency", False, problems, notes)
    Kall = np.asarray(Kall).reshape(B, ne)
    for i, f in enumerate(ctx.freqs):
        zi = Z[i]
        history = []
        ok = broken = False
        for eps, K in zip(amps, Kall[i]):
            history.append((eps, K))
            if not np.isfinite(K):
                problems.append(f"time law at {f:g} Hz, eps = {eps:g} {unit} gives a non-finite first harmonic")
                broken = True
                break
            if zi != 0:
                rel = abs(K - zi) / abs(zi)
                if rel <= ctx.rtol:
                    ok = True
                    notes.append(f"{f:g} Hz: time law {K:.6g} vs impedance {zi:.6g}, "
                                 f"relative difference {rel:.2e} at eps = {eps:g} {unit}")
                    break
            elif len(history) >= 3:
                mags = [abs(k) for _, k in history]
                if all(b <= a / math.sqrt(10.0) for a, b in zip(mags, mags[1:])):
                    ok = True
                    notes.append(f"{f:g} Hz: impedance 0 and the time law's first-harmonic ratio "
                                 f"vanishes with the amplitude ({mags[0]:.3g} -> {mags[-1]:.3g})")
                    break
        if not ok and not broken:
            tail = ", ".join(f"eps={e:g}: {k:.6g}" for e, k in history)
            if zi != 0:
                problems.append(f"{f:g} Hz: impedance(p, i omega) = {zi:.6g} but the time law's "
                                f"first-harmonic ratio is {tail} (relative tolerance {ctx.rtol:g})")
            else:
                problems.append(f"{f:g} Hz: impedance is 0 but the time law's first-harmonic ratio does "
                                f"not vanish with the amplitude: {tail}")
    return CheckResult("time_vs_frequency", not problems, problems, notes)
