"""Compiled plant steps for the batched engine: the RK4 step as C, once per process and expression graph.

Two ways, both giving the uncompiled step's numbers (no floating-point contraction; checked at build):

- :func:`batch_kernel`: the step's SX instructions as the body of one C loop over ``KERNEL_WIDTH``
  runs, which the C compiler vectorizes (several runs per instruction);
- :func:`jit_compiled`: the step compiled by CasADi's JIT, then mapped.

:func:`compiled_stepper` is what :func:`~mfpc_casadi.engine.batch.simulate_batch` calls: the plant's
step mapped over the runs, through the kernel where one builds, else the JIT step, else uncompiled
(no C compiler, or a CVODES/IDAS step); :func:`is_compiled` says whether a step is compiled already
(then compiling is free).
"""

from __future__ import annotations

import math
import tempfile

import casadi as ca
import numpy as np

from mfpc_casadi.core.plant import Plant

#: Flags of the JIT-compiled steps: optimized, and no fused multiply-add (the results stay those of
#: CasADi's virtual machine, operation for operation; sqrt is exact in any case).
JIT_FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno")

#: Runs one call of a vectorized batch kernel steps (:func:`batch_kernel`); a batch is padded to a multiple.
KERNEL_WIDTH = 32

_JIT_CACHE: dict[str, ca.Function | None] = {}
_KERNEL_CACHE: dict[str, ca.Function | None] = {}

# C of the SX operations a batch kernel knows; any other operation: no kernel (the JIT step is mapped).
# They are the operations of CasADi's virtual machine (the same libm calls), so the kernel's results
# are those of the step; fmin/fmax as glibc defines them (NaN-ignoring).
_C_UNARY = {
    ca.OP_ASSIGN: "{a}", ca.OP_NEG: "(-{a})", ca.OP_SQ: "({a}*{a})", ca.OP_TWICE: "(2.*{a})", ca.OP_INV: "(1./{a})",
    ca.OP_SQRT: "sqrt({a})", ca.OP_EXP: "exp({a})", ca.OP_LOG: "log({a})", ca.OP_FABS: "fabs({a})",
    ca.OP_SIN: "sin({a})", ca.OP_COS: "cos({a})", ca.OP_TAN: "tan({a})", ca.OP_ASIN: "asin({a})",
    ca.OP_ACOS: "acos({a})", ca.OP_ATAN: "atan({a})", ca.OP_SINH: "sinh({a})", ca.OP_COSH: "cosh({a})",
    ca.OP_TANH: "tanh({a})", ca.OP_ASINH: "asinh({a})", ca.OP_ACOSH: "acosh({a})", ca.OP_ATANH: "atanh({a})",
    ca.OP_FLOOR: "floor({a})", ca.OP_CEIL: "ceil({a})", ca.OP_ERF: "erf({a})", ca.OP_LOG1P: "log1p({a})",
    ca.OP_EXPM1: "expm1({a})", ca.OP_NOT: "(!{a})",
    ca.OP_SIGN: "(({a})<0 ? -1. : ({a})>0 ? 1. : ({a}))",
}
_C_BINARY = {
    ca.OP_ADD: "({a}+{b})", ca.OP_SUB: "({a}-{b})", ca.OP_MUL: "({a}*{b})", ca.OP_DIV: "({a}/{b})",
    ca.OP_POW: "pow({a},{b})", ca.OP_CONSTPOW: "pow({a},{b})", ca.OP_ATAN2: "atan2({a},{b})",
    ca.OP_FMOD: "fmod({a},{b})", ca.OP_HYPOT: "hypot({a},{b})", ca.OP_COPYSIGN: "copysign({a},{b})",
    ca.OP_FMAX: "(({a})>=({b}) || ({b})!=({b}) ? ({a}) : ({b}))",
    ca.OP_FMIN: "(({a})<=({b}) || ({b})!=({b}) ? ({a}) : ({b}))",
    ca.OP_LT: "(({a})<({b}))", ca.OP_LE: "(({a})<=({b}))", ca.OP_EQ: "(({a})==({b}))", ca.OP_NE: "(({a})!=({b}))",
    ca.OP_AND: "(({a}) && ({b}))", ca.OP_OR: "(({a}) || ({b}))", ca.OP_IF_ELSE_ZERO: "(({a}) ? ({b}) : 0.)",
}


