"""Parameter perturbations of a prepared batch, for the solvers' sensitivities ``dK/dtheta``.

A sensitivity request (``Solver.solve(..., sensitivities=...)``) maps each
parameter name to the element parameters it feeds, ``{element index: element
parameter name}`` (a model parameter bound to several elements moves them all
together). :func:`stacked_perturbation` builds ONE :class:`Prepared` holding the
batch once per requested parameter, that parameter moved by a small step in
every row, with the transformer areas and the constant algebraic Jacobian
recomputed, so a solver differentiates its own equations in the parameters
by one batched evaluation per step direction.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

__all__ = ["parameter_values", "sensitivity_steps", "stacked_perturbation", "tile_rows", "check_targets"]

#: Relative step of the parameter differences [-] (absolute in SI where a parameter is 0).
REL_STEP = 1e-6


def check_targets(asm, targets) -> dict[str, dict[int, str]]:
    """The request as ``{name: {element index: element parameter}}``, checked against the network.

    Raises
    ------
    ValueError
        An element index outside the network or an element parameter it does not have.
    """
    els = asm.network.elements
    out: dict[str, dict[int, str]] = {}
    for name, where in dict(targets).items():
        where = {int(i): str(p) for i, p in dict(where).items()}
        for i, p in where.items():
            if not 0 <= i < len(els):
                raise ValueError(f"sensitivity {name!r}: element index {i} outside the network "
                                 f"({len(els)} elements)")
            known = [spec.name for spec in type(els[i].element).parameters]
            if p not in known:
                raise ValueError(f"sensitivity {name!r}: element {els[i].name!r} has no parameter {p!r} "
                                 f"(it has {', '.join(known)})")
        out[str(name)] = where
    return out


def parameter_values(prep, where: dict[int, str]) -> np.ndarray:
    """Value (B,) of a parameter in every row: that of the first element parameter it feeds [SI]."""
    if not where:
        return np.zeros(prep.B)
    i, p = next(iter(where.items()))
    return np.asarray(prep.eparams[i][p], dtype=float) * np.ones(prep.B)


def sensitivity_steps(prep, targets: dict, rel_step: float = REL_STEP) -> np.ndarray:
    """Step (P, B) of every requested parameter in every row: ``rel_step * |theta|`` (``rel_step`` at 0) [SI]."""
    steps = []
    for where in targets.values():
        th = np.abs(parameter_values(prep, where))
        steps.append(rel_step * np.where(th > 0, th, 1.0))
    return np.array(steps).reshape(len(targets), prep.B)


def tile_rows(prep, P: int):
    """The batch repeated ``P`` times (rows ``p * B + b``)."""
    return prep.take(np.tile(np.arange(prep.B), P))


def stacked_perturbation(asm, prep, targets: dict, steps: np.ndarray, sign: float = 1.0, *,
                         signs: tuple | None = None, include_base: bool = False):
    """The batch once per parameter ``p``, that parameter moved by ``sign * steps[p]`` (rows ``p * B + b``).

    Parameters
    ----------
    asm : Assembly
    prep : Prepared
        Batch of ``B`` rows.
    targets : dict
        Name -> ``{element index: element parameter}`` (:func:`check_targets`), ``P`` entries.
    steps : ndarray (P, B)
        Steps [SI].
    sign : float
        Direction (+1 or -1, or a multiple for one-sided formulas).
    signs : tuple of float, optional
        Several directions, one block of ``P * B`` rows each, in this order (instead of ``sign``).
    include_base : bool
        Put the unmoved batch first (``B`` more rows).

    Returns
    -------
    Prepared
        ``(include_base + len(signs)) * P * B`` rows; areas and the constant Jacobian follow the
        moved parameters, the velocity-dependence pattern is the batch's.
    """
    P, B = len(targets), prep.B
    signs = (sign,) if signs is None else tuple(signs)
    n0 = B if include_base else 0
    n = n0 + len(signs) * P * B
    idx = np.concatenate([np.arange(B)] * bool(include_base) + [np.tile(np.arange(B), P * len(signs))])
    big = prep.take(idx)
    eparams = [{k: np.array(v, dtype=float) for k, v in ep.items()} for ep in big.eparams]
    for q, sg in enumerate(signs):
        for p, where in enumerate(targets.values()):
            rows = slice(n0 + (q * P + p) * B, n0 + (q * P + p + 1) * B)
            for i, name in where.items():
                eparams[i][name][rows] += sg * steps[p]
    lay, els = asm.layout, asm.network.elements
    areas = (np.stack([np.asarray(els[i].element.area(eparams[i]), dtype=float) * np.ones(n) for i in lay.tr],
                      axis=1) if lay.tr else np.zeros((n, 0)))
    K0 = asm._constant_jacobian(areas, n)
    return replace(big, eparams=eparams, areas=areas, K0=K0)
