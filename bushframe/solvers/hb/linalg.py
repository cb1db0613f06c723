"""Batched linear algebra of HB: block-triangular and small dense solves, GMRES, BLAS threads."""
from __future__ import annotations

import contextlib
import ctypes

import numpy as np


# ---------------------------------------------------------------------------
# BLAS threads
# ---------------------------------------------------------------------------

_BLAS_SETTER: list = []


def _blas_thread_setter():
    """``openblas_set_num_threads_local`` of the OpenBLAS numpy uses, or None (cached)."""
    if not _BLAS_SETTER:
        fun = None
        try:
            with open("/proc/self/maps") as fh:
                paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and "/" in ln})
            for path in paths:
                lib = ctypes.CDLL(path)
                fun = getattr(lib, "openblas_set_num_threads_local", None)
                if fun is not None:
                    fun.restype, fun.argtypes = ctypes.c_int, [ctypes.c_int]
                    break
        except (OSError, AttributeError, IndexError):
            fun = None
        _BLAS_SETTER.append(fun)
    return _BLAS_SETTER[0]


@contextlib.contextmanager
def _blas_threads(n: int | None):
    """Set the calling thread's BLAS threads to n for the block (no-op if unsupported)."""
    fun = _blas_thread_setter() if n else None
    old = None
    if fun is not None:
        try:
            old = fun(int(n))
        except (OSError, ValueError):
            old = None
    try:
        yield
    finally:
        if old is not None:
            fun(old)

# ---------------------------------------------------------------------------
# batched direct solves
# ---------------------------------------------------------------------------

