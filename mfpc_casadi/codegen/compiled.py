"""Software in the loop: the generated C controller (:mod:`mfpc_casadi.codegen`), compiled and
run by the simulation engine.

:class:`CompiledController` compiles ``name.c`` with the system C compiler (``cc``, found with
:func:`shutil.which`) into a shared library, loads it with :mod:`ctypes` and follows the
:class:`~mfpc_casadi.controllers.base.Controller` protocol, so :func:`~mfpc_casadi.engine.simulate.simulate`
runs the C code in the closed loop: the check that the firmware computes what Python computes.

Design
------
- *From a controller* (``CompiledController(mc.MFPC(...))``): the C code depends on the run's
  :class:`~mfpc_casadi.controllers.base.ControlSetup` (sample time, bounds, ``u0``), known only at
  ``reset(setup)``; it is generated and compiled there, once per distinct source (the library is
  cached under the source's SHA-256, so the runs of a study compile once).
- *From a directory* (``CompiledController("out/", name="tanks_mfpc")``, the files of
  :func:`~mfpc_casadi.codegen.generate.generate_c`): the baked-in setup is read back from ``name.json`` and
  ``reset`` refuses a run whose setup differs (regenerate for it).
- It logs each loop's estimate of ``F`` (``<y>_F_est``, read by ``name_estimates`` after each
  step; NaN before the first), as the Python controllers do, and a constrained MFPC's solver
  health (a failed QP counted as a fallback); not their other signals.
- The library's state is a ctypes buffer of ``name_state_size()`` bytes; ``step`` hands the loops'
  outputs and set-points (loop order) and returns the input vector when ``name_step`` says it
  changed, ``None`` when held. The engine clips it again, which changes nothing: the C code clips.
- It is compiled with ``-std=c99 -O2 -ffp-contract=off`` (no fused multiply-add: the Python
  arithmetic, operation for operation) unless ``flags`` says otherwise.
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import os
import shutil
import tempfile
from typing import Sequence

import numpy as np

from mfpc_casadi.codegen.generate import check_generatable, generate_c
from mfpc_casadi.codegen.heol import setpoint_digest
from mfpc_casadi.codegen.writer import CodegenError, GeneratedC
from mfpc_casadi.controllers.base import Controller, ControllerError, ControlSetup, Observation
from mfpc_casadi.core import signals
from mfpc_casadi.core.compiler import DEFAULT_FLAGS, cached_library, check_flags, find_compiler


def build_library(generated: GeneratedC, compiler: str | None = None, flags: Sequence[str] = DEFAULT_FLAGS) -> str:
    """The shared library of ``generated``, compiled once per source and flags (cached).

    Parameters
    ----------
    generated : GeneratedC
        What :func:`~mfpc_casadi.codegen.generate.generate_c` wrote.
    compiler : str, optional
        See :func:`find_compiler`.
    flags : sequence of str
        Compiler flags.
    """
    files = {}
    for path in (generated.header, generated.source):
        with open(path, "rb") as f:
            files[os.path.basename(path)] = f.read()
    return cached_library(generated.name, files, os.path.basename(generated.source), compiler, flags)


def read_manifest(directory: str, name: str) -> dict:
    """The settings :func:`~mfpc_casadi.codegen.generate.generate_c` recorded in ``directory/name.json``.

    Parameters
    ----------
    directory : str
        The generated files' directory.
    name : str
        Their prefix.
    """
    path = os.path.join(directory, f"{name}.json")
    if not os.path.exists(path):
        raise CodegenError(f"{path} not found: CompiledController(directory) needs the files of "
                           f"mc.generate_c(controller, setup, directory, name) (pass name= if it is not the "
                           f"only .json there)")
    with open(path) as f:
        return json.load(f)


class CompiledController(Controller):
    """The generated C code of an iP, an MFPC or HEOL, compiled and run in the loop (module docstring).

    Parameters
    ----------
    controller : IntelligentP, MFPC, HEOL or str
        The Python controller (generated at each ``reset`` for the run's setup), or the directory
        of files written by :func:`~mfpc_casadi.codegen.generate.generate_c`.
    setup : ControlSetup, optional
        With a controller: generate and compile now, for this setup (``reset`` then checks the
        run's setup is the same).
    name : str, optional
        The C prefix (default ``"mfpc_ctrl"``; from a directory, the one ``.json`` there).
    precision : {"double", "float"}
        With a controller: the generated arithmetic.
    compiler : str, optional
        The C compiler (default ``$CC`` or ``cc``).
    flags : sequence of str
        Compiler flags of the library (default :data:`DEFAULT_FLAGS`). ``-ffast-math`` (and the
        flags it implies) is refused: the library would switch the whole Python process to
        flush-to-zero arithmetic when loaded, and missing samples would become NaN inputs.
    duration : float, optional
        HEOL (required there): the length of the runs its nominal trajectory is tabulated for
        (:mod:`mfpc_casadi.codegen.heol`); a run longer than that holds the table's last row.

    Attributes
    ----------
    generated : GeneratedC or None
        What was generated (from a controller, after ``reset`` or with ``setup``; its files are kept
        beside the cached library). From a directory: None, the settings are in ``manifest``.
    manifest : dict
        The baked-in settings (:meth:`~mfpc_casadi.codegen.writer.GeneratedC.to_json`).
    state_size : int
        ``sizeof(name_state)`` in bytes (after loading).

    Examples
    --------
    The two-tank iP's C code in the loop, against the Python controller (needs ``cc``):

    >>> import dataclasses
    >>> import numpy as np
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi.reproduce import experiments
    >>> model, ctrl, sc = experiments.get("two_tanks-ip").build()
    >>> short = dataclasses.replace(sc, duration=20.0)
    >>> in_c = mc.simulate(model, CompiledController(ctrl, name="tanks_ip"), short)
    >>> in_python = mc.simulate(model, ctrl, short)
    >>> bool(np.allclose(in_c.u, in_python.u, rtol=1e-12, atol=0.0))
    True
    """

    knowledge = "as the generated controller"

    def __init__(self, controller, setup: ControlSetup | None = None, name: str | None = None,
                 precision: str = "double", compiler: str | None = None, flags: Sequence[str] = DEFAULT_FLAGS,
                 duration: float | None = None):
        super().__init__()
        self._flags = check_flags(flags)
        self._compiler = find_compiler(compiler)  # no compiler: fail now, with the reason
        self._duration = duration
        self._precision = precision
        self.generated: GeneratedC | None = None
        self.manifest: dict | None = None
        self._lib = None
        self._built_for = None
        if isinstance(controller, (str, os.PathLike)):
            directory = os.fspath(controller)
            if name is None:
                found = sorted(f[:-5] for f in os.listdir(directory) if f.endswith(".json"))
                if len(found) != 1:
                    raise CodegenError(f"{directory} holds {len(found)} generated manifests ({found}); pass name=")
                name = found[0]
            self._source_controller = None
            self._directory, self._name = directory, name
            self.manifest = read_manifest(directory, name)
            self._precision = self.manifest["precision"]
            self.name = f"{self.manifest['kind']} (C)"
            self._load_directory()
        else:
            check_generatable(controller)  # refuse an NMPC or a user's controller now, not at the run
            self._source_controller = controller
            self._name = name or "mfpc_ctrl"
            self.name = f"{getattr(controller, 'name', type(controller).__name__)} (C)"
            if setup is not None:
                self._generate(setup)

    # ------------------------------------------------------------------ building
    def _generate(self, setup: ControlSetup) -> None:
        # generated in a scratch directory, kept (with the library) in the cache: one copy per source
        with tempfile.TemporaryDirectory(prefix="mfpc_codegen_") as scratch:
            generated = generate_c(self._source_controller, setup, scratch, self._name, self._precision,
                                   self._duration)
            library = build_library(generated, self._compiler, self._flags)
            shutil.copy(generated.manifest, os.path.dirname(library))
        self.generated = dataclasses.replace(generated, directory=os.path.dirname(library))
        self.manifest = self.generated.to_json()
        self._load(library)
        self._built_for = setup

    def _load_directory(self) -> None:
        m = self.manifest
        spec = GeneratedC(name=m["name"], directory=self._directory, precision=m["precision"], kind=m["kind"],
                          update=m["update"], loops=(), input_names=tuple(m["input_names"]), u0=(), input_lower=(),
                          input_upper=(), sample_time=float(m["sample_time"]),
                          samples_per_period=int(m["samples_per_period"]))
        self._load(build_library(spec, self._compiler, self._flags))

    def _load(self, library: str) -> None:
        lib = ctypes.CDLL(library)
        n, real = self.manifest["name"], self._ctype()
        ptr = ctypes.POINTER(real)
        self._init, self._step = getattr(lib, f"{n}_init"), getattr(lib, f"{n}_step")
        self._init.restype, self._init.argtypes = None, [ctypes.c_void_p]
        self._step.restype = ctypes.c_int
        self._step.argtypes = [ctypes.c_void_p, ptr, ptr, ptr]
        self._estimates = getattr(lib, f"{n}_estimates")
        self._estimates.restype, self._estimates.argtypes = None, [ctypes.c_void_p, ptr]
        size = getattr(lib, f"{n}_state_size")
        size.restype = ctypes.c_ulong
        self.state_size = int(size())
        self._state = ctypes.create_string_buffer(self.state_size)
        m = self.manifest
        self._y_take = [lp["output_index"] for lp in m["loops"]]
        n_loops, n_inputs = len(m["loops"]), len(m["input_names"])
        self._y = (real * n_loops)()
        self._sp = (real * n_loops)()
        self._u = (real * n_inputs)()
        self._F = (real * n_loops)()
        self._F_names = [signals.F_estimate(lp["output"]) for lp in m["loops"]]
        # constrained loops: their QP failures, logged as the Python MFPC logs its solver health
        self._qp_count = getattr(lib, f"{n}_qp_count", None)
        if self._qp_count is not None:
            self._qp_count.restype, self._qp_count.argtypes = ctypes.c_ulong, [ctypes.c_void_p, ctypes.c_int]
        self._lib = lib

    # ------------------------------------------------------------------ pickling
    #: The loaded library and its ctypes buffers, which a pickle leaves out.
    _LOADED = ("_lib", "_init", "_step", "_estimates", "_state", "_y", "_sp", "_u", "_F", "_qp_count", "_y_take",
               "_F_names", "state_size")

    def __getstate__(self) -> dict:
        # ctypes handles do not pickle: the copy loads its library again (the C state of a run is
        # not kept: the next reset starts one)
        return {k: v for k, v in self.__dict__.items() if k not in self._LOADED}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lib = None
        if self._source_controller is None:
            self._load_directory()  # the files generate_c wrote, where they were
        else:
            self._built_for = None  # generated and compiled again at the next reset (or loaded from the cache)

    def _ctype(self):
        return ctypes.c_float if self._precision == "float" else ctypes.c_double

    # ------------------------------------------------------------------ protocol
    def _check_setup(self, setup: ControlSetup) -> None:
        """The run's setup must be the one baked into the code."""
        m = self.manifest
        found = {
            "sample_time": repr(float(setup.sample_time)), "samples_per_period": int(setup.samples_per_period),
            "u0": [repr(float(v)) for v in np.asarray(setup.u0, dtype=float).reshape(-1)],
            "input_lower": [repr(float(v)) for v in np.asarray(setup.input_lower, dtype=float).reshape(-1)],
            "input_upper": [repr(float(v)) for v in np.asarray(setup.input_upper, dtype=float).reshape(-1)],
            "input_names": list(setup.model.input_names),
        }
        for key, value in found.items():
            if m[key] != value:
                raise ControllerError(f"{self.name}: the generated code was made for {key} = {m[key]}, this run has "
                                      f"{value}; regenerate it with mc.generate_c(controller, setup, ...)")
        if m.get("setpoint_digest") is not None:  # HEOL: the table holds one set-point schedule
            taken = [lp["output_index"] for lp in m["loops"]]
            if setpoint_digest(setup, taken, int(m["nominal_samples"])) != m["setpoint_digest"]:
                raise ControllerError(f"{self.name}: the generated HEOL tabulates its nominal trajectory for another "
                                      f"set-point schedule than this run's; regenerate it for this scenario")
        outputs = list(setup.model.output_names)
        for lp in m["loops"]:
            if lp["output_index"] >= len(outputs) or outputs[lp["output_index"]] != lp["output"]:
                raise ControllerError(f"{self.name}: the generated loop {lp['output']}<-{lp['input']} does not match "
                                      f"the model's outputs {outputs}; regenerate it for this model")

    def _reset(self, setup: ControlSetup) -> None:
        if self._source_controller is None:
            self._check_setup(setup)  # the files' baked-in setup must be this run's
        elif self._built_for is not setup:
            self._generate(setup)  # generated for this very setup: nothing to check against
        self._init(self._state)
        self._qp_failures = 0
        self._applied = None
        self._k = 0

    def step(self, obs: Observation) -> np.ndarray | None:
        if obs.k != self._k:
            raise ControllerError(f"{self.name}: step at every sample from k = 0; got k = {obs.k} after "
                                  f"{self._k - 1}")
        self._k += 1
        # in float the C code holds float(u): compare in its precision
        as_real = np.float32 if self._precision == "float" else np.float64
        if self._applied is not None and not np.array_equal(obs.u_applied.astype(as_real),
                                                            self._applied.astype(as_real)):
            # the C code feeds its estimators the input it wrote; a different applied input breaks that
            raise ControllerError(f"{self.name}: the applied input {obs.u_applied.tolist()} is not the one the C "
                                  f"code wrote ({self._applied.tolist()}): apply name_step's u unchanged")
        y = obs.y[self._y_take]
        sp = obs.setpoint[self._y_take]
        for n in range(len(self._y_take)):
            self._y[n], self._sp[n] = y[n], sp[n]
        rc = self._step(self._state, self._y, self._sp, self._u)
        u = np.array(self._u[:], dtype=float)
        self._estimates(self._state, self._F)
        for name, value in zip(self._F_names, self._F):
            self.signals[name] = float(value)
        if self._qp_count is not None and rc == 1:  # a constrained MFPC moved (a control instant)
            failures = int(self._qp_count(self._state, 2))
            failed, self._qp_failures = failures > self._qp_failures, failures
            self.signals[signals.SOLVER_SUCCESS] = 0.0 if failed else 1.0
            self.signals[signals.FALLBACK] = 1.0 if failed else 0.0
        if rc < 0:
            raise ControllerError(f"{self.name}: the generated code reported a fault at t = {obs.t:g} (a non-finite "
                                  f"estimate, or a plan on a NaN set-point), where the Python controller raises")
        self._applied = u
        return u if rc else None
