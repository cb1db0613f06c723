"""The ``hooks`` check: the optional hooks of :mod:`bushframe.element` keep their contract.

* ``group_key``: hashable (the solvers use it as a dictionary key), and the
  stacked call the solvers make for elements of one class with equal keys
  (their parameter arrays concatenated along the batch axis) gives each
  element its own result;
* ``uses_velocity`` (mechanical): a bool, ``False`` whenever ``depends_on``
  does not list ``"v"``, ``True`` for a batch when it is ``True`` for any
  of its rows, and when ``False`` the force is the same with ``v=None``;
* ``force_and_partials`` (mechanical, where overridden): equal to ``force``
  and ``partials`` at the same inputs;
* ``diagnose``: ``None`` or an :class:`~bushframe.element.ElementDiagnosis`
  whose values are float arrays of the batch shape ``(B,)`` (NaN allowed,
  no infinity) and whose warnings are ``(B,)`` strings, each ``''`` or
  ``"kind: details"``; row by row, and without modifying its inputs.

The derivative hooks (``partials``, ``dpressure_drop``, ``flow_partials``)
are compared with central differences by the ``partials`` check.
"""
from __future__ import annotations

import re

import numpy as np

from ..element import SIGNALS, Element, ElementDiagnosis, InertanceElement, MechanicalElement, ResistanceElement
from .context import _Ctx, _call, _close, _inputs, _overrides
from .report import CheckResult

__all__: list[str] = []

#: A warning of ElementDiagnosis: ``"kind: details"``, one line, the kind not empty.
WARNING_FORM = re.compile(r"[^:\s][^:\n]*: \S[^\n]*")

#: Per-row amplitude factors of the diagnose signals (so that a threshold lies between rows).
_DIAGNOSE_SCALES = np.array([1e-3, 1e-1, 1.0, 10.0, 100.0])
_DIAGNOSE_SAMPLES = (64, 96)


def _check_hooks(ctx: _Ctx) -> CheckResult:
    problems: list[str] = []
    notes: list[str] = []
    _check_group_key(ctx, problems, notes)
    if ctx.role == "mechanical":
        _check_uses_velocity(ctx, problems, notes)
        _check_force_and_partials(ctx, problems, notes)
    _check_diagnose(ctx, problems, notes)
    derivative = {"mechanical": (MechanicalElement, "partials"), "resistance": (ResistanceElement, "dpressure_drop"),
                  "inertance": (InertanceElement, "flow_partials")}.get(ctx.role)
    if derivative is not None:
        base, name = derivative
        notes.append(f"{name}: " + ("overridden, compared with central differences by the 'partials' check"
                                    if _overrides(ctx.cls, base, name) else "default (central differences)"))
    return CheckResult("hooks", not problems, problems, notes)


# ---------------------------------------------------------------------------
# group_key
# ---------------------------------------------------------------------------

def _law_at(ctx: _Ctx, p, x):
    """The role's time law at the operating points ``x`` (from :func:`_inputs`): the call the solvers stack."""
    el = ctx.el
    if ctx.role == "mechanical":
        u, v, d, z, _ = x
        return el.force(p, u, v if el.uses_velocity(p) else None, d, z)
    if ctx.role == "resistance":
        return el.pressure_drop(p, x[0])
    if ctx.role == "inertance":
        return el.flow_derivative(p, x[0], x[1])
    if ctx.role == "compliance":
        return el.compliance(p, x[0])
    return el.area(p)


def _stack(a, b):
    """Two elements' arrays side by side along the batch (last) axis, as the solvers stack them."""
    if a is None or b is None:
        return None
    return np.concatenate([np.asarray(a), np.asarray(b)], axis=-1)


def _second_factor(ctx: _Ctx, name: str, factors: np.ndarray) -> float:
    """1.2 when the second element's parameter ``name`` stays admissible scaled by it, else 1."""
    spec = next((s for s in ctx.cls.parameters if s.name == name), None)
    if spec is None or spec.name == ctx.fractional:
        return 1.0
    return 1.0 if np.any(spec.violations(float(ctx.full[name]) * factors * 1.2)) else 1.2