def _kernel_source(step: ca.Function, name: str, width: int) -> str | None:
    """C of a CasADi external stepping ``width`` runs (columns) with one loop the compiler vectorizes:
    the step's SX instructions, one scalar statement each, inside a loop over the runs. None when
    the step uses an operation the kernel does not know."""
    body = []
    for k in range(step.n_instructions()):
        op, i, o = step.instruction_id(k), step.instruction_input(k), step.instruction_output(k)
        if op == ca.OP_INPUT:
            body.append(f"w{o[0]} = arg[{i[0]}][j*{step.nnz_in(i[0])}+{i[1]}];")
        elif op == ca.OP_OUTPUT:
            body.append(f"res[{o[0]}][j*{step.nnz_out(o[0])}+{o[1]}] = w{i[0]};")
        elif op == ca.OP_CONST:
            c = float(step.instruction_constant(k))
            if not math.isfinite(c):
                return None
            body.append(f"w{o[0]} = {c!r};")
        elif op in _C_UNARY:
            body.append(f"w{o[0]} = " + _C_UNARY[op].format(a=f"w{i[0]}") + ";")
        elif op in _C_BINARY:
            body.append(f"w{o[0]} = " + _C_BINARY[op].format(a=f"w{i[0]}", b=f"w{i[1]}") + ";")
        else:
            return None
    if any(step.sparsity_in(i).nnz() != step.sparsity_in(i).numel() for i in range(step.n_in())) or any(
            step.sparsity_out(i).nnz() != step.sparsity_out(i).numel() for i in range(step.n_out())):
        return None

    def dense(rows: int) -> str:  # a dense rows x width pattern, compressed column storage
        colind = ", ".join(str(rows * c) for c in range(width + 1))
        return f"{{{rows}, {width}, {colind}, {', '.join(str(r) for _ in range(width) for r in range(rows))}}}"

    sp_in = "\n".join(f"static const casadi_int sp_in{q}[] = {dense(step.nnz_in(q))};" for q in range(step.n_in()))
    sp_out = "\n".join(f"static const casadi_int sp_out{q}[] = {dense(step.nnz_out(q))};" for q in range(step.n_out()))
    work = ", ".join(f"w{q}" for q in range(step.sz_w())) or "w_unused"
    cases_in = " ".join(f"if (i == {q}) return sp_in{q};" for q in range(step.n_in()))
    cases_out = " ".join(f"if (i == {q}) return sp_out{q};" for q in range(step.n_out()))
    statements = "\n    ".join(body)
    return f"""#include <math.h>
#define casadi_real double
#define casadi_int long long int
{sp_in}
{sp_out}
int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  int j;
  for (j = 0; j < {width}; ++j) {{
    casadi_real {work};
    {statements}
  }}
  return 0;
}}
casadi_int {name}_n_in(void) {{ return {step.n_in()}; }}
casadi_int {name}_n_out(void) {{ return {step.n_out()}; }}
const casadi_int* {name}_sparsity_in(casadi_int i) {{ {cases_in} return 0; }}
const casadi_int* {name}_sparsity_out(casadi_int i) {{ {cases_out} return 0; }}
"""


