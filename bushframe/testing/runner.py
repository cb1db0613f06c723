"""Running the checks: :func:`check_element` and the pytest mixin :class:`ElementContractTests`."""
from __future__ import annotations

from typing import ClassVar, Iterable, Mapping

from ..element import Element, ParamSpec
from .checks_metadata import _check_metadata
from .checks_numeric import _check_linearity, _check_partials, _check_vectorisation
from .hooks import _check_hooks
from .context import CHECKS, DEFAULT_FREQUENCIES_HZ, _Ctx
from .report import CheckResult, ContractError, ContractReport
from .time_frequency import _check_time_vs_frequency

__all__ = ["check_element", "ElementContractTests"]


_RUNNERS = {"metadata": _check_metadata, "vectorisation": _check_vectorisation,
            "partials": _check_partials, "linearity": _check_linearity,
            "time_vs_frequency": _check_time_vs_frequency, "hooks": _check_hooks}


def check_element(cls: type[Element], params: Mapping[str, float], *,
                  checks: Iterable[str] = CHECKS,
                  frequencies_hz: Iterable[float] = DEFAULT_FREQUENCIES_HZ,
                  amplitude: float | None = None, rtol: float = 1e-3,
                  steps_per_period: int = 256, max_periods: int = 60,
                  raise_on_failure: bool = True) -> ContractReport:
    """Run the contract checks on an element class.

    Parameters
    ----------
    cls : type
        The element class (a subclass of one of the role classes of
        :mod:`bushframe.element`).
    params : mapping of str to float
        Parameter values in SI, a physically meaningful set (for example
        the baseline values of the model the element is meant for).
        Parameters with a default may be omitted.
    checks : iterable of str
        Which of :data:`CHECKS` to run (default: all). ``metadata`` always
        runs first; the others are skipped when it fails.
    frequencies_hz : iterable of float
        Frequencies of the time-vs-frequency check [Hz].
    amplitude : float, optional
        Largest drive amplitude ``eps`` in SI (default
        :data:`DEFAULT_AMPLITUDE` of the element's role); nonlinear elements
        are also tried at ``eps/10, eps/100, ...``.
    rtol : float
        Relative tolerance between the time law's first-harmonic ratio and
        the impedance.
    steps_per_period : int
        RK4 steps per period for elements with internal states.
    max_periods : int
        Periods integrated at most to reach the periodic steady state.
    raise_on_failure : bool
        Raise :class:`ContractError` when a check fails (default); otherwise
        just return the report.

    Returns
    -------
    ContractReport
        One :class:`CheckResult` per check that ran.

    Raises
    ------
    ContractError
        A check failed (with ``raise_on_failure``); the message is the
        whole report.
    ValueError
        An unknown check name.
    """
    checks = list(checks)
    bad = [c for c in checks if c not in _RUNNERS]
    if bad:
        raise ValueError(f"unknown check(s) {bad}; choose from {', '.join(CHECKS)}")
    ctx = _Ctx(cls, params, frequencies_hz, amplitude, rtol, steps_per_period, max_periods)
    label = getattr(cls, "type_name", "") or getattr(cls, "__name__", repr(cls))
    report = ContractReport(f"{label} ({getattr(cls, '__module__', '?')}.{getattr(cls, '__qualname__', '?')})")
    specs = getattr(cls, "parameters", ()) or ()
    ctx.full = {s.name: float(s.default) for s in specs if isinstance(s, ParamSpec) and s.default is not None}
    ctx.full.update({k: float(v) for k, v in params.items()})
    try:
        ctx.el = cls("contract_test")
    except Exception as exc:  # noqa: BLE001
        report.results.append(CheckResult("metadata", False,
                                          [f"cls('name') raised {type(exc).__name__}: {exc}"]))
        return _finish(report, raise_on_failure)
    _run_checks(ctx, checks, report)
    return _finish(report, raise_on_failure)


def _run_checks(ctx: _Ctx, checks: list[str], report: ContractReport) -> None:
    """Append the result of every check to ``report``: metadata first, the others only when it passed."""
    meta = _check_metadata(ctx)
    report.results.append(meta)
    for name in CHECKS[1:]:
        if name not in checks:
            continue
        if not meta.passed:
            report.results.append(CheckResult(name, True, [], ["skipped: metadata check failed"]))
            continue
        try:
            report.results.append(_RUNNERS[name](ctx))
        except Exception as exc:  # noqa: BLE001 - a crash in plugin code is a failed check
            report.results.append(CheckResult(name, False, [f"the check crashed: {type(exc).__name__}: {exc}"]))
    if "metadata" not in checks and meta.passed:
        report.results.remove(meta)


def _finish(report: ContractReport, raise_on_failure: bool) -> ContractReport:
    if raise_on_failure and not report.passed:
        raise ContractError(str(report))
    return report


class ElementContractTests:
    """Pytest mixin: one test per contract check.

    Subclass it in a module pytest collects, with a name starting with
    ``Test``, and set at least ``element`` and ``params``::

        class TestDahlFriction(ElementContractTests):
            element = DahlFriction
            params = {"sigma0": 1e5, "F_c": 4.0}

    Optional class attributes: ``frequencies_hz``, ``amplitude``, ``rtol``
    (see :func:`check_element`).
    """

    #: The element class under test.
    element: ClassVar[type[Element] | None] = None
    #: Parameter values in SI.
    params: ClassVar[dict[str, float]] = {}
    #: Frequencies of the time-vs-frequency check [Hz].
    frequencies_hz: ClassVar[tuple[float, ...]] = DEFAULT_FREQUENCIES_HZ
    #: Largest drive amplitude in SI (None: role default).
    amplitude: ClassVar[float | None] = None
    #: Relative tolerance of the time-vs-frequency check.
    rtol: ClassVar[float] = 1e-3

    def _contract(self, check: str) -> None:
        if self.element is None:
            raise ContractError(f"{type(self).__name__}: set the class attribute 'element'")
        check_element(self.element, self.params, checks=("metadata", check) if check != "metadata"
                      else ("metadata",), frequencies_hz=self.frequencies_hz,
                      amplitude=self.amplitude, rtol=self.rtol)

    def test_metadata(self) -> None:
        """Role, version, names, units, bounds, ports, states, test parameters."""
        self._contract("metadata")

    def test_vectorisation(self) -> None:
        """Batched arrays in, batched arrays out, row by row."""
        self._contract("vectorisation")

    def test_partials(self) -> None:
        """Hand-written derivatives against finite differences."""
        self._contract("partials")

    def test_linearity(self) -> None:
        """``linear = True`` really means linear."""
        self._contract("linearity")

    def test_time_vs_frequency(self) -> None:
        """The time law's small-signal first harmonic equals the impedance."""
        self._contract("time_vs_frequency")

    def test_hooks(self) -> None:
        """The optional hooks: ``group_key``, ``uses_velocity``, ``diagnose``."""
        self._contract("hooks")
