"""The closed-loop benchmark suite: the paper's question asked of the field's canonical plants.

:mod:`~mfpc_casadi.benchmarks.cases` holds the plants (a registry, one module each, with the
published parameters and operating points); :mod:`~mfpc_casadi.benchmarks.case` says what a
benchmark is; :mod:`~mfpc_casadi.benchmarks.scales` the facts every family starts from,
:mod:`~mfpc_casadi.benchmarks.families` the families, :mod:`~mfpc_casadi.benchmarks.learned` the
learned models, :mod:`~mfpc_casadi.benchmarks.suite` the runner (:func:`run_benchmarks`) and
:mod:`~mfpc_casadi.benchmarks.leaderboard` its table and figures. Importing this package does not
build the plants.
"""

from mfpc_casadi.benchmarks.case import NOMINAL, Benchmark, BenchmarkError
from mfpc_casadi.benchmarks.families import FAMILIES
from mfpc_casadi.benchmarks.leaderboard import Leaderboard
from mfpc_casadi.benchmarks.suite import SIZES, Settings, SuiteError, SuiteSize, run_benchmark, run_benchmarks

__all__ = ["Benchmark", "BenchmarkError", "NOMINAL", "FAMILIES", "Leaderboard", "run_benchmarks", "run_benchmark",
           "SuiteSize", "SIZES", "Settings", "SuiteError"]
