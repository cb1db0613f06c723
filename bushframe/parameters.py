"""Named model parameters: value, unit, bounds and vary flag.

One :class:`Parameters` object is shared by the model file, the solvers, the
fitter and the reports. Values are SI; ``unit`` is the unit the model file
used, kept for reports and for writing fitted model files back.

A parameter may be a table over the peak-to-peak excitation amplitude (model
IV-2's ``A_x(x_a)``): linear in ``x_a`` between table points and held at the
end values outside.
"""
from __future__ import annotations

import copy as _copy
from collections.abc import Iterator, MutableMapping
from dataclasses import dataclass

import numpy as np

__all__ = ["Parameter", "Parameters", "Entry", "amplitude_key"]


def amplitude_key(amplitude_m: float) -> str:
    """Label of a table entry, e.g. ``0.1mm`` for 1e-4 m."""
    return f"{amplitude_m * 1e3:g}mm"


@dataclass
class Parameter:
    """One named parameter.

    Parameters
    ----------
    name : str
        Paper symbol, e.g. ``eta_c``.
    value : float or None
        SI value; None for an amplitude table.
    unit : str, optional
        Unit the model file gave (display only).
    min, max : float, optional
        Bounds in SI, used by the fitter and checked on input.
    vary : bool
        Whether the fitter may change it.
    table_amplitudes, table_values : ndarray, optional
        Peak-to-peak amplitudes [m] and SI values of an amplitude table.
    """

    name: str
    value: float | None
    unit: str | None = None
    min: float | None = None
    max: float | None = None
    vary: bool = False
    description: str = ""
    table_amplitudes: np.ndarray | None = None
    table_values: np.ndarray | None = None

    @property
    def is_table(self) -> bool:
        """Whether the parameter is a table over peak-to-peak amplitude."""
        return self.table_amplitudes is not None

    def evaluate(self, amplitude_m) -> np.ndarray:
        """Value at each peak-to-peak amplitude [m] (broadcast to its shape)."""
        amplitude_m = np.asarray(amplitude_m, dtype=float)
        if self.is_table:
            return np.interp(amplitude_m, self.table_amplitudes, self.table_values)
        return np.full(amplitude_m.shape, float(self.value))

    def values(self) -> np.ndarray:
        """All stored SI values (one, or the table's)."""
        return np.atleast_1d(self.table_values if self.is_table else np.float64(self.value))


@dataclass
class Entry:
    """A single scalar degree of freedom: a parameter or one table entry."""

    key: str  #: ``eta_c`` or ``A_x@0.1mm``
    name: str
    index: int | None  #: table index, None for a scalar
    value: float
    min: float | None
    max: float | None
    vary: bool
    unit: str | None


class Parameters(MutableMapping):
    """Ordered collection of :class:`Parameter` by name."""

    def __init__(self, items: dict[str, Parameter] | None = None):
        self._d: dict[str, Parameter] = dict(items or {})

    # mapping protocol
    def __getitem__(self, name: str) -> Parameter:
        return self._d[name]

    def __setitem__(self, name: str, par: Parameter) -> None:
        self._d[name] = par

    def __delitem__(self, name: str) -> None:
        del self._d[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)

    def copy(self) -> "Parameters":
        """A deep copy (parameters and tables are not shared)."""
        return Parameters({k: _copy.deepcopy(v) for k, v in self._d.items()})

    def evaluate(self, amplitude_m) -> dict[str, np.ndarray]:
        """Every parameter's value at each amplitude [m]: name -> array."""
        return {k: p.evaluate(amplitude_m) for k, p in self._d.items()}

    def as_si(self) -> dict[str, object]:
        """Plain SI values for reports: float, or ``{amplitude_mm: value}`` for tables."""
        out: dict[str, object] = {}
        for k, p in self._d.items():
            if p.is_table:
                out[k] = {amplitude_key(a): float(v) for a, v in zip(p.table_amplitudes, p.table_values)}
            else:
                out[k] = float(p.value)
        return out

    # scalar degrees of freedom (fitter)
    def entries(self) -> list[Entry]:
        """Every scalar degree of freedom, table entries expanded."""
        out = []
        for k, p in self._d.items():
            if p.is_table:
                for i, (a, v) in enumerate(zip(p.table_amplitudes, p.table_values)):
                    out.append(Entry(f"{k}@{amplitude_key(a)}", k, i, float(v), p.min, p.max, p.vary, p.unit))
            else:
                out.append(Entry(k, k, None, float(p.value), p.min, p.max, p.vary, p.unit))
        return out

    def set_entry(self, key: str, value: float) -> None:
        """Set a scalar or table entry by its :class:`Entry` key."""
        name, _, amp = key.partition("@")
        p = self._d[name]
        if amp:
            labels = [amplitude_key(a) for a in p.table_amplitudes]
            if amp not in labels:
                raise KeyError(f"{name} has no table entry {amp}; entries: {', '.join(labels)}")
            vals = p.table_values.copy()
            vals[labels.index(amp)] = value
            p.table_values = vals
        else:
            if p.is_table:  # a scalar replaces the table
                p.table_amplitudes = None
                p.table_values = None
            p.value = float(value)

    def free(self) -> list[str]:
        """Names of the parameters marked ``vary``."""
        return [k for k, p in self._d.items() if p.vary]
