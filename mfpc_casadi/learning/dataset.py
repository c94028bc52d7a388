"""Sampled input–output data for identification: one :class:`Dataset` from arrays, a CSV or a run.

A dataset is ``n`` samples at a uniform ``sample_time``: inputs ``u[k]`` (held over
``[t_k, t_k + sample_time)``, zero-order hold, as the closed-loop engine applies them) and
measured outputs ``y[k]`` at ``t_k``. Every model's ``fit`` (:class:`mfpc_casadi.GreyBoxModel`,
:class:`mfpc_casadi.ArxModel`, :class:`mfpc_casadi.NeuralStateSpace`) takes one, and checks its names
against the plant's, so a column can never be fitted to the wrong variable.

Examples
--------
>>> import numpy as np
>>> import mfpc_casadi as mc
>>> data = mc.Dataset(u=np.ones((5, 1)), y=np.arange(5.0)[:, None], sample_time=4.0,
...                   input_names=["u"], output_names=["h2"])
>>> len(data), float(data.t[-1])
(5, 16.0)
>>> est, held_out = data.split(0.6)
>>> len(est), len(held_out), float(held_out.t[0])
(3, 2, 0.0)
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

#: Relative spread of the time steps under which a time axis counts as uniform.
UNIFORM_RTOL = 1e-6


class DataError(ValueError):
    """Data that cannot be used as given (non-finite values, mismatched lengths or names)."""


def _names(kind: str, names, width: int) -> tuple[str, ...]:
    if isinstance(names, str):
        names = [names]
    names = tuple(str(n) for n in names)
    if len(names) != width:
        raise DataError(f"{len(names)} {kind} name(s) {list(names)} for {width} {kind} column(s)")
    if len(set(names)) != len(names):
        raise DataError(f"{kind} names must be distinct, got {list(names)}")
    return names


def _matrix(kind: str, values) -> np.ndarray:
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise DataError(f"{kind} must be numbers, got {type(values).__name__}") from None
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] == 0:
        raise DataError(f"{kind} must be a non-empty (n_samples, n_{kind}) array, got shape {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DataError(f"{kind} hold {int(bad.sum())} NaN or infinite value(s), the first at sample {row}, "
                        f"column {col} ({a[row, col]}); drop or interpolate them before fitting")
    return a


def _sample_time_of(t: np.ndarray) -> float:
    """The step of a uniform time axis, or a :class:`DataError` naming the first irregular step."""
    if t.ndim != 1 or len(t) < 2:
        raise DataError(f"a time axis needs at least 2 instants, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise DataError("the time axis holds NaN or infinite values")
    steps = np.diff(t)
    dt = float(np.median(steps))
    if dt <= 0:
        raise DataError("the time axis must increase")
    off = np.abs(steps - dt) > UNIFORM_RTOL * dt
    if off.any():
        k = int(np.argmax(off))
        raise DataError(f"the time axis is not uniform: step {k} is {steps[k]:g}, the median step is {dt:g}; "
                        "resample the data to a uniform sample_time first")
    return dt


@dataclass(frozen=True, eq=False)
class Dataset:
    """Uniformly sampled input–output data.

    Parameters
    ----------
    u : array_like
        Inputs, ``(n, n_inputs)`` (a 1-D array is one input). ``u[k]`` is held from ``t[k]``
        to ``t[k + 1]``.
    y : array_like
        Measured outputs, ``(n, n_outputs)``, at ``t[k]``.
    sample_time : float
        Type: float > 0. Time between samples, in the plant's time unit.
    input_names, output_names : sequence of str
        Column names; models are matched to them by name.
    units : mapping of str to str, optional
        Units of the columns and of ``"time"``. Default: none.
    name : str, optional
        Short label (figures, tables).
    source : str, optional
        Where the data come from (a citation, a DOI, a run's label).
    t0 : float, optional
        Time of the first sample. Default: 0.

    Raises
    ------
    DataError
        Non-finite values, inputs and outputs of different lengths, a non-positive sample time,
        names that do not match the columns.
    """

    u: np.ndarray
    y: np.ndarray
    sample_time: float
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    units: Mapping[str, str] = field(default_factory=dict)
    name: str = ""
    source: str = ""
    t0: float = 0.0

    def __post_init__(self):
        u, y = _matrix("inputs", self.u), _matrix("outputs", self.y)
        if len(u) != len(y):
            raise DataError(f"inputs have {len(u)} samples and outputs {len(y)}: they must have the same length")
        ts = self.sample_time
        if not isinstance(ts, numbers.Real) or isinstance(ts, bool) or not math.isfinite(ts) or ts <= 0:
            raise DataError(f"sample_time must be a finite number > 0, got {ts!r}")
        u.setflags(write=False)
        y.setflags(write=False)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "sample_time", float(ts))
        object.__setattr__(self, "input_names", _names("input", self.input_names, u.shape[1]))
        object.__setattr__(self, "output_names", _names("output", self.output_names, y.shape[1]))
        object.__setattr__(self, "units", dict(self.units or {}))
        object.__setattr__(self, "t0", float(self.t0))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_arrays(cls, t, u, y, input_names: Sequence[str], output_names: Sequence[str], **kwargs) -> "Dataset":
        """A dataset from a time axis and arrays; the sample time is read off ``t``, which must be uniform.

        Examples
        --------
        >>> import numpy as np, mfpc_casadi as mc
        >>> mc.Dataset.from_arrays([0, 2, 4], [1, 1, 0], [0.0, 0.5, 0.9], ["u"], ["h2"]).sample_time
        2.0
        """
        t = np.asarray(t, dtype=float)
        dt = _sample_time_of(t)
        n = len(_matrix("inputs", u))
        if len(t) != n:
            raise DataError(f"the time axis has {len(t)} instants and the inputs {n} samples")
        return cls(u=u, y=y, sample_time=dt, input_names=input_names, output_names=output_names,
                   t0=float(t[0]), **kwargs)

    @classmethod
    def from_csv(cls, path, inputs: Sequence[str], outputs: Sequence[str], *, time: str | None = None,
                 sample_time: float | None = None, input_names: Sequence[str] | None = None,
                 output_names: Sequence[str] | None = None, **kwargs) -> "Dataset":
        """A dataset from columns of a CSV file (with a header row).

        Parameters
        ----------
        path : path-like
            The CSV file.
        inputs, outputs : sequence of str
            Column names of the inputs and outputs.
        time : str, optional
            Column of the time axis (uniform). Give it or ``sample_time``.
        sample_time : float, optional
            Time between rows, when the file has no time column.
        input_names, output_names : sequence of str, optional
            Names in the dataset (to match a plant). Default: the column names.
        **kwargs
            ``units``, ``name``, ``source``.
        """
        import pandas as pd

        frame = pd.read_csv(Path(path))
        wanted = [*inputs, *outputs, *([time] if time else [])]
        missing = [c for c in wanted if c not in frame.columns]
        if missing:
            raise DataError(f"{path}: no column(s) {missing}; columns: {list(frame.columns)}")
        if (time is None) == (sample_time is None):
            raise DataError("give the time column (time=...) or the sample time (sample_time=...), not both or neither")
        kwargs.setdefault("name", Path(path).stem)
        names = dict(input_names=input_names or list(inputs), output_names=output_names or list(outputs))
        u, y = frame[list(inputs)].to_numpy(float), frame[list(outputs)].to_numpy(float)
        if time is not None:
            return cls.from_arrays(frame[time].to_numpy(float), u, y, **names, **kwargs)
        return cls(u=u, y=y, sample_time=sample_time, **names, **kwargs)

    @classmethod
    def from_result(cls, result, *, measured: bool = True) -> "Dataset":
        """The inputs applied and the outputs measured (or, ``measured=False``, the noise-free ones) of a run.

        The last instant of a run has no input interval after it and is dropped.
        """
        y = result.y_meas if measured else result.y_true
        return cls.from_arrays(result.t[:-1], result.u[:-1], y[:-1], result.input_names, result.output_names,
                               units=dict(result.units), name=result.experiment_name or result.scenario_name,
                               source=f"simulated: {result.plant_name}, {result.controller_name}, seed {result.seed}")

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return len(self.u)

    @property
    def t(self) -> np.ndarray:
        """Sample instants, ``t0 + k * sample_time``."""
        return self.t0 + self.sample_time * np.arange(len(self))

    def window(self, start: int, stop: int | None = None) -> "Dataset":
        """Samples ``start`` to ``stop`` (Python slice rules, step 1), with their own ``t0``."""
        stop = len(self) if stop is None else stop
        k = range(len(self))[start:stop]
        if len(k) == 0:
            raise DataError(f"window({start}, {stop}) of a {len(self)}-sample dataset is empty")
        return Dataset(u=self.u[k.start:k.stop], y=self.y[k.start:k.stop], sample_time=self.sample_time,
                       input_names=self.input_names, output_names=self.output_names, units=self.units,
                       name=self.name, source=self.source, t0=float(self.t[k.start]))

    def split(self, fraction: float) -> tuple["Dataset", "Dataset"]:
        """The first ``fraction`` of the samples and the rest (e.g. fitting and held-out parts).

        Both parts restart at ``t0 = 0`` so each can be simulated on its own.
        """
        if not 0.0 < fraction < 1.0:
            raise DataError(f"split fraction must lie in (0, 1), got {fraction!r}")
        cut = int(round(fraction * len(self)))
        if cut < 1 or cut >= len(self):
            raise DataError(f"split({fraction}) of {len(self)} samples leaves an empty part")
        first, rest = self.window(0, cut), self.window(cut)
        return first, Dataset(u=rest.u, y=rest.y, sample_time=rest.sample_time, input_names=rest.input_names,
                              output_names=rest.output_names, units=rest.units, name=rest.name,
                              source=rest.source)

    def check_against(self, plant) -> None:
        """Raise :class:`DataError` unless the plant has every input and output of the data by name."""
        missing_u = [n for n in self.input_names if n not in plant.input_names]
        lacking_u = [n for n in plant.input_names if n not in self.input_names]
        missing_y = [n for n in self.output_names if n not in plant.output_names]
        if missing_u or lacking_u or missing_y:
            raise DataError(
                f"data {self.name or '(unnamed)'} do not match plant {plant.name!r}: data inputs "
                f"{list(self.input_names)}, plant inputs {list(plant.input_names)}; data outputs "
                f"{list(self.output_names)}, plant outputs {list(plant.output_names)}. Rename the columns "
                "(input_names=/output_names=) or the plant's variables")

    def inputs_for(self, plant) -> np.ndarray:
        """The inputs in the plant's input order, ``(n, n_inputs)``."""
        self.check_against(plant)
        return self.u[:, [self.input_names.index(n) for n in plant.input_names]]

    def to_frame(self):
        """A pandas ``DataFrame``: ``time``, the inputs, the outputs."""
        import pandas as pd

        return pd.DataFrame({"time": self.t, **{n: self.u[:, i] for i, n in enumerate(self.input_names)},
                             **{n: self.y[:, i] for i, n in enumerate(self.output_names)}})

    def __repr__(self) -> str:
        return (f"Dataset({self.name or 'unnamed'}: {len(self)} samples every {self.sample_time:g}, "
                f"inputs {list(self.input_names)}, outputs {list(self.output_names)})")