class _TriSolve:
    """Batched solve of the algebraic Jacobian by its block-triangular order.

    Uses :meth:`Assembly.block_plan`: equations are matched to unknowns and
    grouped into levels whose blocks only read unknowns of earlier levels, so
    ``J x = b`` is a forward substitution (divisions for 1 x 1 blocks, small
    dense solves otherwise). Instants with a negligible pivot fall back to a
    dense LU.
    """

    def __init__(self, plan, m: int, pattern: np.ndarray | None = None):
        self.m = m
        self.steps = []
        done: list = []
        for lv in plan.levels:
            for br, bc in lv.blocks:
                br = np.asarray(br, dtype=np.intp)
                bc = np.asarray(bc, dtype=np.intp)
                prev = [c for c in done if pattern is None or np.any(pattern[br, c])]
                prev = np.asarray(prev, dtype=np.intp)
                # flat indices into J.reshape(N, m*m) of the coupling to earlier unknowns
                cpl = (br[:, None] * m + prev[None, :]) if len(prev) else None
                self.steps.append((br, bc, prev, cpl))
            done += [int(c) for c in lv.cols]

    def solve(self, J: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``J^-1 b`` for J (N, m, m), b (N, m, q)."""
        Jt = np.ascontiguousarray(J.transpose(1, 2, 0))          # (m, m, N): instants last
        bt = np.ascontiguousarray(b.transpose(1, 2, 0))          # (m, q, N)
        return self.solve_t(Jt, bt).transpose(2, 0, 1)

    def solve_t(self, Jt: np.ndarray, bt: np.ndarray) -> np.ndarray:
        """``J^-1 b`` in instants-last layout: Jt (m, m, N), bt (m, q, N) -> (m, q, N)."""
        m, q, N = bt.shape
        Xt = np.empty_like(bt)
        bad = np.zeros(N, dtype=bool)
        rowmax = np.max(np.abs(Jt), axis=1)                      # (m, N)
        for br, bc, prev, _ in self.steps:
            if len(bc) == 1:
                r, c = br[0], bc[0]
                rhs = bt[r].copy()
                for c2 in prev:
                    rhs -= Jt[r, c2] * Xt[c2]
                piv = Jt[r, c]
                bad |= np.abs(piv) <= 1e-13 * rowmax[r]
                with np.errstate(divide="ignore", invalid="ignore"):
                    Xt[c] = rhs / piv
            else:
                rhs = bt[br].copy()                               # (nb, q, N)
                for c2 in prev:
                    rhs -= Jt[br, c2][:, None, :] * Xt[c2][None]
                A = Jt[br[:, None], bc[None, :]].transpose(2, 0, 1)   # (N, nb, nb)
                Xt[bc] = _solve_small(A, rhs.transpose(2, 0, 1)).transpose(1, 2, 0)
        if np.any(bad):
            idx = np.flatnonzero(bad)
            Xt[:, :, idx] = _solve_small(Jt[:, :, idx].transpose(2, 0, 1),
                                         bt[:, :, idx].transpose(2, 0, 1)).transpose(1, 2, 0)
        return Xt


class _HarmonicSplit:
    """Which unknowns of the state Newton system are eliminated first, and in what order the rest are solved.

    A state whose rows of the Jacobian hold only ``D``, scaled identities and
    fractional factors (constant rate partials, not a compliance state)
    couples the cosine and sine coefficients of each harmonic ``k >= 1`` to
    those of the same harmonic only. Take such states ``S`` that do not
    couple to one another: their rows at harmonic ``k`` read
    ``A_lk [a, b]_lk + (the other states' a_k, b_k) = rhs`` with one 2 x 2
    block ``A_lk`` per state and harmonic. Eliminating them leaves the Schur
    complement on ``V`` (every coefficient of the other states and the means
    of ``S``), a much smaller dense system (:class:`_SplitJacobian`). The
    states come from the partials
    (:meth:`_Jacobian.state_system <bushframe.solvers.hb.jacobian._Jacobian.state_system>`).

    Parameters
    ----------
    n_s, H : int
        States and harmonics of the system ``(R, n_s (2H+1), n_s (2H+1))``.
    states : sequence of int
        The states ``S`` (one-harmonic rows, no coupling among them).
    """

    def __init__(self, n_s: int, H: int, states):
        N1 = 2 * H + 1
        k = np.arange(1, H + 1)[None, :]
        self.n_s, self.H = n_s, H
        self.states = tuple(int(l) for l in states)
        S = np.asarray(self.states, dtype=np.intp)
        #: the other states, whose rows are kept whole
        self.others = tuple(int(l) for l in np.setdiff1d(np.arange(n_s), S))
        others = np.asarray(self.others, dtype=np.intp)
        #: flat indices (n_S, H) of the cosine and the sine coefficients of the states S
        self.ca, self.cb = S[:, None] * N1 + k, S[:, None] * N1 + H + k
        keep = np.ones(n_s * N1, dtype=bool)
        keep[self.ca.reshape(-1)] = keep[self.cb.reshape(-1)] = False
        #: flat indices of the unknowns V that stay (the columns of the complement, in this order)
        self.v = np.flatnonzero(keep)
        #: flat indices of the equations of the complement, in the order of its rows: every row of the other
        #: states, then the mean rows of S
        self.eq = np.concatenate([(others[:, None] * N1 + np.arange(N1)).reshape(-1), S * N1])
        #: flat indices (2 n_V, H) of the other states' cosine then sine coefficients of harmonic k, and their
        #: positions in v
        self.w = np.concatenate([others[:, None] * N1 + k, others[:, None] * N1 + H + k])
        where = np.full(n_s * N1, -1)
        where[self.v] = np.arange(len(self.v))
        self.w_in_v = where[self.w]


class _SplitJacobian:
    """The state Jacobian of :class:`_HarmonicSplit` ``split`` in split form, and its solve.

    ``JV`` (R, len(split.eq), N): the rows ``split.eq`` whole; ``a``, ``p``,
    ``c``, ``d`` (R, n_S, H): the 2 x 2 blocks ``[[a, p], [c, d]]`` of the
    rows and columns (cosine, sine) of harmonic k of each state of S;
    ``ra``, ``rb`` (R, n_S, 2 n_V, H): the entries of the cosine and the sine
    rows in the columns ``split.w`` (the other states at the same harmonic).
    Every other entry of the rows of S is zero.
    """

    #: largest 1-norm condition number of a 2 x 2 block before a row is solved whole
    MAX_CONDITION = 1e10
    #: largest growth of the Schur complement over the Jacobian's entries before a row is solved whole
    MAX_GROWTH = 1e8

    def __init__(self, split: _HarmonicSplit, JV, a, p, c, d, ra, rb):
        self.split = split
        self.JV, self.a, self.p, self.c, self.d, self.ra, self.rb = JV, a, p, c, d, ra, rb
        self.R = JV.shape[0]

    @classmethod
    def from_dense(cls, split: _HarmonicSplit, J: np.ndarray) -> "_SplitJacobian":
        """The split form of a dense J (R, N, N) whose rows of S have the structure (not checked)."""
        ca, cb, w = split.ca, split.cb, split.w
        return cls(split, J[:, split.eq], J[:, ca, ca], J[:, ca, cb], J[:, cb, ca], J[:, cb, cb],
                   J[:, ca[:, None, :], w[None]], J[:, cb[:, None, :], w[None]])

    def take(self, idx) -> "_SplitJacobian":
        """The rows (batch rows) ``idx``."""
        return _SplitJacobian(self.split, *(x[idx] for x in (self.JV, self.a, self.p, self.c, self.d,
                                                              self.ra, self.rb)))

    def finite(self) -> np.ndarray:
        """Per batch row: whether every entry is finite."""
        return np.all([np.all(np.isfinite(x.reshape(self.R, -1)), axis=1)
                       for x in (self.JV, self.a, self.p, self.c, self.d, self.ra, self.rb)], axis=0)

    def solve_finite(self, b: np.ndarray):
        """``(x, ok)``: :meth:`solve` on the rows whose Jacobian and ``b`` (R, N, q) are finite (``ok``), zero on
        the others (what Newton's step and the sensitivities hand on for rows they then mark as failed)."""
        ok = self.finite() & np.all(np.isfinite(b.reshape(self.R, -1)), axis=1)
        if np.all(ok):
            return self.solve(b), ok
        x = np.zeros(b.shape)
        if np.any(ok):
            x[ok] = self.take(ok).solve(b[ok])
        return x, ok

    def dense(self) -> np.ndarray:
        """The dense Jacobian (R, N, N)."""
        sp = self.split
        ca, cb, w = sp.ca, sp.cb, sp.w
        N = sp.n_s * (2 * sp.H + 1)
        J = np.zeros((self.R, N, N))
        J[:, sp.eq] = self.JV
        J[:, ca, ca], J[:, ca, cb], J[:, cb, ca], J[:, cb, cb] = self.a, self.p, self.c, self.d
        J[:, ca[:, None, :], w[None]] = self.ra
        J[:, cb[:, None, :], w[None]] = self.rb
        return J

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``J^-1 b`` for b (R, N, q) through the Schur complement on ``V``.

        Rows with an ill-conditioned 2 x 2 block or a large growth of the
        complement, and batches with a singular complement, are solved whole
        (:func:`_solve_small` of :meth:`dense`).
        """
        sp = self.split
        ca, cb, v, wv = sp.ca, sp.cb, sp.v, sp.w_in_v
        a, p, c, d, ra, rb, JV = self.a, self.p, self.c, self.d, self.ra, self.rb, self.JV
        with np.errstate(divide="ignore", invalid="ignore"):
            det = a * d - p * c
            cond = (np.maximum(np.abs(a) + np.abs(c), np.abs(p) + np.abs(d))
                    * np.maximum(np.abs(d) + np.abs(c), np.abs(p) + np.abs(a)) / np.abs(det))
            ia, ib, ic, id_ = d / det, -p / det, -c / det, a / det                  # (R, n_S, H)
        xa_w, xb_w = ia[:, :, None] * ra + ib[:, :, None] * rb, ic[:, :, None] * ra + id_[:, :, None] * rb
        ba, bb = b[:, ca], b[:, cb]                                            # (R, n_S, H, q)
        xa_b, xb_b = ia[..., None] * ba + ib[..., None] * bb, ic[..., None] * ba + id_[..., None] * bb
        va, vb = JV[:, :, ca], JV[:, :, cb]                                    # (R, n_v, n_S, H)
        schur = JV[:, :, v]
        top = np.max([_largest(x) for x in (a, p, c, d, ra, rb, JV)], axis=0)
        schur[:, :, wv] -= np.einsum("rvlh,rlwh->rvwh", va, xa_w) + np.einsum("rvlh,rlwh->rvwh", vb, xb_w)
        rv = b[:, sp.eq] - np.einsum("rvlh,rlhq->rvq", va, xa_b) - np.einsum("rvlh,rlhq->rvq", vb, xb_b)
        whole = ~((np.max(cond, axis=(1, 2)) <= self.MAX_CONDITION) & (_largest(schur) <= self.MAX_GROWTH * top))
        if np.any(whole):
            schur[whole] = np.eye(len(v))
        try:
            xv = np.linalg.solve(schur, rv)
        except np.linalg.LinAlgError:
            return _solve_small(self.dense(), b)
        x = np.empty(b.shape)
        x[:, v] = xv
        xw = xv[:, wv]                                                          # (R, 2 n_V, H, q)
        x[:, ca] = xa_b - np.einsum("rlwh,rwhq->rlhq", xa_w, xw)
        x[:, cb] = xb_b - np.einsum("rlwh,rwhq->rlhq", xb_w, xw)
        bad = np.flatnonzero(whole)
        if len(bad):
            x[bad] = _solve_small(self.take(bad).dense(), b[bad])
        return x


def _largest(x: np.ndarray) -> np.ndarray:
    """``max |x|`` over all but the first axis, without the temporary of ``abs`` (NaN where x has one)."""
    axes = tuple(range(1, x.ndim))
    return np.maximum(np.max(x, axis=axes), -np.min(x, axis=axes))


def _solve_small(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``A^-1 b``; rows with a singular A get a least-squares answer (NaN if hopeless)."""
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        out = np.empty(np.broadcast_shapes(A.shape[:-2], b.shape[:-2]) + b.shape[-2:])
        for i in range(A.shape[0]):
            try:
                out[i] = np.linalg.solve(A[i], b[i])
            except np.linalg.LinAlgError:
                out[i] = np.linalg.lstsq(A[i], b[i], rcond=None)[0]
        return out

# ---------------------------------------------------------------------------
# matrix-free iterative solve
# ---------------------------------------------------------------------------

def _gmres(A, Minv, b: np.ndarray, tol: float, restart: int, max_restarts: int):
    """Right-preconditioned restarted GMRES for a batch of systems ``A x = b`` (b: (R, N)).

    ``A`` and ``Minv`` act on (R, N) arrays row by row. Returns ``x`` and a
    per-row flag of ``|b - A x| <= tol |b|``.
    """
    R, N = b.shape
    x = np.zeros_like(b)
    bn = np.linalg.norm(b, axis=1)
    bn = np.where(bn > 0, bn, 1.0)
    conv = np.zeros(R, dtype=bool)
    for _ in range(max_restarts):
        r = b - A(x)
        beta = np.linalg.norm(r, axis=1)
        conv = beta <= tol * bn
        if np.all(conv):
            break
        V = np.zeros((restart + 1, R, N))
        W = np.zeros((restart, R, N))
        Hh = np.zeros((R, restart + 1, restart))
        cs = np.zeros((R, restart))
        sn = np.zeros((R, restart))
        g = np.zeros((R, restart + 1))
        g[:, 0] = beta
        V[0] = r / np.where(beta > 0, beta, 1.0)[:, None]
        n = 0
        for j in range(restart):
            W[j] = Minv(V[j])
            w = A(W[j])
            for i in range(j + 1):
                hij = np.einsum("rn,rn->r", w, V[i])
                Hh[:, i, j] = hij
                w -= hij[:, None] * V[i]
            hn = np.linalg.norm(w, axis=1)
            Hh[:, j + 1, j] = hn
            V[j + 1] = w / np.where(hn > 0, hn, 1.0)[:, None]
            for i in range(j):
                t = cs[:, i] * Hh[:, i, j] + sn[:, i] * Hh[:, i + 1, j]
                Hh[:, i + 1, j] = -sn[:, i] * Hh[:, i, j] + cs[:, i] * Hh[:, i + 1, j]
                Hh[:, i, j] = t
            den = np.hypot(Hh[:, j, j], Hh[:, j + 1, j])
            ok = den > 0
            cs[:, j] = np.where(ok, Hh[:, j, j] / np.where(ok, den, 1.0), 1.0)
            sn[:, j] = np.where(ok, Hh[:, j + 1, j] / np.where(ok, den, 1.0), 0.0)
            Hh[:, j, j] = np.where(ok, den, Hh[:, j, j])
            Hh[:, j + 1, j] = 0.0
            g[:, j + 1] = -sn[:, j] * g[:, j]
            g[:, j] = cs[:, j] * g[:, j]
            n = j + 1
            if np.all((np.abs(g[:, j + 1]) <= tol * bn) | conv):
                break
        # y from the triangular system, then x += W y
        y = np.zeros((R, n))
        for i in range(n - 1, -1, -1):
            acc = g[:, i] - np.einsum("rk,rk->r", Hh[:, i, i + 1:n], y[:, i + 1:n])
            d = Hh[:, i, i]
            y[:, i] = np.where(d != 0, acc / np.where(d != 0, d, 1.0), 0.0)
        y = np.where(conv[:, None], 0.0, y)
        x += np.einsum("krn,rk->rn", W[:n], y)
    r = b - A(x)
    conv = np.linalg.norm(r, axis=1) <= tol * bn
    return x, conv
