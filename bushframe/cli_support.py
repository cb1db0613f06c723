"""What the ``bushframe`` commands share: exit codes, the consoles, the parsers of the grid and
memory options, the error guard (exceptions -> one message and an exit code), Ctrl-C / SIGTERM
handling and the progress bar.

The exit codes are documented (and re-exported) by :mod:`bushframe.cli`.
"""
from __future__ import annotations

import contextlib
import re
import signal
import traceback
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.markup import escape

from .errors import BushframeError, InputError, PluginError

if TYPE_CHECKING:  # annotations only: numpy loads when a command computes
    import numpy as np

__all__ = ["EXIT_OK", "EXIT_INTERNAL", "EXIT_INPUT", "EXIT_NOT_CONVERGED", "EXIT_PLUGIN", "EXIT_INTERRUPT",
           "err", "out", "parse_freqs", "parse_amplitudes", "parse_size", "fail", "internal_error", "guard",
           "sigterm_as_interrupt", "interrupts_deferred", "ProgressBar", "say_note"]

EXIT_OK, EXIT_INPUT, EXIT_NOT_CONVERGED, EXIT_PLUGIN, EXIT_INTERRUPT = 0, 2, 3, 4, 130
EXIT_INTERNAL = 1

#: Messages, warnings and progress (stderr).
err = Console(stderr=True, highlight=False, markup=False, soft_wrap=True)
#: Command output proper (stdout): element tables, validation results.
out = Console(highlight=False, markup=False, soft_wrap=True)


def say_note(text: str, quiet: bool = False) -> None:
    """Print ``note: TEXT`` on stderr (nothing when ``text`` is empty or with --quiet).

    Used for the file a bare model or data name was resolved to
    (:mod:`bushframe.resources`).
    """
    if text and not quiet:
        err.print(f"[yellow]note:[/] {escape(text)}", markup=True)


# ---------------------------------------------------------------------------
# parsing of the grid and memory options
# ---------------------------------------------------------------------------

def parse_freqs(text: str) -> np.ndarray:
    """``"1:50:1"`` (inclusive) or ``"1,2,5"`` -> frequencies [Hz]."""
    import numpy as np  # noqa: PLC0415 - numpy only when a command computes (not for --help)

    hint = "give start:stop:step in Hz (stop included), e.g. 1:50:1, or a comma list 5,10,20"
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) == 2:
                parts.append(1.0)
            if len(parts) != 3:
                raise ValueError
        else:
            vals = np.array([float(p) for p in text.split(",") if p.strip()])
    except ValueError:
        raise InputError(f"--freqs {text!r} is not a frequency list", file="command line", hint=hint) from None
    if ":" in text:
        start, stop, step = parts
        if not all(np.isfinite(parts)):
            raise InputError(f"--freqs {text!r}: start, stop and step must be finite", file="command line", hint=hint)
        if step <= 0:
            raise InputError(f"--freqs {text!r}: the step {step:g} must be positive", file="command line", hint=hint)
        if stop < start:
            raise InputError(f"--freqs {text!r}: stop {stop:g} is below start {start:g}", file="command line",
                             hint=hint)
        n = int(np.floor((stop - start) / step + 1e-9)) + 1
        if n > 1_000_000:
            raise InputError(f"--freqs {text!r} gives {n:,} frequencies, more than 1,000,000",
                             file="command line", hint="use a larger step")
        vals = start + step * np.arange(n)
    if vals.size == 0 or not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        raise InputError(f"--freqs {text!r}: frequencies must be positive and finite", file="command line",
                         hint="e.g. --freqs 1:50:1")
    return vals


def parse_amplitudes(text: str) -> np.ndarray:
    """``"0.1,0.5,1.0,2.0"`` (peak-to-peak mm) -> amplitudes [m]."""
    import numpy as np  # noqa: PLC0415

    try:
        vals = np.array([float(p) for p in text.split(",") if p.strip()])
    except ValueError:
        raise InputError(f"--amplitudes {text!r} is not a list of numbers", file="command line",
                         hint="peak-to-peak amplitudes in mm, e.g. 0.1,0.5,1.0,2.0") from None
    if vals.size == 0 or not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        raise InputError(f"--amplitudes {text!r}: amplitudes must be positive and finite", file="command line",
                         hint="peak-to-peak amplitudes in mm, e.g. 0.1,0.5,1.0,2.0")
    return vals * 1e-3


_SIZE = re.compile(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKMGT]i?B|B)?\s*")
_SIZE_FACTORS = {None: 1, "B": 1, "kB": 1e3, "KB": 1e3, "MB": 1e6, "GB": 1e9, "TB": 1e12,
                 "KiB": 2**10, "kiB": 2**10, "MiB": 2**20, "GiB": 2**30, "TiB": 2**40}


