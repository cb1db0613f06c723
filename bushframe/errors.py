"""Exception types shared by every bushframe module.

Every error a user can cause derives from :class:`BushframeError`; the CLI
prints it without a traceback. :class:`InputError` carries the place in an
input file (file, line, column, or CSV row) and a hint on how to fix it.
"""
from __future__ import annotations

__all__ = ["BushframeError", "InputError", "NetworkError", "SolverError", "PluginError", "SolverInterrupted"]


class BushframeError(Exception):
    """Base class of all errors bushframe raises on purpose."""


class InputError(BushframeError, ValueError):
    """Bad user input, located in a file.

    Parameters
    ----------
    message : str
        What is wrong, including the offending value.
    file : str, optional
        The file the input came from.
    line, column : int, optional
        1-based position in the file (YAML) ; for CSV files ``line`` is the
        1-based line number of the row in the file.
    hint : str, optional
        What is allowed / how to fix it.
    """

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None,
                 column: int | None = None, hint: str | None = None):
        self.message = message
        self.file = file
        self.line = line
        self.column = column
        self.hint = hint
        super().__init__(str(self))

    @property
    def where(self) -> str:
        """``file:line:column`` (as far as known) of the offending input."""
        parts = [self.file or "<input>"]
        if self.line is not None:
            parts.append(str(self.line))
            if self.column is not None:
                parts.append(str(self.column))
        return ":".join(parts)

    def __str__(self) -> str:
        text = f"{self.where}: {self.message}"
        if self.hint:
            text += f"\n  hint: {self.hint}"
        return text


class NetworkError(BushframeError):
    """A network that cannot be assembled (topology or structural singularity)."""


class SolverError(BushframeError):
    """A solver could not run at all (as opposed to a point that did not converge)."""


class PluginError(BushframeError):
    """An element plugin failed to load or breaks the plugin contract."""


class SolverInterrupted(KeyboardInterrupt):
    """Ctrl-C inside a batched solver; the rows it had finished are kept.

    A subclass of :class:`KeyboardInterrupt`: code that does not handle it
    stops as on any Ctrl-C. The sweep (:func:`bushframe.sweep.run`) turns it
    into :class:`~bushframe.sweep.SweepInterrupted` with those rows in its
    partial result.

    Parameters
    ----------
    partial : object
        The solver's result object (``TimeResult`` or ``HBResult``) as far as
        it got; only the rows marked in ``done`` are meaningful.
    done : bool ndarray (B,)
        Rows whose outcome (converged or not, with its reason) was complete
        when the interrupt arrived.
    """

    def __init__(self, partial, done):
        super().__init__("solver interrupted")
        self.partial = partial
        self.done = done
