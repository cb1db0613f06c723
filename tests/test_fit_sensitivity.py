"""Solver sensitivities dK/dtheta against central differences of converged solutions.

HB (implicit function theorem at the converged balance) is checked against
central differences of solutions warm-started at the same harmonics and
instants (``warm_refine=False``, Newton to 1e-12): the derivative of the K the
solver reports. The transfer function (exact linear algebra) against central
differences of ``Assembly.stiffness``. Every model parameter of IV-1 and IV-2
that an element uses, at the file's values and at a far parameter set.
"""
from __future__ import annotations


import numpy as np
import pytest

from bushframe.fit import Evaluator, _Problem, _scaling, hb_available, resolve_vary
from bushframe.model import load_model
from bushframe.solvers import Capability, get_solver

from conftest import MODEL_DEFS

MODELS = MODEL_DEFS      # the installed model files (also outside the clone)

AMPS = np.repeat([1e-4, 2e-3], 4)
FREQS = np.tile([3.0, 9.0, 17.0, 41.0], 2)
#: A far parameter set: every varied parameter of the file moved by a factor (within its bounds).
FAR = {"k_r": 0.6, "eta_r": 2.5, "alpha_r": 1.6, "I_i": 0.4, "xi_R": 3.0, "eta_c": 4.0, "alpha_c": 2.0,
       "mu_c": 3.0, "sigma_c": 0.3, "A_x": 1.3}

pytestmark = pytest.mark.skipif(not hb_available(), reason="bushframe.solvers.hb not available")


def _targets(asm, names):
    return {n: {i: k for i, el in enumerate(asm.network.elements) for k, b in el.bindings.items() if b == n}
            for n in names}


def _model(name, far):
    m = load_model(MODELS / f"{name}.yaml")
    if far:
        vals = {}
        for e in m.parameters.entries():
            f = FAR.get(e.name)
            if f is not None and e.vary:
                vals[e.key] = float(np.clip(e.value * f, e.min if e.min is not None else -np.inf,
                                            e.max if e.max is not None else np.inf))
        m = m.with_values(vals)
    return m


def _used_names(m):
    return sorted({b for el in m.network.elements for b in el.bindings.values() if isinstance(b, str)})


def _relative_errors(name, far, h=1e-5, model=None):
    """Per parameter: max |dK_ift - dK_central| / max |dK_central| over the points (``model``: instead of
    the file ``name``)."""
    m = model if model is not None else _model(name, far)
    asm = m.assembly()
    vals = m.parameters.evaluate(AMPS)
    prep = asm.prepare(vals, AMPS.size)
    names = _used_names(m)
    cls = get_solver("hb")
    settings = cls.Settings(k_tol=1e-4, newton_tol=1e-12)
    res = cls(settings).solve(asm, prep, FREQS, AMPS, sensitivities=_targets(asm, names))
    assert res.converged.all(), res.message
    warm = cls(settings.replace(warm_refine=False, warm_fallback=False))
    errs = {}
    for n in names:
        theta = vals[n]
        if np.all(theta == 0):
            continue
        K = []
        for sg in (1.0, -1.0):
            v2 = dict(vals)
            v2[n] = theta * (1 + sg * h)
            r = warm.solve(asm, asm.prepare(v2, AMPS.size), FREQS, AMPS, start=res.state)
            assert r.converged.all(), (n, r.message)
            K.append(r.K)
        fd = (K[0] - K[1]) / (2 * h * theta)
        scale = np.max(np.abs(fd))
        if scale * np.max(np.abs(theta)) < 1e-9 * np.max(np.abs(res.K)):   # K does not depend on it
            assert np.max(np.abs(res.sensitivities[n])) * np.max(np.abs(theta)) < 1e-6 * np.max(np.abs(res.K)), n
            continue
        errs[n] = float(np.max(np.abs(res.sensitivities[n] - fd)) / scale)
    return errs


@pytest.mark.parametrize("name", ["IV-1", "IV-2"])
@pytest.mark.parametrize("far", [False, True], ids=["baseline", "far"])
def test_hb_sensitivities_match_central_differences(name, far):
    errs = _relative_errors(name, far)
    assert {"k_r", "eta_c", "mu_c", "xi_R", "A_x", "alpha_r", "sigma_c", "I_i"} <= set(errs)
    bad = {k: v for k, v in errs.items() if not v < 1e-4}
    assert not bad, bad


def test_hb_sensitivities_through_the_assembler_match_central_differences(monkeypatch):
    """Without the instants-last kernel (the path of networks with internal element states): the elimination
    comes dense from the assembler and the sensitivities read it so."""
    from bushframe.solvers.hb import machinery

    made = []
    monkeypatch.setattr(machinery, "_Kernel", lambda *a: made.append(a) and None)
    errs = _relative_errors("IV-2", False)
    assert made, "the kernel was not asked for: the monkeypatch did not reach the solver"
    assert {"k_r", "eta_c", "mu_c", "xi_R", "A_x", "alpha_r", "sigma_c", "I_i"} <= set(errs)
    bad = {k: v for k, v in errs.items() if not v < 1e-4}
    assert not bad, bad


