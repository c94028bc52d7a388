"""Checks of settings shared by every module: one definition each, one wording of the error.

Each function validates one kind of value and raises the ``ValueError`` subclass its caller
names (``error=``), with a message that names the bad value and what would work. Foundation
code: it imports nothing from the rest of the package, so any module may use it.

Examples
--------
>>> check_alpha(5.0, "loop h2<-u")
5.0
>>> whole_multiple(3.0, 0.1, "window", "sample_time")
30
"""

from __future__ import annotations

import math
import numbers
from typing import Mapping, Sequence

import numpy as np



def short_repr(value) -> str:
    """``repr(value)`` cut to 60 characters: a bad value as an error message quotes it.

    Examples
    --------
    >>> len(short_repr([0.5] * 40)), short_repr([0.5] * 40)[-3:]
    (60, '...')
    """
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."

def check_alpha(alpha, owner: str = "", error: type[ValueError] = ValueError) -> float:
    """``alpha`` of an ultra-local model as a float: finite and non-zero (its sign is the loop's).

    Examples
    --------
    >>> check_alpha(0.0, "loop y<-u")
    Traceback (most recent call last):
    ...
    ValueError: loop y<-u: alpha must be finite and non-zero, got 0.0
    >>> check_alpha("1")
    Traceback (most recent call last):
    ...
    ValueError: alpha must be a number, got the string '1'; write 1 without quotes
    """
    prefix = f"{owner}: " if owner else ""
    if isinstance(alpha, (str, bytes)):
        # float("1") would quietly turn a mistyped setting into a gain
        raise error(f"{prefix}alpha must be a number, got the string {alpha!r}; write {alpha.strip()} without quotes"
                    if isinstance(alpha, str) and _is_number_text(alpha) else f"{prefix}alpha must be a number, got {alpha!r}")
    try:
        value = float(alpha)
    except (TypeError, ValueError):
        raise error(f"{prefix}alpha must be a number, got {alpha!r}") from None
    if isinstance(alpha, bool) or not math.isfinite(value) or value == 0.0:
        raise error(f"{prefix}alpha must be finite and non-zero, got {alpha!r}")
    return value


def _is_number_text(text) -> bool:
    try:
        float(text)
    except (TypeError, ValueError):
        return False
    return True


#: Orders of the ultra-local model ``y^(order) = F + alpha u`` the toolkit handles.
ORDERS = (1, 2)


def check_order(order, owner: str = "", error: type[ValueError] = ValueError) -> int:
    """The ultra-local model's order as an int, 1 or 2 (strict: ``True`` or ``2.0`` are not orders).

    Examples
    --------
    >>> check_order(2)
    2
    >>> check_order(3, "loop y<-u")
    Traceback (most recent call last):
    ...
    ValueError: loop y<-u: order must be 1 or 2, got 3
    """
    if isinstance(order, (bool, np.bool_)) or not isinstance(order, numbers.Integral) or int(order) not in ORDERS:
        prefix = f"{owner}: " if owner else ""
        raise error(f"{prefix}order must be 1 or 2, got {order!r}")
    return int(order)


def positive(name: str, value, error: type[ValueError] = ValueError, allow_inf: bool = False) -> float:
    """A positive number (finite unless ``allow_inf``), as a float.

    Any real number type counts (``np.float32(10)`` is 10.0); a string does not, even a
    numeric one (``"10"`` is a mistake to name, not to convert).

    Examples
    --------
    >>> positive("duration", np.float32(10))
    10.0
    >>> positive("duration", "10")
    Traceback (most recent call last):
    ...
    ValueError: duration must be a positive number, got '10'
    """
    if isinstance(value, (str, bytes)):
        raise error(f"{name} must be a positive number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a positive number, got {value!r}") from None
    if isinstance(value, bool) or not v > 0 or math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise error(f"{name} must be a positive{'' if allow_inf else ' finite'} number, got {value!r}")
    return v


def whole_multiple(value: float, base: float, value_name: str, base_name: str,
                   error: type[ValueError] = ValueError, minimum: int = 1) -> int:
    """``value / base`` as an integer ``>= minimum``; an error unless ``value`` is a whole multiple of ``base``.

    Examples
    --------
    >>> whole_multiple(0.25, 0.1, "control_period", "sample_time")
    Traceback (most recent call last):
    ...
    ValueError: control_period 0.25 is not a whole multiple of sample_time 0.1
    """
    positive(base_name, base, error)
    positive(value_name, value, error)
    ratio = float(value) / float(base)
    if not math.isfinite(ratio):
        raise error(f"{value_name} {value} / {base_name} {base} is not finite")
    n = int(round(ratio))
    if abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise error(f"{value_name} {value} is not a whole multiple of {base_name} {base}")
    if n < minimum:
        raise error(f"{value_name} {value} spans {n} {base_name}(s); at least {minimum} needed")
    return n


