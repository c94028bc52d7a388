"""Datasets shipped with the toolkit.

Examples
--------
>>> from mfpc_casadi.learning import data as datasets
>>> estimation, validation = datasets.cascaded_tanks()
>>> len(estimation), len(validation), estimation.sample_time
(1024, 1024, 4.0)
"""

from __future__ import annotations

from importlib import resources

from mfpc_casadi.learning.dataset import Dataset

CASCADED_TANKS_CITATION = (
    "M. Schoukens, P. Mattsson, T. Wigren, J.-P. Noël, 'Cascaded tanks benchmark combining soft and hard "
    "nonlinearities', Workshop on Nonlinear System Identification Benchmarks, 2016; data: 4TU.ResearchData, "
    "DOI 10.4121/12960104"
)

#: Saturation level of the benchmark's level sensor (V).
CASCADED_TANKS_SENSOR_MAX = 10.0


def cascaded_tanks() -> tuple[Dataset, Dataset]:
    """The Cascaded Tanks benchmark's estimation and validation records (real measurements).

    Input ``u``: pump voltage (V); output ``h2``: lower-tank level sensor (V, saturating at
    10 V); 1,024 samples each at 4 s. Fit on the estimation record only; the validation record
    is for the final free-run comparison (its first samples may serve to estimate the initial
    state). Citation: :data:`CASCADED_TANKS_CITATION`.
    """
    import pandas as pd

    with resources.files(__package__).joinpath("cascaded_tanks.csv").open("r") as f:
        frame = pd.read_csv(f)
    sample_time = float(frame["Ts"].iloc[0])
    units = {"u": "V", "h2": "V", "time": "s"}
    return tuple(
        Dataset(u=frame[f"u{part}"].to_numpy(float), y=frame[f"y{part}"].to_numpy(float), sample_time=sample_time,
                input_names=["u"], output_names=["h2"], units=units, name=f"cascaded_tanks-{label}",
                source=CASCADED_TANKS_CITATION)
        for part, label in (("Est", "estimation"), ("Val", "validation"))
    )