#: IV-1 with chamber wall 1 attached to the sleeve instead of the ground: the transmitted force then has a
#: spring of a state (u = x - u_wall), a friction of an unknown velocity and a fractional damper of a state
FORCE_PATH_VARIANT = """
bushframe: 1
name: IV-1-wall-on-sleeve
extends: {base}
network:
  replace:
    - {{name: wall1_spring, type: cubic_compliance_spring, between: [wall1, sleeve], A_c: A_c, V_c0: V_c0,
       beta_C0: beta_C0, beta_C1: beta_C1, beta_C2: beta_C2, beta_C3: beta_C3}}
    - {{name: wall1_damper, type: fractional_damper, between: [wall1, sleeve], eta: eta_c, alpha: alpha_c}}
    - {{name: wall1_friction, type: tanh_friction, between: [wall1, sleeve], mu: mu_c, sigma: sigma_c}}
"""


def test_hb_sensitivities_of_a_transmitted_force_through_the_states(tmp_path, monkeypatch):
    """The force's linearisation along (dZ, dY) (``_Kernel.force_change``) with every kind of term: the
    partials f_u, f_v and f_d of elements in the transmitted force whose inputs move with the solution."""
    from bushframe.solvers.hb import kernel as kernel_module

    path = tmp_path / "variant.yaml"
    path.write_text(FORCE_PATH_VARIANT.format(base=(MODELS / "IV-1.yaml").as_posix()), encoding="utf-8")
    seen = []
    real = kernel_module._Kernel.force_change

    def spy(self, rows, force_partials, dz, dy, dd):
        seen.append({k: tuple(v is not None for v in parts) for k, parts in force_partials.items()})
        return real(self, rows, force_partials, dz, dy, dd)
    monkeypatch.setattr(kernel_module._Kernel, "force_change", spy)
    errs = _relative_errors("IV-1-wall-on-sleeve", False, model=load_model(path))
    kinds = {i for call in seen for parts in call.values() for i, there in enumerate(parts) if there}
    assert kinds == {0, 1, 2}, f"f_u, f_v, f_d not all exercised: {seen[:1]}"
    assert {"k_r", "eta_c", "mu_c", "xi_R", "A_x", "alpha_c", "sigma_c", "I_i"} <= set(errs)
    bad = {k: v for k, v in errs.items() if not v < 1e-4}
    assert not bad, bad


def test_hb_sensitivities_planted_fault_is_caught(monkeypatch):
    """A wrong sign in the state sensitivity makes the comparison fail (the test can fail)."""
    from bushframe.solvers.hb import sensitivity as sens

    orig = sens._state_sensitivity
    monkeypatch.setattr(sens, "_state_sensitivity", lambda *a: -orig(*a))
    errs = _relative_errors("IV-1", False)
    assert max(errs.values()) > 1e-2


def test_solvers_declare_sensitivities():
    assert get_solver("hb")().supports(Capability.SENSITIVITIES)
    assert get_solver("tf")().supports(Capability.SENSITIVITIES)
    assert not get_solver("rk4gl")().supports(Capability.SENSITIVITIES)


@pytest.mark.parametrize("name", ["II", "IV-1", "IV-2"])
def test_tf_sensitivities_match_central_differences(name):
    m = _model(name, far=False)
    asm = m.assembly()
    f = np.linspace(1.0, 50.0, 12)
    amp = np.full(f.size, 5e-4)
    vals = m.parameters.evaluate(amp)
    prep = asm.prepare(vals, f.size)
    names = _used_names(m)
    res = get_solver("tf")().solve(asm, prep, f, amp, sensitivities=_targets(asm, names))
    for n in names:
        if np.all(vals[n] == 0):
            continue
        h = 1e-6
        Kp = asm.stiffness(asm.prepare({**vals, n: vals[n] * (1 + h)}, f.size), 2j * np.pi * f)
        Km = asm.stiffness(asm.prepare({**vals, n: vals[n] * (1 - h)}, f.size), 2j * np.pi * f)
        fd = (Kp - Km) / (2 * h * vals[n])
        scale = np.max(np.abs(fd))
        if scale * np.max(np.abs(vals[n])) < 1e-9 * np.max(np.abs(res.K)):
            continue
        assert np.max(np.abs(res.sensitivities[n] - fd)) / scale < 1e-6, n


def test_fit_jacobian_from_sensitivities_matches_central_differences_of_the_residual():
    """The fitter's Jacobian (sensitivities, table weights, scaling, static term) against central differences
    of its own residual at the same discretisation; IV-2 with its A_x table."""
    m = load_model(MODELS / "IV-2.yaml")
    keys = resolve_vary(m)
    amps, freqs = np.repeat([1e-4, 5e-4, 1e-3, 2e-3], 2), np.tile([5.0, 20.0], 4)
    ev = Evaluator(m, amps, freqs, "hb", get_solver("hb").Settings(k_tol=1e-4, newton_tol=1e-12))
    scl, _ = _scaling(m, keys)
    from bushframe.fit import StaticTerm
    from bushframe.fit.problem import _table_weights

    static = StaticTerm(m, keys, 1.2e6, 2.0, "test")
    prob = _Problem(ev, scl, np.full(amps.size, 1.3e6 + 2e5j), 1.2e6, 1e-4, jacobian="solver",
                    discretisation="fixed", static=static)
    for j, k in enumerate(keys):
        if "@" in k:
            prob.weights[j] = _table_weights(m, k, amps)
            prob.affected[j] = np.flatnonzero(prob.weights[j] > 0)
    u0 = np.full(len(keys), 0.05)
    J = prob.jac(u0).copy()
    h = 1e-5
    for j in range(len(keys)):
        up, um = u0.copy(), u0.copy()
        up[j] += h
        um[j] -= h
        fd = (prob.fun(up) - prob.fun(um)) / (2 * h)
        scale = max(np.max(np.abs(fd)), 1e-12)
        assert np.max(np.abs(J[:, j] - fd)) / scale < 1e-4, keys[j]
