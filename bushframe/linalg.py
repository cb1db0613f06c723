"""Small batched linear-algebra helpers shared by the assembler and the solvers."""
from __future__ import annotations

import numpy as np

__all__ = ["lstsq_rows"]


def lstsq_rows(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Row-by-row least squares ``J[b]^+ r[b]`` for batches with a singular matrix.

    Parameters
    ----------
    J : ndarray (B, m, m)
    r : ndarray (B, m)

    Returns
    -------
    ndarray (B, m)
        NaN rows where ``J[b]`` or ``r[b]`` is not finite or the solve fails.
    """
    out = np.full_like(r, np.nan)
    for b in range(J.shape[0]):
        if np.all(np.isfinite(J[b])) and np.all(np.isfinite(r[b])):
            try:
                out[b] = np.linalg.lstsq(J[b], r[b], rcond=None)[0]
            except np.linalg.LinAlgError:
                pass
    return out
