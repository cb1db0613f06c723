"""The ``bushframe`` console script: starts what a command can start before the command line is imported.

Importing the command line (typer, rich, numpy, pydantic) takes a few tenths
of a second; a ``run`` that draws its plot starts the plot's worker process
first (:func:`bushframe.plot_worker.start_early`), so that the worker's
matplotlib import overlaps with it. Everything else is
:func:`bushframe.cli.main`.
"""
from __future__ import annotations

import sys

__all__ = ["main"]


def main() -> None:
    """Console-script entry point (``[project.scripts]``)."""
    if sys.argv[1:2] == ["run"]:                 # only run draws a plot: other commands import nothing here
        from .plot_worker import start_early  # noqa: PLC0415 - light: os, pickle, subprocess

        start_early(sys.argv[1:])
    from .cli import main as cli_main  # noqa: PLC0415

    cli_main()


if __name__ == "__main__":  # pragma: no cover
    main()
