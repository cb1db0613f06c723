"""The numerical checks of the time law: ``vectorisation``, ``partials`` and ``linearity``."""
from __future__ import annotations

import numpy as np

from ..element import InertanceElement, MechanicalElement, ResistanceElement
from .context import _Ctx, _call, _close, _inputs, _overrides, _shape_problem
from .report import CheckResult
from .transformer import check_transformer_linearity, check_transformer_partials


# ---------------------------------------------------------------------------
# vectorisation and broadcasting
# ---------------------------------------------------------------------------

def _methods(ctx: _Ctx, p, x):
    """(label, callable, args, exact-shape) of every method of the role, for inputs x."""
    el, role = ctx.el, ctx.role
    if role == "mechanical":
        u, v, d, z, s = x
        out = [("force(p, u, v, d, z)", el.force, (p, u, v, d, z), True),
               ("partials(p, u, v, d, z)", lambda *a: el.partials(*a), (p, u, v, d, z), None),
               ("impedance(p, s)", el.impedance, (p, x[4]), False)]
        if ctx.has_states():
            out += [("state_rhs(p, u, v, d, z)", el.state_rhs, (p, u, v, d, z), "states"),
                    ("rest_state(p)", el.rest_state, (p,), "states")]
        return out
    if role == "resistance":
        q, s = x
        return [("pressure_drop(p, q)", el.pressure_drop, (p, q), True),
                ("dpressure_drop(p, q)", el.dpressure_drop, (p, q), False),
                ("impedance(p, s)", el.impedance, (p, s), False)]
    if role == "inertance":
        dp, q, s = x
        out = [("flow_derivative(p, dp, q)", el.flow_derivative, (p, dp, q), True),
               ("impedance(p, s)", el.impedance, (p, s), False)]
        if hasattr(el, "flow_partials"):
            out.append(("flow_partials(p, dp, q)", lambda *a: el.flow_partials(*a), (p, dp, q), None))
        return out
    if role == "compliance":
        dp, s = x
        return [("compliance(p, dp)", el.compliance, (p, dp), True),
                ("rest_pressure(p)", el.rest_pressure, (p,), True),
                ("impedance(p, s)", el.impedance, (p, s), False)]
    if role == "transformer":
        return [("area(p)", el.area, (p,), False)]
    return []


def _take(x, i):
    if x is None:
        return None
    if isinstance(x, dict):
        return {k: np.asarray(v)[i:i + 1] for k, v in x.items()}
    arr = np.asarray(x)
    if arr.ndim == 2:
        return arr[:, i:i + 1]
    if arr.ndim == 1:
        return arr[i:i + 1]
    return arr


def _as_rows(out, B, kind):
    """Normalise a method result to a list of (B,)-arrays (or (n, B))."""
    if kind is None:  # tuple of partials
        return [np.broadcast_to(np.asarray(o, dtype=complex), (B,)) for o in out]
    arr = np.asarray(out)
    if kind == "states":
        return [arr]
    return [np.broadcast_to(arr, (B,))]


