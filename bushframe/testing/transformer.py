"""The checks of a transformer (``role = "transformer"``): its law inside the solvers' equations.

A transformer gives only its area ``A = area(p)``; the law is applied by the
assembler: the relative velocity ``v`` of the mechanical port pushes the flow
``Q = A v`` out of ``h_b`` into ``h_a``, and the port needs the force
``F = A (p_a - p_b)``. These checks put the element into a bench network and
read ``Q`` and ``F`` out of the equations every solver uses
(:meth:`bushframe.assembler.Assembly.solve`, the time face) and out of the
transfer function (:meth:`bushframe.assembler.Assembly.stiffness`, the
frequency face)::

    x (driven) --[transformer m: (x, ground), h: (c, ground)]-- c
    c --[bench resistance R]-- ground,   c --[bench compliance C]-- ground

in three orientations (as written, hydraulic port reversed, mechanical port
reversed). At an instant with velocity ``xdot`` and compliance pressure
``dp`` the flow the transformer pushes into ``c`` is ``q_R + q_C`` and the
force it needs at ``x`` is ``F_T``; driven by ``x = eps sin(omega t)`` the
bench has ``K(s) = A^2 R s / (1 + R C s)`` (a damper ``A^2 R`` below
``1/(2 pi R C)`` = 12 Hz, the spring ``A^2 / C`` above).

* ``partials``: ``dQ/dv = A``, ``dF/d(dp) = A`` and no cross terms (central
  differences of the solved instant), and the assembled Jacobian the Newton
  and harmonic-balance solvers use equals central differences of the
  residual;
* ``linearity``: ``Q`` and ``F`` scale with ``(v, dp)`` and superpose;
* ``time_vs_frequency``: the first harmonic of the periodic steady state
  (RK4 on the bench's state) over ``X`` equals the transfer function, and
  both equal ``A^2 i omega R / (1 + i omega R C)``; ``area`` is positive.
"""
from __future__ import annotations

import numpy as np

from ..element import ComplianceElement, ParamSpec, ResistanceElement
from .context import _Ctx, _call, _close, _shape
from .report import CheckResult

__all__: list[str] = []

#: Bench resistance [N*s/m^5] and compliance [m^5/N]: the corner frequency 1/(2 pi R C) is 12 Hz.
BENCH_R = 1.0e9
BENCH_C = 1.0 / (2 * np.pi * 12.0 * BENCH_R)

#: (mechanical port, hydraulic port) of the transformer in the bench, and the signs that turn the bench's
#: quantities into the port's (v = s_m xdot, p_a - p_b = s_h p_c, flow into h_a = s_h (q_R + q_C)).
ORIENTATIONS = {"as written": (("x", "ground"), ("c", "ground"), 1.0, 1.0),
                "hydraulic port reversed": (("x", "ground"), ("ground", "c"), 1.0, -1.0),
                "mechanical port reversed": (("ground", "x"), ("c", "ground"), -1.0, 1.0)}


class _BenchResistance(ResistanceElement):
    """Linear resistance of the transformer bench."""

    type_name = "contract_bench_resistance"
    summary = law = "p_a - p_b = R q"
    parameters = (ParamSpec("R", "N*s/m^5", "resistance", min=0.0),)

    def pressure_drop(self, p, q):
        return p["R"] * q

    def dpressure_drop(self, p, q):
        return p["R"] + 0 * q

    def impedance(self, p, s):
        return p["R"] + 0 * np.asarray(s, dtype=complex)


class _BenchCompliance(ComplianceElement):
    """Linear compliance of the transformer bench."""

    type_name = "contract_bench_compliance"
    summary = law = "q = C d(p_a - p_b)/dt"
    parameters = (ParamSpec("C", "m^5/N", "compliance", min=0.0, min_inclusive=False),)

    def compliance(self, p, dp):
        return p["C"] + 0 * dp