def _check_group_key(ctx: _Ctx, problems: list[str], notes: list[str]) -> None:
    key = getattr(ctx.el, "group_key", None)
    try:
        hash(key)
    except TypeError as exc:
        problems.append(f"group_key {key!r} is not hashable ({exc}): the solvers group elements of one class "
                        "by it in a dictionary")
        return
    notes.append(f"group_key {key!r}" + (" (default: every element of the class in one stacked call)"
                                          if key is None else ""))
    # two elements of the class with other parameter values (per-row factors, the second set rolled)
    B = 4
    f1 = ctx.row_variants(B)
    f2 = {k: np.roll(v, 1) * _second_factor(ctx, k, np.roll(v, 1)) for k, v in f1.items()}
    p1, p2 = ctx.p(B, f1), ctx.p(B, f2)
    try:
        if ctx.el.check(p2):
            p2 = ctx.p(B, {k: np.roll(v, 1) for k, v in f1.items()})
    except Exception:  # noqa: BLE001 - check() itself is the metadata check's subject
        p2 = ctx.p(B, {k: np.roll(v, 1) for k, v in f1.items()})
    x1, x2 = _inputs(ctx, p1, B), _inputs(ctx, p2, B)
    x2 = tuple(None if a is None else (0.6 * np.asarray(a) if i < 3 and ctx.role == "mechanical" else a)
               for i, a in enumerate(x2))
    one = _call(problems, "the time law of element 1", _law_at, ctx, p1, x1)
    two = _call(problems, "the time law of element 2", _law_at, ctx, p2, x2)
    both = _call(problems, "the stacked time law of elements 1 and 2", _law_at, ctx,
                 {k: _stack(p1[k], p2[k]) for k in p1}, tuple(_stack(a, b) for a, b in zip(x1, x2)))
    if one is None or two is None or both is None:
        return
    want = np.concatenate([np.broadcast_to(np.asarray(one, dtype=float), (B,)),
                           np.broadcast_to(np.asarray(two, dtype=float), (B,))])
    if not _close(np.broadcast_to(np.asarray(both, dtype=float), (2 * B,)), want, 1e-12, 1e-300):
        problems.append("the stacked call the solvers make for elements of one class with equal group_key "
                        "(parameter arrays concatenated along the batch) differs from calling each element: "
                        "the time law must act row by row")


# ---------------------------------------------------------------------------
# uses_velocity
# ---------------------------------------------------------------------------

def _check_uses_velocity(ctx: _Ctx, problems: list[str], notes: list[str]) -> None:
    el, dep = ctx.el, ctx.cls.depends_on
    B = 5
    p = ctx.p(B, ctx.row_variants(B))
    batch = _call(problems, "uses_velocity(p)", el.uses_velocity, p)
    if batch is None:
        return
    if not isinstance(batch, (bool, np.bool_)):
        problems.append(f"uses_velocity(p) returned {type(batch).__name__}, expected a bool (one answer per batch)")
        return
    rows = [_call(problems, f"uses_velocity(row {i})", el.uses_velocity, {k: v[i:i + 1] for k, v in p.items()})
            for i in range(B)]
    if batch and "v" not in dep:
        problems.append("uses_velocity() is True but depends_on does not list 'v'")
    if any(bool(r) for r in rows if r is not None) and not batch:
        problems.append("uses_velocity() is True for a row but False for a batch containing it: the solver asks "
                        "once per batch and would pass v=None to that row")
    u, v, d, z, _ = _inputs(ctx, p, B)
    if not batch:
        F = el.force(p, u, v, d, z)
        F0 = _call(problems, "force(p, u, None, d, z)", el.force, p, u, None, d, z)
        if F0 is None:
            problems.append("uses_velocity() is False but force() fails with v=None (the solver passes None then)")
        elif not _close(F, F0, 1e-12, 1e-300):
            problems.append("uses_velocity() is False but the force differs when v is given")
    notes.append(f"uses_velocity: {bool(batch)} for the test parameters"
                 + ("" if _overrides(ctx.cls, MechanicalElement, "uses_velocity") else " (default: 'v' in depends_on)"))