def batch_kernel(step: ca.Function, width: int = KERNEL_WIDTH) -> ca.Function | None:
    """``step`` over ``width`` runs as one compiled C loop across the runs (SIMD), or None.

    The step's SX instructions become the body of a loop over the runs, which the C compiler
    vectorizes (several runs per instruction); compiled with CasADi's ``Importer`` (``"shell"``,
    the system's C compiler, :data:`JIT_FLAGS`) and loaded as a CasADi ``external``
    ``(x[n_states x width], u, p) -> xf``, column ``b`` one run. Checked against ``step`` on
    random points at build; None without a compiler, for an operation it does not know, or if
    the check fails (callers then map ``step`` itself).

    Parameters
    ----------
    step : casadi.Function
        A one-step map ``x_next = step(x, u, p)`` of dense vectors (an SX function).
    width : int
        Runs per call (map the kernel over blocks for more).
    """
    if not step.is_a("SXFunction"):
        return None
    key = f"{width}:{step.serialize()}"
    if key in _KERNEL_CACHE:
        return _KERNEL_CACHE[key]
    _KERNEL_CACHE[key] = None
    name = f"batch_kernel_{len(_KERNEL_CACHE)}"
    source = _kernel_source(step, name, width)
    if source is None:
        return None
    with _build_directory() as tmp:
        path = f"{tmp}/{name}.c"
        with open(path, "w") as fh:
            fh.write(source)
        for options in _compiler_options(tmp):
            try:
                kernel = ca.external(name, ca.Importer(path, "shell", options))
                break
            except RuntimeError:  # no (working) compiler, or flags it does not take
                continue
        else:
            return None
    # the kernel must give the step's results, run by run (here on random points)
    rng = np.random.default_rng(0)
    args = [rng.uniform(0.1, 2.0, (step.nnz_in(i), width)) for i in range(step.n_in())]
    try:
        with np.errstate(all="ignore"):
            got = np.asarray(kernel(*args)[0] if step.n_out() > 1 else kernel(*args), dtype=float)
            want = np.asarray(step.map(width)(*args)[0] if step.n_out() > 1 else step.map(width)(*args), dtype=float)
    except RuntimeError:
        return None
    if not np.allclose(got, want, rtol=1e-13, atol=0.0, equal_nan=True):
        return None
    _KERNEL_CACHE[key] = kernel
    return kernel


