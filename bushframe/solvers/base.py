"""The steady-state solver contract: settings, one result type, reason codes.

A solver is a subclass of :class:`Solver` registered in the entry-point
group ``bushframe.solvers`` (built-in ones exactly like third-party ones).
It declares

* ``name`` (the ``--method`` value and the model file's ``solver: {method: ...}``),
  ``summary`` (one line for ``--help`` and the docs);
* ``Settings``, a :class:`SolverSettings` dataclass whose fields carry their
  admissible ranges (:func:`setting`), so the CLI, the model file and the
  docs validate and describe them the same way;
* ``capabilities`` it supports (:class:`Capability`), ``diagnostics`` it
  reports per row (:class:`DiagnosticSpec`);

and implements :meth:`Solver.solve`, which returns a :class:`SteadyState`
for a batch of rows (parameter sets x amplitudes x frequencies): complex
``K``, ``converged``, a :class:`Reason` code with its message per row,
typed per-row diagnostics, per-row warnings and, where the solver has them,
harmonics, traces, element diagnostics, a warm-start state and
sensitivities ``dK/dtheta``. On Ctrl-C it raises
:class:`~bushframe.errors.SolverInterrupted` carrying the partial
:class:`SteadyState` and the mask of the rows that had finished.

The sweep, the fitter and the study reach solvers only through this
contract (:func:`get_solver`).
"""
from __future__ import annotations

import dataclasses
import enum
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping

import numpy as np

from ..errors import InputError

__all__ = [
    "Reason", "Capability", "DiagnosticSpec", "SolverSettings", "setting", "SteadyState", "MemoryEstimate",
    "Solver", "COMMON_DIAGNOSTICS",
]


class Reason(enum.IntEnum):
    """Why a row has no trustworthy ``K`` (``OK``: it has one).

    The code is machine-readable (run.json ``reason_code``); the per-row
    message says the details (which limit, which value, what to change).
    """

    OK = 0
    #: the iteration limit was reached (Newton iterations, periods of time marching)
    NOT_CONVERGED = 1
    #: the discretisation could not be refined far enough (harmonics, instants)
    NOT_RESOLVED = 2
    #: the state became non-finite
    DIVERGED = 3
    #: a singular or ill-conditioned linear system
    SINGULAR = 4
    #: the time step is far beyond the stability limit of the method
    UNSTABLE_STEP = 5
    #: Ctrl-C arrived before the row finished
    INTERRUPTED = 6
    #: the solver raised an exception for this row (contained by the sweep)
    SOLVER_ERROR = 7
    #: the parameter set is outside the admissible range of an element
    INADMISSIBLE = 8
    #: the row was not asked for
    NOT_EVALUATED = 9
    #: the solver reported a non-finite K as converged
    NON_FINITE = 10


class Capability(str, enum.Enum):
    """What a solver can do beyond ``K`` (declared in :attr:`Solver.capabilities`)."""

    #: K follows the nonlinear element laws (otherwise: the linearisation about rest)
    NONLINEAR = "nonlinear"
    #: |F_k|/|F_1| of the transmitted force (superharmonics)
    HARMONICS = "harmonics"
    #: periodic time traces of every node, element and state on request (settings.traces)
    TRACES = "traces"
    #: element diagnostics from the converged periodic state (Element.diagnose)
    ELEMENT_DIAGNOSTICS = "element_diagnostics"
    #: warm start from a previous solution (``start=``)
    WARM_START = "warm_start"
    #: sensitivities dK/dtheta at the converged solution (``sensitivities=``)
    SENSITIVITIES = "sensitivities"
    #: Ctrl-C keeps the finished rows (raises SolverInterrupted)
    INTERRUPT = "interrupt"


@dataclass(frozen=True)
class DiagnosticSpec:
    """Declaration of one per-row diagnostic of a solver.

    Parameters
    ----------
    name : str
        Key in :attr:`SteadyState.diagnostics` (and in run.json).
    unit : str
        Unit of the value (``"-"`` when dimensionless).
    description : str
        One line for the docs.
    kind : {"f", "i", "b", "c", "O"}
        numpy dtype kind of the values.
    shape : tuple of int
        Trailing shape per row (``()`` for one value per row).
    """

    name: str
    unit: str
    description: str
    kind: str = "f"
    shape: tuple = ()


