"""Helpers for CasADi's ``conic`` (QP) plugins: quiet options per plugin, a silenced C stdout.

Some plugins print whatever their options say: qpOASES prints its copyright banner whenever a
solver (or its memory) is created, whatever ``printLevel`` is, and has been seen printing its
infeasibility messages too; CasADi routes that text to ``sys.stdout`` or to the C ``stdout``
(file descriptor 1), where it would corrupt ``mfpc-casadi run --json`` and doctest output.
:data:`QUIET_OPTIONS` holds the options that silence what can be silenced, and
:func:`silenced_stdout` swallows the rest, at the Python and at the C level.

Used by the QPs of :mod:`mfpc_casadi.controllers.linear_mpc` and :mod:`mfpc_casadi.model_free.constrained`.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import sys
from typing import Iterator

__all__ = ["QUIET_OPTIONS", "silenced_stdout"]

#: Plugin options that turn a plugin's own printing off (plugins missing here print nothing by
#: default). Copy before changing: the dictionaries are shared.
QUIET_OPTIONS = {"qpoases": {"printLevel": "none"}, "osqp": {"osqp": {"verbose": False}}}


@contextlib.contextmanager
def silenced_stdout(active: bool) -> Iterator[None]:
    """Swallow what is printed on stdout while active, from Python and from C.

    The Python level is redirected to a buffer, file descriptor 1 to ``os.devnull`` (C's
    buffered text is flushed there before fd 1 is restored). Without a usable fd 1 (e.g. a
    captured stdout with no file behind it) only the Python level is silenced.

    Parameters
    ----------
    active : bool
        Whether to silence; False makes the context a no-op (so that callers can silence
        only the plugins that print, e.g. ``silenced_stdout(solver == "qpoases")``).

    Examples
    --------
    >>> with silenced_stdout(True):
    ...     print("swallowed")
    >>> with silenced_stdout(False):
    ...     print("shown")
    shown
    """
    if not active:
        yield
        return
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no usable fd 1: silence the Python level only
        saved = None
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            if saved is None:
                yield
                return
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 1)
                yield
    finally:
        if saved is not None:
            _flush_c_stdio()  # text still in C's stdout buffer goes to /dev/null, not to stdout
            os.dup2(saved, 1)
            os.close(saved)


def _flush_c_stdio() -> None:
    """``fflush(NULL)`` of the C library, where it can be reached."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library reachable this way (e.g. Windows): skip
        pass
