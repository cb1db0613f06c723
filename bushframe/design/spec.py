"""The versioned study file of ``bushframe sweep`` (``sweep: 1``), validated with pydantic.

A study file names a model file and says which of its parameters vary and how,
on which grid of amplitudes and frequencies, with which solver::

    sweep: 1                       # study-file format version (required)
    name: tolerance-IV-1
    model: ../../model_defs/IV-1.yaml   # relative to the study file
    parameters:
      k_r:   {tolerance: 10 %}                        # uniform within +-10 % of the model's value
      I_i:   {tolerance: 10 %, distribution: normal}  # +-10 % = +-3 sigma, truncated there
      mu_c:  {min: 2 N, max: 8 N}
      A_x@0.1mm: {tolerance: 5 %}                     # one entry of an amplitude table
    sampling: {method: saltelli, samples: 16, seed: 1}
    amplitudes: [0.1 mm, 2 mm]
    frequencies: {start: 1 Hz, stop: 50 Hz, step: 1 Hz}
    solver: {method: hb, settings: {k_tol: 1.0e-3}}
    merit: {frequencies: [10 Hz], data: ../data/measured_dynamic_stiffness.csv}
    sensitivity: {method: auto}
    execution: {variants_per_task: auto}

Every value with a dimension takes a unit (bare numbers are SI, as in model
files); every error names the file, the line and what is allowed
(:func:`load_study`).
"""
from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..errors import InputError
from ..units import parse_quantity
from ..yamlio import Locator, did_you_mean, load_yaml

__all__ = ["FORMAT_VERSION", "StudyFile", "ParameterSpec", "VariedParameter", "Study", "load_study",
           "SAMPLING_METHODS", "SENSITIVITY_METHODS", "DISTRIBUTIONS"]

#: The study-file format version this bushframe reads.
FORMAT_VERSION = 1

SAMPLING_METHODS = ("grid", "lhs", "sobol", "monte-carlo", "saltelli", "morris")
SENSITIVITY_METHODS = ("auto", "sobol", "morris", "rbd-fast", "none")
DISTRIBUTIONS = ("uniform", "normal", "lognormal")

#: Largest number of variants x grid points a study accepts.
MAX_STUDY_POINTS = 50_000_000

Quantity = float | int | str


class ParameterSpec(BaseModel):
    """How one parameter varies."""

    model_config = ConfigDict(extra="forbid")
    nominal: Quantity | None = Field(None, description="centre of the tolerance (default: the model file's value)")
    tolerance: Quantity | None = Field(None, description="'10 %' of the nominal value, or an absolute '50 N/mm'")
    min: Quantity | None = Field(None, description="lower bound (instead of a tolerance)")
    max: Quantity | None = Field(None, description="upper bound (instead of a tolerance)")
    distribution: Literal["uniform", "normal", "lognormal"] = Field(
        "uniform", description="uniform between the bounds; normal / lognormal truncated at them")
    sigmas: float = Field(3.0, gt=0, le=10, description="normal, lognormal: the bounds are +-sigmas standard "
                                                         "deviations (of ln(value) for lognormal)")
    values: list[Quantity] | None = Field(None, min_length=1, description="grid: these values (instead of levels)")
    levels: int | None = Field(None, ge=1, le=1000, description="grid: levels of this parameter (default: sampling.levels)")


class SamplingModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    method: Literal["grid", "lhs", "sobol", "monte-carlo", "saltelli", "morris"] = Field(
        ..., description="grid (full factorial), lhs (Latin hypercube), sobol (Sobol sequence), monte-carlo, "
                         "saltelli (SALib, for Sobol indices), morris (SALib trajectories, for screening)")
    samples: int | None = Field(None, ge=1, le=10_000_000,
                                description="points (lhs, sobol, monte-carlo), base samples N (saltelli: N (D+2) "
                                            "variants), trajectories (morris: N (D+1) variants)")
    seed: int = Field(0, ge=0, description="seed of the random and scrambled sequences")
    levels: int = Field(3, ge=1, le=1000, description="grid: levels per parameter; morris: grid levels (even)")
    second_order: bool = Field(False, description="saltelli: also second-order indices (N (2D+2) variants)")


class SolverSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    method: str = Field("hb", description="an installed solver (bushframe solvers)")
    settings: dict = Field(default_factory=dict, description="settings of that solver (bushframe solvers --verbose)")


class MeritSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    frequencies: list[Quantity] = Field(default_factory=list,
                                        description="|K| and |K|/K_static at these frequencies (added to the grid)")
    data: str | None = Field(None, description="measured data CSV (relative to the study file): RMS error, eq. 13")
    K0: Quantity | None = Field(None, description="static stiffness of the RMS norm (default: the data set's)")


class SensitivitySpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    method: Literal["auto", "sobol", "morris", "rbd-fast", "none"] = Field(
        "auto", description="auto: sobol for saltelli sampling, morris for morris, rbd-fast for lhs / sobol / "
                            "monte-carlo, none for grid")
    resamples: int = Field(100, ge=10, le=100_000, description="bootstrap resamples of the confidence intervals")
    conf_level: float = Field(0.95, gt=0, lt=1, description="confidence level of the intervals")


class ExecutionSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    variants_per_task: int | Literal["auto"] = Field(
        "auto", description="variants solved in one task (one batched solver call); auto: about 1600 grid rows")
    retries: int = Field(3, ge=0, le=100, description="times a task lost with its worker is recomputed")


class StudyFile(BaseModel):
    """Top level of a study file."""

    model_config = ConfigDict(extra="forbid")
    sweep: Literal[1] = Field(..., description="study-file format version")
    name: str = Field(..., min_length=1, description="study name")
    description: str = Field("", description="free text")
    model: str = Field(..., min_length=1, description="model file, relative to the study file")
    parameters: dict[str, ParameterSpec] = Field(..., min_length=1, description="parameters to vary")
    sampling: SamplingModel
    amplitudes: list[Quantity] = Field(..., min_length=1, description="peak-to-peak amplitudes, e.g. [0.1 mm, 2 mm]")
    frequencies: list[Quantity] | dict[str, Quantity] | str = Field(
        ..., description="a list, {start, stop, step} (stop included) or 'start:stop:step' in Hz")
    solver: SolverSpec = Field(default_factory=SolverSpec)
    merit: MeritSpec = Field(default_factory=MeritSpec)
    sensitivity: SensitivitySpec = Field(default_factory=SensitivitySpec)
    execution: ExecutionSpec = Field(default_factory=ExecutionSpec)


_SECTIONS = {"parameters": ParameterSpec, "sampling": SamplingModel, "solver": SolverSpec, "merit": MeritSpec,
             "sensitivity": SensitivitySpec, "execution": ExecutionSpec}


@dataclass(frozen=True)
class VariedParameter:
    """One varied parameter, resolved to SI.

    Attributes
    ----------
    key : str
        Parameter name, or table entry ``A_x@0.1mm``.
    unit : str
        SI unit of the values.
    nominal, lo, hi : float
        Nominal value and bounds [SI].
    distribution : str
        ``uniform``, ``normal`` or ``lognormal`` (truncated at the bounds).
    sigmas : float
        Standard deviations between the centre and a bound (normal, lognormal).
    values : tuple of float, optional
        Explicit grid values [SI].
    levels : int, optional
        Grid levels of this parameter.
    """

    key: str
    unit: str
    nominal: float
    lo: float
    hi: float
    distribution: str = "uniform"
    sigmas: float = 3.0
    values: tuple | None = None
    levels: int | None = None