def parse_size(text: str) -> float:
    """``"8GiB"``, ``"500 MB"`` or a number of bytes -> bytes."""
    m = _SIZE.fullmatch(text or "")
    if m is None or m.group(2) not in _SIZE_FACTORS or float(m.group(1)) <= 0:
        raise InputError(f"--max-memory {text!r} is not a memory size", file="command line",
                         hint="e.g. --max-memory 8GiB or --max-memory 500MB")
    return float(m.group(1)) * _SIZE_FACTORS[m.group(2)]


# ---------------------------------------------------------------------------
# error handling shared by the commands
# ---------------------------------------------------------------------------

def fail(exc: Exception) -> None:
    """Print a user error (no traceback) and exit with its code (4 plugin, else 2)."""
    if isinstance(exc, PluginError):
        err.print(f"[bold red]plugin error:[/] {escape(str(exc))}", markup=True)
        raise typer.Exit(EXIT_PLUGIN)
    text = str(exc)
    if isinstance(exc, KeyError) and exc.args:
        text = str(exc.args[0])
    err.print(f"[bold red]error:[/] {escape(text)}", markup=True)
    raise typer.Exit(EXIT_INPUT)


def internal_error(exc: BaseException, verbose: bool) -> None:
    """An exception that is not a user error: a bug. One message, the traceback with --verbose."""
    if verbose:
        err.print("".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    err.print(f"[bold red]internal error:[/] {escape(type(exc).__name__)}: {escape(str(exc))}", markup=True)
    err.print("  this is a bug in bushframe or in an element plugin; rerun with --verbose for the traceback "
              "and report it with the model file")
    raise typer.Exit(EXIT_INTERNAL)


@contextlib.contextmanager
def guard(verbose: bool = False):
    """User errors -> message and exit 2/4; Ctrl-C -> 130; anything else -> internal error, exit 1."""
    import numpy as np  # noqa: PLC0415

    try:
        with np.errstate(all="ignore"):
            yield
    except typer.Exit:
        raise
    except (BushframeError, KeyError) as exc:
        fail(exc)
    except KeyboardInterrupt:
        err.print("interrupted")
        raise typer.Exit(EXIT_INTERRUPT)
    except MemoryError as exc:
        err.print(f"[bold red]error:[/] out of memory ({escape(str(exc))})", markup=True)
        err.print("  hint: fewer points per chunk (--chunk-rows), fewer --jobs, or smaller "
                  "--points-per-period / --max-periods")
        raise typer.Exit(EXIT_INPUT)
    except Exception as exc:  # noqa: BLE001 - the CLI boundary: never a bare traceback
        internal_error(exc, verbose)


# ---------------------------------------------------------------------------
# Ctrl-C, SIGTERM and the progress bar
# ---------------------------------------------------------------------------

@contextlib.contextmanager
def sigterm_as_interrupt():
    """Turn SIGTERM into KeyboardInterrupt while a sweep runs (partial results are kept the same way)."""
    def handler(signum, frame):
        raise KeyboardInterrupt
    try:
        old = signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def interrupts_deferred():
    """Hold Ctrl-C / SIGTERM while a set of output files is written; raise KeyboardInterrupt after it.

    Each file is already replaced atomically; this keeps the set consistent
    (no new ``stiffness.csv`` beside an old ``run.json``).
    """
    got: list[int] = []

    def handler(signum, frame):
        got.append(signum)
    sigs = [signal.SIGINT] + ([signal.SIGTERM] if hasattr(signal, "SIGTERM") else [])
    try:
        old = {sg: signal.signal(sg, handler) for sg in sigs}
    except (ValueError, OSError):  # not the main thread
        yield got
        return
    try:
        yield got
    finally:
        for sg, h in old.items():
            signal.signal(sg, h)
    if got:
        raise KeyboardInterrupt


class ProgressBar:
    """A rich progress bar on stderr when it is a terminal (and not --quiet); otherwise silent."""

    def __init__(self, enabled: bool, total: int, label: str, unit: str = "points", left: str = ""):
        """``unit`` names what is counted; ``left`` is a word printed before the time remaining."""
        self.bar = None
        if enabled and err.is_terminal:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,  # noqa: PLC0415
                                       TimeElapsedColumn, TimeRemainingColumn)
            columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn(unit),
                       TimeElapsedColumn()] + ([TextColumn(left)] if left else []) + [TimeRemainingColumn()]
            self.bar = Progress(*columns, console=err, transient=True)
            self.task = self.bar.add_task(label, total=total)

    def __enter__(self):
        if self.bar is not None:
            self.bar.start()
        return self

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.stop()
        return False

    def __call__(self, done: int, total: int) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=done, total=total)
