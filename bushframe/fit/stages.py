"""The stages of one fit: the start (staged, multi-start), the polish, the holding of weak combinations.

:class:`FitRun` holds what every stage needs (the model, the free entries and
their scaling, the static term, the priors, the solver and its settings) and
builds the least-squares problem of any subset of the data
(:meth:`FitRun.problem`). The stages:

* :meth:`FitRun.small_signal_start` -- a nonlinear model's transfer function
  (its small-signal limit) fitted to the smallest amplitude, with a
  multi-start of its own (microseconds per evaluation); the parameters the
  linearisation does not see (a turbulent resistance, one of friction level
  and smoothing) keep their start values;
* :meth:`FitRun.best_start` -- short fits from a handful of candidate starts
  on thinned data, the best kept;
* :meth:`FitRun.polish` -- the fit on all points; with a fixed
  discretisation it is re-resolved at the end of each LM run until the cost
  of the resolved solution agrees;
* :meth:`FitRun.hold_weak` -- one parameter of every combination the data
  cannot determine held, the others refitted.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..solvers import Capability
from .evaluator import Evaluator
from .identify import freeze_note, freeze_plan, null_directions, visible_columns
from .problem import _Problem, _table_weights
from .result import _uncertainty
from .starts import StartOutcome, multistart, quasi_random_starts, run_lm, thin

__all__ = ["FitRun"]

#: Points per amplitude of the multi-start's short fits.
_THIN_POINTS = 10
#: Relative cost change between the fixed-discretisation and the re-resolved solution below which a polish stops.
_RESOLVE_RTOL = 1e-3


class FitRun:
    """Context of one fit (see the module docstring).

    Parameters
    ----------
    model : Model
    data : MeasuredData
        The fitted points.
    keys : list of str
        Free entry keys.
    scl : _Scaling
    method : str
    settings : SolverSettings
        Solver settings of the final evaluation.
    iterate_settings : SolverSettings
        Solver settings of the LM iterations.
    K0 : float
        Normalising static stiffness [N/m].
    static : StaticTerm or None
    priors : list of Prior
    opts : FitOptions
    diff_step : float
        Finite-difference step in u (finite-difference Jacobians).
    progress, log : callable or None
    warm_start : bool
    """

    def __init__(self, model, data, keys, scl, method, settings, iterate_settings, K0, static, priors, opts,
                 diff_step, progress=None, log=None, warm_start=True):
        self.model, self.data, self.keys, self.scl = model, data, list(keys), scl
        self.method, self.settings, self.iterate_settings = method, settings, iterate_settings
        self.K0, self.static, self.priors, self.opts = K0, static, list(priors), opts
        self.diff_step, self.progress, self.log = diff_step, progress, log or (lambda msg: None)
        self.warm_start = warm_start
        self.held: dict[str, str] = {}
        self.stages: list[dict] = []
        self.n_model_evals = 0
        self.n_batches = 0
        self.problems: list[_Problem] = []

    # ------------------------------------------------------------------ problems
    def problem(self, data=None, method: str | None = None, settings=None) -> _Problem:
        """The least-squares problem of the points ``data`` (default all) with ``method`` and ``settings``.

        Only problems of all points report to ``progress`` (the stages log their own lines).
        """
        progress = self.progress if data is None else None
        data = self.data if data is None else data
        method = method or self.method
        settings = settings if settings is not None else (self.iterate_settings if method == self.method else None)
        ev = Evaluator(self.model, data.amplitude_pp_m, data.frequency_hz, method, settings)
        jac = "fd" if self.opts.jacobian == "fd" else "solver"
        disc = "fixed" if self.opts.discretisation == "auto" and jac == "solver" else "resolve"
        static = self.static
        if static is not None and len(data) != len(self.data):
            static = static.scaled(len(data) / len(self.data))
        prob = _Problem(ev, self.scl, np.asarray(data.K), self.K0, self.diff_step, progress,
                        warm_start=self.warm_start, jacobian=jac, discretisation=disc, static=static,
                        priors=self.priors)
        amp = np.asarray(data.amplitude_pp_m)
        for j, k in enumerate(self.keys):
            if "@" in k:
                w = _table_weights(self.model, k, amp)
                prob.affected[j] = np.flatnonzero(w > 0)
                prob.weights[j] = w
        prob.held = set(self.held)
        self.problems.append(prob)
        return prob

    def free_mask(self) -> np.ndarray:
        """Entries not held."""
        return np.array([k not in self.held for k in self.keys], dtype=bool)

    def count(self) -> tuple[int, int, float]:
        """Parameter sets evaluated, batched solver calls and solver time of every problem so far."""
        sets = sum(p.ev.n_sets for p in self.problems)
        batches = sum(p.ev.n_batches for p in self.problems)
        return sets, batches, sum(p.ev.solver_time for p in self.problems)

    def _stage(self, name: str, t0: tuple, **info) -> None:
        """Record a finished stage; ``t0`` is :func:`_clock` at its start (wall and CPU seconds)."""
        rec = {"stage": name, "elapsed_s": time.perf_counter() - t0[0], "cpu_s": time.process_time() - t0[1], **info}
        self.stages.append(rec)

    # ------------------------------------------------------------------ starts
    def uses_multistart(self) -> bool:
        """Whether the fit starts with a multi-start (``start``; ``auto``: solvers with sensitivities)."""
        start = self.opts.start
        if start == "multistart":
            return True
        return start == "auto" and self.opts.jacobian != "fd" and _fast(self.method)

    def uses_staged(self) -> bool:
        """Whether a nonlinear model starts from its small-signal (transfer-function) fit."""
        start = self.opts.start
        return start in ("staged", "multistart", "auto") and not self.model.is_linear() and self.method != "tf"

    def small_signal_start(self, u0: np.ndarray) -> np.ndarray:
        """A nonlinear model's transfer function fitted to the smallest amplitude (the staged start)."""
        t0 = _clock()
        a_min = float(np.min(self.data.amplitude_pp_m))
        da = self.data.at_amplitude(a_min)
        prob = self.problem(da, method="tf", settings=None)
        J = prob.jac(u0)
        free = visible_columns(J) & self.free_mask()
        # a combination the linearisation cannot see (mu_c and sigma_c only as mu_c * sigma_c): hold its largest member
        for v in null_directions(J, free, 1e-7):
            j = int(np.argmax(np.abs(v) * free))
            free[j] = False
        invisible = [k for k, f in zip(self.keys, free) if not f and k not in self.held]
        cands = [u0] + quasi_random_starts(u0, prob.lo, prob.hi, self.scl.log, 3, seed=self.opts.seed)
        outs = multistart(prob, cands, ["file"] + [f"qmc{i}" for i in range(1, len(cands))], free, 12)
        best = outs[0]
        opt = run_lm(prob, best.u, free, 40, 1e-10, 1e-10)
        self._stage("small-signal start (tf, smallest amplitude)", t0, amplitude_m=a_min, points=len(da),
                    free=[k for k, f in zip(self.keys, free) if f], held_at_start=invisible,
                    cost=float(opt.cost), starts=len(cands))
        self.log(f"  small-signal start: tf fit at {a_min * 1e3:g} mm (cost {opt.cost:.5g}); "
                 f"kept at their start values (not seen by the linearisation): {', '.join(invisible) or 'none'}")
        return opt.x

    def best_start(self, centre: np.ndarray, labelled: list[tuple[str, np.ndarray]]) -> np.ndarray:
        """Short fits on thinned data from the centre, ``labelled`` candidates and quasi-random starts; the best."""
        t0 = _clock()
        n_starts = self.opts.n_starts or 4
        starts = [("centre", centre)] + [(lab, u) for lab, u in labelled if not np.allclose(u, centre)]
        lo, hi = self.scl.bounds_u()
        qmc = quasi_random_starts(centre, lo, hi, self.scl.log, max(0, n_starts - len(starts)), seed=self.opts.seed)
        starts += [(f"qmc{i + 1}", u) for i, u in enumerate(qmc)]
        data = self.data if self.method == "tf" else thin(self.data, _THIN_POINTS)
        prob = self.problem(data)
        free = self.free_mask()
        J = prob.jac(centre)   # directions these points cannot see at all are held for the short fits
        free &= visible_columns(J)
        for v in null_directions(J, free, 1e-7):
            free[int(np.argmax(np.abs(v) * free))] = False
        outs: list[StartOutcome] = multistart(prob, [u for _, u in starts], [lab for lab, _ in starts],
                                              free, self.opts.short_nfev if self.method != "tf" else 20,
                                              log=lambda m: self.log("  " + m))
        if not outs or not math.isfinite(outs[0].cost):
            return centre
        self._stage("multi-start (short fits" + ("" if self.method == "tf" else ", thinned data") + ")", t0,
                    points=len(data), starts=[{"label": o.label, "cost": o.cost, "evaluations": o.nfev}
                                              for o in outs], best=outs[0].label)
        return outs[0].u

    # ------------------------------------------------------------------ polish
    def polish(self, prob: _Problem, u0: np.ndarray, max_nfev: int, xtol: float, ftol: float, label: str):
        """LM on all points from ``u0``; with a fixed discretisation re-resolved until the cost agrees.

        Returns ``(u, opt, nfev)``; ``prob``'s cache then holds the (resolved) solution.
        """
        t0 = _clock()
        free = self.free_mask()
        nfev0, njev0 = prob.nfev, prob.njev
        u = np.asarray(u0, dtype=float)
        opt = None
        rounds = 3 if prob.fixed else 1
        for k in range(rounds):
            left = max_nfev - (prob.nfev - nfev0)
            if left < 1 and opt is not None:
                break
            opt = run_lm(prob, u, free, max(left, 1), xtol, ftol)
            u = opt.x
            if not prob.fixed:
                break
            cost_fixed = 0.5 * float(prob.fun(u) @ prob.fun(u))
            prob.reset_discretisation()
            r = prob.fun(u)
            cost_res = 0.5 * float(r @ r)
            agree = abs(cost_res - cost_fixed) <= _RESOLVE_RTOL * max(cost_res, 1e-300)
            self.log(f"  {label}: round {k + 1}, cost {cost_fixed:.6g}, re-resolved {cost_res:.6g}")
            if agree:
                break
        if free.any() and opt is None:  # pragma: no cover - defensive
            raise RuntimeError("polish did not run")
        self._stage(label, t0, evaluations=prob.nfev - nfev0, jacobians=prob.njev - njev0,
                    cost=0.5 * float(prob.fun(u) @ prob.fun(u)), message=str(opt.message))
        return u, opt, prob.nfev - nfev0

    # ------------------------------------------------------------------ identifiability
    def hold_once(self, prob: _Problem, u: np.ndarray, rcond: float, only_null: bool = False) -> list[str]:
        """Hold one parameter of every weak combination at ``u`` (only non-identifiable ones with
        ``only_null``); returns the keys newly held, each with its note in :attr:`held`."""
        J = prob.jac(u)
        r = prob.fun(u)
        ok = prob.cache[3]
        at = ["held" if k in self.held else None for k in self.keys]
        _, _, _, combos, _ = _uncertainty(J, r, u, self.scl, at, rcond, prob.row_mask(ok))
        if only_null:
            combos = [c for c in combos if c["kind"] == "non-identifiable"]
        plan = freeze_plan(combos, set(self.held), self.opts.max_sd)
        x = self.scl.to_x(u)
        for key, combo in plan:
            j = self.keys.index(key)
            unit = self.model.parameter_unit(key.partition("@")[0])
            self.held[key] = freeze_note(key, float(x[j]), unit, combo)
            self.log("  " + self.held[key])
        for p in self.problems:
            p.held = set(self.held)
        return [k for k, _ in plan]


def _clock() -> tuple[float, float]:
    """(wall, CPU) seconds now."""
    return time.perf_counter(), time.process_time()


def _fast(method: str) -> bool:
    """Whether ``method`` has sensitivities and warm starts (a multi-start is affordable)."""
    from ..solvers import get_solver  # noqa: PLC0415

    caps = get_solver(method).capabilities
    return Capability.SENSITIVITIES in caps and (method == "tf" or Capability.WARM_START in caps)