@dataclass
class Study:
    """A study file, checked and resolved to SI (from :func:`load_study`).

    Attributes
    ----------
    name, description : str
    path : str
        The study file.
    model_path : str
        The model file (resolved against the study file's folder).
    parameters : list of VariedParameter
    sampling : SamplingModel
    amplitudes_m, frequencies_hz : ndarray
        The grid [m], [Hz] (named merit frequencies included, sorted).
    solver : str
    solver_settings : dict
        Settings of that solver, as given (validated by the solver's Settings).
    merit_frequencies_hz : ndarray
    data_path : str or None
    K0 : float or None
        Static stiffness of the RMS norm [N/m] when the study file gives it.
    sensitivity : SensitivitySpec
    variants_per_task : int or None
        None: chosen from the grid (about 1600 rows per task).
    retries : int
    text_sha256 : str
        Hash of the study file's text.
    """

    name: str
    description: str
    path: str
    model_path: str
    parameters: list
    sampling: SamplingModel
    amplitudes_m: np.ndarray
    frequencies_hz: np.ndarray
    solver: str
    solver_settings: dict
    merit_frequencies_hz: np.ndarray
    data_path: str | None
    K0: float | None
    sensitivity: SensitivitySpec
    variants_per_task: int | None
    retries: int
    text_sha256: str = ""
    locator: Locator | None = field(default=None, repr=False)

    @property
    def keys(self) -> list[str]:
        """Names of the varied parameters, in file order."""
        return [p.key for p in self.parameters]

    def digest(self) -> str:
        """Hash of everything that determines the study's numbers (not its name or description)."""
        rec = {"model": self.model_path, "parameters": [p.__dict__ for p in self.parameters],
               "sampling": self.sampling.model_dump(), "amplitudes": self.amplitudes_m.tolist(),
               "frequencies": self.frequencies_hz.tolist(), "solver": self.solver,
               "settings": self.solver_settings, "vpt": self.variants_per_task}
        return hashlib.sha256(json.dumps(rec, sort_keys=True, default=str).encode()).hexdigest()


def _pydantic_error(exc: ValidationError, loc: Locator) -> InputError:
    err = exc.errors()[0]
    path = tuple(p for p in err["loc"] if not (isinstance(p, str) and (p in ("float", "int", "str", "list[...]",
                                                                             "dict[str,...]", "literal['auto']")
                                                                        or p.startswith(("list[", "dict[")))))
    kind = err["type"]
    allowed = _allowed_keys(path[:-1])
    if kind == "extra_forbidden":
        key = path[-1]
        sugg = did_you_mean(str(key), allowed)
        hint = f"allowed keys here: {', '.join(allowed)}" + (f"; did you mean {sugg!r}?" if sugg else "")
        if path == ("bushframe",):
            hint = "this looks like a model file; a study file starts with 'sweep: 1' and names its model file"
        return loc.error(path, f"unknown key {key!r}", hint, at_key=True)
    if kind == "missing":
        where = path[:-1]
        return loc.error(where, f"missing required key {path[-1]!r}",
                         f"add '{path[-1]}:' here" + ("; a study file starts with 'sweep: 1'"
                                                      if path == ("sweep",) else ""))
    where = ".".join(str(p) for p in path) or "top level"
    val = err.get("input")
    shown = f" (got {val!r})" if not isinstance(val, (dict, list)) else ""
    hint = f"this bushframe reads study-file format version {FORMAT_VERSION}: write 'sweep: 1'" \
        if path == ("sweep",) else "see docs/tutorials/design-study.md for the keys of a study file"
    return loc.error(path, f"{where}: {err['msg']}{shown}", hint)


def _allowed_keys(parent: tuple) -> list[str]:
    """The keys allowed in the mapping at ``parent``."""
    if not parent:
        return list(StudyFile.model_fields)
    if parent[0] == "parameters":
        return list(ParameterSpec.model_fields) if len(parent) == 2 else []
    section = _SECTIONS.get(parent[0])
    return list(section.model_fields) if section is not None and len(parent) == 1 else []


_PERCENT = re.compile(r"\s*([+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)\s*%\s*")


