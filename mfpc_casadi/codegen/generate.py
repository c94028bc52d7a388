"""Generated, dependency-free C for the model-free controllers and HEOL: :func:`generate_c`.

Model-free control's promise is a controller trivial to run on the smallest hardware: per loop an
FIR filter over a window of ``N + 1`` samples (the algebraic estimator,
:mod:`mfpc_casadi.model_free.estimation`) and one line of arithmetic (the iP move
:func:`~mfpc_casadi.controllers.model_free.ip_law`, the MFPC's first optimal move or its played plan).
:func:`generate_c` writes that controller, for one :class:`~mfpc_casadi.controllers.base.ControlSetup`,
as ``name.h`` / ``name.c``: C99, no dynamic memory, nothing beyond ``<math.h>``.

What is generated
-----------------
Everything the setup fixes is a constant, printed with 17 significant digits (``repr(float)``,
so a double constant is the Python value bit for bit): the estimator weights, ``alpha``, the gains
``K`` (``K = lambda coth(lambda H)`` for the MFPC, computed here by
:func:`~mfpc_casadi.model_free.optimal.mfpc_gain`), the sample time, the control period in samples, the input
bounds, the held input ``u0`` and the plausible range of each measured output
(:meth:`~mfpc_casadi.controllers.base.Controller.screen`). The state struct ``name_state`` holds
what changes: per loop a ring buffer of ``N + 1`` outputs and ``N`` inputs (one copy, the window
read in two segments: half the memory of the Python double-written buffer), the counters of the
start-up, the last estimate, the phase within the control period and the input last applied.

The interface, one call per measurement sample::

    void name_init(name_state *s);          /* once, at power-up */
    void name_reset(name_state *s);         /* restart a run: empty windows, u = u0 */
    int  name_step(name_state *s, const name_real *y, const name_real *setpoint, name_real *u);
    unsigned long name_state_size(void);    /* sizeof(name_state), for a caller without the header */
    void name_estimates(const name_state *s, name_real *F);  /* telemetry: each loop's latest F */

``y`` and ``setpoint`` hold the measured output and the set-point of each *loop*, in the
controller's loop order (``NAME_N_LOOPS`` values; a NaN is a missing sample, a NaN set-point
holds the input); ``u`` receives the full input vector (``NAME_N_INPUTS`` values, in the model's
input order), already clipped to the input bounds: the C code assumes that what it writes is what
the actuator applies over the next sample (the estimator is fed it, as the Python controller is
fed ``u_applied``). ``name_step`` returns 1 when ``u`` changed, 0 when the input is held and -1 when
the Python controller would have raised (a non-finite estimate, or a plan on a NaN set-point;
the input is then held). ``name_real`` is ``double`` or, with ``precision="float"``, ``float``.

Exactness
---------
The C code performs the Python controller's floating-point operations in the same order, except
the window's dot products (numpy's BLAS sums in its own order; the C in four partial sums,
for speed), and, for ``update="play"``,
``exp``/``sinh`` of the C library instead of numpy's: both differ by rounding only, and the
closed loop is stable, so a whole run agrees to about 1e-14 relative (the tests ask 1e-12).
Compile without ``-ffast-math`` to keep that: it lets the compiler re-associate the sums and
assume no NaN, which breaks the missing-sample test ``isfinite(y)``. Constrained loops solve their
QP with another algorithm than the Python controller's daqp, so they agree to the solvers'
tolerances instead (:mod:`mfpc_casadi.codegen.constrained`).

Scope
-----
:class:`~mfpc_casadi.controllers.ip.IntelligentP` and :class:`~mfpc_casadi.controllers.mfpc.MFPC`
on the scenario's set-points (no ``references``), start-ups ``"wait"`` and ``"steady"``, loops of
order 1 and 2 (the iPD move ``-(F + K_P e + K_D dy_est/dt) / alpha``, its ``dy/dt`` estimated
over the window, a missing sample predicted on the model's parabola); the MFPC with a receding
horizon, unconstrained, every update mode (``"hold"``, ``"feedback"``, and ``"play"`` for order 1), and
constrained loops (``MFPCLoop(constrained=True)``, ``"hold"``; double precision: a QP per move,
:mod:`mfpc_casadi.codegen.constrained`).
:class:`~mfpc_casadi.controllers.heol.HEOL` (both updates, set-points or ``references``) with its
nominal trajectory tabulated for a run of a given ``duration`` (:mod:`mfpc_casadi.codegen.heol`).
Anything else (a shrinking horizon, constrained loops in float, references of an iP/MFPC, the MPCs,
a user's controller or a subclass) is refused with a :class:`CodegenError` naming it.

How
---
Each kind of controller has its writer (:mod:`mfpc_casadi.codegen.writer`: the registry, the
shared skeleton, the C templates): :func:`describe` looks the controller's type up, the writer
computes the constants, and :func:`generate_c` writes its two files and the manifest.
"""

from __future__ import annotations

import json
import os

from mfpc_casadi.codegen.writer import (PRECISIONS, CodegenError, GeneratedC, Writer, check_c_name,
                                        writer_for)
from mfpc_casadi.controllers.base import ControlSetup
from mfpc_casadi.engine.simulate import control_setup


