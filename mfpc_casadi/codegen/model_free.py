"""Generated, dependency-free C for the model-free controllers (issue 13).

Model-free control's promise is a controller trivial to run on the smallest hardware: per loop an
FIR filter over a window of ``N + 1`` samples (the algebraic estimator,
:mod:`mfpc_casadi.model_free.estimation`) and one line of arithmetic (the iP move
:func:`~mfpc_casadi.controllers.ip.ip_law`, the MFPC's first optimal move or its played plan).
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
"""

from __future__ import annotations

import dataclasses
import json
import keyword
import math
import os
import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mfpc_casadi.controllers.base import ControllerError, ControlSetup
from mfpc_casadi.controllers.heol import HEOL
from mfpc_casadi.controllers.ip import IntelligentP
from mfpc_casadi.controllers.mfpc import MFPC
from mfpc_casadi.controllers.model_free import LoopEstimators
from mfpc_casadi.core.limits import plausible_range
from mfpc_casadi.engine.simulate import control_setup

#: Arithmetic of the generated code: ``name_real`` is this C type.
PRECISIONS = ("double", "float")

#: C99 keywords and names the generated code would shadow: refused as a ``name``.
_C_RESERVED = frozenset("""auto break case char const continue default do double else enum extern float for goto if
inline int long register restrict return short signed sizeof static struct switch typedef union unsigned void
volatile while _Bool _Complex _Imaginary main exp sinh expm1 isfinite isnan fabs""".split())

_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


class CodegenError(ValueError):
    """A controller, setup or option that cannot be generated as C."""


@dataclass(frozen=True)
class GeneratedLoop:
    """The constants of one generated loop.

    Parameters
    ----------
    output : str
        The loop's measured output.
    input : str
        The loop's input.
    output_index : int
        Its index in ``model.output_names``.
    input_index : int
        Its index in ``model.input_names``.
    alpha : float
        The ultra-local model's ``alpha``.
    gain : float
        ``K`` of the move ``u = -(F + K e) / alpha``.
    n_intervals : int
        ``N``, the estimator window in samples.
    steady : bool
        Whether the estimator starts ``"steady"`` (else ``"wait"``).
    y_weights : tuple of float
        The ``N + 1`` output weights, oldest sample first.
    u_weights : tuple of float
        The ``N`` input weights.
    plausible : tuple of float
        ``(lower, upper)``: measurements outside are dropouts (``-inf, inf``: none).
    shape : tuple
        ``update="play"``: ``(kind, lam, horizon, denominator)`` of the plan's error shape
        (:func:`~mfpc_casadi.model_free.optimal.decay_shape`); ``()`` otherwise.
    order : int
        The ultra-local model's order, 1 or 2.
    derivative_gain : float
        ``K_D`` of an order-2 loop (0 for order 1).
    ydot_y_weights : tuple of float
        Order 2: the output weights of the ``dy/dt`` estimate (``()`` for order 1).
    ydot_u_weights : tuple of float
        Order 2: the input weights of the ``dy/dt`` estimate.
    """

    output: str
    input: str
    output_index: int
    input_index: int
    alpha: float
    gain: float
    n_intervals: int
    steady: bool
    y_weights: tuple
    u_weights: tuple
    plausible: tuple
    shape: tuple = ()
    order: int = 1
    derivative_gain: float = 0.0
    ydot_y_weights: tuple = ()
    ydot_u_weights: tuple = ()


