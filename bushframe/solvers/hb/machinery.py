"""The harmonic-balance machinery of one assembly, :class:`_HB`: the residual, Jacobian and Newton mixins together."""
from __future__ import annotations

from ...assembler import Assembly, Prepared
from ..diagnostics import diagnosed_elements
from .jacobian import _Jacobian
from .kernel import _Kernel
from .linalg import _TriSolve
from .newton import _Newton
from .residual import _Residual
from .settings import HBSettings
from .structure import _Structure


class _HB(_Residual, _Jacobian, _Newton):
    """Harmonic-balance machinery for one assembly (see :mod:`bushframe.solvers.hb`).

    Attributes
    ----------
    asm : Assembly
    structure : _Structure
        Index maps of ``asm`` that HB needs.
    settings : HBSettings
    tri : _TriSolve or None
        Block-triangular solve of the algebraic Jacobian (None: dense LU).
    diagnosed : list of int
        Elements with a :meth:`~bushframe.element.Element.diagnose` hook.
    kernel : _Kernel or None
        The instants-last evaluation of the equations (networks with a block
        plan and no internal element states; None: through the assembler).
    """

    def __init__(self, asm: Assembly, settings: HBSettings):
        self.asm = asm
        self.structure = _Structure(asm)
        self.settings = settings
        self.tri = None
        self.kernel = None
        self.diagnosed = diagnosed_elements(asm.network)

    def use_block_plan(self, prep: Prepared) -> None:
        """Solve the algebraic Jacobian by the assembly's block-triangular plan for ``prep``, where it has one."""
        structure = self.structure
        if structure.m:
            try:
                plan = self.asm.block_plan(prep)
            except Exception:  # noqa: BLE001 - the plan is an optimisation only
                plan = None
            if plan is not None and plan.levels:
                self.tri = _TriSolve(plan, structure.m, self.asm.incidence_pattern(prep.vdep))
                if not structure.zint:
                    self.kernel = _Kernel(self, plan, prep)
