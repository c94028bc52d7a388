"""Generated C for the constrained MFPC loops (:mod:`mfpc_casadi.codegen.constrained`):
the per-move QP solved in C (dense Goldfarb-Idnani) against the Python controller (daqp).

Two QP algorithms agree only to their tolerances, so the 1e-12 of the unconstrained loops does
not apply. Measured here (200 random plans per design, seed 1; whole closed-loop runs):

- plans whose terminal is met (the hard optimum): C vs daqp <= 2.7e-10 of ``max(1, max|u|)``;
- plans out of reach (``rho_far``): daqp loses digits there (C vs daqp: 1.5e-6 on ``u_0`` for the
  tanks' order-2 design; on the rate-limited order-2 design daqp's plans break the rate limit by
  up to 0.19 and ``u_0`` differs by 1.2e-2), while C agrees with qpOASES (osqp polished where
  qpOASES fails) to 7e-9 and breaks no constraint by more than 2e-13;
- closed loops: ``two_tanks-mfpc2-constrained`` (75 of 3940 moves solve a QP) inputs to 3.0e-5
  absolute (max |u| 28.5), IAE to 8e-8 relative; the same with a rate limit 5 (196 QP moves, 92
  re-solves) 5.3e-5 and 1.3e-6; order 1 with a rate limit 0.05 (1588 QP moves) 2.3e-13; the CSTR
  with both loops constrained (10 QP moves) 2e-12 of |Tc| ~ 300. Every run "ok" in both.

Tolerances: those measurements with a margin of about 10 (the order-2 loops feed daqp's
``rho_far`` digits back through the plant); order 1 is held to 1e-8 absolute (daqp's met-plan
agreement, ~1e-9 of max |u| ~ 1.2, with margin).
"""

import ctypes
import dataclasses
import math
import subprocess

import numpy as np
import pytest
from tests.codegen.test_model_free import CC, STRICT, needs_cc

import mfpc_casadi as mc
from mfpc_casadi.codegen.compiled import CompiledController
from mfpc_casadi.codegen.constrained import constrained_tables
from mfpc_casadi.codegen.generate import generate_c, scenario_setup
from mfpc_casadi.codegen.writer import CodegenError
from mfpc_casadi.model_free.constrained import ConstrainedUltraLocalQP, piecewise_response
from mfpc_casadi.reproduce import experiments


def order1_rate_limited():
    """The two-tank order-1 MFPC with a rate limit 0.05 (and the run's u >= 0): bounds and rate active."""
    model, _, sc = experiments.get("two_tanks-mfpc").build()
    ctrl = mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0, q=1e-4, constrained=True,
                                rate_limit=0.05)])
    return model, ctrl, sc


def order2_constrained():
    return experiments.get("two_tanks-mfpc2-constrained").build()


def order2_rate_limited():
    """``two_tanks-mfpc2-constrained`` with a rate limit 5: no closed-form reach, hard re-solves decide."""
    model, ctrl, sc = order2_constrained()
    return model, mc.MFPC([dataclasses.replace(ctrl.loops[0], rate_limit=5.0)]), sc


def two_constrained_loops():
    """``cstr-mfpc2`` (an order-2 and an order-1 loop) with both loops constrained and rate limited."""
    model, ctrl, sc = experiments.get("cstr-mfpc2").build()
    loops = [dataclasses.replace(lp, constrained=True, rate_limit=rate) for lp, rate in zip(ctrl.loops, (5.0, 0.002))]
    return model, mc.MFPC(loops), sc


def single_piece_loops():
    """``cstr-mfpc`` with both loops constrained and rate limited: the c loop's horizon is one
    control period, a plan of one piece (measured: 1.6e-12 of |Tc| ~ 300)."""
    model, ctrl, sc = experiments.get("cstr-mfpc").build()
    loops = [dataclasses.replace(lp, constrained=True, rate_limit=rate) for lp, rate in zip(ctrl.loops, (2.0, 0.002))]
    return model, mc.MFPC(loops), sc


#: (case, max |du| absolute, IAE relative, least QP moves in the run, least extra solves). The
#: two-loop CSTR: measured 2e-12 of |Tc| ~ 300 and 3e-12 on the IAE; held to daqp's 1e-10 relative
#: on met plans (times 300, with margin).
CASES = [(order2_constrained, 1e-3, 1e-6, 50, 0), (order2_rate_limited, 1e-3, 2e-5, 100, 50),
         (order1_rate_limited, 1e-8, 1e-9, 1000, 0), (two_constrained_loops, 1e-6, 1e-9, 5, 0),
         (single_piece_loops, 1e-6, 1e-9, 5, 0)]


