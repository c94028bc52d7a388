"""What every C writer shares: the settings it bakes in, the literals, the templates, the registry.

A *writer* turns one kind of controller into ``name.h`` / ``name.c``. Each kind has its own
module that registers its writer for the controller types it covers
(:func:`register_writer`); :func:`~mfpc_casadi.codegen.generate.generate_c` looks the
controller's type up with :func:`writer_for`, so no writer knows the others and adding a kind
touches no existing module:

- :mod:`mfpc_casadi.codegen.model_free`: :class:`~mfpc_casadi.controllers.ip.IntelligentP` and
  :class:`~mfpc_casadi.controllers.mfpc.MFPC`;
- :mod:`mfpc_casadi.codegen.constrained`: an MFPC with constrained loops (a QP per move);
- :mod:`mfpc_casadi.codegen.heol`: :class:`~mfpc_casadi.controllers.heol.HEOL`.

The fixed C text lives in ``templates/`` (``string.Template`` files, read with
:mod:`importlib.resources`, so the installed package has them); the writers fill in what
depends on the controller: constants, the loops' calls, the control law. :class:`Writer` holds
the skeleton every kind shares (the header, the estimator state, ``name_init`` / ``name_reset`` /
``name_step``) and the hooks a kind fills.
"""

from __future__ import annotations

import functools
import keyword
import math
import os
import re
import string
from dataclasses import dataclass
from importlib import resources
from typing import Callable, Sequence

import numpy as np

from mfpc_casadi.controllers.base import ControlSetup
from mfpc_casadi.core.limits import plausible_range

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
    """What :func:`~mfpc_casadi.codegen.generate.generate_c` wrote.

    Parameters
    ----------
    name : str
        The C prefix (``name.h``, ``name.c``, ``name_step``...).
    directory : str
        Where the files are.
    precision : {"double", "float"}
        The C type of ``name_real``.
    kind : {"iP", "MFPC", "HEOL"}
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
    mfpc_casadi.codegen.writer.CodegenError: name '2tanks' is not a C identifier: use a letter, then letters, ...
    """
    if not isinstance(name, str) or not _IDENTIFIER.match(name) or not name.isascii():
        raise CodegenError(f"name {name!r} is not a C identifier: use a letter, then letters, digits or "
                           f"underscores (e.g. 'tanks_mfpc')")
    if name in _C_RESERVED or keyword.iskeyword(name):
        raise CodegenError(f"name {name!r} is a C keyword or a <math.h> name; choose another prefix "
                           f"(e.g. '{name}_ctrl')")
    return name


# ------------------------------------------------------------------------------------ literals
def literal(value: float, precision: str, nan: bool = False, infinite: bool = False) -> str:
    """A C literal of ``value``: ``repr`` has 17 significant digits where needed and round-trips.

    Parameters
    ----------
    value : float
        The constant.
    precision : {"double", "float"}
        ``"float"`` appends the ``f`` suffix.
    nan, infinite : bool
        Where the code expects them (HEOL's "no set-point", a constrained loop's missing bound),
        NaN is written ``NAN`` and +-inf ``(-)INFINITY`` (``<math.h>``); anywhere else a
        non-finite constant is a :class:`CodegenError`.

    Examples
    --------
    >>> literal(0.1, "double"), literal(0.1, "float"), literal(float("inf"), "double", infinite=True)
    ('0.1', '0.1f', 'INFINITY')
    """
    value = float(value)
    if nan and math.isnan(value):
        return "NAN"
    if infinite and math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    if not math.isfinite(value):
        raise CodegenError(f"cannot write the non-finite constant {value} as a C literal")
    return repr(value) + ("f" if precision == "float" else "")


def c_array(values: Sequence[float], precision: str, per_line: int = 4) -> str:
    """A C initializer ``{...}`` of ``values``, ``per_line`` literals a line.

    Parameters
    ----------
    values : sequence of float
        The finite constants.
    precision : {"double", "float"}
        Their C type (:func:`literal`).
    per_line : int
        Literals per line.

    Examples
    --------
    >>> print(c_array([1.0, 0.5, 0.25], "double", per_line=2))
    {
        1.0, 0.5,
        0.25
    }
    """
    items = [literal(v, precision) for v in values]
    rows = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "{\n    " + ",\n    ".join(rows) + "\n}"


def indent(text: str, spaces: int) -> str:
    """``text`` with ``spaces`` more spaces before each of its lines (a block nested in C)."""
    pad = " " * spaces
    return pad + text.replace("\n", "\n" + pad)


# ------------------------------------------------------------------------------------ templates
@functools.lru_cache(maxsize=None)
def _template(name: str) -> string.Template:
    text = resources.files("mfpc_casadi.codegen").joinpath("templates").joinpath(name).read_text(encoding="utf-8")
    return string.Template(text[:-1] if text.endswith("\n") else text)


