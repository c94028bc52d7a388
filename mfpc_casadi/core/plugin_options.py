"""Checks of the options given to a CasADi solver plugin (``nlpsol``/IPOPT, ``conic``), before CasADi sees them.

A wrong type (``{"print_time": "no"}``, ``{"ipopt.max_iter": "50"}``) otherwise ends in a raw
CasADi assertion when the solver is built (``Assertion "is_int()" failed: type mismatch``), at
the controller's first reset, without naming the option. The plugin's own option table
(``casadi.nlpsol_option_type``, ``casadi.conic_option_type``) gives each option's type; IPOPT's
options (``"ipopt.*"``) are not in CasADi's table, so they are checked by building a one-variable
IPOPT problem with them (about 2 ms) and naming the first one IPOPT refuses.

Examples
--------
>>> check_plugin_options("nlpsol", "ipopt", {"print_time": False, "ipopt.max_iter": 50})
>>> check_plugin_options("nlpsol", "ipopt", {"ipopt.max_iter": "50"})
Traceback (most recent call last):
...
ValueError: solver_options['ipopt.max_iter'] must be an integer for IPOPT, got str '50'
"""

from __future__ import annotations

import numbers
import re
from typing import Mapping

import casadi as ca
import numpy as np

from mfpc_casadi.core.conic import silenced_stdout

__all__ = ["check_plugin_options"]

#: What a value of each CasADi option type may be (CasADi's ``GenericType::can_cast_to``:
#: numbers cast to one another, a string to a list of strings). Types missing here are not checked.
_ACCEPTS = {
    "OT_BOOL": (numbers.Real, np.bool_), "OT_INT": (numbers.Real, np.bool_), "OT_DOUBLE": (numbers.Real, np.bool_),
    "OT_STRING": (str,), "OT_DICT": (Mapping,), "OT_STRINGVECTOR": (str, list, tuple),
    "OT_INTVECTOR": (list, tuple), "OT_DOUBLEVECTOR": (list, tuple), "OT_BOOLVECTOR": (list, tuple),
}
_WORDS = {"OT_BOOL": "True or False", "OT_INT": "an integer", "OT_DOUBLE": "a number", "OT_STRING": "a string",
          "OT_DICT": "a dict", "OT_STRINGVECTOR": "a list of strings", "OT_INTVECTOR": "a list of integers",
          "OT_DOUBLEVECTOR": "a list of numbers", "OT_BOOLVECTOR": "a list of booleans"}
#: IPOPT's type assertions, as CasADi words them, and what they ask for.
_IPOPT_WORDS = {"is_int()": "an integer", "is_double()": "a number", "is_string()": "a string"}
_OPTION_TYPE = {"nlpsol": ca.nlpsol_option_type, "conic": ca.conic_option_type}


def check_plugin_options(kind: str, plugin: str, options, error: type[ValueError] = ValueError,
                         name: str = "solver_options") -> None:
    """Raise ``error`` naming the first option of the wrong type or unknown to the plugin.

    Parameters
    ----------
    kind : {"nlpsol", "conic"}
        The CasADi solver family.
    plugin : str
        The plugin (``"ipopt"``, ``"qpoases"``, ``"osqp"``...).
    options : mapping
        The options, as they will be given to ``casadi.nlpsol``/``casadi.conic`` (dotted keys
        such as ``"ipopt.max_iter"`` address a nested dict option).
    error : type
        The ``ValueError`` subclass raised.
    name : str
        The setting's name in the messages.

    Examples
    --------
    >>> check_plugin_options("conic", "qpoases", {"printLevel": 0})
    Traceback (most recent call last):
    ...
    ValueError: solver_options['printLevel'] must be a string for qpoases (OT_STRING), got int 0
    """
    if not isinstance(options, Mapping):
        raise error(f"{name} must be a mapping {{option: value}}, got {type(options).__name__} {options!r}")
    nested = {}
    for key, value in options.items():
        if not isinstance(key, str):
            raise error(f"{name} keys must be option names (strings), got {key!r}")
        head, dot, tail = key.partition(".")
        expected = _option_type(kind, plugin, head, error, name)
        if dot:
            if expected != "OT_DICT":
                raise error(f"{name}[{key!r}]: {head!r} is not a dict option of {plugin} ({expected})")
            if head == "ipopt":
                nested[tail] = value
            continue
        accepts = _ACCEPTS.get(expected)
        if accepts is not None and not isinstance(value, accepts):
            raise error(f"{name}[{key!r}] must be {_WORDS[expected]} for {plugin} ({expected}), "
                        f"got {type(value).__name__} {value!r}")
        if key == "ipopt" and kind == "nlpsol":
            nested.update(value)
    if kind == "nlpsol" and plugin == "ipopt" and nested:
        _check_ipopt(nested, error, name)


def _option_type(kind: str, plugin: str, key: str, error, name: str) -> str:
    try:
        return _OPTION_TYPE[kind](plugin, key)
    except RuntimeError:
        hint = f" (IPOPT's own options take the prefix 'ipopt.', e.g. 'ipopt.{key}')" if plugin == "ipopt" else ""
        raise error(f"{name}[{key!r}] is not an option of {kind} plugin {plugin!r}{hint}; its options are "
                    f"casadi.{kind}_options({plugin!r}) and the common ones (e.g. 'print_time')") from None


def _check_ipopt(nested: dict, error, name: str) -> None:
    """Build a one-variable IPOPT problem with the options; if IPOPT refuses, name the option."""
    if _ipopt_refusal(nested) is None:
        return
    for key, value in nested.items():
        message = _ipopt_refusal({key: value})
        if message is None:
            continue
        if "No such IPOPT option" in message:
            raise error(f"{name}['ipopt.{key}']: IPOPT has no option {key!r} (see IPOPT's option list)")
        wanted = next((w for a, w in _IPOPT_WORDS.items() if a in message), None)
        if wanted is not None:
            raise error(f"{name}['ipopt.{key}'] must be {wanted} for IPOPT, got {type(value).__name__} {value!r}")
        first = re.sub(r"\s+", " ", message.strip().splitlines()[-1])
        raise error(f"{name}['ipopt.{key}'] = {value!r} is refused by IPOPT: {first}")


def _ipopt_refusal(ipopt_options: dict) -> str | None:
    x = ca.SX.sym("x")
    opts = {"ipopt": {"print_level": 0, "sb": "yes", **ipopt_options}, "print_time": False}
    try:
        with silenced_stdout(True):  # IPOPT prints its verdict on an invalid setting
            ca.nlpsol("option_check", "ipopt", {"x": x, "f": x**2}, opts)
    except RuntimeError as err:
        return str(err)
    return None
