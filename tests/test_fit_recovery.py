"""Recovery of known parameters: IV-1 data made by bushframe, the fit started far away.

The parameter set is chosen here (not the model file's), the data are
harmonic-balance solutions at ``k_tol = 1e-5`` with 0.5 % complex noise, and
every free parameter starts 50 % away (alternately x1.5 and x0.5). The fit
must return every parameter it calls identifiable (not held, with a standard
error) within 2 standard errors of the truth, with the static stiffness as a
datum and without it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bushframe.data import MeasuredData
from bushframe.fit import Evaluator, fit, hb_available, resolve_vary, static_stiffness
from bushframe.model import load_model
from bushframe.solvers.hb import HBSettings

from conftest import MODEL_DEFS

MODELS = MODEL_DEFS      # the installed model files (also outside the clone)

#: The chosen IV-1 parameter set [SI].
TRUTH = {"k_r": 1.1e6, "eta_r": 1.2e5, "alpha_r": 0.22, "A_x": 2.8e-3, "I_i": 1.5e7, "xi_R": 3.0,
         "eta_c": 2.0e4, "alpha_c": 0.35, "mu_c": 6.0, "sigma_c": 1500.0}

pytestmark = pytest.mark.skipif(not hb_available(), reason="bushframe.solvers.hb not available")


def _data(true, with_k0: bool, seed: int = 11):
    amps = np.repeat([1e-4, 5e-4, 1e-3, 2e-3], 15)
    freqs = np.tile(np.linspace(2.0, 48.0, 15), 4)
    b = Evaluator(true, amps, freqs, "hb", HBSettings(k_tol=1e-5)).evaluate([{}])
    assert b.ok.all(), b.reason
    rng = np.random.default_rng(seed)
    eps = 0.005 * (rng.standard_normal(amps.size) + 1j * rng.standard_normal(amps.size)) / math.sqrt(2)
    K0 = static_stiffness(true) if with_k0 else None
    return MeasuredData(amps, freqs, b.K[0] * (1 + eps), K0=K0, source="synthetic IV-1")


def _start(true, keys):
    vals = {k: true.parameters[k].value * (1.5 if i % 2 == 0 else 0.5) for i, k in enumerate(keys)}
    return true.with_values(vals, origin="50 % away")


def _check(res, truth) -> dict:
    """Per identifiable parameter: |fitted - true| in standard errors."""
    out = {}
    for k, p in res.parameters.items():
        if p.held or not p.identifiable or p.stderr is None:
            continue
        out[k] = abs(p.value - truth[k]) / p.stderr
    return out


@pytest.mark.slow
@pytest.mark.parametrize("with_k0", [True, False], ids=["with K0", "without K0"])
def test_recover_IV1_from_50_percent_away(with_k0):
    true = load_model(MODELS / "IV-1.yaml").with_values(TRUTH, origin="chosen truth")
    keys = resolve_vary(true)
    assert set(keys) == set(TRUTH)
    data = _data(true, with_k0)
    res = fit(_start(true, keys), data)
    assert res.success, res.message
    assert (res.static is not None) == with_k0
    z = _check(res, TRUTH)
    assert len(z) >= 6, (res.held, {k: p.stderr for k, p in res.parameters.items()})
    assert max(z.values()) <= 2.0, z
    # the residual is the noise: RMS about 0.5 % of |K| / K0
    for a, v in res.rms.items():
        sel = np.isclose(data.amplitude_pp_m, a)
        expect = 0.005 * np.sqrt(np.mean(np.abs(data.K[sel]) ** 2)) / res.K0
        assert v == pytest.approx(expect, rel=0.35), (a, v, expect)
