"""Harmonic balance (HB) for the periodic steady state of any assembled network.

Formulation
-----------
The unknowns of a row are the real Fourier coefficients of every **state**
``z_l(t)`` of the :class:`~bushframe.assembler.Assembly`, harmonics
``0..H``, stored as ``[a_0, a_1..a_H, b_1..b_H]`` with
``z(t) = a_0 + sum_k a_k cos(k w t) + b_k sin(k w t)``, together with the
**algebraic unknowns** ``y`` at ``M`` collocation instants ``t_j = j T / M``
of one period (``M >= 2H + 2``). The equations are

* the algebraic equations ``r(z_j, y_j, x_j, xdot_j, d_j) = 0`` of
  :meth:`Assembly.evaluate <bushframe.assembler.Assembly.evaluate>` at every
  instant (``y`` is not band-limited: it carries what the nonlinear laws make
  of the band-limited states),
* the state equations projected on harmonics ``0..H`` by alternating
  frequency-time evaluation (AFT): ``D P[g(z)] - P[h(z, y, d)] = 0`` with
  ``D`` the spectral time derivative (``i k w``) and ``P`` the DFT of the
  ``M`` instants. ``g = z`` and ``h = dz/dt`` for mechanical displacements,
  inertance flows and internal element states; a compliance state uses the
  conservative form ``g = W(dp) = int_rest^dp C``, the volume taken up since
  rest, with ``h = q``, so that the discretisation conserves volume exactly,
* fractional inputs exact per harmonic: ``D^alpha`` of harmonic ``k`` is
  ``(i k w)^alpha`` applied to the deviation from rest (zero mean term);
  excitation ``x(t) = (x_a/2) sin(w t)`` enters exactly,
* one **invariant** per closed incompressible hydraulic region (hydraulic
  nodes joined by resistances and inertances that do not reach ground): the
  region's volume balance ``sum A (u_a - u_b) + sum W``, which time marching
  from rest keeps at its rest value 0 and which the mean state equations
  leave undetermined, replaces one mean state equation of the region.

Newton's method acts on ``(Z, y_j)`` with the exact Jacobian: the element
partials at the instants (``dF/du``, ``dF/dd`` of mechanical elements,
``dF/dv`` of velocity-dependent ones, ``dpressure_drop`` of resistances,
inertance and compliance laws; finite differences for elements that give
only a time law) are eliminated instant by instant
(``dy_j = -r_y^-1 (r + r_z dz_j + r_d dd_j)``, a forward substitution in the
block-triangular order of :meth:`Assembly.block_plan
<bushframe.assembler.Assembly.block_plan>`, dense LU where that fails), and
the state Jacobian ``D P diag(g') E - P diag(h_z) E - P diag(h_d) E Lambda``
is assembled from the DFT of the partials (Toeplitz-plus-Hankel blocks in the
harmonic index; partials constant over the period give scaled identities)
and solved batched by dense LU over all rows; above ``dense_max`` unknowns
it is applied matrix-free inside GMRES, preconditioned by the exact
Jacobian of the lower harmonics. A backtracking line search on a scaled
residual keeps the iteration robust. For networks with a block plan and no
internal element states the equations are evaluated by
:class:`~bushframe.solvers.hb.kernel._Kernel` in an instants-last layout,
with the eliminated partials kept sparse.

Resolution
----------
Two resolutions are adapted per row until ``K`` settles to ``k_tol``
(relative change between consecutive refinements): the harmonic count ``H``
and the number of instants ``M``. A sharp law such as the friction
``mu tanh(sigma v)`` with ``sigma = 1000 s/m`` leaves the states smooth but
makes the DFT quadrature of the element laws converge slowly until the
instants resolve the ``tanh`` width (about ``4 sigma |v|_max`` instants per
period); refining ``M`` at fixed ``H`` costs ``O(M)`` instead of the
``O(H^3)`` of more harmonics. From ``(H0, M0 = samples_per_harmonic * H0)``
the first refinement doubles ``H`` and ``M`` together (``K`` changing by
less than ``k_tol`` resolves both: the common case, two levels per row); a
row whose ``K`` still moves is refined in ``M`` until it settles (or
``M >= 16 H``, where aliasing no longer masks the harmonic check), then in
``H`` (keeping ``M >= samples_per_harmonic * H``), then in ``M`` again
(:mod:`~bushframe.solvers.hb.ladder`). Each finer level starts from the
coarser solution embedded there (about two Newton iterations); the first
level, which a refinement always follows, only needs ``K`` well below
``k_tol`` and uses the Newton tolerance ``min(sqrt(newton_tol), k_tol/100)``.

All rows start from the linearised network's response
(:meth:`Assembly.transfer_matrix <bushframe.assembler.Assembly.transfer_matrix>`)
and are solved together; rows that fail fall back to continuation in
frequency from converged rows of the same amplitude and parameters, with
sub-steps when needed.

Warm starts
-----------
Every converged row hands back its final state (:attr:`SteadyState.state`, an
:class:`HBStart`: the state coefficients ``Z``, the algebraic unknowns ``Y``
at the instants and the ``(H, M)`` they belong to). ``solve_hb(...,
start=state)`` starts those rows' damped Newton iteration from it at the
given ``(H, M)`` instead of from the linear response at ``(H0, M0)``; with
``refine=False`` they stop there (converged iff Newton converges, ``K`` from
that discretisation), which is what finite differences of ``K`` across
nearby parameter sets want: every set on the same discretisation, a few
Newton iterations each. A warm row whose Newton iteration fails restarts
cold (``fallback=True``).

``K = F1 / X1`` is the ratio of the first-harmonic DFT coefficients of
``F_T`` (at the ``M`` instants) and of ``x``; for a linear network it equals
``K(i w)`` of :meth:`Assembly.stiffness <bushframe.assembler.Assembly.stiffness>`.
"""
from __future__ import annotations

from .driver import solve_hb
from .settings import HBSettings, HBStart
from .solver import HarmonicBalanceSolver

__all__ = ["HBSettings", "HBStart", "HarmonicBalanceSolver", "solve_hb"]