# ---------------------------------------------------------------------------
# force_and_partials
# ---------------------------------------------------------------------------

def _check_force_and_partials(ctx: _Ctx, problems: list[str], notes: list[str]) -> None:
    """An overridden ``force_and_partials`` equals ``force`` and ``partials`` at the same inputs."""
    if not _overrides(ctx.cls, MechanicalElement, "force_and_partials"):
        notes.append("force_and_partials: default (force and partials)")
        return
    el = ctx.el
    B = 5
    p = ctx.p(B, ctx.row_variants(B))
    u, v, d, z, _ = _inputs(ctx, p, B)
    got = _call(problems, "force_and_partials(p, u, v, d, z)", el.force_and_partials, p, u, v, d, z)
    if got is None:
        return
    if not (isinstance(got, tuple) and len(got) == 2 and len(got[1]) == 3):
        problems.append("force_and_partials() must return (force, (dF/du, dF/dv, dF/dd))")
        return
    F, parts = el.force(p, u, v, d, z), el.partials(p, u, v, d, z)
    before = len(problems)
    if not _close(got[0], F, 1e-12, 1e-300):
        problems.append("force_and_partials(): its force differs from force() at the same inputs")
    for name, a, b in zip(("dF/du", "dF/dv", "dF/dd"), got[1], parts):
        if not _close(a, b, 1e-12, 1e-300):
            problems.append(f"force_and_partials(): its {name} differs from partials() at the same inputs")
    if len(problems) == before:
        notes.append("force_and_partials: overridden, equal to force() and partials()")


# ---------------------------------------------------------------------------
# diagnose
# ---------------------------------------------------------------------------

def _signals(ctx: _Ctx, p, B: int, N: int) -> dict:
    """The role's signals (names of SIGNALS) over one period at 10 Hz, amplitudes spread over the rows."""
    w = 2 * np.pi * 10.0
    t = np.arange(N) / (N * 10.0)
    eps = ctx.amplitude * _DIAGNOSE_SCALES[:B, None]
    s, c = np.sin(w * t)[None, :], np.cos(w * t)[None, :]
    el, role = ctx.el, ctx.role
    rep = {k: np.repeat(np.asarray(v, dtype=float), N) for k, v in p.items()}
    if role == "mechanical":
        u, v = eps * s, eps * w * c
        alpha = ctx.alpha(p)
        d = None if alpha is None else (eps * w ** alpha[:, None] * np.sin(w * t[None, :] + alpha[:, None] * np.pi / 2))
        z = None
        if ctx.has_states():
            z = np.repeat(np.asarray(el.rest_state(p), dtype=float), N, axis=1)
        F = el.force(rep, u.ravel(), v.ravel(), None if d is None else d.ravel(), z)
        return {"u": u, "v": v, "F": np.broadcast_to(np.asarray(F, dtype=float), (B * N,)).reshape(B, N)}
    if role == "transformer":
        return {"v": eps * w * c, "dp": 1e4 * eps / ctx.amplitude * s}
    if role == "compliance":
        rest = np.broadcast_to(np.asarray(el.rest_pressure(p), dtype=float), (B,))[:, None]
        dp = rest + eps * s
        C = np.broadcast_to(np.asarray(el.compliance(rep, dp.ravel()), dtype=float), (B * N,)).reshape(B, N)
        return {"q": C * eps * w * c, "dp": dp}
    q = eps * s
    if role == "resistance":
        dp = el.pressure_drop(rep, q.ravel())
    else:
        from .time_frequency import _solve_inertance  # noqa: PLC0415
        dp = _solve_inertance(el, rep, q.ravel(), (eps * w * c).ravel())
    return {"q": q, "dp": np.broadcast_to(np.asarray(dp, dtype=float), (B * N,)).reshape(B, N)}