def _quantity(value, loc: Locator, path: tuple, expected: str | None) -> float:
    """A number (SI) or 'number unit' string in SI, of the dimension of ``expected``."""
    line, col = loc.where(path) or (None, None)
    if isinstance(value, bool):
        raise loc.error(path, f"expected a number or a quantity, got {value!r}")
    return parse_quantity(value, expected=expected, file=loc.file, line=line, column=col)


def _tolerance(value, nominal: float, unit: str, loc: Locator, path: tuple) -> float:
    """Half-width of a tolerance [SI]: ``'10 %'`` of the nominal value or an absolute quantity."""
    if isinstance(value, str) and _PERCENT.fullmatch(value):
        pct = float(_PERCENT.fullmatch(value).group(1))
        if not (0 < pct < 100):
            raise loc.error(path, f"tolerance {value!r} must be between 0 and 100 %")
        return abs(nominal) * pct / 100.0
    if not isinstance(value, str) or len(value.split(None, 1)) < 2:
        raise loc.error(path, f"tolerance {value!r} has no unit",
                        f"write '10 %' for a relative tolerance or an absolute one with the unit of the "
                        f"parameter ({unit})")
    tol = _quantity(value, loc, path, unit)
    if not tol > 0:
        raise loc.error(path, f"tolerance {value!r} must be positive")
    return tol


def _resolve_parameter(key: str, spec: ParameterSpec, model, loc: Locator) -> VariedParameter:
    path = ("parameters", key)
    name, _, entry = key.partition("@")
    if name not in model.parameters:
        sugg = did_you_mean(name, list(model.parameters))
        raise loc.error(path, f"model {model.name!r} has no parameter {name!r}",
                        f"its parameters: {', '.join(model.parameters)}" + (f"; did you mean {sugg!r}?" if sugg else ""),
                        at_key=True)
    par = model.parameters[name]
    entries = {e.key: e for e in model.parameters.entries() if e.name == name}
    if par.is_table and not entry:
        raise loc.error(path, f"parameter {name!r} is a table over amplitude; vary its entries",
                        f"its entries: {', '.join(entries)}", at_key=True)
    if key not in entries:
        raise loc.error(path, f"parameter {name!r} has no entry {key!r}",
                        f"its entries: {', '.join(entries)}" if par.is_table else f"vary it as {name!r}", at_key=True)
    unit = model.parameter_unit(name) or "1"
    nominal = entries[key].value if spec.nominal is None else _quantity(spec.nominal, loc, path + ("nominal",), unit)
    values = None
    if spec.values is not None:
        values = tuple(_quantity(v, loc, path + ("values", i), unit) for i, v in enumerate(spec.values))
    if spec.tolerance is not None:
        if spec.min is not None or spec.max is not None:
            raise loc.error(path, "give either a tolerance or min/max, not both")
        tol = _tolerance(spec.tolerance, nominal, unit, loc, path + ("tolerance",))
        if spec.distribution == "lognormal":
            if nominal <= 0:
                raise loc.error(path, "a lognormal distribution needs a positive nominal value")
            factor = 1.0 + tol / abs(nominal)
            lo, hi = nominal / factor, nominal * factor
        else:
            lo, hi = nominal - tol, nominal + tol
    elif spec.min is not None and spec.max is not None:
        lo = _quantity(spec.min, loc, path + ("min",), unit)
        hi = _quantity(spec.max, loc, path + ("max",), unit)
        if spec.nominal is None:
            nominal = math.sqrt(lo * hi) if spec.distribution == "lognormal" and lo > 0 else 0.5 * (lo + hi)
    elif values is not None:
        lo, hi = min(values), max(values)
    else:
        raise loc.error(path, f"parameter {key!r}: say how it varies",
                        "give 'tolerance: 10 %', or 'min:' and 'max:', or (grid) 'values: [...]'")
    if not lo < hi and values is None:
        raise loc.error(path, f"the range of {key!r} is empty: min {lo:g} >= max {hi:g}", "swap or widen them")
    if spec.distribution == "lognormal" and lo <= 0:
        raise loc.error(path, f"a lognormal distribution needs positive bounds, got min {lo:g}")
    for bound, what in ((par.min, "min"), (par.max, "max")):
        if bound is None:
            continue
        bad = lo < bound if what == "min" else hi > bound
        if bad:
            raise loc.error(path, f"the range [{lo:g}, {hi:g}] of {key!r} goes past the {what} {bound:g} that "
                                  f"the model file {model.path} declares", "narrow the range or change the model file")
    return VariedParameter(key, unit, float(nominal), float(lo), float(hi), spec.distribution, float(spec.sigmas),
                           values, spec.levels)


