"""Steady-state solvers: one contract (:mod:`bushframe.solvers.base`), one discovery path.

Every solver registers in the entry-point group ``bushframe.solvers``; the
built-in ones (``tf``, ``rk4gl``, ``hb``, ``reference``) exactly like a
third-party package's. Look them up with :func:`get_solver` (the class) or
:func:`make_solver` (an instance with validated settings); :func:`available`
lists the installed names without importing any solver.
"""
from __future__ import annotations

from .base import (COMMON_DIAGNOSTICS, Capability, DiagnosticSpec, MemoryEstimate, Reason, Solver, SolverSettings,
                   SteadyState, setting)

__all__ = ["Capability", "COMMON_DIAGNOSTICS", "DiagnosticSpec", "MemoryEstimate", "Reason", "Solver",
           "SolverSettings", "SteadyState", "setting", "available", "get_solver", "make_solver"]


#: The built-in solvers in the order they are listed (third-party ones follow, by name).
BUILTIN_ORDER = ("tf", "rk4gl", "hb", "reference")


def available() -> list[str]:
    """Names of the installed solvers, built-in ones first (imports none of them)."""
    from ..registry import solvers  # noqa: PLC0415

    names = solvers.names()
    return [n for n in BUILTIN_ORDER if n in names] + [n for n in names if n not in BUILTIN_ORDER]


def get_solver(name: str) -> type[Solver]:
    """The solver class registered as ``name``.

    Raises
    ------
    InputError
        Unknown name (the hint lists the installed solvers).
    PluginError
        The solver's plugin failed to import or breaks the contract.
    """
    from ..errors import InputError  # noqa: PLC0415
    from ..registry import solvers  # noqa: PLC0415
    from ..yamlio import did_you_mean  # noqa: PLC0415

    names = available()
    if name not in names:
        sugg = did_you_mean(str(name), names)
        raise InputError(f"unknown method {name!r}", file="command line",
                         hint=f"choose one of {', '.join(names)}" + (f"; did you mean {sugg!r}?" if sugg else ""))
    return solvers.get(name)


def make_solver(name: str, settings: SolverSettings | None = None) -> Solver:
    """An instance of solver ``name`` with ``settings`` (default: its defaults), validated."""
    return get_solver(name)(settings)
