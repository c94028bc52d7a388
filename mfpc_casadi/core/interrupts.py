"""Ctrl-C that always stops: CasADi's bindings must not swallow a ``KeyboardInterrupt``.

While IPOPT (or another CasADi plugin) runs, CasADi polls Python for signals; when it sees
Ctrl-C it aborts the solve and reports a failed solve (``NonIpopt_Exception_Thrown``, a
warning "KeyboardInterruptException" or a ``RuntimeError``) — and the ``KeyboardInterrupt``
itself is gone. An NMPC would then record a solver failure, apply its fallback and carry on.

:func:`interrupt_guard` records every SIGINT that arrives while it is active, whatever CasADi
does with the exception; leaving the guard (or calling :func:`raise_if_interrupted` inside it)
raises ``KeyboardInterrupt`` when one arrived. Guards nest; outside the main thread they do
nothing (Python delivers signals to the main thread only).

Examples
--------
>>> with interrupt_guard():
...     pass          # a CasADi call here cannot swallow Ctrl-C
"""

from __future__ import annotations

import contextlib
import signal
import threading

_state = {"depth": 0, "pending": False, "previous": None}


def _handler(signum, frame):
    _state["pending"] = True
    raise KeyboardInterrupt


@contextlib.contextmanager
def interrupt_guard():
    """Record SIGINT while active; raise ``KeyboardInterrupt`` on exit if one arrived."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    outermost = _state["depth"] == 0
    if outermost:
        current = signal.getsignal(signal.SIGINT)
        if current is not signal.default_int_handler:
            # Someone else (a test runner, a GUI) handles Ctrl-C: leave their handler alone.
            yield
            return
        _state["previous"] = current
        _state["pending"] = False
        signal.signal(signal.SIGINT, _handler)
    _state["depth"] += 1
    try:
        yield
    except KeyboardInterrupt:
        _state["pending"] = False  # the interrupt is on its way out already
        raise
    except BaseException as err:
        if _state["pending"]:  # e.g. CasADi's RuntimeError for the interrupt it caught
            _state["pending"] = False
            raise KeyboardInterrupt from err
        raise
    finally:
        _state["depth"] -= 1
        if outermost:
            signal.signal(signal.SIGINT, _state["previous"])
    raise_if_interrupted()


def raise_if_interrupted() -> None:
    """Raise ``KeyboardInterrupt`` if Ctrl-C arrived under a guard and was swallowed."""
    if _state["pending"]:
        _state["pending"] = False
        raise KeyboardInterrupt