#: Diagnostics every solver may report under the same names.
COMMON_DIAGNOSTICS = (
    DiagnosticSpec("min_pressure_pa", "Pa", "lowest node pressure over the period (NaN without hydraulic nodes)"),
    DiagnosticSpec("harmonic_ratio_2_5", "-", "|F_k|/|F_1| of the transmitted force, k = 2..5", shape=(4,)),
)


# ---------------------------------------------------------------------------
# settings
# ---------------------------------------------------------------------------

def setting(default, help: str, *, ge=None, gt=None, le=None, lt=None, choices=None, flag: str | None = None,
            optional: bool = False, unit: str = "-"):
    """A field of a :class:`SolverSettings` dataclass with its admissible range.

    Parameters
    ----------
    default
        Default value.
    help : str
        One line for ``--help``, errors and the docs.
    ge, gt, le, lt : float, optional
        Bounds (greater or equal, greater than, ...).
    choices : tuple, optional
        The allowed values.
    flag : str, optional
        The CLI flag that sets it (named in errors), e.g. ``--points-per-period``.
    optional : bool
        Whether None is allowed (then it means "not set").
    unit : str
        Unit of the value.
    """
    meta = {"help": help, "ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices, "flag": flag,
            "optional": optional, "unit": unit}
    return field(default=default, metadata=meta)