@dataclass(frozen=True)
class GeneratedC:
    """What :func:`generate_c` wrote.

    Parameters
    ----------
    name : str
        The C prefix (``name.h``, ``name.c``, ``name_step``...).
    directory : str
        Where the files are.
    precision : {"double", "float"}
        The C type of ``name_real``.
    kind : {"iP", "MFPC"}
        The controller generated.
    update : str
        ``"hold"``, ``"feedback"`` or ``"play"`` (``"hold"`` for an iP).
    loops : tuple of GeneratedLoop
        The loops, in the controller's order (the order of ``y`` and ``setpoint``).
    input_names : tuple of str
        The model's inputs, the order of ``u``.
    u0 : tuple of float
        The input held before the run.
    input_lower, input_upper : tuple of float
        The input bounds the generated code clips to.
    sample_time : float
        ``Ts``.
    samples_per_period : int
        Samples per control period.
    nominal : NominalTable or None
        HEOL: its tabulated nominal trajectory (:mod:`mfpc_casadi.codegen.heol`); None otherwise.
    constrained : tuple of ConstrainedTables
        MFPC: the constants of its constrained loops' QPs (:mod:`mfpc_casadi.codegen.constrained`);
        ``()`` when none.
    """

    name: str
    directory: str
    precision: str
    kind: str
    update: str
    loops: tuple
    input_names: tuple
    u0: tuple
    input_lower: tuple
    input_upper: tuple
    sample_time: float
    samples_per_period: int
    nominal: object = None
    constrained: tuple = ()

    @property
    def header(self) -> str:
        """Path of ``name.h``."""
        return os.path.join(self.directory, f"{self.name}.h")

    @property
    def source(self) -> str:
        """Path of ``name.c``."""
        return os.path.join(self.directory, f"{self.name}.c")

    @property
    def manifest(self) -> str:
        """Path of ``name.json``: these settings, for :class:`~mfpc_casadi.codegen.compiled.CompiledController`."""
        return os.path.join(self.directory, f"{self.name}.json")

    def to_json(self) -> dict:
        """The settings as JSON-ready data (floats as ``repr`` strings: ``inf`` survives)."""
        out = {k: getattr(self, k) for k in ("name", "precision", "kind", "update", "input_names",
                                              "samples_per_period")}
        out["input_names"] = list(self.input_names)
        out["sample_time"] = repr(self.sample_time)
        for k in ("u0", "input_lower", "input_upper"):
            out[k] = [repr(v) for v in getattr(self, k)]
        out["loops"] = [{"output": lp.output, "input": lp.input, "output_index": lp.output_index,
                         "input_index": lp.input_index} for lp in self.loops]
        if self.nominal is not None:  # HEOL: the schedule the table was made for
            out["nominal_samples"] = self.nominal.n_samples
            out["setpoint_digest"] = self.nominal.setpoint_digest
        return out


def check_c_name(name) -> str:
    """``name`` if it can prefix the generated C identifiers; a :class:`CodegenError` otherwise.

    Parameters
    ----------
    name : str
        A letter, then letters, digits or underscores; not a C keyword (a leading underscore is
        reserved to the C implementation).

    Examples
    --------
    >>> check_c_name("tanks_mfpc")
    'tanks_mfpc'
    >>> check_c_name("2tanks")      # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    mfpc_casadi.codegen.model_free.CodegenError: name '2tanks' is not a C identifier: use a letter, then letters, ...
    """
    if not isinstance(name, str) or not _IDENTIFIER.match(name) or not name.isascii():
        raise CodegenError(f"name {name!r} is not a C identifier: use a letter, then letters, digits or "
                           f"underscores (e.g. 'tanks_mfpc')")
    if name in _C_RESERVED or keyword.iskeyword(name):
        raise CodegenError(f"name {name!r} is a C keyword or a <math.h> name; choose another prefix "
                           f"(e.g. '{name}_ctrl')")
    return name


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
    cls = type(controller)
    # exact classes: a subclass may override step, and the C code would not run the override
    if cls is HEOL:
        return "HEOL", controller.update
    if cls not in (IntelligentP, MFPC):
        raise CodegenError(f"cannot generate C for {getattr(controller, 'name', cls.__name__)!r} "
                           f"({cls.__module__}.{cls.__qualname__}): only mc.IntelligentP, mc.MFPC and mc.HEOL "
                           f"(not subclasses) can be generated; run other controllers in Python")
    if controller.references:
        raise CodegenError(f"{controller.name}: loops tracking references {sorted(controller.references)} cannot "
                           f"be generated yet; track the scenario's set-points (no references=)")
    constrained = [lp for lp in controller.loops if getattr(lp, "constrained", False)]
    if cls is IntelligentP:
        if constrained:
            raise CodegenError(f"{controller.name}: constrained iP loops cannot be generated; use an MFPC")
        return "iP", "hold"
    if constrained and controller.update != "hold":  # MFPC refuses them too; a mutated controller
        raise CodegenError(f"{controller.name}: constrained loops are generated with update 'hold', not "
                           f"{controller.update!r}")
    if controller.horizon_mode != "receding":
        raise CodegenError(f"MFPC: horizon_mode {controller.horizon_mode!r} cannot be generated (its gains "
                           f"change with time); use horizon_mode='receding'")
    return "MFPC", controller.update


