"""Outcomes of the contract checks: :class:`CheckResult`, :class:`ContractReport`, :class:`ContractError`."""
from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["CheckResult", "ContractError", "ContractReport"]


class ContractError(AssertionError):
    """An element breaks the plugin contract; the message lists every failed check."""


@dataclass
class CheckResult:
    """Outcome of one check.

    Attributes
    ----------
    name : str
        One of :data:`CHECKS`.
    passed : bool
        Whether the check passed (a check that does not apply passes).
    problems : list of str
        What is wrong, one line each (empty when passed).
    notes : list of str
        Informational lines (what was compared, skipped parts).
    """

    name: str
    passed: bool
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass
class ContractReport:
    """All check results for one element class and parameter set.

    Attributes
    ----------
    element : str
        ``type_name`` (or class name) of the element checked.
    results : list of CheckResult
    """

    element: str
    results: list[CheckResult] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        """Whether every check passed."""
        return all(r.passed for r in self.results)

    def failures(self) -> list[CheckResult]:
        """The checks that failed."""
        return [r for r in self.results if not r.passed]

    def __getitem__(self, name: str) -> CheckResult:
        for r in self.results:
            if r.name == name:
                return r
        raise KeyError(name)

    def __str__(self) -> str:
        lines = [f"element contract of {self.element}: "
                 + ("all checks passed" if self.passed else
                    f"{len(self.failures())} check(s) failed")]
        for r in self.results:
            lines.append(f"  [{'ok' if r.passed else 'FAIL'}] {r.name}")
            lines += [f"      - {p}" for p in r.problems]
            lines += [f"        {n}" for n in r.notes]
        return "\n".join(lines)