@dataclass
class SolverSettings:
    """Base class of solver settings: a dataclass whose fields are declared with :func:`setting`.

    :meth:`validate` checks every field against its declaration and raises
    one :class:`~bushframe.errors.InputError` naming the setting, the value
    and what is allowed.
    """

    @classmethod
    def specs(cls) -> list[tuple[str, Any, dict]]:
        """``(name, default, metadata)`` of every declared field, in declaration order."""
        out = []
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else None
            out.append((f.name, default, dict(f.metadata)))
        return out

    def what(self, name: str) -> str:
        """How a setting is named in messages: its flag (or key) and its help text."""
        meta = self._meta(name)
        label = meta.get("flag") or name
        return f"{label} ({meta['help']})" if meta.get("help") else label

    @classmethod
    def _meta(cls, name: str) -> dict:
        return dict(next(f.metadata for f in dataclasses.fields(cls) if f.name == name))

    def validate(self, origin: str = "command line") -> "SolverSettings":
        """Check every field; return self.

        Raises
        ------
        InputError
            A value of the wrong type or outside its range (``file=origin``).
        """
        for name, default, meta in self.specs():
            if not meta:
                continue
            problem = _check_value(getattr(self, name), default, meta)
            if problem:
                raise InputError(f"{self.what(name)} = {getattr(self, name)!r} {problem[0]}", file=origin,
                                 hint=problem[1])
        return self

    def as_dict(self) -> dict:
        """The settings as plain data (run.json)."""
        return dataclasses.asdict(self)

    def replace(self, **changes) -> "SolverSettings":
        """A copy with some fields changed (not validated)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, values: Mapping, *, origin: str = "command line",
                     locate=None) -> "SolverSettings":
        """Settings from a mapping of field name -> value (model file, CLI), validated.

        ``locate(key, message, hint)`` (optional) places an error in the source file.
        """
        names = [n for n, _, _ in cls.specs()]
        for key in values:
            if key not in names:
                from ..yamlio import did_you_mean  # noqa: PLC0415

                sugg = did_you_mean(str(key), names)
                msg = f"unknown setting {key!r} of {cls.__name__}"
                hint = f"known settings: {', '.join(names)}" + (f"; did you mean {sugg!r}?" if sugg else "")
                raise locate(key, msg, hint) if locate else InputError(msg, file=origin, hint=hint)
        obj = cls(**dict(values))
        try:
            return obj.validate(origin)
        except InputError as exc:
            if locate is None:
                raise
            bad = next((k for k in values if k in exc.message), None)
            raise locate(bad, exc.message, exc.hint) from None


def _range_text(meta: dict, integer: bool) -> str:
    lo = [f"{meta['ge']} <= value"] if meta.get("ge") is not None else (
        [f"{meta['gt']} < value"] if meta.get("gt") is not None else [])
    hi = [f"<= {meta['le']}"] if meta.get("le") is not None else (
        [f"< {meta['lt']}"] if meta.get("lt") is not None else [])
    text = " ".join(lo + hi) if lo else ("value " + " ".join(hi) if hi else "any value")
    return text + (" (an integer)" if integer else "")


def _check_value(v, default, meta: dict) -> tuple[str, str | None] | None:
    """``(problem, hint)`` for a bad value, else None."""
    if v is None:
        return None if meta.get("optional") else ("is not set", None)
    choices = meta.get("choices")
    if choices is not None:
        return None if v in choices else ("is unknown", f"choose {', '.join(map(str, choices))}")
    if isinstance(default, bool) or (default is None and not any(meta.get(k) is not None
                                                                  for k in ("ge", "gt", "le", "lt"))):
        if isinstance(default, bool) and not isinstance(v, (bool, np.bool_)):
            return ("is not true or false", None)
        return None
    integer = isinstance(default, int) and not isinstance(default, bool) or (
        default is None and isinstance(meta.get("ge"), int) and not isinstance(meta.get("ge"), bool))
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(v)) or (integer and float(v) != int(v)):
        return (f"is not {'an integer' if integer else 'a number'}", None)
    bad = ((meta.get("ge") is not None and v < meta["ge"]) or (meta.get("gt") is not None and v <= meta["gt"])
           or (meta.get("le") is not None and v > meta["le"]) or (meta.get("lt") is not None and v >= meta["lt"]))
    return ("is out of range", f"allowed: {_range_text(meta, integer)}") if bad else None


# ---------------------------------------------------------------------------
# the result
# ---------------------------------------------------------------------------

@dataclass
class SteadyState:
    """Per-row outcome of a steady-state solve (rows in batch order); every solver returns it.

    Attributes
    ----------
    method : str
        Name of the solver.
    K : complex ndarray (B,)
        Dynamic stiffness ``F_T1 / X1`` [N/m]; NaN where not converged.
    converged : bool ndarray (B,)
    reason : int ndarray (B,)
        :class:`Reason` code per row (0 where converged).
    message : object ndarray (B,)
        Why a row did not converge, in words ('' where fine).
    diagnostics : dict of str to ndarray
        Per-row values declared by the solver's :attr:`Solver.diagnostics`
        (and :data:`COMMON_DIAGNOSTICS`), leading axis B.
    warnings : object ndarray (B,)
        Per row, a list of warnings (``"kind: details"``) about converged rows
        whose result may be inaccurate (a coarse time step, ...).
    element_diagnostics : dict
        Element name -> :class:`~bushframe.element.ElementDiagnosis` values
        from :meth:`Element.diagnose <bushframe.element.Element.diagnose>`
        (solvers with :attr:`Capability.ELEMENT_DIAGNOSTICS`).
    traces : dict, optional
        Periodic time traces (``t``, ``x``, ``F_T``, ``force[<element>]``,
        ``p[<node>]``, states), each (B, N), when the settings asked for them.
    state : object, optional
        Warm-start state (solver-specific) for :meth:`Solver.solve` (``start=``).
    sensitivities : dict of str to complex ndarray (B,), optional
        ``dK/dtheta`` [N/m per unit of theta] per requested parameter.
    stats : dict
        Batch-level numbers: ``elapsed_s`` and solver statistics (steps, ...).
    settings : SolverSettings, optional
        The settings used.
    """

    method: str
    K: np.ndarray
    converged: np.ndarray
    reason: np.ndarray
    message: np.ndarray
    diagnostics: dict = field(default_factory=dict)
    warnings: np.ndarray | None = None
    element_diagnostics: dict = field(default_factory=dict)
    traces: dict | None = None
    state: Any = None
    sensitivities: dict | None = None
    stats: dict = field(default_factory=dict)
    settings: SolverSettings | None = None

    def __post_init__(self) -> None:
        B = len(self.K)
        self.K = np.asarray(self.K, dtype=complex)
        self.converged = np.asarray(self.converged, dtype=bool)
        self.reason = np.asarray(self.reason, dtype=np.int16)
        message = np.empty(B, dtype=object)
        message[:] = [str(m) if m is not None else "" for m in self.message]
        self.message = message
        if self.warnings is None:
            self.warnings = empty_warnings(B)

    def __len__(self) -> int:
        return len(self.K)

    @classmethod
    def build(cls, method: str, K, converged, message, *, reason=None, **fields) -> "SteadyState":
        """A result from per-row messages; rows without a code get ``NOT_CONVERGED`` if not converged."""
        converged = np.asarray(converged, dtype=bool)
        if reason is None:
            reason = np.where(converged, Reason.OK, Reason.NOT_CONVERGED)
        return cls(method, K, converged, reason, message, **fields)

    def fail(self, rows, code: Reason, message: str | np.ndarray) -> None:
        """Mark ``rows`` (mask or indices) as not converged with a reason (K becomes NaN)."""
        idx = np.arange(len(self))[rows]
        self.K[idx] = np.nan
        self.converged[idx] = False
        self.reason[idx] = int(code)
        msgs = np.broadcast_to(np.asarray(message, dtype=object), idx.shape)
        for i, m in zip(idx, msgs):
            self.message[i] = m

    def warn(self, i: int, text: str) -> None:
        """Add a warning to row ``i``."""
        self.warnings[i].append(text)

    @classmethod
    def concatenate(cls, parts: list) -> "SteadyState":
        """Consecutive results as one (rows in order); diagnostics kept where every part has them.

        Traces and element diagnostics missing in a part are NaN there; ``state``
        is left None (warm-start states are solver-specific: the solver joins
        them); ``stats`` are the first part's.
        """
        first = parts[0]
        keys = [k for k in first.diagnostics if all(k in p.diagnostics for p in parts)]
        diagnostics = {k: np.concatenate([np.asarray(p.diagnostics[k]) for p in parts]) for k in keys}
        warnings = empty_warnings(sum(len(p) for p in parts))
        off = 0
        for p in parts:
            for j in range(len(p)):
                warnings[off + j] = list(p.warnings[j])
            off += len(p)
        element_diagnostics: dict = {}
        names = {(e, k) for p in parts for e, vals in p.element_diagnostics.items() for k in vals}
        for e, k in sorted(names):
            element_diagnostics.setdefault(e, {})[k] = np.concatenate(
                [np.asarray(p.element_diagnostics.get(e, {}).get(k, np.full(len(p), np.nan))) for p in parts])
        return cls(first.method, np.concatenate([p.K for p in parts]),
                   np.concatenate([p.converged for p in parts]), np.concatenate([p.reason for p in parts]),
                   np.concatenate([p.message for p in parts]), diagnostics=diagnostics, warnings=warnings,
                   element_diagnostics=element_diagnostics, traces=_join_traces(parts), stats=dict(first.stats),
                   settings=first.settings)

    def diagnostics_record(self) -> dict:
        """Per-row data for run.json and the sweep: the diagnostics plus ``reason`` (message) and
        ``reason_code``."""
        out = dict(self.diagnostics)
        out["reason"] = self.message.copy()
        out["reason_code"] = self.reason.astype(int)
        for name, values in self.element_diagnostics.items():
            for key, v in values.items():
                out.setdefault(key, {})[name] = np.asarray(v)
        return out


def _join_traces(parts: list) -> dict | None:
    """Traces of consecutive parts as one (NaN rows for parts without them)."""
    with_tr = [p for p in parts if p.traces is not None]
    if not with_tr:
        return None
    traces = {}
    for name, v in with_tr[0].traces.items():
        if isinstance(v, np.ndarray) and v.ndim >= 1:
            traces[name] = np.concatenate([np.asarray(p.traces[name]) if p.traces is not None and name in p.traces
                                           else np.full((len(p),) + v.shape[1:], np.nan) for p in parts])
        else:
            traces[name] = v
    return traces


def empty_warnings(n: int) -> np.ndarray:
    """An object array of ``n`` empty lists."""
    out = np.empty(n, dtype=object)
    for i in range(n):
        out[i] = []
    return out


@dataclass(frozen=True)
class MemoryEstimate:
    """What one row of a batch needs (for chunking and refusing too large sweeps).

    Attributes
    ----------
    row_bytes : float
        Worst-case memory per row of a batch [bytes].
    engine_bytes : float
        Memory per row of one history engine whose total must stay under its
        own ceiling (0 when the solver has none) [bytes].
    detail : str
        What the estimate counts, for the message when a single row does not fit.
    hint : str, optional
        What to change when a single row does not fit.
    """

    row_bytes: float
    engine_bytes: float = 0.0
    detail: str = ""
    hint: str | None = None


# ---------------------------------------------------------------------------
# the solver
# ---------------------------------------------------------------------------

class Solver(ABC):
    """Base class of steady-state solvers (see the module docstring).

    Parameters
    ----------
    settings : SolverSettings, optional
        Validated on construction; default ``Settings()``.
    """

    #: ``--method`` name; must equal the entry-point name.
    name: ClassVar[str] = ""
    #: One line for ``--help`` and the docs.
    summary: ClassVar[str] = ""
    #: The settings dataclass.
    Settings: ClassVar[type[SolverSettings]] = SolverSettings
    #: What the solver supports beyond K.
    capabilities: ClassVar[frozenset] = frozenset()
    #: Per-row diagnostics the solver reports (besides :data:`COMMON_DIAGNOSTICS`).
    diagnostics: ClassVar[tuple[DiagnosticSpec, ...]] = ()
    #: Whether large sweeps gain from worker processes (False for microseconds per row).
    parallel: ClassVar[bool] = True
    #: Rows per chunk when the caller does not say (None: the sweep's default).
    default_chunk_rows: ClassVar[int | None] = None
    #: Version of the solver contract the class was written for.
    contract_version: ClassVar[int] = 1

    def __init__(self, settings: SolverSettings | None = None):
        if settings is None:
            settings = self.Settings()
        if not isinstance(settings, self.Settings):
            raise TypeError(f"solver {self.name!r} takes {self.Settings.__name__}, got {type(settings).__name__}")
        self.settings = settings.validate()

    def supports(self, capability: Capability | str) -> bool:
        """Whether the solver declares ``capability``."""
        return Capability(capability) in self.capabilities

    @classmethod
    def settings_from_model(cls, options: Mapping, origin: str = "command line") -> SolverSettings:
        """Default settings from a model file's ``solver:`` section (``options[<name>]`` mapping)."""
        return cls.Settings.from_mapping(dict(options.get(cls.name) or {}), origin=origin)

    @abstractmethod
    def solve(self, asm, prep, freq_hz, amp_pp_m, *, progress=None, start=None,
              sensitivities=None) -> SteadyState:
        """Periodic steady state and dynamic stiffness of every row.

        Parameters
        ----------
        asm : Assembly
        prep : Prepared
            Batch of ``B`` rows (parameters resolved).
        freq_hz, amp_pp_m : ndarray (B,)
            Excitation frequency [Hz] and peak-to-peak amplitude [m] per row.
        progress : callable, optional
            ``progress(done_rows, total_rows)`` as rows finish.
        start : object, optional
            A warm-start state from a previous :attr:`SteadyState.state`
            (:attr:`Capability.WARM_START`).
        sensitivities : mapping, optional
            Parameter name -> ``{element index: element parameter name}`` of the
            parameters whose ``dK/dtheta`` is wanted (:attr:`Capability.SENSITIVITIES`).

        Returns
        -------
        SteadyState

        Raises
        ------
        SolverInterrupted
            On Ctrl-C (solvers with :attr:`Capability.INTERRUPT`).
        """

    def advise(self, model, amplitudes_m, freqs_hz) -> list[str]:
        """Warnings before a sweep of this grid starts (default: none), e.g. a time step too coarse."""
        return []

    def memory_per_row(self, asm) -> MemoryEstimate:
        """Memory one row needs in a batch (default: small dense linear systems)."""
        lay = asm.layout
        n = len(lay.mech_free) + len(lay.hyd_free) + len(lay.branches) + 1
        return MemoryEstimate(16.0 * (3 * n * n + 4 * n), 0.0, f"solver {self.name}")

    def settings_record(self) -> dict:
        """The settings for run.json / fit.json."""
        return self.settings.as_dict()
