"""Stable descriptions of controllers: what a study's store keys each controller's runs by.

A stored run may be reused only for the very controller that made it. :func:`controller_hash`
builds a description of a freshly built (not yet reset) controller — its class and everything it
holds: frozen settings and loops (dataclasses, field by field), gains (floats by ``repr``: exact),
arrays (their bytes), mappings (sorted), a model plant (its names, parameters, bounds and its ODE's
CasADi function, serialized: exact constants), CasADi expressions and functions, and
Python functions (their code, constants, defaults and closure) — and hashes it. The same settings
give the same hash in any process; any changed setting gives another.

What cannot be described (an object with neither fields nor a ``__dict__``, e.g. a handle to a
C library) makes the hash ``None``: :func:`~mfpc_casadi.comparison.runner.compare` then never reuses that
controller's stored runs (it runs them again and warns once, :class:`StoreWarning`), since a
result it cannot tie to the controller's settings might be stale. A function's *global* names are
not followed (a factory's globals are, through the controller it builds).

Examples
--------
>>> import mfpc_casadi as mc
>>> slow = controller_hash(mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)]))
>>> slow == controller_hash(mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)]))
True
>>> slow == controller_hash(mc.PI([mc.PILoop("h2", "u", kp=0.6, ti=20.0)]))
False
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import types
from collections.abc import Mapping, Set

import casadi as ca
import numpy as np

#: Nesting deeper than this is not described (a runaway structure, not settings).
MAX_DEPTH = 40


class StoreWarning(UserWarning):
    """A study's store cannot tell whether a controller's stored runs are its own: they are run again."""


class UndescribableError(TypeError):
    """Raised inside :func:`describe` for a value it cannot describe stably; names where it is."""


def controller_hash(controller) -> str | None:
    """SHA-256 of :func:`describe` of ``controller``; None when some part of it cannot be described.

    Parameters
    ----------
    controller : Controller
        A freshly built controller (before its first reset: a reset adds the run's state).

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> len(controller_hash(mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])))
    64
    """
    try:
        text = json.dumps(describe(controller), sort_keys=True, separators=(",", ":"))
    except UndescribableError:
        return None
    return hashlib.sha256(text.encode()).hexdigest()


def why_undescribable(controller) -> str | None:
    """Which part of ``controller`` :func:`describe` cannot describe (None: all of it can).

    Parameters
    ----------
    controller : Controller
        As for :func:`controller_hash`.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> why_undescribable(mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])) is None
    True
    """
    try:
        describe(controller)
    except UndescribableError as err:
        return str(err)
    return None


def describe(value, path: str = "controller", _seen: tuple = ()):
    """A JSON-able, process-independent description of ``value`` (see the module docstring).

    Parameters
    ----------
    value : object
        What to describe.
    path : str
        Its name in the error message (``controller.loops[0].kp``).

    Raises
    ------
    UndescribableError
        For a value it cannot describe, naming ``path`` and the value's type.

    Examples
    --------
    >>> describe({"b": 1.0, "a": (2, None)})
    {'dict': [['a', ['tuple', 2, None]], ['b', 'f1.0']]}
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, np.bool_):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return "f" + repr(float(value))  # repr: exact, and NaN/inf survive JSON
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, complex):
        return ["complex", repr(value)]
    if isinstance(value, type):
        return ["class", _qualified(value)]
    if len(_seen) > MAX_DEPTH:
        raise UndescribableError(f"{path} nests more than {MAX_DEPTH} levels deep")
    if any(value is s for s in _seen):
        return ["cycle"]
    return _describe_container(value, path, (*_seen, value))


