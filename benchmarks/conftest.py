"""Shared set-up of the benchmarks: model batches of the default IV-1 sweep."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODEL_DEFS = ROOT / "model_defs"
sys.path.insert(0, str(Path(__file__).resolve().parent))

#: default sweep of the benchmarks: peak-to-peak amplitudes [m] x frequencies [Hz]
AMPLITUDES = (1e-4, 5e-4, 1e-3, 2e-3)
FREQUENCIES = tuple(float(f) for f in range(1, 51))


def make_batch(name: str, amplitudes, freqs):
    """(assembly, prepared batch, frequency (B,), amplitude (B,)) of a model over a grid."""
    from bushframe.model import load_model
    from bushframe.sweep import batch_grid

    m = load_model(MODEL_DEFS / f"{name}.yaml")
    asm = m.assembly()
    amp, f = batch_grid(amplitudes, freqs)
    return asm, asm.prepare(m.parameters.evaluate(amp), len(amp)), f, amp


@pytest.fixture(scope="session")
def batch():
    """``batch(name, amplitudes, freqs)``, cached per grid."""
    cache = {}

    def get(name, amplitudes=AMPLITUDES, freqs=FREQUENCIES):
        key = (name, tuple(amplitudes), tuple(freqs))
        if key not in cache:
            cache[key] = make_batch(name, amplitudes, freqs)
        return cache[key]
    return get


@pytest.fixture(scope="session")
def shared_results():
    """Timings shared between benchmarks of one session (for ratios measured in the same run)."""
    return {}
