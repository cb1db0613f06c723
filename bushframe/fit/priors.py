"""Explicit priors on free parameters: a regularisation the user sees and changes.

A prior ``NAME=VALUE+-SD`` adds the residual ``(u - u_prior) / sd_u`` to the
fit, in the scaled units ``u`` of the parameter: for a log-scaled parameter
``u = ln x`` and a relative ``SD`` (``10%``) is the standard deviation of
``ln x``; an absolute ``SD`` (``2 N``) is divided by the value. It pulls a
combination the data cannot determine towards ``VALUE`` instead of freezing
it, and the fit report lists every prior with its pull.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["Prior", "parse_prior", "make_priors"]


@dataclass
class Prior:
    """A Gaussian prior on one free entry in its scaled unit.

    Attributes
    ----------
    key : str
        Entry key.
    value : float
        Prior value [SI].
    sd : float
        Standard deviation: relative (``relative=True``) or absolute [SI].
    relative : bool
    index : int
        Position of ``key`` among the fit's free entries (set by :meth:`bind`).
    u_prior, sd_u : float
        The prior in the parameter's scaled unit (set by :meth:`bind`).
    """

    key: str
    value: float
    sd: float
    relative: bool = True
    index: int = -1
    u_prior: float = 0.0
    sd_u: float = 1.0

    def bind(self, scl) -> "Prior":
        """This prior placed in the scaling ``scl`` of a fit (its index and scaled value)."""
        if self.key not in scl.keys:
            raise InputError(f"--prior {self.key}: not a free parameter of this fit", file="command line",
                             hint=f"free parameters: {', '.join(scl.keys)}")
        j = scl.keys.index(self.key)
        sd_abs = self.sd * abs(self.value) if self.relative else self.sd
        if scl.log[j]:
            if self.value <= 0:
                raise InputError(f"--prior {self.key}: the value must be positive", file="command line")
            u_prior = math.log(self.value / scl.x0[j])
            sd_u = self.sd if self.relative else sd_abs / self.value
        else:
            u_prior = (self.value - scl.x0[j]) / scl.scale[j]
            sd_u = sd_abs / scl.scale[j]
        if not sd_u > 0:
            raise InputError(f"--prior {self.key}: the standard deviation must be positive", file="command line")
        return Prior(self.key, self.value, self.sd, self.relative, j, float(u_prior), float(sd_u))

    def residual(self, u) -> float:
        """``(u - u_prior) / sd_u`` at the scaled parameters ``u`` [-]."""
        return (float(u[self.index]) - self.u_prior) / self.sd_u

    def jacobian_row(self, n: int) -> np.ndarray:
        """The residual's derivative in ``u`` (1, n)."""
        row = np.zeros((1, n))
        row[0, self.index] = 1.0 / self.sd_u
        return row

    @property
    def text(self) -> str:
        """``key = value +- sd`` for the report."""
        sd = f"{100 * self.sd:g} %" if self.relative else f"{self.sd:g} (SI)"
        return f"{self.key} = {self.value:.6g} +- {sd}"

    def record(self) -> dict:
        """The prior as plain data (fit.json ``priors``)."""
        return {"key": self.key, "value": self.value, "sd": self.sd, "relative": self.relative, "text": self.text}


def parse_prior(text: str, model) -> Prior:
    """``"k_r=1200 N/mm+-10%"`` (or ``+-0.1``, ``+-50 N/mm``) -> :class:`Prior` [SI].

    Raises
    ------
    InputError
        Not ``NAME=VALUE+-SD``, an unknown parameter, or a value that does not parse.
    """
    from ..units import parse_quantity  # noqa: PLC0415

    hint = "give NAME=VALUE+-SD, e.g. --prior 'k_r=1200 N/mm+-10%' (SD relative with %, else in the unit)"
    name, eq, rest = str(text).partition("=")
    name = name.strip()
    if not eq or "+-" not in rest or not name:
        raise InputError(f"--prior {text!r} is not NAME=VALUE+-SD", file="command line", hint=hint)
    keys = [e.key for e in model.parameters.entries()]
    if name not in keys:
        raise InputError(f"--prior {text!r}: model {model.name!r} has no parameter {name!r}", file="command line",
                         hint=f"known parameters: {', '.join(keys)}")
    unit = model.parameter_unit(name.partition("@")[0])
    vtext, _, sdtext = rest.partition("+-")
    try:
        value = _quantity(vtext, unit, parse_quantity)
        sdtext = sdtext.strip()
        if sdtext.endswith("%"):
            sd, relative = float(sdtext[:-1]) / 100.0, True
        elif any(c.isalpha() for c in sdtext):
            sd, relative = _quantity(sdtext, unit, parse_quantity), False
        else:
            sd, relative = float(sdtext), True
    except (ValueError, InputError) as exc:
        raise InputError(f"--prior {text!r}: {exc}", file="command line", hint=hint) from None
    if not (math.isfinite(value) and math.isfinite(sd) and sd > 0):
        raise InputError(f"--prior {text!r}: the value must be finite and the SD positive", file="command line",
                         hint=hint)
    return Prior(name, value, sd, relative)


def _quantity(text: str, unit, parse_quantity) -> float:
    """A number (SI) or ``"<number> <unit>"`` of the parameter's dimension, in SI."""
    return float(parse_quantity(text.strip(), expected=unit if unit and unit != "-" else None,
                                file="command line"))


def make_priors(priors, model) -> list[Prior]:
    """Priors from :class:`Prior` objects, ``"NAME=VALUE+-SD"`` texts or ``{key: (value, relative sd)}``."""
    if not priors:
        return []
    if isinstance(priors, dict):
        return [Prior(k, float(v[0]), float(v[1]), True) for k, v in priors.items()]
    return [p if isinstance(p, Prior) else parse_prior(p, model) for p in priors]