def kernel_map(kernel: ca.Function, step: ca.Function, batch: int, width: int = KERNEL_WIDTH) -> ca.Function:
    """``step.map(batch)`` computed by ``kernel`` over blocks of ``width`` runs (the last padded).

    Parameters
    ----------
    kernel : casadi.Function
        ``step`` over ``width`` runs (:func:`batch_kernel`).
    step : casadi.Function
        The one-run step.
    batch : int
        The runs.
    width : int
        The kernel's runs per call.
    """
    blocks = -(-batch // width)
    pad = blocks * width - batch
    args = [ca.MX.sym(step.name_in(i), step.nnz_in(i), batch) for i in range(step.n_in())]
    padded = [a if pad == 0 else ca.horzcat(a, ca.repmat(a[:, batch - 1], 1, pad)) for a in args]
    out = kernel.map(blocks)(*padded)
    out = [out] if step.n_out() == 1 else list(out)
    return ca.Function(f"map{batch}_{step.name()}_kernel", args, [o[:, :batch] for o in out],
                       step.name_in(), step.name_out())


def jit_compiled(step: ca.Function) -> ca.Function:
    """``step`` compiled to C by CasADi's JIT (``compiler="shell"``: the system's C compiler), once
    per process and expression graph; ``step`` itself where that is not possible (no compiler,
    or not an SX function, e.g. a CVODES step).

    Parameters
    ----------
    step : casadi.Function
        A one-step map ``x_next = step(x, u, p)`` (:meth:`~mfpc_casadi.core.plant.Plant.stepper`).

    Examples
    --------
    >>> from mfpc_casadi import plants
    >>> step = plants.two_tanks().stepper(0.1)
    >>> fast = jit_compiled(step)        # fast is step when no C compiler is found
    >>> args = ([3.0, 3.0], [0.9], [1.0, 1.0, 0.6, 0.5])
    >>> bool(np.array_equal(np.asarray(fast(*args)), np.asarray(step(*args))))
    True
    """
    if not step.is_a("SXFunction"):
        return step
    key = step.serialize()
    if key not in _JIT_CACHE:
        _JIT_CACHE[key] = None
        args = [ca.SX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(step.n_in())]
        with _build_directory() as tmp:
            for options in _compiler_options(tmp):
                try:
                    compiled = ca.Function(
                        f"{step.name()}_jit", args, step.call(args), step.name_in(), step.name_out(),
                        {"jit": True, "compiler": "shell", "jit_name": f"{step.name()}_jit", "jit_cleanup": False,
                         "jit_options": options})
                except RuntimeError:  # no (working) compiler: the next one, plainer flags, then give up
                    continue
                _JIT_CACHE[key] = compiled
                break
    return _JIT_CACHE[key] or step


def _build_directory():
    """A private temporary directory for the C compiler's files (removed once the library is
    loaded: the compiled code stays mapped), so that nothing is written to the working directory."""
    return tempfile.TemporaryDirectory(prefix="mfpc_casadi_jit_")


def _compiler_options(directory: str):
    """Options of CasADi's shell compiler to try in turn: the default compiler, then ``cc``; with
    :data:`JIT_FLAGS`, then plain ``-O2``."""
    for flags in (list(JIT_FLAGS), ["-O2"]):
        for compiler in ({}, {"compiler": "cc", "linker": "cc"}):
            yield {**compiler, "flags": list(flags), "directory": directory + "/", "cleanup": False}


#: The mapped compiled steps built so far, by (step, runs).
_MAPPED: dict[tuple[str, int], ca.Function] = {}


def compiled_stepper(plant: Plant, dt: float, method: str, substeps: int, batch: int) -> ca.Function:
    """``plant.stepper(dt, method, substeps, batch=batch)`` compiled to C: the vectorized kernel
    mapped over blocks of runs (:func:`batch_kernel`), else the JIT-compiled step mapped
    (:func:`jit_compiled`), else (no compiler, a CVODES/IDAS step) the uncompiled mapped step.

    Parameters
    ----------
    plant : Plant
        The plant stepped.
    dt : float
        The step length.
    method : {"rk4", "cvodes", "idas"}
        The integrator (only RK4 is compiled).
    substeps : int
        RK4 substeps per step.
    batch : int
        The runs stepped in one call (columns).

    Examples
    --------
    >>> import numpy as np
    >>> from mfpc_casadi import plants
    >>> tanks = plants.two_tanks()
    >>> fast, plain = compiled_stepper(tanks, 0.1, "rk4", 10, 3), tanks.stepper(0.1, "rk4", 10, batch=3)
    >>> args = (np.full((2, 3), 3.0), np.full((1, 3), 0.9), np.tile(tanks.param_vector()[:, None], 3))
    >>> bool(np.array_equal(np.asarray(fast(*args)), np.asarray(plain(*args))))
    True
    """
    step = plant.stepper(dt, method, substeps)
    if not step.is_a("SXFunction"):
        return plant.stepper(dt, method, substeps, batch=batch)
    key = (step.serialize(), int(batch))
    if key not in _MAPPED:
        kernel = batch_kernel(step)
        _MAPPED[key] = (kernel_map(kernel, step, int(batch)) if kernel is not None
                        else jit_compiled(step).map(int(batch)))
    return _MAPPED[key]


def is_compiled(step: ca.Function) -> bool:
    """Whether ``step`` (a one-run step) has a compiled kernel or JIT version in this process.

    Parameters
    ----------
    step : casadi.Function
        A one-run step (:meth:`~mfpc_casadi.core.plant.Plant.stepper`).
    """
    key = step.serialize()
    return _KERNEL_CACHE.get(f"{KERNEL_WIDTH}:{key}") is not None or _JIT_CACHE.get(key) is not None
