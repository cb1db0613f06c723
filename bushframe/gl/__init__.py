r"""Grünwald-Letnikov (GL) fractional derivatives and their history sums.

Conventions (``shared/spec/conventions.md``, paper eq. 6-7 and 25):

* GL weights ``w_0 = 1``, ``w_j = w_{j-1} (1 - (a + 1) / j)``, that is
  ``w_j = (-1)^j binom(a, j)``.
* The derivative acts on the deviation from rest ``u[n] = z(t_n) - z_rest``;
  samples before ``t_0`` are zero (the system was at rest for ``t < t_0``).
* ``D^a z(t_n) ~= h^-a sum_{j=0}^{J} w_j u[n - j]`` with ``J = n`` (full
  history) or ``J = min(n, N_j)`` (history truncated to ``N_j`` lags).

History sums for the RK4 solver
-------------------------------
With ``L = N_j`` (or unlimited) define the history sum, without the ``j = 0``
term,

    ``T(m) = sum_{j=1}^{min(m, L)} w_j u[m - j]``,   ``T(0) = 0``.

At RK4 step ``n`` (samples ``u[0..n]`` known) eq. (25a-d) need ``T(n)`` and
``T(n + 1)``::

    stage 1:    D = h^-a (u_stage + T(n))
    stages 2,3: D = h^-a (u_stage + (T(n) + T(n+1)) / 2)
    stage 4:    D = h^-a (u_stage + T(n+1))

A history engine (:class:`DirectHistory`, :class:`FastHistory`) holds
``u[0..n-1]`` for ``B`` independent rows; ``engine.t_current`` is ``T(n)``
and ``engine.push(u[n])`` appends a sample and returns ``T(n + 1)``. One step
of the solver is therefore::

    T_n = engine.t_current        # T(n), engine.n == n
    T_n1 = engine.push(u_n)       # T(n+1), engine.n == n + 1
    ... four stages using T_n, T_n1 ...

:class:`FastHistory` evaluates the far history by block FFT convolutions of
doubling size (the lag/source tiling of Hairer, Lubich & Schlichte, 1985) and
the near history (lags ``1 .. near-1``) by a direct dot product; its results
equal :class:`DirectHistory` to rounding (about ``1e-15`` relative to
``sum_j |w_j u[m-j]|``), truncation included, at ``O(log^2 n)`` amortised
cost per step instead of ``O(n)``.

Both engines allocate on demand: their per-row buffers grow with the samples
actually pushed (capacity doubling from a few thousand samples, dropping the
columns no later push can read), so a batch whose rows leave early costs
memory for the samples pushed, not for ``n_max``. (Allocating ``n_max`` up
front is not free even though ``np.zeros`` pages are mapped lazily: numpy
asks for transparent huge pages on large arrays, and with rows shorter than
2 MiB touching the first columns of every row faults in the whole buffer.)
"""
from __future__ import annotations

from .engines import DEFAULT_MAX_BYTES, DirectHistory, HistoryEngine, HistoryFullError, HistoryMemoryError
from .fast import FastHistory, make_history
from .weights import gl_derivative, gl_periodic_derivative, gl_symbol, gl_weights

__all__ = [
    "gl_weights",
    "gl_derivative",
    "gl_periodic_derivative",
    "gl_symbol",
    "HistoryEngine",
    "DirectHistory",
    "FastHistory",
    "make_history",
    "HistoryMemoryError",
    "HistoryFullError",
    "DEFAULT_MAX_BYTES",
]
