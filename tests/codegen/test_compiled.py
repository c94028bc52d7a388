"""The generated C in ``mc.compare`` ("simulate and compare run the C code in the loop"):
a CompiledController is one more controller of a study, sequential or in worker processes, and
its rows equal the Python controller's."""

import dataclasses
import functools
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from tests.codegen.test_model_free import needs_cc

import mfpc_casadi as mc
from mfpc_casadi.codegen.compiled import CompiledController
from mfpc_casadi.reproduce import experiments


def python_controller(experiment):
    """A fresh controller of ``experiment`` (module level: worker processes unpickle it)."""
    return experiments.get(experiment).build()[1]


def compiled_controller(experiment, name, duration=None):
    """The C code of ``experiment``'s controller, generated at each run's reset."""
    return CompiledController(python_controller(experiment), name=name, duration=duration)


def columns(table, controller):
    rows = table[table["controller"] == controller].sort_values(["scenario", "seed"])
    return rows.reset_index(drop=True)


def check_same_rows(comparison, python_name, c_name, metrics):
    table = comparison.table
    py, c = columns(table, python_name), columns(table, c_name)
    assert len(py) == len(c) > 0
    assert list(py["status"]) == list(c["status"]) and set(py["status"]) == {"ok"}
    assert py[metrics[0]].max() > 0  # a metric that measures something
    for metric in metrics:
        np.testing.assert_allclose(c[metric].to_numpy(float), py[metric].to_numpy(float), rtol=1e-12, atol=0.0)


@needs_cc
def test_compare_runs_the_generated_code_beside_the_python_controller():
    model, _, sc = experiments.get("two_tanks-mfpc").build()
    scenarios = {"nominal": dataclasses.replace(sc, duration=150.0),
                 "noisier": dataclasses.replace(sc, duration=150.0, noise_std=0.2)}
    comparison = mc.compare(model, {"MFPC": functools.partial(python_controller, "two_tanks-mfpc"),
                                    "MFPC (C)": functools.partial(compiled_controller, "two_tanks-mfpc", "cmp_mfpc")},
                            scenarios, seeds=3, progress=False)
    check_same_rows(comparison, "MFPC", "MFPC (C)", ["h2.iae", "h2.max_abs_error", "u.total_variation"])


@needs_cc
def test_compare_in_worker_processes_with_heol():
    model, _, sc = experiments.get("cstr-heol").build()
    with ProcessPoolExecutor(max_workers=2) as pool:
        comparison = mc.compare(model, {"HEOL": functools.partial(python_controller, "cstr-heol"),
                                        "HEOL (C)": functools.partial(compiled_controller, "cstr-heol", "cmp_heol",
                                                                      sc.duration)},
                                sc, seeds=2, executor=pool, progress=False)
    check_same_rows(comparison, "HEOL", "HEOL (C)", ["c.iae", "h.iae", "Tc.total_variation", "F.total_variation"])
