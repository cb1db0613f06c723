"""Shared fixtures: paths to the shipped model files and data."""
from __future__ import annotations

from pathlib import Path

import pytest

from bushframe.resources import builtin_models_dir, example_data_dir

ROOT = Path(__file__).resolve().parents[1]
#: The model files and the data set as installed (the repository's model_defs/ and examples/data/ through an
#: editable install, the wheel's copies otherwise), so tests that use only these also run outside the clone.
MODEL_DEFS = builtin_models_dir()
MODEL_NAMES = ["I", "II", "III", "IV-0", "IV-1", "IV-2"]
DATA_CSV = example_data_dir() / "measured_dynamic_stiffness.csv"
#: The clone's examples/ folder (tutorial models, sweep studies): absent where the tests run outside the clone
#: against an installed wheel (.ci/run's wheel stage), so tests reading it skip there and say why.
EXAMPLES = ROOT / "examples"
needs_clone = pytest.mark.skipif(not EXAMPLES.is_dir(),
                                 reason=f"reads the clone's examples/ folder, not present at {EXAMPLES} "
                                        "(tests run outside the clone against the installed wheel)")


def line_of(text: str, needle: str) -> int:
    """The 1-based line of ``text`` holding ``needle`` (what a located error must name)."""
    for i, line in enumerate(text.splitlines(), 1):
        if needle in line:
            return i
    raise AssertionError(needle)


def interrupt_after(k: int):
    """A ``progress(done, total)`` callback raising KeyboardInterrupt (as Ctrl-C would) once ``k`` rows are done.

    The solvers call it inside their loops, so the interrupt lands where a real one would.
    """
    def progress(done, total):
        if done >= k:
            raise KeyboardInterrupt
    return progress


@pytest.fixture
def model_path():
    def _p(name: str) -> Path:
        return MODEL_DEFS / f"{name}.yaml"
    return _p
