"""bushframe-dahl: a Dahl friction element for bushframe.

The package registers one element type, ``dahl_friction``, in the
``bushframe.elements`` entry-point group (see ``pyproject.toml``); bushframe
finds it without any import or configuration.
"""
from .element import DahlFriction

__all__ = ["DahlFriction"]
__version__ = "0.1.0"
