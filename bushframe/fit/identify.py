"""Identifiability handled, not only reported: which parameters to hold, and bound warnings with the fix.

The uncertainty analysis (:func:`~bushframe.fit.result._uncertainty`) finds the
directions of the scaled Jacobian the data determine badly: a relative
singular value below ``rcond`` (non-identifiable) or a standard deviation
along the direction above ``max_sd`` in ``ln x`` (a factor ``e`` for
``max_sd = 1``). :func:`freeze_plan` picks, for each such direction, the
parameter with the largest weight in it and holds it at its current value
(which ties the others of the combination to it); the note says which
combination and why, and how to set it instead (a prior).
"""
from __future__ import annotations

import numpy as np

__all__ = ["freeze_plan", "bound_warnings", "visible_columns", "null_directions"]


def freeze_plan(combos: list, held: set, max_sd: float) -> list[tuple[str, dict]]:
    """``(key, combination)`` to hold: one per weak direction (weakest first), each a key not yet held.

    Parameters
    ----------
    combos : list of dict
        ``non_identifiable`` entries of the uncertainty analysis (``combination``,
        ``kind``, ``relative_singular_value``, ``std_along_direction``).
    held : set of str
        Keys already held.
    max_sd : float
        Largest acceptable standard deviation along a direction [ln units].
    """
    out: list[tuple[str, dict]] = []
    chosen = set(held)
    for c in sorted(combos, key=lambda c: c["relative_singular_value"]):
        sd = c.get("std_along_direction")
        weak = c["kind"] == "non-identifiable" or sd is None or sd > max_sd
        if not weak:
            continue
        cand = [k for k, _ in sorted(c["combination"].items(), key=lambda kv: -abs(kv[1])) if k not in chosen]
        if cand:
            chosen.add(cand[0])
            out.append((cand[0], c))
    return out


def freeze_note(key: str, value: float, unit: str | None, combo: dict) -> str:
    """Why ``key`` is held: the combination, how badly it is determined, and the alternative."""
    sd = combo.get("std_along_direction")
    how = ("cannot determine it at all" if combo["kind"] == "non-identifiable"
           else f"determine it only to a factor {np.exp(sd):.3g}" if sd is not None and sd < 50
           else "hardly determine it")
    terms = combo["text"].split(" is ")[0]
    unit = f" {unit}" if unit and unit != "-" else ""
    return (f"{key} held at {value:.6g}{unit}: the data {how} along {terms} "
            f"(relative singular value {combo['relative_singular_value']:.2e}); the other parameters of that "
            f"combination are tied to it. To set it instead, give a prior (--prior '{key}=VALUE+-SD') or hold "
            f"it at a known value ('vary: false')")


def bound_warnings(params: dict, model, static_used: bool, static_keys: set) -> list[str]:
    """A warning with the fix for every free parameter that stopped on a bound."""
    out = []
    for key, p in params.items():
        if not p.at_bound:
            continue
        name = key.partition("@")[0]
        unit = f" {p.unit}" if p.unit else ""
        bound = p.min if p.at_bound == "min" else p.max
        where = "lower" if p.at_bound == "min" else "higher"
        fix = [f"if the bound is not physical, widen it ('{p.at_bound}:' of {name} in {model.path})",
               f"else hold {key} at a physical value ('vary: false' or leave it out of --vary)",
               f"or give a prior (--prior '{key}=VALUE+-SD')"]
        if not static_used and key in static_keys:
            fix.insert(0, "fit the static stiffness K0 too (a '# K0:' line in the data or --k0; "
                          "it fixes the rubber stiffness)")
        out.append(f"{key} stopped on its {p.at_bound} bound ({bound:.6g}{unit} SI): the data pull it {where}, "
                   f"so another parameter may be standing in for it. Fix: " + "; ".join(fix))
    return out


def visible_columns(J: np.ndarray, rel: float = 1e-9) -> np.ndarray:
    """Columns of ``J`` that are not (numerically) zero: the parameters the residual depends on."""
    norms = np.linalg.norm(J, axis=0)
    top = norms.max() if norms.size else 0.0
    return norms > rel * top if top > 0 else np.zeros(J.shape[1], dtype=bool)


def null_directions(J: np.ndarray, free: np.ndarray, rcond: float) -> list[np.ndarray]:
    """Unit vectors (over all columns) of the directions of ``J[:, free]`` with relative singular value < rcond."""
    idx = np.flatnonzero(free)
    if not idx.size:
        return []
    _, S, Vt = np.linalg.svd(J[:, idx], full_matrices=False)
    smax = S[0] if S.size and S[0] > 0 else 1.0
    out = []
    for i in np.flatnonzero(S / smax < rcond):
        v = np.zeros(J.shape[1])
        v[idx] = Vt[i]
        out.append(v)
    return out