def per_name(name: str, value, names: Sequence[str], error: type[ValueError] = ValueError,
             default: float | None = None) -> np.ndarray:
    """One float per name from a scalar, a sequence in ``names`` order or a ``{name: value}`` mapping.

    A mapping may leave names out when ``default`` is given.

    Examples
    --------
    >>> per_name("noise_std", {"h2": 0.1}, ["h1", "h2"], default=0.0).tolist()
    [0.0, 0.1]
    """
    names = list(names)
    if isinstance(value, Mapping):
        unknown = [k for k in value if k not in names]
        if unknown:
            raise error(f"{name} given for {unknown}, not among {names}")
        missing = [k for k in names if k not in value]
        if missing and default is None:
            raise error(f"{name} misses {missing}")
        arr = np.array([float(value.get(k, default)) for k in names])
    elif np.ndim(value) == 0:
        arr = np.full(len(names), float(value))
    else:
        arr = np.asarray(value, dtype=float).reshape(-1)
        if arr.size != len(names):
            raise error(f"{name} needs {len(names)} values {names}, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise error(f"{name} must be finite, got {arr.tolist()}")
    return arr


def weight_matrix(name: str, value, n: int, definite: bool = False, allow_none: bool = False,
                  error: type[ValueError] = ValueError) -> np.ndarray | None:
    """A quadratic-cost weight as a symmetric ``(n, n)`` PSD (or PD) matrix, checked.

    Parameters
    ----------
    name : str
        Named in the error messages (``"Q"``, ``"R"``, ...).
    value : float, sequence or array
        A scalar (times the identity), ``n`` diagonal entries or an ``(n, n)`` matrix.
    n : int
        Expected size.
    definite : bool
        Require positive definite (e.g. an input weight that must make the QP strictly convex).
    allow_none : bool
        Return None for ``value=None`` (an optional weight) instead of a zero matrix.
    error : type
        The ``ValueError`` subclass raised (each caller names its own).

    Examples
    --------
    >>> weight_matrix("R", [1.0, 2.0], 2)
    array([[1., 0.],
           [0., 2.]])
    """
    if value is None:
        return None if allow_none else np.zeros((n, n))
    M = np.asarray(value, dtype=float)
    if M.ndim == 0:
        M = float(M) * np.eye(n)
    elif M.ndim == 1:
        if M.size != n:
            raise error(f"{name} has {M.size} diagonal entries, expected {n}")
        M = np.diag(M)
    elif M.shape != (n, n):
        raise error(f"{name} has shape {M.shape}, expected ({n}, {n})")
    if not np.all(np.isfinite(M)):
        raise error(f"{name} has non-finite entries")
    scale = max(1.0, float(np.abs(M).max()))
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-12 * scale):
        raise error(f"{name} must be symmetric, got {M.tolist()}")
    M = 0.5 * (M + M.T)
    low = float(np.linalg.eigvalsh(M).min())
    if definite and low <= 1e-12 * scale:
        raise error(f"{name} must be positive definite; smallest eigenvalue {low:.3g}")
    if low < -1e-12 * scale:
        raise error(f"{name} must be positive semidefinite; smallest eigenvalue {low:.3g}")
    return M


def point_vectors(plant, operating_point, error: type[ValueError] = ValueError) -> tuple[np.ndarray, np.ndarray]:
    """``(x, u)`` of ``plant`` from an ``(x, u)`` pair or one mapping of states and inputs (what
    :meth:`~mfpc_casadi.core.plant.Plant.steady_state` returns).

    Examples
    --------
    >>> from mfpc_casadi import plants
    >>> x, u = point_vectors(plants.two_tanks(), {"h1": 1.0, "h2": 2.0, "u": 0.5})
    >>> x.tolist(), u.tolist()
    ([1.0, 2.0], [0.5])
    >>> point_vectors(plants.two_tanks(), {"h2": 2.0})
    Traceback (most recent call last):
    ...
    ValueError: the operating point lacks ['h1', 'u']: give every state and input of plant 'two_tanks' (e.g. plant.steady_state(...)) or an (x, u) pair
    """
    if isinstance(operating_point, Mapping):
        missing = [n for n in (*plant.state_names, *plant.input_names) if n not in operating_point]
        if missing:
            raise error(f"the operating point lacks {missing}: give every state and input of plant {plant.name!r} "
                        f"(e.g. plant.steady_state(...)) or an (x, u) pair")
        return (np.array([operating_point[n] for n in plant.state_names], dtype=float),
                np.array([operating_point[n] for n in plant.input_names], dtype=float))
    try:
        x, u = operating_point
    except (TypeError, ValueError):
        raise error(f"operating_point must be (x, u) or a mapping of states and inputs, got "
                    f"{operating_point!r}") from None
    try:
        return plant.state_vector(x), plant.input_vector(u)
    except ValueError as err:  # a PlantError is a ValueError
        raise error(f"operating point of plant {plant.name!r}: {err}") from None


def loop_pairs(plant, loops, error: type[ValueError] = ValueError) -> list[tuple[str, str]]:
    """The ``(output, input)`` pairs of decentralized loops, from pairs or ``{output: input}``:
    names of the plant, each output and each input in one loop only.

    Examples
    --------
    >>> from mfpc_casadi import plants
    >>> loop_pairs(plants.cstr(), {"c": "Tc", "h": "F"})
    [('c', 'Tc'), ('h', 'F')]
    >>> loop_pairs(plants.cstr(), [("c", "Tc"), ("h", "Tc")])
    Traceback (most recent call last):
    ...
    ValueError: input(s) ['Tc'] appear in more than one loop: each loop pairs its own output with its own input
    """
    items = list(loops.items()) if isinstance(loops, Mapping) else list(loops)
    if not items:
        raise error("loops is empty: give (output, input) pairs, e.g. [('h2', 'u')]")
    for item in items:
        if not (isinstance(item, tuple) and len(item) == 2 and all(isinstance(v, str) for v in item)):
            raise error(f"each loop must be an (output, input) pair of names, got {item!r}")
        output, input_name = item
        if output not in plant.output_names:
            raise error(f"{output!r} is not a measured output of plant {plant.name!r}; outputs: "
                        f"{list(plant.output_names)}")
        if input_name not in plant.input_names:
            raise error(f"{input_name!r} is not an input of plant {plant.name!r}; inputs: {list(plant.input_names)}")
    for k, what in ((0, "output"), (1, "input")):
        names = [item[k] for item in items]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise error(f"{what}(s) {twice} appear in more than one loop: each loop pairs its own output with its "
                        f"own input")
    return items
