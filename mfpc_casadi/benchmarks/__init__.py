"""The closed-loop benchmark suite: the paper's question asked of the field's canonical plants.

:mod:`~mfpc_casadi.benchmarks.cases` holds the plants (a registry, one module each, with the
published parameters and operating points); :mod:`~mfpc_casadi.benchmarks.case` says what a
benchmark is. Importing this package does not build the plants.
"""

from mfpc_casadi.benchmarks.case import NOMINAL, Benchmark, BenchmarkError

__all__ = ["Benchmark", "BenchmarkError", "NOMINAL"]