def qp_counts(compiled: CompiledController, name: str) -> list[int]:
    """``(qp_moves, qp_solves, qp_failures)`` of the compiled controller's state."""
    count = getattr(compiled._lib, f"{name}_qp_count")
    count.restype, count.argtypes = ctypes.c_ulong, [ctypes.c_void_p, ctypes.c_int]
    return [int(count(compiled._state, i)) for i in range(3)]


@needs_cc
@pytest.mark.parametrize("case,atol,iae_rtol,least_moves,least_resolves", CASES,
                         ids=["order2", "order2_rate", "order1_rate", "two_loops", "one_piece"])
def test_compiled_constrained_loop_follows_the_python_run(case, atol, iae_rtol, least_moves, least_resolves):
    model, ctrl, sc = case()
    ref = mc.simulate(model, ctrl, sc)
    compiled = CompiledController(ctrl, name="cons")
    res = mc.simulate(model, compiled, sc)
    moves, solves, failures = qp_counts(compiled, "cons")
    assert res.status == ref.status == "ok"
    err = float(np.nanmax(np.abs(res.u - ref.u)))
    iae_ref, iae = (sum(m.iae for m in r.metrics().outputs.values()) for r in (ref, res))
    print(f"{case.__name__}: max |du| {err:.3g} (max |u| {np.nanmax(np.abs(ref.u)):.3g}), IAE {iae_ref:.10g} vs "
          f"{iae:.10g}, QP moves {moves} solves {solves} failures {failures}, state {compiled.state_size} B")
    assert moves >= least_moves and failures == 0  # the QP shaped many moves, and never failed
    assert solves - moves >= least_resolves  # hard (and rho_far) re-solves, where no closed form decides
    assert ref.metrics().solver.fallbacks == 0
    assert err <= atol
    assert abs(iae - iae_ref) <= iae_rtol * iae_ref


def plan_function(compiled: CompiledController, name: str):
    f = getattr(compiled._lib, f"{name}_constrained_plan")
    D = ctypes.c_double
    f.restype, f.argtypes = ctypes.c_int, [ctypes.c_int, D, D, D, D, ctypes.POINTER(D)]
    return f


@needs_cc
def test_a_failed_qp_applies_the_clipped_unconstrained_move_as_python_does(monkeypatch):
    """Every QP made to fail (C: ``-DQP_MAX_ITER=0``; Python: a failed plan from ``solve``): both
    apply the clipped unconstrained move, so the runs agree to rounding, and C counts the failures."""
    model, ctrl, sc = order1_rate_limited()
    compiled = CompiledController(ctrl, name="fails", flags=("-std=c99", "-O2", "-ffp-contract=off", "-DQP_MAX_ITER=0"))
    res = mc.simulate(model, compiled, sc)
    moves, solves, failures = qp_counts(compiled, "fails")
    monkeypatch.setattr(ConstrainedUltraLocalQP, "solve", lambda self, *a, **k: self._failed("forced", math.nan))
    ref = mc.simulate(model, ctrl, sc)
    err = float(np.nanmax(np.abs(res.u - ref.u)))
    print(f"forced failures: C {failures} of {moves} QP moves; Python fallbacks {ref.metrics().solver.fallbacks}; "
          f"max |du| {err:.3g}")
    assert moves > 100 and failures == moves == solves
    assert ref.metrics().solver.fallbacks == failures
    assert res.metrics().solver == ref.metrics().solver  # CompiledController logs the same solver health
    assert err <= 1e-12
    step = ctrl.loops[0].rate_limit * sc.control_period  # the fallback keeps the rate limit (and the bounds)
    for run in (ref, res):
        assert np.max(np.abs(np.diff(run.u[:, 0]))) <= step * (1 + 1e-9) and np.min(run.u) >= 0.0


def plan_check(design, inputs, e0, a, u_prev, v0):
    """``(terminal residual, largest constraint violation)`` of a plan, by the exact propagation."""
    c, h = design.constraints, design.piece_times
    e, v = piecewise_response(design.order, design.alpha, a, e0, v0, inputs, h)
    residual = abs(e[-1]) + (design.horizon * abs(v[-1]) if design.order == 2 else 0.0)
    lower = max(c.lower, min(c.upper, u_prev - c.rate_limit * h[0]))  # u_prev inside the bounds here
    violation = max(float(np.max(lower - inputs[:1])), float(np.max(inputs - c.upper)), float(np.max(c.lower - inputs)))
    if c.rate_limited:
        violation = max(violation, float(np.max(np.abs(np.diff(inputs, prepend=u_prev)) - c.rate_limit * h)))
    return residual, violation


@needs_cc
@pytest.mark.parametrize("case,ranges", [
    (order2_constrained, dict(e0=3.0, v0=0.5, a=1.0, u_prev=10.0)),
    (order2_rate_limited, dict(e0=3.0, v0=0.5, a=1.0, u_prev=10.0)),
    (order1_rate_limited, dict(e0=0.5, v0=0.0, a=0.2, u_prev=0.5))], ids=["order2", "order2_rate", "order1_rate"])
