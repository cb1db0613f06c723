"""Let the tests run from a source checkout too (the package need not be installed)."""
import sys
from pathlib import Path

try:
    import bushframe_dahl  # noqa: F401
except ImportError:  # not installed: use the source tree next to this folder
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