def _describe_container(value, path: str, seen: tuple):
    """The description of a value that holds others (arrays, collections, objects)."""
    sub = functools.partial(describe, _seen=seen)
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "biufc":  # numbers: their bytes (exact, and fast for a long table)
            digest = hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()
            return ["array", value.dtype.str, list(value.shape), digest]
        return ["array", value.dtype.str, list(value.shape), sub(value.tolist(), path)]
    if isinstance(value, (list, tuple)):
        return [type(value).__name__, *(sub(v, f"{path}[{i}]") for i, v in enumerate(value))]
    if isinstance(value, Set):
        items = [sub(v, f"{path}{{}}") for v in value]
        return ["set", *sorted(items, key=_sort_key)]
    if isinstance(value, Mapping):
        pairs = [[sub(k, f"{path} key"), sub(v, f"{path}[{k!r}]")] for k, v in value.items()]
        return {"dict": sorted(pairs, key=lambda kv: _sort_key(kv[0]))}
    if isinstance(value, ca.DM):
        return ["DM", sub(np.array(value), path)]
    if isinstance(value, (ca.SX, ca.MX)):  # printing rounds constants to 6 digits: serialize instead
        return [type(value).__name__, _serialized(ca.Function("e", ca.symvar(value), [value]), path)]
    if isinstance(value, ca.Function):
        return ["casadi.Function", _serialized(value, path)]
    if isinstance(value, functools.partial):
        return ["partial", sub(value.func, f"{path}.func"), sub(value.args, f"{path}.args"),
                sub(value.keywords, f"{path}.keywords")]
    if isinstance(value, (types.FunctionType, types.MethodType, types.BuiltinFunctionType)):
        return _describe_function(value, path, sub)
    if isinstance(value, types.CodeType):
        return ["code", value.co_code.hex(), sub(value.co_consts, f"{path}.co_consts"), list(value.co_names)]
    return _describe_object(value, path, sub)


def _describe_function(fn, path: str, sub):
    """A function by its name, code, defaults and closure; a bound method with its object."""
    if isinstance(fn, types.MethodType):
        return ["method", sub(fn.__func__, f"{path}.__func__"), sub(fn.__self__, f"{path}.__self__")]
    if isinstance(fn, types.BuiltinFunctionType):
        owner = getattr(fn, "__self__", None)
        described = None if owner is None or isinstance(owner, types.ModuleType) else sub(owner, f"{path}.__self__")
        return ["builtin", getattr(fn, "__module__", None), fn.__qualname__, described]
    cells = [c.cell_contents if _filled(c) else ["empty cell"] for c in (fn.__closure__ or ())]
    return ["function", fn.__module__, fn.__qualname__, sub(fn.__code__, f"{path}.__code__"),
            sub(fn.__defaults__, f"{path}.__defaults__"), sub(fn.__kwdefaults__, f"{path}.__kwdefaults__"),
            sub(cells, f"{path}.__closure__")]


def _describe_object(value, path: str, sub):
    """A dataclass field by field, a plant by its definition, another object by its ``__dict__``."""
    from mfpc_casadi.core.plant import Plant

    name = _qualified(type(value))
    if isinstance(value, Plant):
        return ["Plant", value.name, list(value.state_names), list(value.input_names), list(value.output_names),
                sub(value.params, f"{path}.params"), sub(value.bounds, f"{path}.bounds"),
                _serialized(value.ode_function, f"{path}.ode_function")]
    if isinstance(value, types.ModuleType):
        return ["module", value.__name__]
    if dataclasses.is_dataclass(value):
        return ["dataclass", name, {f.name: sub(getattr(value, f.name), f"{path}.{f.name}")
                                    for f in dataclasses.fields(value)}]
    state = getattr(value, "__dict__", None)
    if state is None:
        raise UndescribableError(f"{path} is a {name}, which has neither dataclass fields nor attributes to describe")
    return ["object", name, {k: sub(v, f"{path}.{k}") for k, v in sorted(state.items())}]


def _serialized(fn: ca.Function, path: str) -> str:
    """SHA-256 of a CasADi function's serialization (exact constants, unlike its printout)."""
    try:
        text = fn.serialize()
    except RuntimeError as err:  # e.g. a function of a plugin that cannot be serialized
        raise UndescribableError(f"{path} is a CasADi function that cannot be serialized ({err})") from None
    return hashlib.sha256(text.encode()).hexdigest()


def _filled(cell) -> bool:
    try:
        cell.cell_contents
    except ValueError:  # a cell not yet bound
        return False
    return True


def _qualified(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _sort_key(described) -> str:
    return json.dumps(described, sort_keys=True)


__all__ = ["StoreWarning", "controller_hash", "describe", "why_undescribable"]