def _frequencies(raw, loc: Locator) -> np.ndarray:
    path = ("frequencies",)
    if isinstance(raw, str):
        parts = raw.split(":")
        try:
            start, stop, step = (float(p) for p in (parts + ["1"])[:3]) if len(parts) in (2, 3) else (None,) * 3
        except ValueError:
            start = None
        if start is None:
            raise loc.error(path, f"frequencies {raw!r}: expected 'start:stop:step' in Hz",
                            "or a list [5 Hz, 10 Hz], or {start: 1 Hz, stop: 50 Hz, step: 1 Hz}")
    elif isinstance(raw, dict):
        unknown = [k for k in raw if k not in ("start", "stop", "step")]
        if unknown or not {"start", "stop"} <= set(raw):
            raise loc.error(path, "frequencies: give start, stop and (optionally) step",
                            "e.g. {start: 1 Hz, stop: 50 Hz, step: 1 Hz}")
        start, stop = (_quantity(raw[k], loc, path + (k,), "Hz") for k in ("start", "stop"))
        step = _quantity(raw.get("step", 1.0), loc, path + ("step",), "Hz")
    else:
        vals = np.array([_quantity(v, loc, path + (i,), "Hz") for i, v in enumerate(raw)])
        start = None
    if start is not None:
        if not (step > 0 and stop >= start):
            raise loc.error(path, f"frequencies: need step > 0 and stop >= start (got {start:g}:{stop:g}:{step:g})")
        n = int(np.floor((stop - start) / step + 1e-9)) + 1
        if n > 100_000:
            raise loc.error(path, f"frequencies: {n:,} frequencies are too many", "use a larger step")
        vals = start + step * np.arange(n)
    if vals.size == 0 or not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        raise loc.error(path, "frequencies must be positive and finite")
    return vals


def _amplitudes(raw: list, loc: Locator) -> np.ndarray:
    vals = np.array([_quantity(v, loc, ("amplitudes", i), "m") for i, v in enumerate(raw)])
    for i, a in enumerate(vals):
        if not (0 < a < 0.05):
            raise loc.error(("amplitudes", i), f"amplitude {raw[i]!r} = {a:g} m is not a bushing amplitude",
                            "peak-to-peak amplitudes with a unit, e.g. [0.1 mm, 2 mm] (bare numbers are metres)")
    if len(np.unique(vals)) != len(vals):
        raise loc.error(("amplitudes",), "an amplitude is listed twice")
    return vals


def _check_solver(spec: SolverSpec, loc: Locator, origin: str) -> None:
    from ..solvers import available, get_solver  # noqa: PLC0415

    if spec.method not in available():
        sugg = did_you_mean(spec.method, available())
        raise loc.error(("solver", "method"), f"unknown solver {spec.method!r}",
                        f"installed solvers: {', '.join(available())}" + (f"; did you mean {sugg!r}?" if sugg else ""))
    get_solver(spec.method).Settings.from_mapping(
        spec.settings, origin=origin,
        locate=lambda k, msg, hint: loc.error(("solver", "settings") + ((k,) if k else ()), msg, hint))


