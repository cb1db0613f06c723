"""How a fit runs: :class:`FitOptions` (its defaults are the fast, global fit; :meth:`FitOptions.legacy`
the fitter as it was before solver sensitivities, kept reachable for benchmarks and comparisons)."""
from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

__all__ = ["FitOptions"]


@dataclass
class FitOptions:
    """Options of :func:`bushframe.fit.fit` beyond the model, data and free parameters.

    Attributes
    ----------
    jacobian : {"auto", "solver", "fd"}
        ``auto``/``solver``: ``dK/dtheta`` from the solver's sensitivities
        (tf, hb; :attr:`~bushframe.solvers.Capability.SENSITIVITIES`),
        finite differences for solvers without them; ``fd``: batched finite
        differences always.
    discretisation : {"auto", "resolve"}
        hb with sensitivities (``auto``): every LM evaluation starts from the
        previous one's states at their harmonics and instants, and the
        solution is re-resolved (full refinement) at the end of each LM run
        until its cost agrees; ``resolve``: every evaluation refined from scratch.
    static : bool or None
        Use the measured static stiffness ``K0`` (data set or ``K0=``) as a
        datum at 0 Hz (``--no-static``: False). None (default): in joint
        fits, whose one parameter set describes every amplitude down to the
        small-signal limit that a static test measures; not in per-amplitude
        fits, whose parameters are effective values at one amplitude.
    static_weight : float, optional
        How many measured points the static stiffness counts as; default the
        points of one amplitude (``len(data) / number of amplitudes``).
    start : {"auto", "file", "staged", "multistart"}
        ``file``: the model file's values. ``staged``: nonlinear models first
        fitted by their transfer function (small-signal limit) on the smallest
        amplitude, from which the joint fit starts. ``multistart``: a handful
        of quasi-random starts (``n_starts``) around the start (the staged one
        for nonlinear models), short fits on thinned data, the best polished.
        ``auto``: ``multistart`` (staged for nonlinear models) where the solver
        has sensitivities, else ``staged`` (nonlinear) or ``file``.
    n_starts : int, optional
        Starts of the multi-start (default 4), counting the
        centre, the file values and ``extra_starts``.
    extra_starts : list of dict, optional
        More candidate starts (entry key -> SI value, e.g. another model's fit).
    short_nfev : int
        Residual evaluations of each short fit of the multi-start.
    seed : int
        Seed of the quasi-random starts (results are reproducible).
    identifiability : {"freeze", "report"}
        ``freeze``: after the fit, hold one parameter of every combination the
        data cannot determine (relative singular value below ``rcond``, or a
        standard deviation along it above ``max_sd``) and refit the others;
        ``report``: only report them.
    max_sd : float
        Largest acceptable standard deviation along a direction in ``ln x`` [-].
    hold_at_start : bool
        Also hold the weakly determined combinations found at the start of
        the polish (default: only those the data cannot determine at all;
        the weak ones after a first LM phase, once the fit has walked along them).
    priors : list, optional
        :class:`~bushframe.fit.priors.Prior` or ``"NAME=VALUE+-SD"`` texts.
    iterate_k_tol : float, optional
        hb with sensitivities: ``k_tol`` of the LM iterations, which start at
        ``iterate_harmonics`` harmonics (K to about 2e-3 on IV-1, four times
        cheaper than the settings' own resolution); the solution is then
        re-solved at the settings' own ``k_tol`` and repolished there when a
        Gauss-Newton step at that resolution would move it by more than 0.1
        standard error. None: iterate at the settings' own.
    iterate_harmonics : int
        hb: harmonics of the first level of the LM iterations.
    final_resolution : bool
        Re-solve (and if needed repolish) the solution at the settings' own
        resolution (False: report the iterations' resolution; cross-validation
        folds, whose prediction is evaluated at the settings' resolution anyway).
    """

    jacobian: str = "auto"
    discretisation: str = "auto"
    static: bool | None = None
    static_weight: float | None = None
    start: str = "auto"
    n_starts: int | None = None
    extra_starts: list = field(default_factory=list)
    short_nfev: int = 6
    seed: int = 0
    identifiability: str = "freeze"
    max_sd: float = 1.0
    hold_at_start: bool = False
    priors: list = field(default_factory=list)
    iterate_k_tol: float | None = 3e-3
    iterate_harmonics: int = 4
    final_resolution: bool = True

    def __post_init__(self):
        checks = {"jacobian": ("auto", "solver", "fd"), "discretisation": ("auto", "resolve"),
                  "start": ("auto", "file", "staged", "multistart"), "identifiability": ("freeze", "report")}
        for name, allowed in checks.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"FitOptions.{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if self.n_starts is not None and self.n_starts < 1:
            raise ValueError(f"FitOptions.n_starts must be at least 1, got {self.n_starts}")
        if self.static_weight is not None and not self.static_weight > 0:
            raise ValueError(f"FitOptions.static_weight must be positive, got {self.static_weight}")

    @classmethod
    def legacy(cls) -> "FitOptions":
        """The fitter before solver sensitivities: finite differences, every evaluation refined from
        scratch, the file's start values, no static datum, identifiability only reported."""
        return cls(jacobian="fd", discretisation="resolve", static=False, start="file", identifiability="report",
                   iterate_k_tol=None)

    def uses_static(self, per_amplitude: bool) -> bool:
        """Whether a fit uses the static datum (``static``, or by default only joint fits)."""
        return (not per_amplitude) if self.static is None else bool(self.static)

    def replace(self, **changes) -> "FitOptions":
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)

    def record(self) -> dict:
        """The options as plain data (fit.json ``settings.options``)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["priors"] = [p if isinstance(p, str) else getattr(p, "text", str(p)) for p in self.priors]
        return out
