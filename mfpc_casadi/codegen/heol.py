"""The C writer of HEOL: the nominal trajectory tabulated, the homeostat loops in C.

:class:`~mfpc_casadi.controllers.heol.HEOL` applies ``u = u*(t) + du``: the nominal input ``u*``
comes from the model's flat maps along a smooth reference ``y*(t)`` (Newton solves where the map
is implicit, as the CSTR's temperature), the correction ``du = -(F_est + K dy) / alpha(t)`` from
an algebraic estimator per homeostat ``d(dy)/dt = F + alpha(t) du``, fed ``alpha(t) du``.

What the C code holds
---------------------
The flat maps are not generated: CasADi cannot generate its Newton rootfinder, and a firmware
rarely has the time budget for one per sample. What the run needs of them is a function of time
only, once the set-point schedule is known: ``y*(t_k)``, ``u*(t_k + Ts/2)`` and ``alpha`` at every
sample of the run. :func:`nominal_table` computes them with the Python controller's own machinery
(the same calls, in the same order, as in a run: bit for bit what the Python controller uses) for
the schedule of ``setup.setpoint_preview`` over ``duration``, and stores them run-length encoded:
a row per sample where anything changes (during the set-point transitions), one row per constant
stretch. The C code walks the rows with the sample counter (O(1) per sample).

So the generated HEOL follows the *tabulated* schedule (a recipe known in advance, as the
paper's experiments are): ``setpoint[]`` must be that schedule, and ``name_step`` returns -1 at a
sample whose set-point differs (NaN equals NaN). With ``references=`` the set-points are not
used (as in Python) and not checked. After the last tabulated sample the last row holds.
The estimators, the start-up, the missing samples, the screening and the input clipping are the
shared C code of every writer (:class:`~mfpc_casadi.codegen.writer.Writer`), run with
``alpha = 1`` on ``alpha(t) du``; :class:`HEOLWriter` adds the table and the homeostat loops.

Examples
--------
>>> import tempfile
>>> import mfpc_casadi as mc
>>> from mfpc_casadi.reproduce import experiments
>>> model, heol, sc = experiments.get("cstr-heol").build()
>>> gen = mc.generate_c(heol, mc.codegen.scenario_setup(model, sc), tempfile.mkdtemp(), "cstr_heol", duration=sc.duration)
>>> gen.kind, len(gen.nominal.row_start)       # a constant reference: one row
('HEOL', 1)
"""

from __future__ import annotations

import copy
import hashlib
import math
from dataclasses import dataclass

import numpy as np

from mfpc_casadi.codegen.writer import (CodegenError, GeneratedC, GeneratedLoop, Writer, fill, generated_spec,
                                        literal, plausible_outputs, register_writer)
from mfpc_casadi.controllers.base import ControlSetup
from mfpc_casadi.controllers.heol import HEOL


@dataclass(frozen=True)
class NominalTable:
    """HEOL's nominal trajectory over a run, run-length encoded.

    Parameters
    ----------
    row_start : tuple of int
        The first sample of each row (0 first, increasing).
    ystar : tuple of tuple
        Per row, ``y*`` of each loop at the samples of the row.
    ustar : tuple of tuple
        Per row, ``u*`` of every input (the model's order), held over each sample.
    alpha : tuple of tuple
        Per row, the homeostat ``alpha`` of each loop.
    setpoints : tuple of tuple or None
        Per row, the loops' set-points the row was computed for (NaN: none); None when the
        controller tracks ``references`` (set-points unused).
    n_samples : int
        The table covers samples ``0 .. n_samples``.
    setpoint_digest : str or None
        A digest of the loops' set-points over those samples (:func:`setpoint_digest`).
    """

    row_start: tuple
    ystar: tuple
    ustar: tuple
    alpha: tuple
    setpoints: tuple | None
    n_samples: int
    setpoint_digest: str | None

    def constant_bytes(self, precision: str) -> int:
        """Bytes of the table's constants in the generated code (``unsigned long`` row starts)."""
        real = 8 if precision == "double" else 4
        per_row = len(self.ystar[0]) + len(self.ustar[0]) + len(self.alpha[0])
        per_row += 0 if self.setpoints is None else len(self.setpoints[0])
        return len(self.row_start) * (8 + real * per_row)


