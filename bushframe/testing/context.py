"""What every check needs: the defaults, the context :class:`_Ctx`, shared helpers and typical inputs."""
from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["CHECKS", "DEFAULT_AMPLITUDE", "DEFAULT_FREQUENCIES_HZ"]

#: Names of the checks, in the order they run.
CHECKS = ("metadata", "vectorisation", "partials", "linearity", "time_vs_frequency", "hooks")

#: Frequencies [Hz] of the time-vs-frequency check (the paper's band is 1-50 Hz).
DEFAULT_FREQUENCIES_HZ = (1.0, 12.0, 50.0)

#: Largest drive amplitude ``eps`` per role, in SI (m, m^3/s, m^3/s, Pa).
DEFAULT_AMPLITUDE = {"mechanical": 1e-5, "resistance": 1e-5, "inertance": 1e-5, "compliance": 1e3}

_ROW_FACTORS = (1.0, 1.1, 0.93)   # per-row parameter factors of the broadcasting tests


class _Ctx:
    """What every check needs: class, instance, parameters, drive scales."""

    def __init__(self, cls, params, frequencies_hz, amplitude, rtol, steps_per_period, max_periods):
        self.cls = cls
        self.params = dict(params)
        self.freqs = np.asarray(frequencies_hz, dtype=float)
        self.rtol = float(rtol)
        self.steps = int(steps_per_period)
        self.max_periods = int(max_periods)
        self.role = getattr(cls, "role", "")
        self.amplitude = float(amplitude if amplitude is not None else DEFAULT_AMPLITUDE.get(self.role, 1e-5))
        self.el = None
        self.full: dict[str, float] = {}

    # parameter dictionaries ------------------------------------------------
    def p(self, B: int, rows: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Parameters as arrays of shape (B,) (rows: per-row factors)."""
        out = {}
        for k, v in self.full.items():
            arr = np.full(B, float(v))
            if rows is not None:
                arr = arr * rows[k]
            out[k] = arr
        return out

    def row_variants(self, B: int) -> dict[str, np.ndarray]:
        """Per-row parameter factors inside the admissible range (for broadcasting tests)."""
        factors = {}
        for spec in self.cls.parameters:
            f = np.array([_ROW_FACTORS[i % len(_ROW_FACTORS)] for i in range(B)])
            vals = float(self.full[spec.name]) * f
            if np.any(spec.violations(vals)):
                f = np.ones(B)
            factors[spec.name] = f
        for k in self.full:
            factors.setdefault(k, np.ones(B))
        try:
            if self.el.check(self.p(B, factors)):
                raise ValueError
        except Exception:  # noqa: BLE001 - fall back to identical rows
            factors = {k: np.ones(B) for k in self.full}
        return factors

    @property
    def fractional(self) -> str | None:
        return getattr(self.cls, "fractional", None)

    def alpha(self, p) -> np.ndarray | None:
        return None if self.fractional is None else np.asarray(p[self.fractional], dtype=float)

    def has_states(self) -> bool:
        return bool(getattr(self.cls, "states", ()))


def _overrides(cls, base, name: str) -> bool:
    """Whether ``cls`` overrides method ``name`` of ``base``."""
    return getattr(cls, name, None) is not getattr(base, name, None)


def _shape_problem(what: str, out, B: int, exact: bool = True) -> str | None:
    try:
        arr = np.asarray(out)
    except Exception as exc:  # noqa: BLE001
        return f"{what} returned {type(out).__name__} that is not an array ({exc})"
    if arr.dtype.kind not in "biufc":
        return f"{what} returned dtype {arr.dtype}, expected numbers"
    if exact and arr.shape != (B,):
        return f"{what} returned shape {arr.shape}, expected ({B},)"
    if not exact:
        try:
            np.broadcast_to(arr, (B,))
        except ValueError:
            return f"{what} returned shape {arr.shape}, which does not broadcast to ({B},)"
    if not np.all(np.isfinite(arr)):
        return f"{what} returned non-finite values {arr!r}"
    return None


def _call(problems: list[str], what: str, fn: Callable, *args):
    try:
        return fn(*args)
    except Exception as exc:  # noqa: BLE001 - any failure of plugin code is a finding
        problems.append(f"{what} raised {type(exc).__name__}: {exc}")
        return None


def _close(a, b, rtol: float, atol: float = 0.0) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return bool(np.all(np.abs(a - b) <= rtol * np.maximum(np.abs(a), np.abs(b)) + atol))


def _shape(B: int) -> np.ndarray:
    """B operating points in [-1, 1], none exactly 0 (laws may have a kink at rest)."""
    return np.linspace(-1.0, 1.0, B) * 0.93 + 0.07 if B > 1 else np.array([0.6])


def _mech_inputs(ctx: _Ctx, B: int, p, scale: float = 1.0):
    """Port variables (u, v, d) of B rows around a typical operating point."""
    w = 2 * np.pi * 10.0
    u0 = ctx.amplitude * scale
    shape = _shape(B)
    u = u0 * shape
    v = u0 * w * np.roll(shape, 1) * 0.7
    alpha = ctx.alpha(p)
    d = None if alpha is None else u0 * w ** alpha * np.roll(shape, 2) * 0.8
    return u, v, d


def _inputs(ctx: _Ctx, p, B: int):
    s = 2j * np.pi * np.linspace(1.0, 50.0, B)
    if ctx.role == "mechanical":
        u, v, d = _mech_inputs(ctx, B, p)
        z = None
        if ctx.has_states():
            z = np.asarray(ctx.el.rest_state(p), dtype=float)
        return (u, v, d, z, s)
    a = ctx.amplitude
    shape = _shape(B)
    if ctx.role == "resistance":
        return (a * shape, s)
    if ctx.role == "inertance":
        return (1e4 * shape, a * np.roll(shape, 1), s)
    if ctx.role == "compliance":
        rest = np.broadcast_to(np.asarray(ctx.el.rest_pressure(p), dtype=float), (B,))
        return (rest + a * shape, s)
    return ()
