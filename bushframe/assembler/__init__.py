"""Generic assembly of a network into reduced equations and transfer functions.

Modules: :mod:`~bushframe.assembler.layout` (where every quantity lives, the
:class:`Layout` every solver reads), :mod:`~bushframe.assembler.equations`
(:class:`Assembly`: residual, Jacobian, rest state, state derivatives),
:mod:`~bushframe.assembler.blocks` (block-triangular solve order),
:mod:`~bushframe.assembler.stepper` (fast time-marching stages) and
:mod:`~bushframe.assembler.transfer` (the linearised transfer function).

Formulation (modified nodal analysis, massless mechanical nodes):

* **states** ``z``: the displacement of every free mechanical node, the flow
  of every inertance, the pressure difference of every compliance, and the
  internal states of mechanical elements;
* **algebraic unknowns** ``y`` at each instant: the velocity of every free
  mechanical node, the pressure of every free hydraulic node, the flow of
  every resistance and compliance;
* **equations**: force balance at each free mechanical node (walls are
  massless), continuity at each free hydraulic node, the pressure-drop law of
  each resistance and the pressure constraint ``p_a - p_b = s`` of each
  compliance.

With massless chamber walls and no fluid compliance this reduces the paper's
network to the state ``{y1, y2, q}`` of eq. (24); a node with a compliance keeps
its pressure as a state (model III). The algebraic system is solved by
Newton's method (one step when every element is linear in the unknowns),
batched over all rows ``B`` of a sweep. Fractional derivatives ``D^alpha u``
of the fractional elements are inputs supplied by the solver (Grünwald-Letnikov
in time marching, ``(i k omega)^alpha`` in harmonic balance).

For time marching, :meth:`Assembly.block_plan` orders the algebraic
equations block-triangularly (maximum bipartite matching of the incidence,
then strongly connected components of the matched dependency graph) and
:class:`Stepper` solves them block by block: blocks linear in their own
unknowns take one pass with a precomputed inverse (no Newton iteration; in
every shipped model, including the nonlinear IV models, all blocks are 1 x 1
and linear in their unknown, because the friction and turbulent-track terms
only read unknowns of earlier blocks), only blocks nonlinear in their own
unknowns iterate. :meth:`Assembly.solve` (Newton on the full Jacobian) is
unchanged and gives the same solution to its tolerance.

The same bookkeeping gives the linearised network's transfer function
``K(s) = F_T(s)/X(s)`` at any complex ``s``.
"""
from __future__ import annotations

from .blocks import BlockPlan
from .equations import Assembly, Instant, Prepared, assemble
from .layout import Layout, build_layout
from .stepper import Stepper

__all__ = ["Assembly", "Prepared", "Instant", "Stepper", "BlockPlan", "Layout", "build_layout", "assemble"]
