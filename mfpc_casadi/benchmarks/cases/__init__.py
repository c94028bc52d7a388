"""The benchmark plants, found by ``mfpc-casadi benchmark --plants``: one module each.

Each module of this package registers its :class:`~mfpc_casadi.benchmarks.case.Benchmark` objects
with :func:`register` when imported; the registry imports every module here on first use. To add
a plant, copy ``mfpc_casadi/benchmarks/cases/two_tanks.py`` into a new module of this package,
edit it, and add its reference test (``tests/benchmarks/test_<module>.py``: the published steady
state and linearization).
"""

from __future__ import annotations

import importlib
import pkgutil

from mfpc_casadi.benchmarks.case import Benchmark


class UnknownBenchmarkError(KeyError):
    """No benchmark has that name."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it one readable line
        return str(self.args[0])


_REGISTRY: dict[str, Benchmark] = {}
_DISCOVERED = False


def register(benchmark: Benchmark) -> Benchmark:
    """Add a benchmark to the registry (a name may be registered once)."""
    if not isinstance(benchmark, Benchmark):
        raise TypeError(f"register takes a Benchmark, got {benchmark!r}")
    if benchmark.name in _REGISTRY:
        raise ValueError(f"benchmark {benchmark.name!r} is registered twice")
    _REGISTRY[benchmark.name] = benchmark
    return benchmark


def _discover() -> None:
    global _DISCOVERED
    if not _DISCOVERED:
        _DISCOVERED = True
        for module in pkgutil.iter_modules(__path__):
            importlib.import_module(f"{__name__}.{module.name}")


def names() -> list[str]:
    """All benchmark names, sorted."""
    _discover()
    return sorted(_REGISTRY)


def get(name: str) -> Benchmark:
    """The benchmark called ``name`` (a clear error listing the names otherwise)."""
    _discover()
    if name not in _REGISTRY:
        raise UnknownBenchmarkError(f"unknown benchmark {name!r}; known: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name]