def setpoint_digest(setup: ControlSetup, output_indices, n_samples: int) -> str:
    """A digest of the set-points of ``output_indices`` at samples ``0 .. n_samples`` of ``setup``.

    Parameters
    ----------
    setup : ControlSetup
        The run's setup (its ``setpoint_preview``).
    output_indices : sequence of int
        The loops' outputs, indices in ``model.output_names``.
    n_samples : int
        The last sample.
    """
    times = np.arange(n_samples + 1) * setup.sample_time
    sp = np.ascontiguousarray(np.asarray(setup.setpoint_preview(times), dtype=float)[:, list(output_indices)])
    return hashlib.sha256(sp.tobytes()).hexdigest()[:20]


def _run_length(rows: list) -> list[int]:
    """Indices of the rows that differ from their predecessor (NaN equals NaN), 0 first."""
    starts = [0]
    for k in range(1, len(rows)):
        if any(not np.array_equal(a, b, equal_nan=True) for a, b in zip(rows[k], rows[k - 1])):
            starts.append(k)
    return starts


def nominal_table(controller, setup: ControlSetup, duration) -> tuple[NominalTable, object]:
    """HEOL's nominal ``y*``, ``u*``, ``alpha`` at every sample of a run of ``duration``.

    Parameters
    ----------
    controller : HEOL
        The controller (left untouched: a copy is reset and asked).
    setup : ControlSetup
        The run's setup: sample time, ``u0``, ``x0`` (the Newton solves' default start) and the
        set-point schedule.
    duration : float
        The run's length (the run has ``round(duration / Ts) + 1`` samples).

    Returns
    -------
    (NominalTable, HEOL)
        The table and the reset copy (its loops give the estimators' settings).
    """
    if duration is None:
        raise CodegenError("HEOL: its nominal trajectory is tabulated over the run: pass duration= (the run's "
                           "length, e.g. scenario.duration)")
    if isinstance(duration, bool) or not isinstance(duration, (int, float, np.integer, np.floating)) \
            or not math.isfinite(duration) or duration <= 0:
        raise CodegenError(f"HEOL duration must be a positive number of time units, got {duration!r}")
    n = int(round(float(duration) / setup.sample_time))
    clone = copy.copy(controller)
    clone.loops = copy.deepcopy(controller.loops)  # reset mutates the loops: never the user's
    try:
        clone.reset(setup)
    except ValueError as err:
        raise CodegenError(f"HEOL: {err}") from err
    times = np.arange(n + 1) * setup.sample_time  # the engine's sample instants (Scenario.times)
    sp = np.asarray(setup.setpoint_preview(times), dtype=float)
    out_idx = list(clone.loops.output_indices)
    rows = []
    for k in range(n + 1):
        try:
            ystar, ustar, alpha = clone.nominal(k, float(times[k]), sp[k])
        except ValueError as err:  # FlatnessError, TrajectoryError, ControllerError
            raise CodegenError(f"HEOL: the nominal trajectory fails at t = {times[k]:g}: {err}") from err
        rows.append((sp[k, out_idx] if clone.online_reference else np.zeros(0), np.array(ystar, dtype=float),
                     np.array(ustar, dtype=float), np.array(alpha, dtype=float)))
    starts = _run_length(rows)
    as_rows = lambda j: tuple(tuple(float(v) for v in rows[k][j]) for k in starts)  # noqa: E731
    table = NominalTable(
        row_start=tuple(starts), ystar=as_rows(1), ustar=as_rows(2), alpha=as_rows(3),
        setpoints=as_rows(0) if clone.online_reference else None, n_samples=n,
        setpoint_digest=setpoint_digest(setup, out_idx, n) if clone.online_reference else None)
    return table, clone


def _rows(values, precision: str) -> str:
    """A 2-D C initializer (NaN written as ``NAN``)."""
    return ("{\n    " + ",\n    ".join("{" + ", ".join(literal(v, precision, nan=True) for v in row) + "}"
                                     for row in values) + "\n}")