class _Bench:
    """The bench network around the transformer under test, assembled for a batch of parameter rows."""

    def __init__(self, ctx: _Ctx, p: dict, orientation: str):
        from ..assembler import Assembly  # noqa: PLC0415 - the assembler imports the element contract
        from ..network import ElementInstance, Network  # noqa: PLC0415
        from ..parameters import Parameters  # noqa: PLC0415

        mech, hyd, self.sm, self.sh = ORIENTATIONS[orientation]
        elements = [ElementInstance("transformer", ctx.cls("transformer"), {"mechanical": mech, "hydraulic": hyd},
                                    {k: f"transformer.{k}" for k in p}),
                    ElementInstance("bench_R", _BenchResistance("bench_R"), {"between": ("c", "ground")},
                                    {"R": BENCH_R}),
                    ElementInstance("bench_C", _BenchCompliance("bench_C"), {"between": ("c", "ground")},
                                    {"C": BENCH_C})]
        self.asm = Assembly(Network("transformer-bench", elements, Parameters(), "x"))
        self.B = len(next(iter(p.values())))
        self.prep = self.asm.prepare({f"transformer.{k}": np.asarray(v, dtype=float) for k, v in p.items()}, self.B)
        lay = self.asm.layout
        self.iq = (int(lay.y_res_flow[0]), int(lay.y_com_flow[0]))

    def law(self, v, dp):
        """(flow into h_a [m^3/s], force needed at m_a [N]) for port velocity v [m/s] and port dp [Pa]."""
        xdot = self.sm * np.asarray(v, dtype=float)
        z = (self.sh * np.asarray(dp, dtype=float))[:, None]
        zero = np.zeros(self.B)
        y, ok, (_, Rm) = self.asm.solve(self.prep, z, zero, xdot, {}, np.zeros((self.B, self.asm.layout.m)),
                                        tol=1e-13, forces=True)
        return self.sh * (y[:, self.iq[0]] + y[:, self.iq[1]]), self.sm * Rm[:, 1]

    def jacobian_problem(self, v, dp) -> str | None:
        """The assembled Jacobian dr/dy against central differences of the residual, at one instant."""
        z = (self.sh * np.asarray(dp, dtype=float))[:, None]
        zero = np.zeros(self.B)
        inst = self.asm.frozen(self.prep, z, zero, self.sm * np.asarray(v, dtype=float), {})
        y0, _, _ = self.asm.solve(self.prep, z, zero, inst.xdot, {}, np.zeros((self.B, self.asm.layout.m)))
        _, J, _, _ = self.asm.evaluate(self.prep, inst, y0)
        for col in range(y0.shape[1]):
            h = 1e-6 * np.maximum(np.abs(y0[:, col]), 1e-6 * np.max(np.abs(y0)) + 1e-30)
            yp, ym = y0.copy(), y0.copy()
            yp[:, col] += h
            ym[:, col] -= h
            fd = (self.asm.evaluate(self.prep, inst, yp, jac=False)[0]
                  - self.asm.evaluate(self.prep, inst, ym, jac=False)[0]) / (2 * h[:, None])
            scale = np.max(np.abs(J[:, :, col])) + np.max(np.abs(fd)) + 1e-300
            if not _close(J[:, :, col], fd, 1e-6, 1e-9 * scale):
                return (f"the assembled Jacobian column of {self.asm.layout.unknown_names[col]} differs from "
                        f"central differences of the residual ({J[0, :, col]} vs {fd[0]})")
        return None

    def stiffness(self, omega):
        """The transfer function K(i omega) of the bench [N/m]."""
        return np.asarray(self.asm.stiffness(self.prep, 1j * omega), dtype=complex)

    def periodic_force(self, omega, eps, steps: int):
        """Force F_T over one period of the periodic steady state of x = eps sin(omega t), and x (B, steps)."""
        h = 2 * np.pi / (omega * steps)

        def rhs(t, z):
            x, xdot = eps * np.sin(omega * t), eps * omega * np.cos(omega * t)
            y, _, _ = self.asm.solve(self.prep, z, x, xdot, {}, np.zeros((self.B, self.asm.layout.m)))
            return self.asm.derivatives(self.prep, z, y, x, xdot, {})

        def period(z, record=False):
            F, X = np.empty((self.B, steps)), np.empty((self.B, steps))
            for n in range(steps):
                t = n * h
                if record:
                    x, xdot = eps * np.sin(omega * t), eps * omega * np.cos(omega * t)
                    _, _, (_, Rm) = self.asm.solve(self.prep, z, x, xdot, {}, np.zeros((self.B, self.asm.layout.m)),
                                                   forces=True)
                    F[:, n], X[:, n] = Rm[:, 1], x
                k1 = rhs(t, z)
                k2 = rhs(t + h / 2, z + (h / 2)[:, None] * k1)
                k3 = rhs(t + h / 2, z + (h / 2)[:, None] * k2)
                k4 = rhs(t + h, z + h[:, None] * k3)
                z = z + (h / 6)[:, None] * (k1 + 2 * k2 + 2 * k3 + k4)
            return z, F, X

        # the bench is linear: z(T) = Phi z(0) + g; two periods give Phi and g, the fixed point is periodic
        zeros = np.zeros((self.B, self.asm.layout.n_states))
        g, _, _ = period(zeros)
        phi = period(zeros + 1.0)[0] - g
        _, F, X = period(g / (1.0 - phi), record=True)
        return F, X


def _area(ctx: _Ctx, p, problems: list[str]):
    A = _call(problems, "area(p)", ctx.el.area, p)
    if A is None:
        return None
    A = np.broadcast_to(np.asarray(A, dtype=float), (len(next(iter(p.values()))),))
    if not np.all(np.isfinite(A) & (A > 0)):
        problems.append(f"area(p) = {A!r} must be positive and finite")
        return None
    return A


def _port_inputs(ctx: _Ctx, B: int):
    """Port velocity [m/s] and pressure difference [Pa] of B operating points."""
    shape = _shape(B)
    return ctx.amplitude * 2 * np.pi * 10.0 * shape, 1e4 * np.roll(shape, 2)


