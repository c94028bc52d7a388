"""The ``mfpc-casadi`` command's entry point: it imports the toolkit only inside a guard.

Importing :mod:`mfpc_casadi` takes a second or two (CasADi, SciPy, matplotlib, pandas); a Ctrl-C
in that time would end in a traceback from the middle of an import, before
:func:`mfpc_casadi.cli.main` could catch it. This launcher, outside the package so that
importing it imports nothing heavy, turns it into the command's one line
``mfpc-casadi: interrupted`` and exit code 130, as everywhere else in the command.

Examples
--------
>>> import mfpc_casadi_cli
>>> mfpc_casadi_cli.main(["list"]) == 0  # doctest: +ELLIPSIS
cstr-heol ...
True
"""

from __future__ import annotations

import sys

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Import the command line and run it; 130 and one line on Ctrl-C during the import.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code (:func:`mfpc_casadi.cli.main`'s).
    """
    try:
        from mfpc_casadi.cli import main as cli_main
    except KeyboardInterrupt:
        print("mfpc-casadi: interrupted", file=sys.stderr)
        return 130
    return cli_main(argv)