def fill(template: str, /, **values) -> str:
    """The C template ``templates/<template>`` with its ``${...}`` fields filled.

    A template's text is its file without the final newline (so a fragment ends where its last
    line ends); every field must be given (a missing one is a ``KeyError``, never a silent hole).

    Parameters
    ----------
    template : str
        The template's file name, e.g. ``"estimator.c"``.
    **values
        The fields, each as C text (or a value whose ``str`` is).

    Examples
    --------
    >>> print(fill("shape.c", k=0, kind="exp", real="c_real", horizon="t", expr="exp(-2.0 * t)"))
    <BLANKLINE>
    /* loop 0: the optimal error shape s(min(t, H)) of the plan, branch "exp" of decay_shape */
    static c_real shape0(c_real t)
    {
        t = t;
        return exp(-2.0 * t);
    }
    """
    return _template(template).substitute(values)


# ------------------------------------------------------------------------------------ settings
def plausible_outputs(setup: ControlSetup) -> tuple[np.ndarray, np.ndarray]:
    """Per model output, the range outside which a measurement is a dropout (``Controller.screen``).

    Parameters
    ----------
    setup : ControlSetup
        The run's setup (its model's state bounds).
    """
    lo, hi = setup.model.bounds_array("state")
    out_idx = list(setup.model.output_indices)
    return plausible_range(lo[out_idx], hi[out_idx])


def generated_spec(setup: ControlSetup, name: str, directory, precision: str, kind: str, update: str, loops,
                   nominal=None) -> GeneratedC:
    """The :class:`GeneratedC` of ``loops`` for ``setup`` (its period checked, its input settings copied).

    Parameters
    ----------
    setup : ControlSetup
        The run's setup.
    name, directory, precision, kind, update
        As in :class:`GeneratedC`.
    loops : sequence of GeneratedLoop
        The loops.
    nominal : NominalTable, optional
        HEOL's table.
    """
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


