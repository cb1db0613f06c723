"""The HB residual's Newton system against central differences of the residual itself.

At states ``Z`` (Fourier coefficients) the algebraic unknowns are eliminated instant by instant:
``F(Z) = Rs(Z, Y*(Z))`` with ``r(Z, Y*(Z)) = 0``. The Jacobian the residual module builds (dense, or the
partials ``hz``, ``hd``, ``gp`` of the matrix-free product) must be ``dF/dZ``, the eliminated residual
``Reff`` must be ``Rs`` where ``r = 0``, and the unknowns' Newton update must follow ``Y*(Z)`` to first
order. Checked for the kernel path and the path through the assembler, away from any solution.
"""
from __future__ import annotations

import numpy as np
import pytest

from test_hb import MAXWELL_NET, _Maxwell, _model_from_text  # the internal-state element of the HB tests

from bushframe.model import load_model
from bushframe.registry import registry
from bushframe.solvers.hb import HBSettings
from bushframe.solvers.hb.machinery import _HB
from bushframe.solvers.hb.structure import _Rows
from conftest import MODEL_DEFS

H, M = 4, 16


@pytest.fixture(autouse=True)
def _maxwell_registered():
    registry.add(_Maxwell, origin="tests/test_hb_residual.py")
    try:
        yield
    finally:
        registry.remove(_Maxwell.type_name)


def _setup(name: str, kernel: bool, settings: HBSettings = HBSettings()):
    model = (_model_from_text(MAXWELL_NET) if name == "maxwell" else load_model(MODEL_DEFS / f"{name}.yaml"))
    amp = np.array([3e-4, 2e-3])
    freq = np.array([4.0, 27.0])
    asm = model.assembly()
    prep = asm.prepare(model.parameters.evaluate(amp), len(amp))
    hb = _HB(asm, settings)
    hb.use_block_plan(prep)
    assert hb.kernel is not None or not kernel          # the kernel path is the one the case names
    if not kernel:
        hb.kernel = None
    rows = _Rows(hb.structure, prep, 2 * np.pi * freq, amp, asm.rest_state(prep),
                 asm.rest_unknowns(prep) if hb.structure.m else np.zeros((len(freq), 0)))
    Z, Y = hb.linear_start(rows, H, M)
    rng = np.random.default_rng(1)                      # away from the solution, all harmonics excited
    Z = Z * (1 + 0.3 * rng.standard_normal(Z.shape)) + 0.05 * rng.standard_normal(Z.shape) * np.max(
        np.abs(Z), axis=2, keepdims=True)
    Y = hb.algebraic(rows, Z, Y, H)
    return hb, rows, Z, Y


def _eliminated(hb, rows, Z, Y0):
    """F(Z) = Rs(Z, Y*(Z)) and Y*(Z)."""
    Y = hb.algebraic(rows, Z, Y0, H)
    return hb.evaluate(rows, Z, Y, H, jac=False)["Rs"], Y


#: linear, nonlinear compliance, friction (IV-1, IV-2) and internal states (finite-difference partials)
MODELS = ["II", "III", "IV-1", "IV-2", "maxwell"]
#: relative agreement with central differences: rounding, or the partials' own differences for internal states
TOL = {"maxwell": 1e-5}
#: (model, kernel path): the internal-state element has no kernel (the assembler path only)
CASES = [pytest.param(n, k, id=f"{n}-{'kernel' if k else 'assembler'}") for n in MODELS for k in (True, False)
         if not (n == "maxwell" and k)]


@pytest.mark.parametrize("name, kernel", CASES)
def test_residual_jacobian_equals_central_differences(name, kernel):
    hb, rows, Z, Y = _setup(name, kernel)
    ev = hb.evaluate(rows, Z, Y, H, jac=True)
    R, n_s, N1 = Z.shape
    # at Y*(Z) the algebraic residual vanishes and the eliminated residual is the residual
    assert np.max(np.abs(ev["r"] / rows.rscale[:, None, :])) < 1e-9
    np.testing.assert_allclose(ev["Reff"], ev["Rs"], rtol=0, atol=1e-9 * np.max(np.abs(ev["Rs"])))
    rng = np.random.default_rng(2)
    for _ in range(2):
        dZ = rng.standard_normal(Z.shape) * np.max(np.abs(Z), axis=2, keepdims=True)
        eps = 1e-6
        Fp, _ = _eliminated(hb, rows, Z + eps * dZ, Y)
        Fm, _ = _eliminated(hb, rows, Z - eps * dZ, Y)
        fd = (Fp - Fm) / (2 * eps)
        Jd = np.einsum("rij,rj->ri", ev["J"], dZ.reshape(R, -1)).reshape(R, n_s, N1)
        scale = np.max(np.abs(fd), axis=2, keepdims=True) + 1e-30      # per state equation
        assert np.max(np.abs(Jd - fd) / scale) < TOL.get(name, 1e-7)


@pytest.mark.parametrize("name, kernel", CASES)
def test_matrix_free_partials_equal_the_dense_jacobian(name, kernel):
    # above dense_max unknowns the residual hands out hz, hd, gp instead of J: their product is J dZ
    hb, rows, Z, Y = _setup(name, kernel)
    J = hb.evaluate(rows, Z, Y, H, jac=True)["J"]
    hb_mf, rows_mf, _, _ = _setup(name, kernel, HBSettings(dense_max=1))
    ev = hb_mf.evaluate(rows_mf, Z, Y, H, jac=True)
    assert "J" not in ev
    R, n_s, N1 = Z.shape
    dZ = np.random.default_rng(3).standard_normal(Z.shape)
    Jd = np.einsum("rij,rj->ri", J, dZ.reshape(R, -1)).reshape(R, n_s, N1)
    mv = hb_mf.matvec(rows_mf, ev, H, M, dZ)
    np.testing.assert_allclose(mv, Jd, rtol=0, atol=1e-11 * np.max(np.abs(Jd)))


@pytest.mark.parametrize("name, kernel", [c for c in CASES if c.values[0] in ("II", "IV-1", "maxwell")])
def test_unknowns_update_follows_the_algebraic_solution(name, kernel):
    # the Newton update of the unknowns is the linearisation of Y*(Z) along the state update
    hb, rows, Z, Y = _setup(name, kernel)
    ev = hb.evaluate(rows, Z, Y, H, jac=True)
    dZ, dY, good = hb.step(rows, ev, H, M)
    assert good.all()
    eps = 1e-6
    _, Yp = _eliminated(hb, rows, Z + eps * dZ, Y)
    _, Ym = _eliminated(hb, rows, Z - eps * dZ, Y)
    fd = (Yp - Ym) / (2 * eps)
    scale = np.max(np.abs(fd), axis=1, keepdims=True) + 1e-30
    assert np.max(np.abs(dY - fd) / scale) < TOL.get(name, 1e-7)
