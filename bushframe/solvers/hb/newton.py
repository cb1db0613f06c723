"""Damped Newton iteration of HB on ``(Z, y_j)`` and its linear start (the :class:`_Newton` mixin)."""
from __future__ import annotations

import numpy as np

from .fourier import _synth
from .linalg import _solve_small
from .structure import _Rows, _ev_take


def _floor_scale(a: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Oscillation amplitudes with a per-variable floor (1e-6 of the batch's largest)."""
    top = np.max(a, axis=0, keepdims=True) if a.size else a
    floor = np.where(top > 0, 1e-6 * top,
                     np.maximum(1e-9 * np.max(np.abs(rest), axis=0, keepdims=True, initial=0.0), 1e-12))
    return np.maximum(a, floor)


def _put_signals(out: dict, sig: dict, rows, pos, n: int) -> None:
    """``out[i][name][rows] = sig[i][name][pos]``, creating NaN arrays (n, M) in ``out`` as needed."""
    for i, s in sig.items():
        dst = out.setdefault(i, {})
        for name, v in s.items():
            v = np.asarray(v)
            if name not in dst:
                dst[name] = np.full((n,) + v.shape[1:], np.nan)
            dst[name][rows] = v[pos]


def _error_estimate(step, lam, prev):
    """Error estimate after full Newton steps from the contraction ``theta = step / prev`` (inf where not estimable).

    Linear contraction leaves ``step theta / (1 - theta)``; once ``theta < 0.1``
    the iteration is in Newton's quadratic regime (exact Jacobians), where the
    next step is about ``theta`` times this one relative to the last
    contraction, ``step theta^2 / (1 - theta)``.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        theta = np.where((lam == 1.0) & np.isfinite(prev) & (prev > 0), step / prev, np.inf)
        rate = np.where(theta < 0.1, theta * theta, theta)
        est = np.where(theta < 0.5, step * rate / (1.0 - theta), np.inf)
    return est


class _Newton:
    """Newton steps of :class:`_HB`; needs ``asm``, ``structure``, ``settings`` and the other two mixins."""

    # ---------------------------------------------------------------- Newton
    def step(self, rows: _Rows, ev: dict, H: int, M: int):
        """Newton update (dZ, dY) and a finiteness flag per row.

        The state update solves ``J dZ = -Reff`` (dense LU, or GMRES above
        ``dense_max``); the unknowns follow from the eliminated partials,
        ``dY = -(G_r + G_z dz + G_d dd)`` at every instant. A row whose
        system is not finite gets a non-finite update and ``good`` False.
        """
        structure = self.structure
        R = rows.R
        N = structure.n_s * (2 * H + 1)
        good = np.all(np.isfinite(ev["Reff"].reshape(R, -1)), axis=1)
        if N and "J_system" in ev:
            x, ok = ev["J_system"].solve_finite(-ev["Reff"].reshape(R, N, 1))
            good &= ok
            dZ = x[..., 0].reshape(R, structure.n_s, 2 * H + 1)
        elif N and "J" in ev:
            rhs = -ev["Reff"].reshape(R, N, 1)
            J = ev["J"]
            if not np.all(good):
                J, rhs = J.copy(), rhs.copy()
                J[~good] = np.eye(N)
                rhs[~good] = 0.0
            dZ = _solve_small(J, rhs)[..., 0].reshape(R, structure.n_s, 2 * H + 1)
        elif N:
            good &= (np.all(np.isfinite(ev["hz"]), axis=(1, 2, 3)) & np.all(np.isfinite(ev["hd"]), axis=(1, 2, 3))
                     & np.all(np.isfinite(ev["gp"]), axis=(1, 2)))
            dZ = self.krylov_step(rows, ev, H, M, good)
        else:
            dZ = np.zeros((R, 0, 2 * H + 1))
        if structure.m and "_G" in ev:
            dY = self._unknowns_update(rows, ev["_G"], dZ, H, M)
        elif structure.m:
            Gt = ev["Gt"]                                            # (m, q, R*M)
            corr = Gt[:, 0, :].copy()                                # (m, R*M)
            if structure.n_s:
                dz = _synth(dZ, M).transpose(1, 0, 2).reshape(structure.n_s, -1)
                for l in range(structure.n_s):
                    corr += Gt[:, 1 + l, :] * dz[l]
            if len(structure.fe):
                dd = self.frac_inputs(rows, dZ, H, M, sel=structure.fe, with_x=False).transpose(1, 0, 2).reshape(
                    len(structure.fe), -1)
                for j in range(len(structure.fe)):
                    corr += Gt[:, 1 + structure.n_s + j, :] * dd[j]
            dY = -corr.reshape(structure.m, R, M).transpose(1, 2, 0)
        else:
            dY = np.zeros((R, M, 0))
        good &= np.all(np.isfinite(dZ), axis=(1, 2)) & np.all(np.isfinite(dY), axis=(1, 2))
        return dZ, dY, good

    def _unknowns_update(self, rows: _Rows, G: dict, dZ: np.ndarray, H: int, M: int) -> np.ndarray:
        """``dY = -(G_r + G_z dz + G_d dd)`` (R, M, m) from the sparse eliminated partials ``G``."""
        structure = self.structure
        n_s, m, R = structure.n_s, structure.m, rows.R
        nfe = len(structure.fe)
        coef = dZ if not nfe else np.concatenate(
            [dZ, self.frac_coefficients(rows, dZ, H, sel=structure.fe, with_x=False)], axis=1)
        samples = _synth(coef, M)                                 # (R, n_s + nfe, M): dz, then dd
        cols = {0: 1.0}
        cols.update({1 + j: samples[:, j] for j in range(n_s + nfe)})
        dY = np.zeros((m, R, M))
        for (i, j), v in G.items():
            if j == 0:
                dY[i] -= v
            else:
                dY[i] -= v * cols[j]
        return np.ascontiguousarray(dY.transpose(1, 2, 0))

    def newton(self, rows: _Rows, Z: np.ndarray, Y: np.ndarray, H: int, maxit: int, signals: dict | None = None,
               tol: float | None = None):
        """Damped Newton on ``(Z, y_j)`` for all rows.

        Parameters
        ----------
        rows : _Rows
        Z, Y : ndarray (R, n_s, 2H+1), (R, M, m)
            Start.
        H, maxit : int
            Harmonics and the iteration limit.
        signals : dict, optional
            Filled with the element signals of the converged rows at their
            final instants (element -> name -> (R, M), NaN elsewhere), from
            the evaluation that accepted the last step.
        tol : float, optional
            Tolerance on the estimated error of the unknowns (default
            ``settings.newton_tol``).

        Returns
        -------
        Z, Y : solution arrays
        ok : bool (R,)
        its : int (R,)
        res : float (R,)  scaled residual RMS
        reason : object (R,)
        FT : (R, M) transmitted force at the solution [N] (NaN where not ok)
        pmin : (R,) lowest node pressure [Pa]
        """
        R, M = rows.R, Y.shape[1]
        tol = self.settings.newton_tol if tol is None else float(tol)
        Z, Y = Z.copy(), Y.copy()
        ok = np.zeros(R, dtype=bool)
        its = np.zeros(R, dtype=int)
        res = np.full(R, np.inf)
        reason = np.array([""] * R, dtype=object)
        FT = np.full((R, M), np.nan)
        pmin = np.full(R, np.nan)
        prev = np.full(R, np.inf)
        active = np.arange(R)
        sub = rows
        capture = signals is not None and bool(self.diagnosed)
        self.update_scales(rows, Z, Y)
        ev = self.evaluate(sub, Z, Y, H, jac=True)
        for _ in range(maxit):
            if not len(active):
                break
            Za, Ya = Z[active], Y[active]
            dZ, dY, good = self.step(sub, ev, H, M)
            step, dZ, dY = self._scaled_step(sub, dZ, dY, good)
            phi0 = ev["phi"]
            # trial at the full step: rows that converge there if it is accepted (a tiny step, or an error
            # estimate below tol: both known before the trial) need no Jacobian there
            small = good & ((step * step * 1e3 < tol) | (_error_estimate(step, 1.0, prev[active]) < tol))
            big = np.flatnonzero(good & ~small)
            phi_t, FT_t, pm_t, evj, sig_t = self._trial(sub, Za, Ya, dZ, dY, H, M, small, big, capture)
            acc = good & ((phi_t <= (1.0 - 1e-4) * phi0) | (step < 10 * tol) | (phi_t < 1e-28))
            lam, phi_new = self._step_lengths(sub, Za, Ya, dZ, dY, H, phi0, phi_t, good, acc)
            Z[active] = Za + lam[:, None, None] * dZ
            Y[active] = Ya + lam[:, None, None] * dY
            its[active] += 1
            res[active] = np.sqrt(phi_new)
            est = _error_estimate(step, lam, prev[active])
            prev[active] = np.where(lam == 1.0, step, np.inf)
            done = acc & (small | (est < tol))
            for q in np.flatnonzero(~good):
                reason[active[q]] = "singular or non-finite Newton system"
            fin = np.flatnonzero(done)
            ok[active[fin]] = True
            FT[active[fin]] = FT_t[fin]
            pmin[active[fin]] = pm_t[fin]
            if capture and len(fin):
                _put_signals(signals, sig_t, active[fin], fin, R)
            keep = np.flatnonzero(~done & good)
            if not len(keep):
                active = active[keep]
                break
            # scales grow with states the linear start did not see (internal element states)
            self.update_scales(sub, Z[active], Y[active], into=(rows, active))
            # Jacobian at the new point: reuse the trial evaluation where the full step was taken
            ev, active, sub = self._next_point(rows, Z, Y, H, M, active, keep, big, acc, evj)
        for q in active:
            if not reason[q]:
                reason[q] = f"Newton did not converge in {maxit} iterations (H = {H}, M = {M})"
        return Z, Y, ok, its, res, reason, FT, pmin

    def _scaled_step(self, rows: _Rows, dZ, dY, good):
        """Largest step relative to the variable scales per row (inf where not ``good``) and the masked step."""
        step = np.max(np.abs(dZ) / rows.zscale[:, :, None], axis=(1, 2), initial=0.0)
        if self.structure.m:
            step = np.maximum(step, np.max(np.abs(dY) / rows.yscale[:, None, :], axis=(1, 2)))
        step = np.where(good, step, np.inf)
        dZ = np.where(good[:, None, None], dZ, 0.0)
        dY = np.where(good[:, None, None], dY, 0.0)
        return step, dZ, dY

    def _trial(self, rows: _Rows, Z, Y, dZ, dY, H: int, M: int, small, big, capture: bool = False):
        """Merit, ``F_T`` and lowest pressure at the full step; the evaluation with the Jacobian of rows ``big``.

        Rows ``small`` (about to converge) are evaluated without the
        Jacobian, rows ``big`` with it (returned for reuse at the next
        iterate, None if there are none); the others get an infinite merit.
        With ``capture`` also the element signals there (element -> name -> (n, M)).
        """
        n = rows.R
        phi_t = np.full(n, np.inf)
        FT_t = np.full((n, M), np.nan)
        pm_t = np.full(n, np.nan)
        evj = None
        sig = {} if capture else None
        for sel, jj in ((np.flatnonzero(small), False), (big, True)):
            if not len(sel):
                continue
            sr = rows if len(sel) == n else rows.take(sel)
            e = self.evaluate(sr, Z[sel] + dZ[sel], Y[sel] + dY[sel], H, jac=jj)
            phi_t[sel], FT_t[sel], pm_t[sel] = e["phi"], e["FT"], e["Pmin"]
            if capture:
                _put_signals(sig, self.element_signals(e), sel, slice(None), n)
            if jj:
                evj = e
        return phi_t, FT_t, pm_t, evj, sig

    def _step_lengths(self, rows: _Rows, Z, Y, dZ, dY, H: int, phi0, phi_t, good, acc):
        """Step length and merit per row: 1 where the full step is accepted, backtracking where it is not."""
        lam = np.where(acc, 1.0, 0.0)
        phi_new = np.where(acc, phi_t, phi0)
        back = np.flatnonzero(good & ~acc)
        if len(back):
            lam_b, phi_b = self.backtrack(rows.take(back), Z[back], Y[back], dZ[back], dY[back], H,
                                          phi0[back], phi_t[back])
            lam[back], phi_new[back] = lam_b, phi_b
        return lam, phi_new

    def _next_point(self, rows: _Rows, Z, Y, H: int, M: int, active, keep, big, acc, evj):
        """Evaluation with the Jacobian at the new iterate of the rows kept, the new active rows and their rows.

        Reuses the trial evaluation where every kept row took its full step.
        """
        reuse = np.isin(keep, big) & acc[keep]
        if np.all(reuse):
            pos = np.searchsorted(big, keep)
            ev = _ev_take(evj, pos, M) if len(pos) < len(big) else evj
            active = active[keep]
            sub = rows.take(active)
        else:
            active = active[keep]
            sub = rows.take(active)
            ev = self.evaluate(sub, Z[active], Y[active], H, jac=True)
        return ev, active, sub

    def backtrack(self, rows: _Rows, Z, Y, dZ, dY, H, phi0, phi1, halvings: int = 7):
        """Step length per row by halving until the scaled residual decreases (else the best one tried)."""
        n = rows.R
        lam = np.full(n, 0.5)
        best_lam = np.zeros(n)
        best_phi = phi0.copy()
        one = phi1 < best_phi
        best_phi[one], best_lam[one] = phi1[one], 1.0
        todo = np.arange(n)
        for _ in range(halvings):
            sr = rows.take(todo) if len(todo) < n else rows
            l_ = lam[todo][:, None, None]
            pt = self.evaluate(sr, Z[todo] + l_ * dZ[todo], Y[todo] + l_ * dY[todo], H, jac=False)["phi"]
            better = pt < best_phi[todo]
            best_phi[todo[better]] = pt[better]
            best_lam[todo[better]] = lam[todo][better]
            accept = pt <= (1.0 - 1e-4 * lam[todo]) * phi0[todo]
            todo = todo[~accept]
            if not len(todo):
                break
            lam[todo] *= 0.5
        # no decrease at all: take a small step anyway to leave a stagnation point
        stuck = best_lam == 0.0
        best_lam[stuck] = lam[stuck]
        return best_lam, np.where(stuck, phi0, best_phi)

    @staticmethod
    def update_scales(rows: _Rows, Z: np.ndarray, Y: np.ndarray, into=None) -> None:
        """Raise the variable scales to 1e-3 of the oscillation amplitudes of the iterate.

        Keeps step and residual tests meaningful for variables whose linear
        response is zero (internal element states, symmetric variables).
        """
        H = (Z.shape[-1] - 1) // 2
        za = np.sqrt(np.sum(Z[:, :, 1:] ** 2, axis=2)) if H else np.zeros(Z.shape[:2])
        zs = np.maximum(rows.zscale, 1e-3 * za)
        if Y.size:
            Yt = np.ascontiguousarray(Y.transpose(0, 2, 1))            # instants last: the reductions run 5x faster
            ya = 0.5 * (Yt.max(axis=2) - Yt.min(axis=2))
        else:
            ya = np.zeros((Y.shape[0], Y.shape[2]))
        ys = np.maximum(rows.yscale, 1e-3 * ya)
        grow = zs / rows.zscale
        rows.gscale = rows.gscale * grow
        rows.zscale, rows.yscale = zs, ys
        if into is not None:
            parent, idx = into
            parent.zscale[idx], parent.yscale[idx], parent.gscale[idx] = zs, ys, rows.gscale

    # ---------------------------------------------------------------- start
    def linear_start(self, rows: _Rows, H: int, M: int):
        """Rest plus the linearised first-harmonic response; sets the rows' scales.

        Returns Z (R, n_s, 2H+1) and Y (R, M, m).
        """
        asm, structure = self.asm, self.structure
        R, N1 = rows.R, 2 * H + 1
        s = 1j * rows.omega
        Mt, rhs, _, _ = asm.transfer_matrix(rows.prep, s)
        nmf, nhf = structure.nmf, structure.nhf
        Xc = -0.25j * rows.amp                      # complex amplitude of x at exp(i w t)
        if Mt.shape[1]:
            w = _solve_small(Mt, rhs[..., None])[..., 0]
            w = np.where(np.isfinite(w), w, 0.0) * Xc[:, None]
        else:
            w = np.zeros((R, 0), dtype=complex)
        Uf = w[:, :nmf]
        Pf = np.zeros((R, asm.layout.n_hyd_nodes), dtype=complex)
        Pf[:, 1:] = w[:, nmf:nmf + nhf]
        Qb = w[:, nmf + nhf:]
        zc = np.zeros((R, structure.n_s), dtype=complex)
        zc[:, asm.layout.z_displacement] = Uf
        zc[:, asm.layout.z_ine_flow] = Qb[:, structure.nr:structure.nr + structure.ni]
        kk = structure.nr + structure.ni + np.arange(structure.nc)
        zc[:, asm.layout.z_com_pressure] = Pf[:, asm.layout.branch_a[kk]] - Pf[:, asm.layout.branch_b[kk]]
        yc = np.zeros((R, structure.m), dtype=complex)
        yc[:, asm.layout.y_velocity] = s[:, None] * Uf
        yc[:, asm.layout.y_pressure] = Pf[:, 1:]
        yc[:, asm.layout.y_res_flow] = Qb[:, :structure.nr]
        yc[:, asm.layout.y_com_flow] = Qb[:, structure.nr + structure.ni:]
        Z = np.zeros((R, structure.n_s, N1))
        Z[:, :, 0] = rows.zrest
        Z[:, :, 1] = 2 * zc.real
        Z[:, :, H + 1] = -2 * zc.imag
        th = 2 * np.pi * np.arange(M) / M
        Y = (rows.yrest[:, None, :] + 2 * yc.real[:, None, :] * np.cos(th)[None, :, None]
             - 2 * yc.imag[:, None, :] * np.sin(th)[None, :, None])
        rows.zscale = _floor_scale(2 * np.abs(zc), rows.zrest)
        rows.yscale = _floor_scale(2 * np.abs(yc), rows.yrest)
        rows.gscale = rows.zscale.copy()
        for k in range(structure.nc):
            l, i = asm.layout.z_com_pressure[k], asm.layout.com[k]
            c0 = structure.els[i].element.compliance(rows.prep.eparams[i], rows.zrest[:, l])
            rows.gscale[:, l] = rows.zscale[:, l] * np.abs(c0)
        rows.rscale = None
        return Z, Y
