"""A disk cache of trained models, keyed by their data and settings (``fit(data, cache=True)``).

A fit with ``cache=True`` (:meth:`GreyBoxModel.fit <mfpc_casadi.learning.grey_box.GreyBoxModel.fit>`,
:meth:`NeuralStateSpace.fit <mfpc_casadi.learning.neural.NeuralStateSpace.fit>`) first looks for an
entry under its **key**, the SHA-256 of

- the data: every dataset's arrays (bytes, shape and dtype), sample time, start time and names;
- the model and its settings: the plant's ODE and measurement as CasADi serializes them, its
  names, parameter values and bounds, and every fitting setting (for a neural model the seed
  enters through the initial weights, which are the start plant's parameter values);
- the fitting code: the source of the modules that fit (this one, the grey-box fit, the neural
  model, the report, the dataset, the plant and its steppers) and the CasADi and NumPy versions.

A hit rebuilds the fitted model from the stored parameter values and report, without solving
anything (identical parameters, so identical predictions). A miss fits, then stores the entry:
one ``KEY.npz`` holding the parameter values (float64) and the report as JSON, written
atomically (:mod:`mfpc_casadi.core.files`), so a concurrent process sees the whole entry or
none. While one process fits, it holds a lock on ``KEY.lock`` (:func:`entry_lock`, POSIX
``flock``; released when the process ends, however it ends): another process (a worker of
``reproduce``, of pytest-xdist) that needs the same fit waits for it and loads it, instead of
training it a second time. An entry that cannot be read, or whose stored key, names or kind disagree with the fit's,
is removed and rebuilt, never trusted. A setting the key cannot describe by value (a callable
that is not a CasADi expression) makes the fit run uncached.

Folder: ``$MFPC_CASADI_CACHE`` if set (``0``, ``off``, ``no``, ``false`` or an empty value turn
the cache off), else ``$XDG_CACHE_HOME/mfpc_casadi/fits``, else ``~/.cache/mfpc_casadi/fits``.

Examples
--------
>>> import os, tempfile
>>> folder = tempfile.mkdtemp()
>>> os.environ["MFPC_CASADI_CACHE"] = folder
>>> cache_folder() == Path(folder)
True
>>> os.environ["MFPC_CASADI_CACHE"] = "off"
>>> cache_folder() is None
True
>>> del os.environ["MFPC_CASADI_CACHE"]
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Mapping

import casadi as ca
import numpy as np

from mfpc_casadi.core.files import atomic_write_bytes
from mfpc_casadi.core.plant import Plant
from mfpc_casadi.learning.dataset import Dataset

try:  # POSIX; elsewhere concurrent processes may both fit (each entry is still written atomically)
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

__all__ = ["CACHE_ENV", "cache_folder", "entry_lock", "fit_key", "load_entry", "store_entry", "CacheKeyError"]

#: The environment variable that relocates the cache (a folder) or turns it off (``0``/``off``).
CACHE_ENV = "MFPC_CASADI_CACHE"

#: Values of :data:`CACHE_ENV` that turn the cache off.
OFF_VALUES = ("", "0", "off", "no", "false")

#: Entry format; a change of layout bumps it (old entries are then misses).
ENTRY_FORMAT = 1

#: The modules whose source enters every key (the code that fits, simulates and rebuilds).
_FITTING_MODULES = ("mfpc_casadi.learning.cache", "mfpc_casadi.learning.grey_box", "mfpc_casadi.learning.neural",
                    "mfpc_casadi.learning.report", "mfpc_casadi.learning.dataset", "mfpc_casadi.core.plant")


class CacheKeyError(TypeError):
    """A fit setting the cache key cannot describe by value: the fit runs without the cache."""


def cache_folder() -> Path | None:
    """The folder of the fit cache (None: the cache is off); see the module docstring.

    Returns
    -------
    pathlib.Path or None
    """
    chosen = os.environ.get(CACHE_ENV)
    if chosen is not None:
        return None if chosen.strip().lower() in OFF_VALUES else Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mfpc_casadi" / "fits"


@functools.lru_cache(maxsize=1)
def _code_fingerprint() -> str:
    """SHA-256 of the fitting modules' source and the numeric libraries' versions."""
    import importlib

    digest = hashlib.sha256(f"casadi {ca.__version__} numpy {np.__version__} format {ENTRY_FORMAT}".encode())
    for name in _FITTING_MODULES:
        digest.update(Path(importlib.import_module(name).__file__).read_bytes())
    return digest.hexdigest()


def _canonical(value):
    """``value`` as JSON-able data, exactly (floats by repr); :class:`CacheKeyError` for what is not data."""
    if isinstance(value, Dataset):
        return {"dataset": [_array(value.u), _array(value.y), repr(float(value.sample_time)), repr(value.t0),
                            list(value.input_names), list(value.output_names)]}
    if isinstance(value, Plant):
        return {"plant": plant_fingerprint(value)}
    if isinstance(value, ca.Function):
        return {"function": hashlib.sha256(value.serialize().encode()).hexdigest()}
    if isinstance(value, np.ndarray):
        return _array(value)
    if isinstance(value, (bool, str, type(None))):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    raise CacheKeyError(f"a fit setting of type {type(value).__name__} ({value!r:.60}) has no value the cache key can "
                    "hold")


def _array(a) -> list:
    a = np.ascontiguousarray(a)
    return [str(a.dtype), list(a.shape), hashlib.sha256(a.tobytes()).hexdigest()]


def plant_fingerprint(plant: Plant) -> str:
    """SHA-256 of what defines a plant's model: its ODE (CasADi serialization), names, values, bounds.

    Examples
    --------
    >>> from mfpc_casadi import plants
    >>> plant_fingerprint(plants.two_tanks()) == plant_fingerprint(plants.two_tanks())
    True
    >>> plant_fingerprint(plants.two_tanks()) == plant_fingerprint(plants.two_tanks().with_params(k1=0.5))
    False
    """
    bounds = {k: [repr(float(b.lower)), repr(float(b.upper))] for k, b in sorted(plant.bounds.items())}
    text = json.dumps([plant.ode_function.serialize(), list(plant.state_names), list(plant.input_names),
                       list(plant.param_names), [repr(float(plant.params[k])) for k in plant.param_names],
                       list(plant.output_names), bounds])
    return hashlib.sha256(text.encode()).hexdigest()


def fit_key(kind: str, parts: Mapping) -> str:
    """The cache key of a fit: SHA-256 of its kind, its parts (data, model, settings) and the code.

    Parameters
    ----------
    kind : str
        The kind of model (``"grey-box"``, ``"neural"``).
    parts : mapping
        Everything the fit depends on, by value (datasets, plants, CasADi functions, numbers,
        strings, sequences and mappings of them).

    Raises
    ------
    CacheKeyError
        A part that is none of these (e.g. a Python callable).
    """
    text = json.dumps({"kind": kind, "parts": _canonical(parts), "code": _code_fingerprint()}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _entry_path(folder: Path, key: str) -> Path:
    return folder / f"{key}.npz"


@contextmanager
def entry_lock(key: str) -> Iterator[None]:
    """Hold the lock of ``key``'s entry (other processes fitting the same key wait), when the cache is on.

    Parameters
    ----------
    key : str
        The fit's key (:func:`fit_key`).
    """
    folder = cache_folder()
    if folder is None or fcntl is None:
        yield
        return
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle = open(folder / f"{key}.lock", "a")
    except OSError:  # a read-only cache folder: fit without the lock
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def load_entry(kind: str, key: str, names) -> tuple[np.ndarray, dict] | None:
    """The stored ``(values, report)`` of ``key``, or None (off, missing, corrupt or stale: then removed).

    Parameters
    ----------
    kind : str
        The kind the entry must have.
    key : str
        The fit's key (:func:`fit_key`).
    names : sequence of str
        The parameter names the stored values must be of, in order.
    """
    folder = cache_folder()
    path = None if folder is None else _entry_path(folder, key)
    if path is None or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as stored:
            values = np.array(stored["values"], dtype=float)
            meta = json.loads(str(stored["meta"][()]))
        good = (meta.get("key") == key and meta.get("kind") == kind and meta.get("names") == list(names)
                and values.shape == (len(names),) and bool(np.all(np.isfinite(values))))
    except (OSError, ValueError, KeyError, TypeError, EOFError, json.JSONDecodeError, UnicodeDecodeError):
        good = False
    if not good:  # corrupt, truncated by hand or written by other code: rebuild it
        path.unlink(missing_ok=True)
        return None
    return values, meta["report"]


def store_entry(kind: str, key: str, names, values, report: Mapping) -> Path | None:
    """Write the entry of ``key`` atomically; its path (None when the cache is off or not writable).

    Parameters
    ----------
    kind : str
        The kind of model.
    key : str
        The fit's key.
    names : sequence of str
        The parameter names of ``values``.
    values : array_like
        The fitted parameter values, float64.
    report : mapping
        The fit's report as JSON-able data (NaN allowed).
    """
    folder = cache_folder()
    if folder is None:
        return None
    meta = json.dumps({"key": key, "kind": kind, "names": list(names), "report": report})
    buffer = io.BytesIO()
    np.savez(buffer, values=np.asarray(values, dtype=np.float64), meta=np.array(meta))
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return atomic_write_bytes(_entry_path(folder, key), buffer.getvalue())
    except OSError:  # a read-only or full cache folder costs a refit next time, not this fit
        return None


def jsonable_floats(values: Mapping) -> dict:
    """``{name: float}`` with every value a Python float (NaN kept: JSON writes it as NaN).

    Examples
    --------
    >>> jsonable_floats({"a": np.float64(1.5), "b": float("nan")})
    {'a': 1.5, 'b': nan}
    """
    return {str(k): float(v) for k, v in values.items()}