# ------------------------------------------------------------------------------------ the writers
class Writer:
    """The C of one kind of controller: the shared skeleton, and the hooks a kind fills.

    A subclass sets :attr:`kind`, implements :meth:`check`, :meth:`describe`,
    :meth:`estimator_calls` and :meth:`step_body`, and overrides the other hooks where its
    controller has more state (each returns C text, ``""`` by default).
    """

    #: ``GeneratedC.kind`` of what it writes.
    kind = ""

    def check(self, controller) -> str:
        """The ``update`` of ``controller`` if it can be generated; a :class:`CodegenError` saying why not."""
        raise NotImplementedError

    def describe(self, controller, setup: ControlSetup, name: str, precision: str, directory,
                 duration) -> GeneratedC:
        """The constants to bake in (``name`` and ``precision`` already checked)."""
        raise NotImplementedError

    def header_note(self, g: GeneratedC) -> str:
        """The header comment's paragraph on this kind."""
        return ""

    def state_fields(self, g: GeneratedC) -> str:
        """This kind's fields of ``name_state`` (after the estimators and ``phase``)."""
        return ""

    def declarations(self, g: GeneratedC) -> str:
        """Declarations of this kind's extra functions in ``name.h``."""
        return ""

    def constants(self, g: GeneratedC) -> str:
        """This kind's constants, after the estimator weights and ``U0``."""
        return ""

    def functions(self, g: GeneratedC) -> str:
        """This kind's static functions, after the estimator's."""
        return ""

    def reset_fields(self, g: GeneratedC) -> str:
        """Reset of this kind's fields in ``name_reset``."""
        return ""

    def step_locals(self, g: GeneratedC) -> str:
        """Locals of ``name_step`` beyond the shared ones."""
        return ""

    def estimator_calls(self, g: GeneratedC) -> str:
        """``name_step`` from the screened outputs ``ym`` to the estimators' update."""
        raise NotImplementedError

    def step_body(self, g: GeneratedC) -> str:
        """``name_step``'s control law, after the estimates ``F`` (sets ``moved``, ``fault``)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ the two files
    def header(self, g: GeneratedC) -> str:
        """The text of ``name.h``."""
        loops = "\n".join(f" *   {k}: {lp.output} <- {lp.input} (output {lp.output_index}, input {lp.input_index}), "
                          f"order {lp.order}, window of {lp.n_intervals} sample intervals"
                          for k, lp in enumerate(g.loops))
        buffers = "\n".join(f"    {g.name}_real ybuf{k}[{lp.n_intervals + 1}];  /* loop {k}: outputs of the window "
                            f"(ring) */\n    {g.name}_real ubuf{k}[{lp.n_intervals}];  /* loop {k}: inputs held "
                            f"between them (ring) */" for k, lp in enumerate(g.loops))
        return fill("header.h", name=g.name, NAME=g.name.upper(), kind=g.kind, update=g.update,
                    sample_time=repr(g.sample_time), per=g.samples_per_period, loops=loops,
                    inputs=", ".join(g.input_names), note=self.header_note(g), precision=g.precision,
                    n_loops=len(g.loops), n_inputs=len(g.input_names), buffers=buffers,
                    fields=self.state_fields(g), declarations=self.declarations(g)) + "\n"

    def source(self, g: GeneratedC) -> str:
        """The text of ``name.c``."""
        n, p = g.name, g.precision
        reset_loops = "\n".join(f"    for (j = 0; j < {lp.n_intervals + 1}; ++j) s->ybuf{k}[j] = 0;\n"
                                f"    for (j = 0; j < {lp.n_intervals}; ++j) s->ubuf{k}[j] = 0;"
                                for k, lp in enumerate(g.loops))
        return fill("source.c", name=n, NAME=n.upper(), real=f"{n}_real", ts=literal(g.sample_time, p),
                    per=g.samples_per_period, ts2_half=literal(g.sample_time ** 2 / 2, p),
                    constants=self._all_constants(g), estimator=fill("estimator.c", name=n, real=f"{n}_real"),
                    functions=self.functions(g), reset_loops=reset_loops, reset_fields=self.reset_fields(g),
                    locals=self.step_locals(g), screens=self._screens(g), estimator_calls=self.estimator_calls(g),
                    body=self.step_body(g), clip=self._clip(g)) + "\n"

    def _all_constants(self, g: GeneratedC) -> str:
        """The estimators' weights and ``U0``, then this kind's constants."""
        R, p = f"{g.name}_real", g.precision
        out = []
        for k, lp in enumerate(g.loops):
            out.append(f"static const {R} WY{k}[{lp.n_intervals + 1}] = {c_array(lp.y_weights, p)};")
            out.append(f"static const {R} WU{k}[{lp.n_intervals}] = {c_array(lp.u_weights, p)};")
            if lp.order == 2:
                out.append(f"static const {R} WDY{k}[{lp.n_intervals + 1}] = {c_array(lp.ydot_y_weights, p)};")
                out.append(f"static const {R} WDU{k}[{lp.n_intervals}] = {c_array(lp.ydot_u_weights, p)};")
        out.append(f"static const {R} U0[{g.name.upper()}_N_INPUTS] = {c_array(g.u0, p)};")
        extra = self.constants(g)
        return "\n".join(out) + ("\n" + extra if extra else "")

    @staticmethod
    def _screens(g: GeneratedC) -> str:
        """``Controller.screen``: a measurement outside its plausible range is a dropout (NaN)."""
        out = []
        for k, lp in enumerate(g.loops):
            lo, hi = lp.plausible
            if math.isfinite(lo) and math.isfinite(hi):
                out.append(f"    ym[{k}] = (y[{k}] >= {literal(lo, g.precision)} && y[{k}] <= "
                           f"{literal(hi, g.precision)}) ? y[{k}] : ({g.name}_real)NAN;")
            else:
                out.append(f"    ym[{k}] = y[{k}];")
        return "\n".join(out)

    @staticmethod
    def _clip(g: GeneratedC) -> str:
        """``np.clip(command, lower, upper)``: only the finite bounds act."""
        out, p = [], g.precision
        for j, (lo, hi) in enumerate(zip(g.input_lower, g.input_upper)):
            if math.isfinite(lo):
                out.append(f"        if (s->u[{j}] < {literal(lo, p)}) s->u[{j}] = {literal(lo, p)};")
            if math.isfinite(hi):
                out.append(f"        if (s->u[{j}] > {literal(hi, p)}) s->u[{j}] = {literal(hi, p)};")
        return "\n".join(out) or "        /* no finite input bounds */"


# ------------------------------------------------------------------------------------ the registry
#: Per controller type, its writers: ``(applies, writer)``, the most specific first.
_WRITERS: dict[type, list[tuple[Callable | None, Writer]]] = {}


def register_writer(controller_type: type, writer: Writer, applies: Callable | None = None) -> None:
    """Make ``writer`` the C writer of the controllers of exactly ``controller_type``.

    Parameters
    ----------
    controller_type : type
        The controller class (exact: a subclass may override ``step``, and the C code would
        not run the override).
    writer : Writer
        Its writer.
    applies : callable, optional
        ``applies(controller) -> bool``: a variant of the type's writer for some of its
        controllers (e.g. an MFPC with constrained loops); checked before the type's default
        writer (the one registered without ``applies``).
    """
    entries = _WRITERS.setdefault(controller_type, [])
    entries[:] = [e for e in entries if e[0] is not applies]  # re-registering replaces
    entries.insert(0 if applies is not None else len(entries), (applies, writer))


def supported_types() -> tuple[type, ...]:
    """The controller types a writer is registered for, in registration order."""
    return tuple(_WRITERS)


def writer_for(controller) -> Writer:
    """The writer registered for ``type(controller)``; a :class:`CodegenError` naming the type otherwise.

    Parameters
    ----------
    controller : Controller
        Any controller.

    Examples
    --------
    >>> import mfpc_casadi as mc
    >>> writer_for(mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)])).kind
    'iP'
    """
    cls = type(controller)
    for applies, writer in _WRITERS.get(cls, ()):
        if applies is None or applies(controller):
            return writer
    names = [f"mc.{t.__name__}" for t in supported_types()]
    listed = ", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else "".join(names)
    raise CodegenError(f"cannot generate C for {getattr(controller, 'name', cls.__name__)!r} "
                       f"({cls.__module__}.{cls.__qualname__}): only {listed} (not subclasses) can be generated; "
                       f"run other controllers in Python")