def _check_vectorisation(ctx: _Ctx) -> CheckResult:
    problems: list[str] = []
    notes: list[str] = []
    B = 5
    factors = ctx.row_variants(B)
    p = ctx.p(B, factors)
    x = _inputs(ctx, p, B)
    nstates = len(getattr(ctx.cls, "states", ()))
    for label, fn, args, kind in _methods(ctx, p, x):
        copies = [None if a is None else (dict((k, np.array(v, copy=True)) for k, v in a.items())
                                          if isinstance(a, dict) else np.array(a, copy=True)) for a in args]
        out = _call(problems, label, fn, *args)
        if out is None:
            if not problems or not problems[-1].startswith(label):
                problems.append(f"{label} returned None")
            continue
        for a, c in zip(args, copies):
            if a is None:
                continue
            same = (all(np.array_equal(a[k], c[k]) for k in a) if isinstance(a, dict)
                    else np.array_equal(np.asarray(a), c))
            if not same:
                problems.append(f"{label} modified one of its inputs in place")
        if kind is None:
            if not isinstance(out, tuple) or len(out) != (3 if ctx.role == "mechanical" else 2):
                problems.append(f"{label} must return a tuple of {3 if ctx.role == 'mechanical' else 2} arrays")
                continue
            for k, o in enumerate(out):
                msg = _shape_problem(f"{label}[{k}]", o, B, exact=False)
                if msg:
                    problems.append(msg)
        elif kind == "states":
            arr = np.asarray(out)
            if arr.shape != (nstates, B):
                problems.append(f"{label} returned shape {arr.shape}, expected ({nstates}, {B})")
                continue
            if not np.all(np.isfinite(arr)):
                problems.append(f"{label} returned non-finite values")
        else:
            msg = _shape_problem(label, out, B, exact=bool(kind))
            if msg:
                problems.append(msg)
                continue
        # row-by-row equality (broadcasting of per-row parameter values)
        try:
            full = _as_rows(out, B, kind)
            for i in range(B):
                ri = fn(*[_take(a, i) for a in args])
                rows = _as_rows(ri, 1, kind)
                for k, (f, r) in enumerate(zip(full, rows)):
                    fi = f[..., i]
                    if not _close(fi, np.asarray(r)[..., 0], 1e-10, 1e-300):
                        problems.append(f"{label}: row {i} of a batch differs from the same row evaluated "
                                        f"alone ({fi} vs {np.asarray(r)[..., 0]}); parameter arrays of "
                                        f"shape (B,) must act row by row")
                        raise StopIteration
        except StopIteration:
            pass
        except Exception as exc:  # noqa: BLE001
            problems.append(f"{label} fails on a batch of one row: {type(exc).__name__}: {exc}")
    if ctx.role == "mechanical" and not problems:
        _check_dependencies(ctx, p, x, problems, notes)
    return CheckResult("vectorisation", not problems, problems, notes)


def _check_dependencies(ctx: _Ctx, p, x, problems, notes):
    el = ctx.el
    u, v, d, z, _ = x
    F = el.force(p, u, v, d, z)
    dep = ctx.cls.depends_on
    for k, name in enumerate(("u", "v", "d")):
        arg = (u, v, d)[k]
        if name in dep or arg is None:
            continue
        args = [u, v, d]
        args[k] = arg * 1.37 + (ctx.amplitude if name == "u" else 1.0)
        F2 = el.force(p, *args, z)
        if not _close(F, F2, 1e-12, 1e-300):
            problems.append(f"force changes with {name!r}, which depends_on {dep!r} does not list; "
                            f"the solver would treat the force as independent of it")
    # uses_velocity() against depends_on and v=None: the 'hooks' check


# ---------------------------------------------------------------------------
# partials
# ---------------------------------------------------------------------------

def _fd(fn, x, step):
    return (fn(x + step) - fn(x - step)) / (2 * step)


def _compare_partial(label, a, fd, problems, B):
    a = np.broadcast_to(np.asarray(a, dtype=float), (B,))
    fd = np.asarray(fd, dtype=float)
    scale = max(np.max(np.abs(a)), np.max(np.abs(fd)))
    if scale == 0:
        return
    if not _close(a, fd, 1e-4, 1e-6 * scale):
        i = int(np.argmax(np.abs(a - fd)))
        problems.append(f"{label}: analytic {a[i]:.6g} vs finite difference {fd[i]:.6g} (row {i})")