def _diagnosis_problems(out, B: int, label: str) -> list[str]:
    if out is None:
        return []
    if not isinstance(out, ElementDiagnosis):
        return [f"{label} returned {type(out).__name__}, expected None or an ElementDiagnosis"]
    found = []
    if not isinstance(out.values, dict):
        found.append(f"{label}: values must be a dict of name -> (B,) array")
    else:
        for key, value in out.values.items():
            arr = np.asarray(value)
            if not (isinstance(key, str) and key):
                found.append(f"{label}: value name {key!r} must be a non-empty string (a run.json key)")
            if arr.shape != (B,) or arr.dtype.kind not in "fiu":
                found.append(f"{label}: value {key!r} has shape {arr.shape} and dtype {arr.dtype}, expected "
                             f"({B},) numbers (one per row)")
            elif np.any(np.isinf(arr)):
                found.append(f"{label}: value {key!r} is infinite; use NaN where it does not apply")
    warnings = np.asarray(out.warnings, dtype=object)
    if warnings.shape != (B,):
        found.append(f"{label}: warnings have shape {warnings.shape}, expected ({B},) (one per row)")
    else:
        for i, text in enumerate(warnings):
            if not isinstance(text, str) or (text and not WARNING_FORM.fullmatch(text)):
                found.append(f"{label}: warning of row {i} is {text!r}; expected '' or one line "
                             "'kind: details' (the kind before the colon groups warnings in summaries)")
    return found


def _check_diagnose(ctx: _Ctx, problems: list[str], notes: list[str]) -> None:
    el = ctx.el
    if not _overrides(ctx.cls, Element, "diagnose"):
        notes.append("diagnose: default (no diagnostics)")
        return
    B = len(_DIAGNOSE_SCALES)
    p = ctx.p(B, ctx.row_variants(B))
    for N in _DIAGNOSE_SAMPLES:
        sig = _call(problems, "building the diagnose signals", _signals, ctx, p, B, N)
        if sig is None:
            return
        missing = set(SIGNALS[ctx.role]) - set(sig)
        assert not missing, missing
        copies = {k: np.array(v, copy=True) for k, v in sig.items()}
        out = _call(problems, f"diagnose(p, signals of {N} samples)", el.diagnose, p, sig)
        if problems:
            return
        if any(not np.array_equal(sig[k], copies[k]) for k in sig):
            problems.append("diagnose() modified its signals in place")
        found = _diagnosis_problems(out, B, f"diagnose(p, signals of {N} samples)")
        problems += found
        if found or out is None:
            continue
        for i in range(B):
            one = el.diagnose({k: v[i:i + 1] for k, v in p.items()}, {k: v[i:i + 1] for k, v in sig.items()})
            if _diagnosis_problems(one, 1, "diagnose of one row") or one is None:
                problems.append(f"diagnose() of row {i} alone does not return a diagnosis of one row")
                return
            same = set(one.values) == set(out.values) and all(
                np.allclose(np.asarray(one.values[k], dtype=float), np.asarray(out.values[k], dtype=float)[i:i + 1],
                            rtol=1e-12, atol=0, equal_nan=True) for k in one.values)
            if not same or str(np.asarray(one.warnings, dtype=object)[0]) != str(np.asarray(out.warnings)[i]):
                problems.append(f"diagnose(): row {i} of a batch differs from the same row diagnosed alone")
                return
    if out is not None and not problems:
        warned = int(sum(1 for w in out.warnings if w))
        notes.append(f"diagnose: values {sorted(out.values)}, warnings on {warned} of {B} rows "
                     f"(amplitudes {', '.join(f'{a:g}' for a in ctx.amplitude * _DIAGNOSE_SCALES)})")