def check_generatable(controller) -> tuple[str, str]:
    """``(kind, update)`` of a controller the generator covers; a :class:`CodegenError` saying why not.

    Parameters
    ----------
    controller : Controller
        Any controller (module docstring: what can be generated).

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> check_generatable(mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)]))
    ('iP', 'hold')
    """
    writer = writer_for(controller)
    return writer.kind, writer.check(controller)


def _written_by(controller, setup: ControlSetup, name: str, precision: str, directory,
                duration) -> tuple[Writer, GeneratedC]:
    """The controller's writer and the constants it bakes in (every refusal raised here)."""
    name = check_c_name(name)
    if precision not in PRECISIONS:
        raise CodegenError(f"precision {precision!r} is not one of {PRECISIONS}")
    if not isinstance(setup, ControlSetup):
        raise CodegenError(f"setup must be the ControlSetup the controller is run with, got {type(setup).__name__}")
    writer = writer_for(controller)
    return writer, writer.describe(controller, setup, name, precision, directory, duration)


def describe(controller, setup: ControlSetup, name: str = "controller", precision: str = "double",
             directory: str = ".", duration: float | None = None) -> GeneratedC:
    """The constants :func:`generate_c` bakes in, without writing anything.

    Parameters
    ----------
    controller : IntelligentP, MFPC or HEOL
        The controller (module docstring: what can be generated).
    setup : ControlSetup
        The setup it is run with (sample time, control period, bounds, ``u0``).
    name : str
        The C prefix (:func:`~mfpc_casadi.codegen.writer.check_c_name`).
    precision : {"double", "float"}
        The C arithmetic.
    directory : str
        Where the files would go.
    duration : float, optional
        HEOL only (required there): the length of the run its nominal trajectory is tabulated over.

    Returns
    -------
    GeneratedC
        The settings; a :class:`CodegenError` where the controller cannot be generated.

    Examples
    --------
    >>> from mfpc_casadi.reproduce import experiments
    >>> model, ctrl, sc = experiments.get("two_tanks-ip").build()
    >>> spec = describe(ctrl, scenario_setup(model, sc), "tanks_ip")
    >>> spec.kind, spec.update, [lp.output for lp in spec.loops]
    ('iP', 'hold', ['h2'])
    """
    return _written_by(controller, setup, name, precision, directory, duration)[1]


def scenario_setup(model, scenario) -> ControlSetup:
    """The :class:`~mfpc_casadi.controllers.base.ControlSetup` :func:`~mfpc_casadi.engine.simulate.simulate`
    gives a controller for ``scenario`` (what to generate the C code for, before the run).

    Parameters
    ----------
    model : Plant
        The controller's model (``simulate``'s ``plant``).
    scenario : Scenario
        The run's scenario.

    Examples
    --------
    >>> from mfpc_casadi.reproduce import experiments
    >>> model, ctrl, sc = experiments.get("cstr-mfpc").build()
    >>> setup = scenario_setup(model, sc)
    >>> setup.sample_time, setup.samples_per_period
    (0.1, 10)
    """
    return control_setup(model, scenario)


def generate_c(controller, setup: ControlSetup, directory: str, name: str, precision: str = "double",
               duration: float | None = None) -> GeneratedC:
    """Write ``controller`` for ``setup`` as dependency-free C99: ``name.h``, ``name.c`` (and ``name.json``).

    Parameters
    ----------
    controller : IntelligentP, MFPC or HEOL
        A model-free controller on set-points, loops of order 1 or 2, or HEOL (module docstring).
    setup : ControlSetup
        The setup the controller is run with: its sample time, control period, input bounds, held
        input ``u0`` and the model's names and state bounds are baked into the code.
    directory : str
        Where to write (created if missing).
    name : str
        Prefix of the files and of every C identifier (a C identifier, e.g. ``"tanks_mfpc"``).
    precision : {"double", "float"}
        ``"double"`` reproduces the Python controller to rounding; ``"float"`` for single-precision
        hardware (its error is measured by the tests).
    duration : float, optional
        HEOL only, and required there: its nominal trajectory (``y*``, ``u*``, ``alpha``, from the
        flat maps along the setup's set-point schedule) is tabulated for the samples of a run of
        this length (:mod:`mfpc_casadi.codegen.heol`).

    Returns
    -------
    GeneratedC
        The paths and the baked-in settings. ``name.json`` records them for
        :class:`~mfpc_casadi.codegen.compiled.CompiledController` (firmware needs only ``.h`` and ``.c``).

    Raises
    ------
    CodegenError
        For a controller that cannot be generated, a bad ``name`` or ``precision``, or a setup that
        does not fit the controller.

    Examples
    --------
    >>> import tempfile
    >>> import mfpc_casadi as mc
    >>> from mfpc_casadi.reproduce import experiments
    >>> model, ctrl, sc = experiments.get("two_tanks-mfpc").build()
    >>> gen = generate_c(ctrl, scenario_setup(model, sc), tempfile.mkdtemp(), "tanks_mfpc")
    >>> "int tanks_mfpc_step(tanks_mfpc_state *s" in open(gen.header).read()
    True
    """
    writer, spec = _written_by(controller, setup, name, precision, directory, duration)
    os.makedirs(directory, exist_ok=True)
    with open(spec.header, "w") as f:
        f.write(writer.header(spec))
    with open(spec.source, "w") as f:
        f.write(writer.source(spec))
    with open(spec.manifest, "w") as f:
        json.dump(spec.to_json(), f, indent=1)
    return spec
