"""Element diagnostics of a converged periodic state (the :meth:`Element.diagnose` hook).

Solvers with :attr:`~bushframe.solvers.base.Capability.ELEMENT_DIAGNOSTICS`
compute the signals of every element that overrides ``diagnose`` at their own
instants of the converged period and hand them to :func:`apply_diagnoses`;
the values land in :attr:`SteadyState.element_diagnostics
<bushframe.solvers.base.SteadyState.element_diagnostics>` and the warnings in
:attr:`SteadyState.warnings <bushframe.solvers.base.SteadyState.warnings>`.
"""
from __future__ import annotations

import numpy as np

from ..element import Element

__all__ = ["diagnosed_elements", "apply_diagnoses"]


def diagnosed_elements(network) -> list[int]:
    """Indices of the network's elements that override :meth:`Element.diagnose`."""
    return [i for i, e in enumerate(network.elements) if type(e.element).diagnose is not Element.diagnose]


def apply_diagnoses(result, network, eparams: list, rows: np.ndarray, signals: dict) -> None:
    """Run ``diagnose`` of each element in ``signals`` and store its output in ``result``.

    Parameters
    ----------
    result : SteadyState
        Filled in place at ``rows``.
    network : Network
    eparams : list of dict
        Per element: parameter arrays of the rows being diagnosed (aligned with ``rows``).
    rows : ndarray of int
        Rows of ``result`` the signals belong to.
    signals : dict of int to dict
        Element index -> signal name -> (len(rows), N) array.
    """
    B = len(result)
    for i, sig in signals.items():
        el = network.elements[i]
        found = el.element.diagnose(eparams[i], sig)
        if found is None:
            continue
        store = result.element_diagnostics.setdefault(el.name, {})
        for key, value in found.values.items():
            if key not in store:
                store[key] = np.full(B, np.nan)
            store[key][rows] = value
        for r, text in zip(rows, found.warnings):
            if text:
                result.warnings[r].append(str(text))
