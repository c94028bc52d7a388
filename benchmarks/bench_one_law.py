"""Can one implementation of the estimator serve both engines? Its update written three ways, timed at
one row (the per-run engine) and at ``B`` rows (the batched engine), in one run.

Run: ``python benchmarks/bench_one_law.py [--rows 1000] [--window 3.0]``. The estimator of the
two-tank MFPC (``Ts = 0.1``, window 3.0: ``N = 30``) is updated with finite samples and a full
window, the common path of every design (start-up, missing samples and failures left out, so each
figure is a lower bound of a complete implementation):

- ``float law``: the shipped :meth:`AlgebraicEstimator.update` (one run, Python floats, one dot
  product per window); at ``B`` rows, ``B`` of them one after the other;
- ``rows law (shipped)``: the shipped batch estimator over a leading run axis, at one row and at
  ``B`` rows (start-up, missing samples and failures included);
- ``rows law (numpy, minimal)``: only the common path over a leading run axis (ring buffer written
  twice, one matrix product per window): the fastest a numpy implementation over rows can be;
- ``CasADi Function``: the same common path as one SX function (window as a shift register),
  called through its zero-copy buffers at one row, and mapped over ``B`` rows, evaluated by
  CasADi's virtual machine and JIT-compiled (``cc -O2``);
- ``CasADi ring``: the samples written into numpy ring buffers (one write per row), the estimate
  one SX function of the buffers and of the weights rotated to the newest sample's position (no
  copies), the whole map JIT-compiled (one C loop over the rows).

The controller level: :meth:`MFPC.step` at a control instant against the batch controller's
``step`` with one row.

The issue's targets: the per-run MFPC update <= 10 us per loop, the batched engine no slower than
0.2 (whose estimator is the shipped rows law). A single implementation must meet both: the last
lines print, for each design, whether it does.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import casadi as ca
import numpy as np

from mfpc_casadi.controllers.base import ControlSetup, Observation
from mfpc_casadi.controllers.mfpc import MFPC, BatchMFPC, MFPCLoop
from mfpc_casadi.model_free.estimation import AlgebraicEstimator, BatchAlgebraicEstimator, estimator_weights
from mfpc_casadi.plants import two_tanks

ALPHA, TS = -5.0, 0.1


def median_us(func, n: int, repeat: int = 5) -> float:
    """Median over ``repeat`` batches of the mean time of ``n`` calls, in microseconds."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(n):
            func()
        times.append((time.perf_counter() - start) / n * 1e6)
    return statistics.median(times)