def _check_partials(ctx: _Ctx) -> CheckResult:
    problems: list[str] = []
    notes: list[str] = []
    el, role, cls = ctx.el, ctx.role, ctx.cls
    B = 5
    p = ctx.p(B, ctx.row_variants(B))
    if role == "mechanical":
        if not _overrides(cls, MechanicalElement, "partials"):
            notes.append("partials() not overridden: bushframe uses central differences")
            return CheckResult("partials", True, [], notes)
        u, v, d, z, _ = _inputs(ctx, p, B)
        w = 2 * np.pi * 10.0
        alpha = ctx.alpha(p)
        scales = (ctx.amplitude, ctx.amplitude * w,
                  None if alpha is None else ctx.amplitude * w ** alpha)
        an = _call(problems, "partials()", el.partials, p, u, v, d, z)
        if an is None:
            return CheckResult("partials", False, problems, notes)
        for k, name in enumerate(("u", "v", "d")):
            base = (u, v, d)[k]
            if base is None:
                continue
            step = 1e-6 * scales[k]

            def f(xk, k=k):
                args = [u, v, d]
                args[k] = xk
                return el.force(p, *args, z)

            _compare_partial(f"dF/d{name}", an[k], _fd(f, base, step), problems, B)
        notes.append(f"partials at u = +-{ctx.amplitude:g} m and matching v, d")
    elif role == "resistance":
        if not _overrides(cls, ResistanceElement, "dpressure_drop"):
            notes.append("dpressure_drop() not overridden: bushframe uses central differences")
            return CheckResult("partials", True, [], notes)
        q, _ = _inputs(ctx, p, B)
        an = _call(problems, "dpressure_drop()", el.dpressure_drop, p, q)
        if an is not None:
            _compare_partial("d(dp)/dq", an, _fd(lambda x: el.pressure_drop(p, x), q, 1e-6 * ctx.amplitude),
                             problems, B)
    elif role == "inertance":
        if not _overrides(cls, InertanceElement, "flow_partials"):
            notes.append("flow_partials() not overridden: bushframe uses central differences")
            return CheckResult("partials", True, [], notes)
        dp, q, _ = _inputs(ctx, p, B)
        an = _call(problems, "flow_partials()", el.flow_partials, p, dp, q)
        if an is not None:
            _compare_partial("d(qdot)/d(dp)", an[0], _fd(lambda x: el.flow_derivative(p, x, q), dp, 1e-2),
                             problems, B)
            _compare_partial("d(qdot)/dq", an[1],
                             _fd(lambda x: el.flow_derivative(p, dp, x), q, 1e-6 * ctx.amplitude), problems, B)
    elif role == "transformer":
        return check_transformer_partials(ctx)
    else:
        notes.append(f"role {role}: no hand-written derivatives in the contract")
    return CheckResult("partials", not problems, problems, notes)


# ---------------------------------------------------------------------------
# linearity
# ---------------------------------------------------------------------------

def _check_linearity(ctx: _Ctx) -> CheckResult:
    problems: list[str] = []
    el, role = ctx.el, ctx.role
    if role == "transformer":   # linear whatever it declares: the assembler applies Q = A v, F = A dp
        return check_transformer_linearity(ctx)
    if not ctx.cls.linear:
        return CheckResult("linearity", True, [], ["declared nonlinear: nothing to check"])
    B = 5
    p = ctx.p(B)
    x = _inputs(ctx, p, B)
    if role == "mechanical":
        u, v, d, z, _ = x
        if ctx.has_states():
            return CheckResult("linearity", True, [], ["internal states: superposition of the force "
                                                        "alone is not meaningful; skipped"])
        zero = np.zeros(B)
        dz = None if d is None else zero

        def law(a):
            return el.force(p, a * u, a * v, None if d is None else a * d, z)
        F0 = el.force(p, zero, zero, dz, z)
    elif role == "resistance":
        q, _ = x

        def law(a):
            return el.pressure_drop(p, a * q)
        F0 = el.pressure_drop(p, np.zeros(B))
    elif role == "inertance":
        dp, q, _ = x

        def law(a):
            return el.flow_derivative(p, a * dp, a * q)
        F0 = el.flow_derivative(p, np.zeros(B), np.zeros(B))
    elif role == "compliance":
        dp, _ = x
        c = np.broadcast_to(el.compliance(p, dp), (B,))
        c2 = np.broadcast_to(el.compliance(p, 3 * dp + 1e4), (B,))
        if not _close(c, c2, 1e-10):
            problems.append("declared linear but compliance(dp) depends on dp")
        return CheckResult("linearity", not problems, problems)
    else:
        return CheckResult("linearity", True, [], [f"role {role}: linear by construction"])
    try:
        F1 = law(1.0) - F0
        for a in (2.0, -3.0):
            if not _close(law(a) - F0, a * F1, 1e-9, 1e-12 * np.max(np.abs(F1)) + 1e-300):
                problems.append(f"declared linear (linear = True) but the law is not: "
                                f"scaling the inputs by {a:g} does not scale the output")
                break
    except Exception as exc:  # noqa: BLE001
        problems.append(f"time law raised {type(exc).__name__}: {exc}")
    return CheckResult("linearity", not problems, problems)
