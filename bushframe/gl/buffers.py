"""Growable per-row sample buffers of the GL history engines (capacity doubling, dropping dead columns)."""
from __future__ import annotations

import numpy as np

__all__: list = []


def _fmt_bytes(b: float) -> str:
    return f"{b / 2**30:.2f} GiB" if b >= 2**28 else f"{b / 2**20:.1f} MiB"


#: Initial length of the growable per-row buffers of the history engines [samples].
_INITIAL_COLUMNS = 4096


def _compact_rows(a: np.ndarray, mask: np.ndarray, c0: int, c1: int) -> np.ndarray:
    """Move the kept rows of ``a`` to its top, in place, and return the view.

    Only columns ``c0:c1`` are moved (the others are dead or not yet
    written). Working in place avoids touching fresh memory (page faults).
    """
    rows = np.flatnonzero(mask)
    for i, src in enumerate(rows):      # src >= i: never overwrites an unread row
        if src != i:
            a[i, c0:c1] = a[src, c0:c1]
    return a[:rows.size]


def _allocated_rows(a: np.ndarray) -> int:
    """Rows of the memory behind ``a``, which may be a leading-rows view."""
    return (a if a.base is None else a.base).shape[0]


def _keep_rows(a: np.ndarray, mask: np.ndarray, c0: int, c1: int) -> np.ndarray:
    """Rows of ``a`` where ``mask`` is true, columns ``c0:c1`` carried over.

    The rows are compacted in place (:func:`_compact_rows`) unless at most
    half of the allocated rows are kept: then they move to a new, smaller
    buffer (the other columns zero) so that the memory of the rows that left
    is released.
    """
    rows = np.flatnonzero(mask)
    c1 = max(c0, c1)
    if 2 * rows.size > _allocated_rows(a):
        return _compact_rows(a, mask, c0, c1)
    out = np.zeros((rows.size, a.shape[1]))
    out[:, c0:c1] = a[rows, c0:c1]
    return out


def _fit_columns(a: np.ndarray, off: int, lo: int, hi: int, valid_hi: int, limit: int,
                 zero_tail: bool) -> tuple[np.ndarray, int]:
    """Make the columns ``lo .. hi-1`` of a growable per-row buffer addressable.

    Column ``c`` of the (virtual) full-length buffer is stored in
    ``a[:, c - off]``. When ``hi`` lies past the end of ``a``, the columns
    before ``lo`` (no longer needed) are dropped and the data in columns
    ``lo .. valid_hi-1`` moves to the front: in place when ``hi - lo`` is at
    most half the length of ``a``, else into a new zeroed buffer of at least
    twice the length, but never longer than ``limit - lo`` columns (and of
    that length when twice would come within 3/4 of it).

    Parameters
    ----------
    a : ndarray, shape (B, C)
        The buffer.
    off : int
        Column stored in ``a[:, 0]`` [samples].
    lo, hi : int
        Oldest column still needed and one past the newest one to address,
        ``off <= lo < hi <= limit`` [samples].
    valid_hi : int
        One past the last column holding data; later columns are zero
        (``zero_tail``) or are written before they are read [samples].
    limit : int
        Length of the virtual full buffer [samples].
    zero_tail : bool
        Zero the columns behind the moved data when moving in place (for
        buffers that are accumulated into).

    Returns
    -------
    a : ndarray, shape (B, C')
        The buffer, ``a`` itself or a new one.
    off : int
        Column stored in its first column (``lo`` when anything moved) [samples].
    """
    cap = a.shape[1]
    if hi - off <= cap:
        return a, off
    src0 = lo - off
    src1 = max(lo, min(valid_hi, off + cap)) - off
    live = src1 - src0
    if 2 * (hi - lo) <= cap:
        a[:, :live] = a[:, src0:src1]   # overlapping ranges: numpy copies via a buffer
        if zero_tail:
            a[:, live:] = 0.0
        return a, lo
    new_cap = max(2 * cap, 2 * (hi - lo))
    if 4 * new_cap >= 3 * (limit - lo):  # close to the limit: take all, skip a last small step
        new_cap = limit - lo
    out = np.zeros((a.shape[0], new_cap))
    out[:, :live] = a[:, src0:src1]
    return out, lo