def _check_sampling(s: SamplingModel, n_par: int, loc: Locator) -> None:
    path = ("sampling",)
    if s.method != "grid" and s.samples is None:
        raise loc.error(path, f"sampling method {s.method!r} needs 'samples:'",
                        "e.g. samples: 64 (saltelli: base samples N, N (D+2) variants)")
    if s.method in ("sobol", "saltelli") and s.samples & (s.samples - 1):
        raise loc.error(path + ("samples",), f"samples: {s.samples} is not a power of 2",
                        "Sobol sequences are balanced for powers of 2: use 16, 32, 64, ...")
    if s.method == "morris" and (s.levels < 2 or s.levels % 2):
        raise loc.error(path + ("levels",), f"morris needs an even number of levels >= 2, got {s.levels}",
                        "levels: 4 is the usual choice")
    if s.method == "saltelli" and n_par < 2:
        raise loc.error(path, "Sobol indices need at least two varied parameters")


def load_study(path: str | Path):
    """Read and check a study file; load its model.

    Returns
    -------
    study : Study
    model : Model
        The base model (the study's ``model:``).

    Raises
    ------
    InputError
        With the study file, line and column, the offending value and what is allowed.
    """
    from ..model import load_model  # noqa: PLC0415

    path = Path(path)
    data, loc = load_yaml(str(path))
    try:
        sf = StudyFile.model_validate(data)
    except ValidationError as exc:
        raise _pydantic_error(exc, loc) from None
    text = path.read_text(encoding="utf-8-sig")
    model_path = (path.parent / sf.model).resolve()
    if not model_path.is_file():
        raise loc.error(("model",), f"model file {sf.model!r} not found (looked for {model_path})",
                        "give the model file's path relative to the study file")
    model = load_model(model_path)
    params = [_resolve_parameter(k, spec, model, loc) for k, spec in sf.parameters.items()]
    _check_sampling(sf.sampling, len(params), loc)
    if sf.sampling.method != "grid":
        for p in params:
            if p.values is not None:
                raise loc.error(("parameters", p.key, "values"), "values: applies to grid sampling only",
                                "give min/max or a tolerance for random or quasi-random sampling")
    _check_solver(sf.solver, loc, str(path))
    amps = _amplitudes(sf.amplitudes, loc)
    freqs = _frequencies(sf.frequencies, loc)
    merit_f = np.array([_quantity(v, loc, ("merit", "frequencies", i), "Hz")
                        for i, v in enumerate(sf.merit.frequencies)])
    if merit_f.size and np.any(merit_f <= 0):
        raise loc.error(("merit", "frequencies"), "merit frequencies must be positive")
    grid_f = np.unique(np.concatenate([freqs, merit_f])) if merit_f.size else freqs
    data_path = None
    if sf.merit.data is not None:
        data_path = str((path.parent / sf.merit.data).resolve())
        if not Path(data_path).is_file():
            raise loc.error(("merit", "data"), f"data file {sf.merit.data!r} not found (looked for {data_path})")
    K0 = None if sf.merit.K0 is None else _quantity(sf.merit.K0, loc, ("merit", "K0"), "N/m")
    vpt = None if sf.execution.variants_per_task == "auto" else int(sf.execution.variants_per_task)
    if vpt is not None and vpt < 1:
        raise loc.error(("execution", "variants_per_task"), "variants_per_task must be at least 1")
    study = Study(sf.name, sf.description, str(path), str(model_path), params, sf.sampling, amps, grid_f,
                  sf.solver.method, dict(sf.solver.settings), merit_f, data_path, K0, sf.sensitivity, vpt,
                  sf.execution.retries, hashlib.sha256(text.encode()).hexdigest(), loc)
    _check_sensitivity(study, loc)
    return study, model


def _check_sensitivity(study: Study, loc: Locator) -> None:
    method, sampling = study.sensitivity.method, study.sampling.method
    needs = {"sobol": ("saltelli",), "morris": ("morris",), "rbd-fast": ("lhs", "sobol", "monte-carlo")}
    if method in needs and sampling not in needs[method]:
        raise loc.error(("sensitivity", "method"), f"sensitivity {method!r} cannot use {sampling!r} sampling",
                        f"{method} needs sampling {' or '.join(needs[method])}; or use method: auto")