def test_plans_agree_with_python_on_random_data(case, ranges):
    """Plans met (the hard optimum) against daqp; plans out of reach (rho_far) against qpOASES (osqp
    polished where qpOASES fails): daqp loses digits there, and on the rate-limited order-2 design
    it returns plans that break the rate limit by up to 0.19 (with a larger residual), which the C
    plans, qpOASES and osqp do not (they agree to 1e-8)."""
    model, ctrl, sc = case()
    setup = scenario_setup(model, sc)
    compiled = CompiledController(ctrl, name="plans")
    compiled.reset(setup)
    plan = plan_function(compiled, "plans")
    design = constrained_tables(ctrl, setup, "double")[0].qp.design
    daqp = ConstrainedUltraLocalQP(design, "daqp")
    others = [ConstrainedUltraLocalQP(design, s) for s in ("qpoases", "osqp")]
    n = design.n_pieces
    buf = (ctypes.c_double * n)()
    rng = np.random.default_rng(1)
    worst = {"met": 0.0, "far": 0.0, "far_u0_daqp": 0.0, "violation": 0.0, "daqp_violation": 0.0}
    counts = {"met": 0, "far": 0, "unchecked": 0}

    def rel(x, y):
        return float(np.max(np.abs(x - y)) / max(1.0, float(np.max(np.abs(y)))))

    for _ in range(200):
        e0, v0, a = (rng.uniform(-1, 1) * ranges[k] for k in ("e0", "v0", "a"))
        u_prev = rng.uniform(0.0, ranges["u_prev"])
        assert plan(0, e0, a, u_prev, v0, buf) == 1
        u = np.array(buf[:])
        ref = daqp.solve(e0, a, u_prev, v0)
        assert ref.success
        residual, violation = plan_check(design, u, e0, a, u_prev, v0)
        worst["violation"] = max(worst["violation"], violation)
        worst["daqp_violation"] = max(worst["daqp_violation"], plan_check(design, ref.inputs, e0, a, u_prev, v0)[1])
        if ref.terminal_residual == 0:
            counts["met"] += 1
            worst["met"] = max(worst["met"], rel(u, ref.inputs))
            continue
        counts["far"] += 1
        worst["far_u0_daqp"] = max(worst["far_u0_daqp"], rel(u[:1], ref.inputs[:1]))
        other = next((p for p in (q.solve(e0, a, u_prev, v0) for q in others) if p.success), None)
        if other is None:  # neither reference converged (rare: osqp's iteration limit)
            counts["unchecked"] += 1
            continue
        worst["far"] = max(worst["far"], rel(u, other.inputs))
        # the smallest residual the constraints allow, to the penalty's trade-off (measured 6e-9 relative)
        assert residual <= plan_check(design, other.inputs, e0, a, u_prev, v0)[0] * (1 + 1e-7) + 1e-12
    print(f"{case.__name__}: {counts}, worst {worst}")
    assert counts["met"] > 15 and counts["far"] - counts["unchecked"] > 15  # both kinds of plans are exercised
    assert worst["met"] <= 1e-8  # measured 2.7e-10
    assert worst["far"] <= 1e-6  # measured 7e-9
    assert worst["violation"] <= 1e-9  # measured 1e-13
    # outside the solver: non-finite data is what Python raises on; an unconstrained loop index is refused
    assert plan(0, math.nan, 0.0, 0.0, 0.0, buf) == -1
    assert plan(1, 0.0, 0.0, 0.0, 0.0, buf) == -2


@needs_cc
@pytest.mark.parametrize("case", [order2_constrained, order2_rate_limited, order1_rate_limited])
@pytest.mark.parametrize("opt", ["-O0", "-O2"])
def test_generated_constrained_code_is_strict_c99(tmp_path, case, opt):
    model, ctrl, sc = case()
    gen = generate_c(ctrl, scenario_setup(model, sc), str(tmp_path), "cons_c")
    source = open(gen.source).read()
    assert [line for line in source.splitlines() if line.startswith("#include")] == [
        "#include <math.h>", '#include "cons_c.h"']
    assert "malloc" not in source and "printf" not in source
    assert "qp_failures" in open(gen.header).read()
    proc = subprocess.run([CC, *STRICT, opt, "-c", gen.source, "-o", str(tmp_path / "x.o")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_constrained_loops_in_float_are_refused(tmp_path):
    model, ctrl, sc = order2_constrained()
    with pytest.raises(CodegenError, match="double precision only"):
        generate_c(ctrl, scenario_setup(model, sc), str(tmp_path), "x", precision="float")