def check_transformer_partials(ctx: _Ctx) -> CheckResult:
    """dQ/dv = A, dF/d(dp) = A, no cross terms; the assembled Jacobian against central differences."""
    problems: list[str] = []
    B = 5
    p = ctx.p(B, ctx.row_variants(B))
    A = _area(ctx, p, problems)
    if A is None:
        return CheckResult("partials", False, problems)
    v, dp = _port_inputs(ctx, B)
    hv, hp = 1e-6 * np.max(np.abs(v)), 1e-6 * np.max(np.abs(dp))
    for orientation in ORIENTATIONS:
        bench = _Bench(ctx, p, orientation)
        (Qv1, Fv1), (Qv0, Fv0) = bench.law(v + hv, dp), bench.law(v - hv, dp)
        (Qp1, Fp1), (Qp0, Fp0) = bench.law(v, dp + hp), bench.law(v, dp - hp)
        d = {"dQ/dv": ((Qv1 - Qv0) / (2 * hv), A), "dF/d(dp)": ((Fp1 - Fp0) / (2 * hp), A),
             "dQ/d(dp)": ((Qp1 - Qp0) / (2 * hp), 0 * A), "dF/dv": ((Fv1 - Fv0) / (2 * hv), 0 * A)}
        scale = {"dQ/dv": A, "dF/d(dp)": A, "dQ/d(dp)": A * hv / hp, "dF/dv": A * hp / hv}
        for name, (fd, want) in d.items():
            if not _close(fd, want, 1e-5, 1e-7 * np.max(scale[name])):
                i = int(np.argmax(np.abs(fd - want)))
                problems.append(f"{orientation}: {name} of the transformer law in the assembled equations is "
                                f"{fd[i]:.6g}, expected {want[i]:.6g} (A = area(p) = {A[i]:.6g} m^2, row {i})")
        msg = bench.jacobian_problem(v, dp)
        if msg:
            problems.append(f"{orientation}: {msg}")
    notes = [f"transformer law Q = A v, F = A dp in the assembled equations, {len(ORIENTATIONS)} orientations, "
             f"A = {A[0]:.6g} m^2 (row 0)"]
    return CheckResult("partials", not problems, problems, notes)


def check_transformer_linearity(ctx: _Ctx) -> CheckResult:
    """Q(v, dp) and F(v, dp) of the assembled equations scale and superpose."""
    problems: list[str] = []
    B = 5
    p = ctx.p(B)
    v, dp = _port_inputs(ctx, B)
    v2, dp2 = np.roll(v, 1) * 0.6, np.roll(dp, 3) * -1.3
    for orientation in ORIENTATIONS:
        bench = _Bench(ctx, p, orientation)
        Q, F = bench.law(v, dp)
        Q2, F2 = bench.law(v2, dp2)
        Qs, Fs = bench.law(v + v2, dp + dp2)
        if not (_close(Qs, Q + Q2, 1e-9, 1e-12 * np.max(np.abs(Q))) and
                _close(Fs, F + F2, 1e-9, 1e-12 * np.max(np.abs(F)))):
            problems.append(f"{orientation}: the transformer law does not superpose")
        for a in (2.0, -3.0):
            Qa, Fa = bench.law(a * v, a * dp)
            if not (_close(Qa, a * Q, 1e-9, 1e-12 * np.max(np.abs(Q))) and
                    _close(Fa, a * F, 1e-9, 1e-12 * np.max(np.abs(F)))):
                problems.append(f"{orientation}: scaling v and dp by {a:g} does not scale the flow and force")
                break
    return CheckResult("linearity", not problems, problems, [f"{len(ORIENTATIONS)} orientations"])


def check_transformer_time_vs_frequency(ctx: _Ctx) -> CheckResult:
    """The bench driven in time (RK4 periodic steady state) against its transfer function and closed form."""
    from .time_frequency import first_harmonic  # noqa: PLC0415

    problems: list[str] = []
    notes: list[str] = []
    omega = 2 * np.pi * ctx.freqs
    B = omega.size
    p = ctx.p(B)
    A = _area(ctx, p, problems)
    if A is None:
        return CheckResult("time_vs_frequency", False, problems, notes)
    closed = A ** 2 * 1j * omega * BENCH_R / (1 + 1j * omega * BENCH_R * BENCH_C)
    for orientation in ORIENTATIONS:
        bench = _Bench(ctx, p, orientation)
        K_tf = bench.stiffness(omega)
        F, X = bench.periodic_force(omega, ctx.amplitude, ctx.steps)
        K_t = first_harmonic(F) / first_harmonic(X)
        for name, K in (("transfer function", K_tf), ("time law (RK4 periodic steady state)", K_t)):
            rel = np.abs(K / closed - 1)
            if not np.all(rel <= ctx.rtol):
                i = int(np.argmax(rel))
                problems.append(f"{orientation}: {name} of the bench at {ctx.freqs[i]:g} Hz is {K[i]:.6g}, "
                                f"A^2 i omega R / (1 + i omega R C) = {closed[i]:.6g} "
                                f"(relative difference {rel[i]:.2e})")
        notes.append(f"{orientation}: time law vs transfer function, largest relative difference "
                     f"{np.max(np.abs(K_t / K_tf - 1)):.2e}")
    return CheckResult("time_vs_frequency", not problems, problems, notes)