class MinimalRows:
    """The estimator's common path over a leading run axis, in numpy."""

    def __init__(self, n: int, rows: int):
        w = estimator_weights(n, TS)
        self.wy, self.wu, self.n, self.L = w.y_weights, w.u_weights, n, n + 1
        self.alpha = np.full(rows, ALPHA)
        self.Y, self.U = np.zeros((rows, 2 * self.L)), np.zeros((rows, 2 * n))
        self.py, self.pu = self.L - 1, n - 1

    def update(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        if not (np.isfinite(y).all() and np.isfinite(u).all()):
            raise ValueError("the minimal path takes finite samples only")
        L, n = self.L, self.n
        self.pu = pu = 0 if self.pu + 1 == n else self.pu + 1
        self.U[:, pu] = u
        self.U[:, pu + n] = u
        self.py = py = 0 if self.py + 1 == L else self.py + 1
        self.Y[:, py] = y
        self.Y[:, py + L] = y
        F = self.Y[:, py + 1:py + 1 + L] @ self.wy + self.alpha * (self.U[:, pu + 1:pu + 1 + n] @ self.wu)
        if not np.isfinite(F).all():
            raise ValueError("overflow")
        return F


def casadi_update(n: int) -> ca.Function:
    """``(y window, u window, y, u, alpha) -> (y window, u window, F)``: the common path as one SX function."""
    w = estimator_weights(n, TS)
    yw, uw = ca.SX.sym("yw", n + 1), ca.SX.sym("uw", n)
    y, u, alpha = ca.SX.sym("y"), ca.SX.sym("u"), ca.SX.sym("alpha")
    yw_next, uw_next = ca.vertcat(yw[1:], y), ca.vertcat(uw[1:], u)
    F = ca.dot(ca.DM(w.y_weights), yw_next) + alpha * ca.dot(ca.DM(w.u_weights), uw_next)
    return ca.Function("estimator_update", [yw, uw, y, u, alpha], [yw_next, uw_next, F])


def buffered(function: ca.Function, rows: int):
    """``function`` bound to numpy arrays of ``rows`` rows (the state fed back): ``(call, inputs, outputs)``."""
    ins = [np.zeros((rows, function.size1_in(i))) for i in range(function.n_in())]
    outs = [np.zeros((rows, function.size1_out(i))) for i in range(function.n_out())]
    buf, call = function.buffer()
    for i, a in enumerate(ins):
        buf.set_arg(i, memoryview(a))
    for i, a in enumerate(outs):
        buf.set_res(i, memoryview(a))
    ins[4][:] = ALPHA
    return buf, call, ins, outs


def casadi_rows(function: ca.Function, rows: int):
    """One update of ``rows`` rows through the buffers: write the samples, call, feed the windows back."""
    buf, call, ins, outs = buffered(function, rows)

    def update(y, u):
        ins[2][:, 0], ins[3][:, 0] = y, u
        call()
        ins[0][:], ins[1][:] = outs[0], outs[1]
        return outs[2][:, 0]
    update.buffer = buf  # the buffer keeps pointers into the arrays: keep it alive with them
    return update


def casadi_ring(n: int, n_rows: int):
    """The estimate as an SX function of ring buffers and rotated weights, mapped over ``n_rows`` rows
    and JIT-compiled as a whole (the VM for one row): an update ``(y, u) -> F``."""
    w, L = estimator_weights(n, TS), n + 1
    y_rot, u_rot = np.zeros((L, L)), np.zeros((n, n))  # row p: the weights when the newest sample is at p
    for p in range(L):
        y_rot[p, (p + 1 + np.arange(L)) % L] = w.y_weights
    for p in range(n):
        u_rot[p, (p + 1 + np.arange(n)) % n] = w.u_weights
    Y, U, wy, wu, alpha = ca.SX.sym("Y", L), ca.SX.sym("U", n), ca.SX.sym("wy", L), ca.SX.sym("wu", n), ca.SX.sym("a")
    function = ca.Function("ring_estimate", [Y, U, wy, wu, alpha], [ca.dot(Y, wy) + alpha * ca.dot(U, wu)])
    if n_rows > 1:
        mapped = function.map("rows", "serial", n_rows, [2, 3], [])  # the weights are shared by the rows
        function = ca.Function("ring_estimate_rows", mapped.mx_in(), mapped.call(mapped.mx_in()),
                               {"jit": True, "compiler": "shell",
                                "jit_options": {"flags": ["-O2", "-ffp-contract=off"], "verbose": False}})
    ins = [np.zeros((n_rows, L)), np.zeros((n_rows, n)), np.zeros(L), np.zeros(n), np.full(n_rows, ALPHA)]
    out = np.zeros(n_rows)
    buf, call = function.buffer()
    for i, a in enumerate(ins):
        buf.set_arg(i, memoryview(a))
    buf.set_res(0, memoryview(out))
    position = [L - 1, n - 1]

    def update(y, u):
        position[1] = pu = (position[1] + 1) % n
        position[0] = py = (position[0] + 1) % L
        ins[1][:, pu], ins[0][:, py] = u, y
        ins[2][:], ins[3][:] = y_rot[py], u_rot[pu]
        call()
        return out
    update.buffer = buf
    return update


def estimator_rows(n_rows: int, window: float, reps: int) -> dict:
    """Median microseconds per update of every design, at ``n_rows`` rows; checks they agree."""
    n = int(round(window / TS))
    rng = np.random.default_rng(0)
    y, u = 3.0 + 1e-3 * rng.standard_normal(n_rows), 0.9 + 1e-3 * rng.standard_normal(n_rows)
    floats = [AlgebraicEstimator(ALPHA, window, TS) for _ in range(n_rows)]
    shipped = BatchAlgebraicEstimator([AlgebraicEstimator(ALPHA, window, TS) for _ in range(n_rows)])
    minimal = MinimalRows(n, n_rows)
    function = casadi_update(n)
    vm = casadi_rows(function if n_rows == 1 else function.map(n_rows), n_rows)
    jit = None
    if n_rows > 1:
        compiled = ca.Function("estimator_update_jit", function.sx_in(), function.call(function.sx_in()),
                               {"jit": True, "compiler": "shell",
                                "jit_options": {"flags": ["-O2", "-ffp-contract=off"], "verbose": False}})
        jit = casadi_rows(compiled.map(n_rows), n_rows)
    designs = {"float law": lambda: [e.update(a, b) for e, a, b in zip(floats, y.tolist(), u.tolist())],
               "rows law (shipped)": lambda: shipped.update(y, u),
               "rows law (numpy, minimal)": lambda: minimal.update(y, u),
               "CasADi Function (VM)": lambda: vm(y, u)}
    if jit is not None:
        designs["CasADi Function (JIT)"] = lambda: jit(y, u)
    ring = casadi_ring(n, n_rows)
    designs["CasADi ring (JIT)" if n_rows > 1 else "CasADi ring (VM)"] = lambda: ring(y, u)
    results = {}
    for name, update in designs.items():
        for _ in range(n + 2):  # fill the windows
            out = update()
        results[name] = np.asarray(out, dtype=float).reshape(-1)
    reference = results["float law"]
    for name, F in results.items():  # the designs compute the same estimate
        np.testing.assert_allclose(F, reference, rtol=1e-9, atol=1e-9, err_msg=name)
    return {name: median_us(update, reps) for name, update in designs.items()}


def mfpc_steps(reps: int) -> tuple[float, float]:
    """Median microseconds of ``MFPC.step`` and of the batch controller's ``step`` with one row, at control instants."""
    plant = two_tanks()
    setup = ControlSetup(plant, TS, TS, np.array([3.0, 3.0]), np.array([0.9]), np.array([0.0]), np.array([np.inf]),
                         lambda t: np.full((np.size(t), 1), 3.0))
    loops = [MFPCLoop("h2", "u", alpha=ALPHA, window=3.0, horizon=5.0, q=1e-2, r=1.0)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the stability check of this toy loop is not the point
        one, row = MFPC(loops), MFPC(loops)
        one.reset(setup)
        row.reset(setup)
    batch = BatchMFPC([row])
    k = [0]

    def per_run():
        k[0] += 1
        return one.step(Observation(k=k[0] - 1, t=(k[0] - 1) * TS, y=np.array([3.0]), u_applied=np.array([0.9]),
                                    setpoint=np.array([3.1]), control_instant=True))
    j = [0]

    def one_row():
        j[0] += 1
        return batch.step(Observation(k=j[0] - 1, t=(j[0] - 1) * TS, y=np.array([[3.0]]),
                                      u_applied=np.array([[0.9]]), setpoint=np.array([[3.1]]), control_instant=True))
    for _ in range(40):
        per_run()
        one_row()
    return median_us(per_run, reps), median_us(one_row, reps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=1000, help="rows of the batched case (default: 1000)")
    parser.add_argument("--window", type=float, default=3.0, help="estimator window (default: 3.0, N = 30)")
    args = parser.parse_args()
    one = estimator_rows(1, args.window, 20000)
    many = estimator_rows(args.rows, args.window, 200)
    print(f"{'estimator update (us)':32s} {'1 row':>10s} {f'{args.rows} rows':>12s}")
    one["CasADi ring (JIT)"] = one.pop("CasADi ring (VM)")  # one row: the VM's buffer call
    one["CasADi Function (JIT)"] = one["CasADi Function (VM)"]
    for name in many:
        print(f"{name:32s} {one[name]:10.2f} {many[name]:12.1f}")
    step, row = mfpc_steps(20000)
    print(f"\n{'MFPC at a control instant (us)':32s} {'1 row':>10s}")
    print(f"{'MFPC.step (float law)':32s} {step:10.2f}")
    print(f"{'batch step with one row':32s} {row:10.2f}")
    batch_ref = many["rows law (shipped)"]
    print("\none implementation for both engines (estimator alone; the MFPC update adds the move and the glue):")
    for name in ("rows law (numpy, minimal)", "CasADi Function (VM)", "CasADi Function (JIT)", "CasADi ring (JIT)"):
        single = one[name]
        print(f"  {name:30s} one row {single:6.2f} us ({single / one['float law']:4.1f}x the float law); "
              f"{args.rows} rows {many[name]:8.1f} us ({many[name] / batch_ref:4.1f}x the shipped rows law)")


if __name__ == "__main__":
    main()