class HEOLWriter(Writer):
    """The C of :class:`~mfpc_casadi.controllers.heol.HEOL`: the tabulated nominal trajectory, an iP per
    homeostat loop, ``u = u* + du``."""

    kind = "HEOL"

    def check(self, controller) -> str:
        return controller.update  # every HEOL can be generated; its schedule is checked by describe

    def describe(self, controller, setup: ControlSetup, name: str, precision: str, directory,
                 duration) -> GeneratedC:
        """The loops' constants and the nominal table."""
        table, clone = nominal_table(controller, setup, duration)
        mf = clone.loops
        plo, phi = plausible_outputs(setup)
        loops = []
        for o, est, i, j in zip(clone.flat.outputs, mf.estimators, mf.output_indices, mf.input_indices):
            w = est.weights()
            loops.append(GeneratedLoop(
                output=o, input=setup.model.input_names[j], output_index=int(i), input_index=int(j),
                alpha=float(est.alpha), gain=float(clone.gains[o]), n_intervals=int(est.n_intervals),
                steady=clone.startup == "steady", y_weights=tuple(float(v) for v in w.y_weights),
                u_weights=tuple(float(v) for v in w.u_weights), plausible=(float(plo[i]), float(phi[i]))))
        return generated_spec(setup, name, directory, precision, self.kind, clone.update, loops, nominal=table)

    # ------------------------------------------------------------------ C text
    def header_note(self, g: GeneratedC) -> str:
        """The header's paragraph on the table."""
        t = g.nominal
        which = (" * setpoint[] must be the schedule it was generated for: name_step returns -1 at a sample\n"
                 " * where it differs (NaN equals NaN)." if t.setpoints is not None else
                 " * The references are tabulated: setpoint[] is not used.")
        rows = f"{len(t.row_start)} row" + ("" if len(t.row_start) == 1 else "s")
        return fill("heol_note.h", n_samples=t.n_samples, rows=rows, bytes=t.constant_bytes(g.precision),
                    which=which)

    def state_fields(self, g: GeneratedC) -> str:
        return fill("heol_state.h", name=g.name, NAME=g.name.upper()) + "\n"

    def constants(self, g: GeneratedC) -> str:
        """The nominal table and the gains."""
        t, p, N, R = g.nominal, g.precision, g.name.upper(), f"{g.name}_real"
        starts = ", ".join(f"{k}UL" for k in t.row_start)
        out = [f"#define NROWS {len(t.row_start)}",
               f"static const unsigned long ROW_START[NROWS] = {{{starts}}};",
               f"static const {R} YSTAR[NROWS][{N}_N_LOOPS] = {_rows(t.ystar, p)};",
               f"static const {R} USTAR[NROWS][{N}_N_INPUTS] = {_rows(t.ustar, p)};",
               f"static const {R} ALPHA[NROWS][{N}_N_LOOPS] = {_rows(t.alpha, p)};",
               f"static const {R} GAIN[{N}_N_LOOPS] = {{{', '.join(literal(lp.gain, p) for lp in g.loops)}}};",
               f"static const int IN[{N}_N_LOOPS] = {{{', '.join(str(lp.input_index) for lp in g.loops)}}};"]
        if t.setpoints is not None:
            out.append(f"static const {R} SETPOINT[NROWS][{N}_N_LOOPS] = {_rows(t.setpoints, p)};")
        return "\n".join(out)

    def step_locals(self, g: GeneratedC) -> str:
        return f"    {g.name}_real dy[{g.name.upper()}_N_LOOPS];\n    int r;\n"

    def estimator_calls(self, g: GeneratedC) -> str:
        """The row in force, ``dy = y - y*`` and each loop's estimator fed ``alpha_prev (u - u*_prev)``
        (``HEOL.step`` up to the estimates)."""
        N, R = g.name.upper(), f"{g.name}_real"
        check = (fill("heol_setpoint_check.c", NAME=N) if g.nominal.setpoints is not None
                 else "    (void)setpoint;  /* references tabulated */")
        calls = "\n".join(
            f"    if (update_estimator(&s->est[{k}], s->ybuf{k}, s->ubuf{k}, {lp.n_intervals}, WY{k}, WU{k}, 0, 0, "
            f"({R})1, {int(lp.steady)}, dy[{k}], s->alpha_prev[{k}] * (s->u[{lp.input_index}] - s->ustar_prev[{k}])) "
            f"!= 0) fault = 1;" for k, lp in enumerate(g.loops))
        return fill("heol_estimators.c", NAME=N, check=check, calls=calls)

    def step_body(self, g: GeneratedC) -> str:
        """``HEOL.step`` after the estimates: the iP on each homeostat, then ``u = u* + du``."""
        return fill("heol_step.c", NAME=g.name.upper(), when="control_instant" if g.update == "hold" else "1")

    def reset_fields(self, g: GeneratedC) -> str:
        N = g.name.upper()
        return (f"    s->k = 0;\n    s->row = 0;\n    s->has_prev = 0;\n"
                f"    for (j = 0; j < {N}_N_LOOPS; ++j) s->du[j] = s->ustar_prev[j] = s->alpha_prev[j] = 0;")


register_writer(HEOL, HEOLWriter())