def _play_shape(alpha: float, horizon: float, q: float, r: float) -> tuple:
    """The branch of :func:`~mfpc_casadi.model_free.optimal.decay_shape` for this loop, chosen once here as
    the Python code chooses it at every plan (its ``lam H`` is fixed)."""
    lam = abs(alpha) * math.sqrt(q / r)
    x = lam * horizon
    if math.isinf(horizon) or x > 1e300:
        return ("exp", lam, horizon, 1.0)
    if x < 1e-100:
        return ("line", lam, horizon, 1.0)
    if x < 1.0:
        return ("sinh", lam, horizon, math.sinh(x))
    return ("exp2", lam, horizon, -math.expm1(-2.0 * x))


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
        The C prefix (:func:`check_c_name`).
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
    """
    name = check_c_name(name)
    if precision not in PRECISIONS:
        raise CodegenError(f"precision {precision!r} is not one of {PRECISIONS}")
    if not isinstance(setup, ControlSetup):
        raise CodegenError(f"setup must be the ControlSetup the controller is run with, got {type(setup).__name__}")
    kind, update = check_generatable(controller)
    if kind == "HEOL":
        return _heol().describe_heol(controller, setup, name, precision, directory, duration)
    if duration is not None:
        raise CodegenError(f"duration is HEOL's (its tabulated nominal trajectory); {kind} needs none")
    mf = LoopEstimators(controller.loops)
    try:
        mf.reset(setup)  # resolves the names and checks the windows against the sample time
    except ControllerError as err:
        raise CodegenError(f"{controller.name}: {err}") from err
    plo, phi = plausible_outputs(setup)
    loops = []
    for lp, est, i, j in zip(controller.loops, mf.estimators, mf.output_indices, mf.input_indices):
        w = est.weights()
        shape = _play_shape(float(lp.alpha), float(lp.horizon), float(lp.q), float(lp.r)) if update == "play" else ()
        loops.append(GeneratedLoop(
            output=lp.output, input=lp.input, output_index=int(i), input_index=int(j), alpha=float(est.alpha),
            gain=float(lp.gain), n_intervals=int(est.n_intervals), steady=lp.startup == "steady",
            y_weights=tuple(float(v) for v in w.y_weights), u_weights=tuple(float(v) for v in w.u_weights),
            plausible=(float(plo[i]), float(phi[i])), shape=shape, order=int(lp.order),
            derivative_gain=float(lp.derivative_gain or 0.0) if lp.order == 2 else 0.0,
            ydot_y_weights=() if lp.order == 1 else tuple(float(v) for v in w.ydot_y_weights),
            ydot_u_weights=() if lp.order == 1 else tuple(float(v) for v in w.ydot_u_weights)))
    spec = generated_spec(setup, name, directory, precision, kind, update, loops)
    if kind == "MFPC" and any(getattr(lp, "constrained", False) for lp in controller.loops):
        spec = dataclasses.replace(spec, constrained=_constrained().constrained_tables(controller, setup, precision))
    return spec


def plausible_outputs(setup: ControlSetup) -> tuple[np.ndarray, np.ndarray]:
    """Per model output, the range outside which a measurement is a dropout (``Controller.screen``)."""
    lo, hi = setup.model.bounds_array("state")
    out_idx = list(setup.model.output_indices)
    return plausible_range(lo[out_idx], hi[out_idx])


def generated_spec(setup: ControlSetup, name: str, directory, precision: str, kind: str, update: str, loops,
                   nominal=None) -> GeneratedC:
    """The :class:`GeneratedC` of ``loops`` for ``setup`` (its period checked, its input settings copied)."""
    per = setup.samples_per_period
    if per < 1 or not math.isclose(per * setup.sample_time, setup.control_period, rel_tol=1e-9):
        raise CodegenError(f"control_period {setup.control_period} is not a whole multiple of sample_time "
                           f"{setup.sample_time}")
    as_tuple = lambda v: tuple(float(x) for x in np.asarray(v, dtype=float).reshape(-1))  # noqa: E731
    return GeneratedC(
        name=name, directory=str(directory), precision=precision, kind=kind, update=update, loops=tuple(loops),
        input_names=tuple(setup.model.input_names), u0=as_tuple(setup.u0), input_lower=as_tuple(setup.input_lower),
        input_upper=as_tuple(setup.input_upper), sample_time=float(setup.sample_time), samples_per_period=int(per),
        nominal=nominal)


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
    spec = describe(controller, setup, name, precision, directory, duration)
    os.makedirs(directory, exist_ok=True)
    with open(spec.header, "w") as f:
        f.write(_header(spec))
    with open(spec.source, "w") as f:
        f.write(_source(spec))
    with open(spec.manifest, "w") as f:
        json.dump(spec.to_json(), f, indent=1)
    return spec


# ------------------------------------------------------------------------------------ C text
def _lit(value: float, precision: str, nan: bool = False, infinite: bool = False) -> str:
    """A C literal of ``value``: ``repr`` has 17 significant digits where needed and round-trips.

    ``nan`` / ``infinite``: where the code expects them (HEOL's "no set-point", a constrained
    loop's missing bound), NaN is written ``NAN`` and +-inf ``(-)INFINITY`` (``<math.h>``);
    anywhere else a non-finite constant is an error.
    """
    value = float(value)
    if nan and math.isnan(value):
        return "NAN"
    if infinite and math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    if not math.isfinite(value):
        raise CodegenError(f"cannot write the non-finite constant {value} as a C literal")
    return repr(value) + ("f" if precision == "float" else "")


def _array(values: Sequence[float], precision: str, per_line: int = 4) -> str:
    items = [_lit(v, precision) for v in values]
    rows = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "{\n    " + ",\n    ".join(rows) + "\n}"


def _header(g: GeneratedC) -> str:
    n, N = g.name, g.name.upper()
    loops = "\n".join(f" *   {k}: {lp.output} <- {lp.input} (output {lp.output_index}, input {lp.input_index}), "
                      f"order {lp.order}, window of {lp.n_intervals} sample intervals" for k, lp in enumerate(g.loops))
    buffers = "\n".join(f"    {n}_real ybuf{k}[{lp.n_intervals + 1}];  /* loop {k}: outputs of the window (ring) */\n"
                        f"    {n}_real ubuf{k}[{lp.n_intervals}];  /* loop {k}: inputs held between them (ring) */"
                        for k, lp in enumerate(g.loops))
    fields, note = (_heol().state_fields(g), _heol().header_note(g)) if g.kind == "HEOL" else (_state_fields(g), "")
    declarations = ""
    if g.constrained:
        cons = _constrained()
        fields, note, declarations = fields + cons.state_fields(g), note + cons.header_note(g), cons.declarations(g)
    return f"""/* {n}.h: generated by mfpc_casadi.codegen.model_free.generate_c -- do not edit.
 *
 * {g.kind} (update "{g.update}"), sample time {g.sample_time!r}, {g.samples_per_period} sample(s) per control period.
 * Loops, in the order of y[] and setpoint[]:
{loops}
 * Inputs, in the order of u[]: {", ".join(g.input_names)}.
 *{note}
 * Call {n}_init once, then {n}_step once per measurement sample (the first call at t = 0).
 * {n}_step writes the input to apply (clipped to the bounds) to u[] and returns 1 when it
 * changed, 0 when held, -1 on a fault the Python controller would raise on (input held).
 * C99, no dynamic memory, only <math.h>. Do not compile with -ffast-math (NaN = missing sample).
 */
#ifndef {N}_H
#define {N}_H

typedef {g.precision} {n}_real;

#define {N}_N_LOOPS {len(g.loops)}
#define {N}_N_INPUTS {len(g.input_names)}

typedef struct {{
    int py, pu;                 /* where the newest output / input was written (-1: none) */
    int ny;                     /* samples in the window, up to N + 1 */
    int first;                  /* the next sample is the run's first */
    int has_last;               /* an estimate exists */
    {n}_real y_last;            /* the previous sample (or its prediction) */
    {n}_real last;              /* the latest estimate of F */
    {n}_real last_ydot;         /* order 2: the latest estimate of dy/dt */
    unsigned long missing;      /* missing samples replaced so far */
}} {n}_estimator;

typedef struct {{
{buffers}
    {n}_estimator est[{N}_N_LOOPS];
    int phase;                  /* sample within the control period (0: a control instant) */
{fields}    {n}_real u[{N}_N_INPUTS];       /* the input applied since the last sample */
}} {n}_state;

void {n}_init({n}_state *s);
void {n}_reset({n}_state *s);
int {n}_step({n}_state *s, const {n}_real *y, const {n}_real *setpoint, {n}_real *u);
unsigned long {n}_state_size(void);
void {n}_estimates(const {n}_state *s, {n}_real *F);  /* telemetry: each loop's latest F (NaN: none yet) */
{declarations}
#endif
"""


def _state_fields(g: GeneratedC) -> str:
    """The iP's / MFPC's own fields of ``name_state`` (after the estimators and ``phase``)."""
    n, N = g.name, g.name.upper()
    play = (f"    unsigned long k;            /* samples since reset (play: time since the plan; wraps) */\n"
            f"    unsigned long k_plan;       /* sample of the last plan */\n"
            f"    int has_plan;\n"
            f"    {n}_real plan_sp[{N}_N_LOOPS];   /* the plans' set-points */\n"
            f"    {n}_real plan_e0[{N}_N_LOOPS];   /* the plans' initial errors */\n") if g.update == "play" else ""
    return (f"    int has_a;                  /* F frozen at a control instant (MFPC) */\n"
            f"    {n}_real a[{N}_N_LOOPS];        /* F frozen at the last control instant (MFPC) */\n{play}")


def _estimator_calls(g: GeneratedC) -> str:
    """Each loop's estimator fed its measured output and the input applied before it (iP, MFPC)."""
    p = g.precision
    return "\n".join(
        f"    if (update_estimator(&s->est[{k}], s->ybuf{k}, s->ubuf{k}, {lp.n_intervals}, WY{k}, WU{k}, "
        + (f"WDY{k}, WDU{k}, " if lp.order == 2 else "0, 0, ")
        + f"{_lit(lp.alpha, p)}, {int(lp.steady)}, ym[{k}], s->u[{lp.input_index}]) != 0) fault = 1;"
        for k, lp in enumerate(g.loops))


def _reset_fields(g: GeneratedC) -> str:
    """Reset of the iP's / MFPC's own fields."""
    N = g.name.upper()
    out = [f"    for (j = 0; j < {N}_N_LOOPS; ++j) s->a[j] = 0;", "    s->has_a = 0;"]
    if g.update == "play":
        out += ["    s->k = 0;", "    s->k_plan = 0;", "    s->has_plan = 0;",
                f"    for (j = 0; j < {N}_N_LOOPS; ++j) s->plan_sp[j] = s->plan_e0[j] = 0;"]
    return "\n".join(out)


def _heol():
    """:mod:`mfpc_casadi.codegen.heol` (imported here: it builds on this module)."""
    from mfpc_casadi.codegen import heol as codegen_heol
    return codegen_heol


def _constrained():
    """:mod:`mfpc_casadi.codegen.constrained` (imported here: it builds on this module)."""
    from mfpc_casadi.codegen import constrained as codegen_constrained
    return codegen_constrained


def _source(g: GeneratedC) -> str:
    n, N, p = g.name, g.name.upper(), g.precision
    R = f"{n}_real"
    consts = []
    for k, lp in enumerate(g.loops):
        consts.append(f"static const {R} WY{k}[{lp.n_intervals + 1}] = {_array(lp.y_weights, p)};")
        consts.append(f"static const {R} WU{k}[{lp.n_intervals}] = {_array(lp.u_weights, p)};")
        if lp.order == 2:
            consts.append(f"static const {R} WDY{k}[{lp.n_intervals + 1}] = {_array(lp.ydot_y_weights, p)};")
            consts.append(f"static const {R} WDU{k}[{lp.n_intervals}] = {_array(lp.ydot_u_weights, p)};")
    consts.append(f"static const {R} U0[{N}_N_INPUTS] = {_array(g.u0, p)};")
    consts = "\n".join(consts)
    ts = _lit(g.sample_time, p)
    reset_loops = "\n".join(f"    for (j = 0; j < {lp.n_intervals + 1}; ++j) s->ybuf{k}[j] = 0;\n"
                            f"    for (j = 0; j < {lp.n_intervals}; ++j) s->ubuf{k}[j] = 0;"
                            for k, lp in enumerate(g.loops))
    screens = []
    for k, lp in enumerate(g.loops):
        lo, hi = lp.plausible
        if math.isfinite(lo) and math.isfinite(hi):  # Controller.screen: outside the range is a dropout
            screens.append(f"    ym[{k}] = (y[{k}] >= {_lit(lo, p)} && y[{k}] <= {_lit(hi, p)}) ? y[{k}] : ({R})NAN;")
        else:
            screens.append(f"    ym[{k}] = y[{k}];")
    heol = _heol() if g.kind == "HEOL" else None
    if heol is not None:
        consts += "\n" + heol.tables(g)
        estimates, body, reset_fields, locals_ = heol.estimator_calls(g), heol.step_body(g), heol.reset_fields(g), heol.step_locals(g)
    else:
        estimates, body, reset_fields, locals_ = _estimator_calls(g), _step_body(g), _reset_fields(g), ""
    functions = ""
    if g.constrained:
        functions = _constrained().functions(g)
        reset_fields += _constrained().reset_fields(g)
    clip = []
    for j, (lo, hi) in enumerate(zip(g.input_lower, g.input_upper)):
        # np.clip(command, lower, upper); only the finite bounds act
        if math.isfinite(lo):
            clip.append(f"        if (s->u[{j}] < {_lit(lo, p)}) s->u[{j}] = {_lit(lo, p)};")
        if math.isfinite(hi):
            clip.append(f"        if (s->u[{j}] > {_lit(hi, p)}) s->u[{j}] = {_lit(hi, p)};")
    clip = "\n".join(clip) or "        /* no finite input bounds */"
    return f"""/* {n}.c: generated by mfpc_casadi.codegen.model_free.generate_c -- do not edit. See {n}.h. */
#include <math.h>
#include "{n}.h"

#define TS {ts}
#define PER {g.samples_per_period}
#define TS2_HALF {_lit(g.sample_time ** 2 / 2, p)}  /* Ts**2 / 2 of the order-2 prediction, as Python rounds it */

{consts}

{_estimator_functions(g)}
{_shape_functions(g)}{functions}
void {n}_reset({n}_state *s)
{{
    int j;
{reset_loops}
    for (j = 0; j < {N}_N_LOOPS; ++j) {{
        s->est[j].py = -1;
        s->est[j].pu = -1;
        s->est[j].ny = 0;
        s->est[j].first = 1;
        s->est[j].has_last = 0;
        s->est[j].y_last = 0;
        s->est[j].last = 0;
        s->est[j].last_ydot = 0;
        s->est[j].missing = 0;
    }}
    s->phase = 0;
{reset_fields}
    for (j = 0; j < {N}_N_INPUTS; ++j) s->u[j] = U0[j];
}}

void {n}_init({n}_state *s)
{{
    {n}_reset(s);
}}

unsigned long {n}_state_size(void)
{{
    return (unsigned long)sizeof({n}_state);
}}

void {n}_estimates(const {n}_state *s, {R} *F)
{{
    int j;
    for (j = 0; j < {N}_N_LOOPS; ++j) F[j] = s->est[j].has_last ? s->est[j].last : ({R})NAN;
}}

int {n}_step({n}_state *s, const {R} *y, const {R} *setpoint, {R} *u)
{{
    {R} ym[{N}_N_LOOPS], F[{N}_N_LOOPS];
    {R} held[{N}_N_INPUTS];  /* the input applied now: kept on a fault */
    int j, fault = 0, moved = 0, ready = 1;
{locals_}    const int control_instant = (s->phase == 0);
    for (j = 0; j < {N}_N_INPUTS; ++j) held[j] = s->u[j];
    s->phase = (s->phase + 1 == PER) ? 0 : s->phase + 1;
{chr(10).join(screens)}
{estimates}
    for (j = 0; j < {N}_N_LOOPS; ++j) {{
        ready = ready && s->est[j].has_last;
        F[j] = s->est[j].last;
    }}
{body}
    if (fault) {{  /* where the Python controller raises: the input is held, never a NaN */
        for (j = 0; j < {N}_N_INPUTS; ++j) s->u[j] = held[j];
        moved = 0;
    }}
    if (moved) {{
{clip}
    }}
    for (j = 0; j < {N}_N_INPUTS; ++j) u[j] = s->u[j];
    return fault ? -1 : moved;
}}
"""



def _estimator_functions(g: GeneratedC) -> str:
    """The C of the algebraic estimator (:class:`~mfpc_casadi.model_free.estimation.AlgebraicEstimator`):
    dot products, the FIR over the ring buffers, the start-ups and the missing-sample prediction;
    the same for every generated controller (``TS`` and ``TS2_HALF`` defined before it)."""
    n, R = g.name, f"{g.name}_real"
    return f"""/* a . b over n terms, in four partial sums: one chain of n dependent additions is what limits a
 * long window (the order-2 tanks': 60 samples); four independent ones overlap (52 -> 33 ns per
 * tanks update). numpy sums in its own order too, so agreement changes by rounding only. */
static {R} dot(const {R} *a, const {R} *b, int n)
{{
    {R} s0 = 0, s1 = 0, s2 = 0, s3 = 0;
    int i = 0;
    for (; i + 4 <= n; i += 4) {{
        s0 += a[i] * b[i];
        s1 += a[i + 1] * b[i + 1];
        s2 += a[i + 2] * b[i + 2];
        s3 += a[i + 3] * b[i + 3];
    }}
    for (; i < n; ++i) s0 += a[i] * b[i];
    return (s0 + s1) + (s2 + s3);
}}

/* The FIR estimate F = wy . y + alpha wu . u over the window, oldest sample first: the ring is
 * read from the oldest entry (p + 1) to its end, then from its start to the newest (p). */
static {R} fir({R} alpha, const {R} *yb, int py, const {R} *ub, int pu, int n, const {R} *wy, const {R} *wu)
{{
    const {R} sy = dot(yb + py + 1, wy, n - py) + dot(yb, wy + (n - py), py + 1);
    const {R} su = dot(ub + pu + 1, wu, n - 1 - pu) + dot(ub, wu + (n - 1 - pu), pu + 1);
    return sy + alpha * su;
}}

/* Order 2: a . b and a . c in one pass (the F and dy/dt weights read the same window), four
 * partial sums each: eight independent chains for the longest windows. */
static void dot2(const {R} *a, const {R} *b, const {R} *c, int n, {R} *ab, {R} *ac)
{{
    {R} s0 = 0, s1 = 0, s2 = 0, s3 = 0, t0 = 0, t1 = 0, t2 = 0, t3 = 0;
    int i = 0;
    for (; i + 4 <= n; i += 4) {{
        s0 += a[i] * b[i];
        t0 += a[i] * c[i];
        s1 += a[i + 1] * b[i + 1];
        t1 += a[i + 1] * c[i + 1];
        s2 += a[i + 2] * b[i + 2];
        t2 += a[i + 2] * c[i + 2];
        s3 += a[i + 3] * b[i + 3];
        t3 += a[i + 3] * c[i + 3];
    }}
    for (; i < n; ++i) {{
        s0 += a[i] * b[i];
        t0 += a[i] * c[i];
    }}
    *ab = (s0 + s1) + (s2 + s3);
    *ac = (t0 + t1) + (t2 + t3);
}}

/* Order 2: fir's F (weights wy, wu) and dy/dt (weights wdy, wdu) in one pass over the window. */
static void fir2({R} alpha, const {R} *yb, int py, const {R} *ub, int pu, int n, const {R} *wy, const {R} *wu,
                 const {R} *wdy, const {R} *wdu, {R} *F, {R} *ydot)
{{
    {R} fy0, fy1, fu0, fu1, dy0, dy1, du0, du1;
    dot2(yb + py + 1, wy, wdy, n - py, &fy0, &dy0);
    dot2(yb, wy + (n - py), wdy + (n - py), py + 1, &fy1, &dy1);
    dot2(ub + pu + 1, wu, wdu, n - 1 - pu, &fu0, &du0);
    dot2(ub, wu + (n - 1 - pu), wdu + (n - 1 - pu), pu + 1, &fu1, &du1);
    *F = (fy0 + fy1) + alpha * (fu0 + fu1);
    *ydot = (dy0 + dy1) + alpha * (du0 + du1);
}}

static void push(int *p, int length, {R} *buf, {R} v)
{{
    *p = (*p + 1 == length) ? 0 : *p + 1;
    buf[*p] = v;
}}

/* AlgebraicEstimator._refresh: F (and, order 2 -- wdy given --, dy/dt) from the full window. */
static int refresh({n}_estimator *e, const {R} *yb, const {R} *ub, int n, const {R} *wy, const {R} *wu,
                   const {R} *wdy, const {R} *wdu, {R} alpha)
{{
    e->has_last = 1;
    if (wdy) {{
        fir2(alpha, yb, e->py, ub, e->pu, n, wy, wu, wdy, wdu, &e->last, &e->last_ydot);
        return !(isfinite(e->last) && isfinite(e->last_ydot));
    }}
    e->last = fir(alpha, yb, e->py, ub, e->pu, n, wy, wu);
    return !isfinite(e->last);
}}

/* AlgebraicEstimator.update: the sample y (NaN: missing) and the input applied before it.
 * Returns nonzero when the estimate is not finite (the Python estimator raises there). */
static int update_estimator({n}_estimator *e, {R} *yb, {R} *ub, int n, const {R} *wy, const {R} *wu,
                            const {R} *wdy, const {R} *wdu, {R} alpha, int steady, {R} y, {R} u_prev)
{{
    int j;
    if (e->first) {{
        e->first = 0;
        if (steady && isfinite(y)) {{  /* "steady": as if at rest before the run */
            for (j = 0; j <= n; ++j) yb[j] = y;
            for (j = 0; j < n; ++j) ub[j] = u_prev;
            e->py = n;
            e->pu = n - 1;
            e->ny = n + 1;
            e->y_last = y;
            return refresh(e, yb, ub, n, wy, wu, wdy, wdu, alpha);
        }}
    }}
    if (e->ny) push(&e->pu, n, ub, u_prev);
    if (!isfinite(y)) {{
        e->missing += 1;
        if (!e->ny) return 0;
        /* the ultra-local model's prediction (the previous sample before any estimate) */
        if (!e->has_last) y = e->y_last;
        else if (!wdy) y = e->y_last + TS * (e->last + alpha * u_prev);
        else {{  /* order 2: the model's parabola, and dy/dt moved on along it */
            y = e->y_last + TS * e->last_ydot + TS2_HALF * (e->last + alpha * u_prev);
            e->last_ydot = e->last_ydot + TS * (e->last + alpha * u_prev);
        }}
        if (!isfinite(y)) return 1;
        push(&e->py, n + 1, yb, y);
        e->y_last = y;
        if (e->ny < n + 1) e->ny += 1;
        return 0;
    }}
    push(&e->py, n + 1, yb, y);
    e->y_last = y;
    if (e->ny < n + 1) e->ny += 1;
    if (e->ny <= n) return 0;
    return refresh(e, yb, ub, n, wy, wu, wdy, wdu, alpha);
}}"""

def _shape_functions(g: GeneratedC) -> str:
    """``update="play"``: the plans' error shape ``s(t)`` per loop (:func:`~mfpc_casadi.model_free.optimal.decay_shape`)."""
    if g.update != "play" or g.kind != "MFPC":  # HEOL's "play" plays u*(t), tabulated
        return ""
    p, R = g.precision, f"{g.name}_real"
    fn = {"double": ("exp", "sinh"), "float": ("expf", "sinhf")}[p]
    out = []
    for k, lp in enumerate(g.loops):
        kind, lam, H, denom = lp.shape
        L, D = _lit(lam, p), _lit(denom, p)
        if kind == "exp":
            expr = f"{fn[0]}(-{L} * t)"
        elif kind == "line":
            expr = f"({_lit(H, p)} - t) / {_lit(H, p)}"
        elif kind == "sinh":
            expr = f"{fn[1]}({L} * ({_lit(H, p)} - t)) / {D}"
        else:
            expr = f"({fn[0]}(-{L} * t) - {fn[0]}(-{L} * ({_lit(2 * H, p)} - t))) / {D}"
        horizon = "t" if math.isinf(H) else f"(t < {_lit(H, p)} ? t : {_lit(H, p)})"
        out.append(f"""
/* loop {k}: the optimal error shape s(min(t, H)) of the plan, branch "{kind}" of decay_shape */
static {R} shape{k}({R} t)
{{
    t = {horizon};
    return {expr};
}}""")
    return "\n".join(out) + "\n"


def _step_body(g: GeneratedC) -> str:
    """The controller's law (``IntelligentP.step`` / ``MFPC.step``) after the estimators' update."""
    n, N = g.name, g.name.upper()
    R = f"{n}_real"
    idx = [lp.input_index for lp in g.loops]
    src, P = ("F" if g.kind == "iP" else "s->a"), g.precision
    # ip_law: -(F + K e) / alpha, order 2 -(F + K_P e + K_D dy_est/dt) / alpha (set-points: no feedforward)
    moves = "\n".join(
        f"        s->u[{j}] = -({src}[{k}] + {_lit(lp.gain, P)} * e[{k}]"
        + (f" + {_lit(lp.derivative_gain, P)} * s->est[{k}].last_ydot" if lp.order == 2 else "")
        + f") / {_lit(lp.alpha, P)};"
        for k, (lp, j) in enumerate(zip(g.loops, idx)))
    error_check = (f"        {R} e[{N}_N_LOOPS];\n"
                   f"        int finite = 1;\n"
                   f"        for (j = 0; j < {N}_N_LOOPS; ++j) {{\n"
                   f"            e[j] = ym[j] - setpoint[j];\n"
                   f"            finite = finite && isfinite(e[j]);\n"
                   f"        }}\n")
    if g.kind == "iP":
        return (f"    if (control_instant && ready) {{\n{error_check}"
                f"        if (finite) {{  /* a missing measurement: hold rather than act on NaN */\n"
                f"    {moves.replace(chr(10), chr(10) + '    ')}\n"
                f"            moved = 1;\n        }}\n    }}")
    head = (f"    if (ready && control_instant) {{  /* F frozen at the control instant */\n"
            f"        for (j = 0; j < {N}_N_LOOPS; ++j) s->a[j] = F[j];\n"
            f"        s->has_a = 1;\n    }}\n")
    if g.update in ("hold", "feedback"):
        when = "ready && s->has_a" + (" && control_instant" if g.update == "hold" else "")
        if g.constrained:  # the constrained loops' moves replace their unconstrained ones
            return head + f"    if ({when}) {{\n{error_check}" + _constrained().wrap_moves(g, moves)
        return (head + f"    if ({when}) {{\n{error_check}"
                f"        if (finite) {{\n    {moves.replace(chr(10), chr(10) + '    ')}\n"
                f"            moved = 1;\n        }}\n    }}")
    # play: plan at a control instant, then the plan's sample averages
    plays = "\n".join(
        f"            yp0 = s->plan_sp[{k}] + s->plan_e0[{k}] * shape{k}(tau);\n"
        f"            yp1 = s->plan_sp[{k}] + s->plan_e0[{k}] * shape{k}(tau + TS);\n"
        f"            s->u[{j}] = ((yp1 - yp0) / TS - s->a[{k}]) / {_lit(lp.alpha, g.precision)};"
        for k, (lp, j) in enumerate(zip(g.loops, idx)))
    if g.precision == "double":  # obs.t - t_plan with t = k Ts, as the Python engine's times
        # (a 32-bit counter wraps after 2^32 samples: then the difference, which unsigned
        # arithmetic keeps right; a signed counter would overflow, undefined behaviour in C)
        tau = f"(s->k >= s->k_plan ? (({R})s->k * TS) - (({R})s->k_plan * TS) : ({R})(s->k - s->k_plan) * TS)"
    else:  # in float k Ts loses the sample's digits after a few thousand samples: count samples instead
        tau = f"({R})(s->k - s->k_plan) * TS"
    return head + f"""    if (ready && s->has_a) {{
        if (control_instant) {{
            int finite = 1;
            for (j = 0; j < {N}_N_LOOPS; ++j) finite = finite && isfinite(ym[j]);
            s->has_plan = 0;  /* a missing measurement drops the plan */
            if (finite) {{
                for (j = 0; j < {N}_N_LOOPS; ++j) {{
                    s->plan_sp[j] = setpoint[j];
                    s->plan_e0[j] = ym[j] - setpoint[j];
                    if (!isfinite(s->plan_e0[j])) fault = 1;  /* mfpc_closed_form raises on a NaN set-point */
                }}
                s->has_plan = !fault;
                s->k_plan = s->k;
            }}
        }}
        if (s->has_plan) {{
            {R} yp0, yp1;
            const {R} tau = {tau};
{plays}
            moved = 1;
        }}
    }}
    s->k += 1;"""
