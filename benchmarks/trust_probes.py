"""Issue 8's probes: one line per fault a new user hit (diverged runs, requested inputs, solver
failures, infeasible targets, large units, late failures, seeds, wrong-sign alpha, outliers, stiff
plants, bad plants and scenarios, extreme settings).

Run: ``python benchmarks/trust_probes.py``. Its 0.1 version (the same probes on the dict metrics)
gave the "before" column of issue 8's closing note on commit c11b335.
"""
import dataclasses
import json
import math
import sys
import warnings

import numpy as np

warnings.simplefilter("ignore")
import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.comparison.tables import summary_rows


def probe(label, fn):
    try:
        print(f"{label}: {fn()}")
    except Exception as e:
        print(f"{label}: {type(e).__name__}: {str(e).splitlines()[0][:150]}")

class Req(mc.Controller):
    name = "req"
    def __init__(self, v, t_on=0.0):
        super().__init__(); self.v, self.t_on = v, t_on
    def step(self, obs):
        return np.array([self.v]) if obs.t >= self.t_on - 1e-12 else None

pi = lambda: mc.PI([mc.PILoop("h2", "u", kp=0.5, ti=20.0)])
sc = plants.two_tanks_scenario(duration=100.0)
def item1():
    good = mc.simulate(plants.two_tanks(), pi(), sc); bad = mc.simulate(plants.two_tanks(), Req(1e300, 1.0), sc)
    g, b = summary_rows([good, bad])
    return f"status {bad.status!r}; IAE good {g['h2.iae']:.4g} vs diverged {b['h2.iae']}; diverged max_violation {b['max_violation']}"
probe("1 diverged run", item1)
def item2():
    r = mc.simulate(plants.two_tanks(), Req(-0.5, 10.0), plants.two_tanks_scenario(duration=20.0)).metrics().to_dict()
    return f"max_violation {r['constraints']['max_violation']}, saturation_fraction {r['inputs']['u'].get('saturation_fraction', 'n/a')}"
probe("2 requested input", item2)
from mfpc_casadi.reproduce.experiments.nmpc import CSTR_NMPC, TANKS_CONTROL_PERIOD, TANKS_NMPC


def item3():
    res = mc.simulate(plants.cstr(), mc.NMPC(dataclasses.replace(CSTR_NMPC, solver_options={"ipopt.max_iter": 1})), plants.cstr_scenario(duration=3.0))
    return f"status {res.status!r}; metrics solver {res.metrics().to_dict().get('solver', 'n/a')}"
probe("3 solver failures", item3)
def item4():
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = mc.simulate(plants.two_tanks(), mc.NMPC(TANKS_NMPC), dataclasses.replace(plants.two_tanks_scenario(nabla=0.0, noise_std=0.0, duration=10.0, control_period=TANKS_CONTROL_PERIOD), setpoints={"h2": -1.0}))
    return f"status {res.status!r}; warnings {[type(x.message).__name__ for x in w]}; final h2 {res.x[-1,1]:.3f}"
probe("4 infeasible target -1 m", item4)
def item5():
    v = mc.Plant("vessel", ["P"], ["q"], {"k": 1e-3}, ode=lambda x, u, p: {"P": -p.k * x.P + u.q})
    return mc.simulate(v, mc.ConstantInput(), mc.Scenario(duration=5.0, sample_time=0.1, x0={"P": 2e8}, u0={"q": 2e5})).status
probe("5 states in Pa (2e8)", item5)
class NaNAt(mc.Controller):
    name = "nan"
    def step(self, obs): return np.array([np.nan if obs.t >= 399.9 - 1e-9 else 0.9])
def item6():
    try:
        mc.simulate(plants.two_tanks(), NaNAt(), plants.two_tanks_scenario(duration=400.0))
    except Exception as e:
        r = getattr(e, "result", None)
        return f"{type(e).__name__}; partial result kept: {r is not None and int(np.isfinite(r.x[:,0]).sum())} samples"
probe("6 NaN at 399.9 s", item6)
probe("7 seed=None recorded", lambda: getattr(mc.simulate(plants.two_tanks(), pi(), plants.two_tanks_scenario(duration=2.0), seed=None), "seed", "no seed attribute"))
def item8():
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = mc.simulate(plants.two_tanks(), mc.MFPC([mc.MFPCLoop("h2", "u", alpha=-5.0, horizon=5.0, window=3.0, q=1e-4)]), plants.two_tanks_scenario())
    return f"status {res.status!r}; max level {np.nanmax(res.x):.3g} m; warnings {[str(x.message)[:60] for x in w]}"
probe("8 wrong sign alpha", item8)
class Outlier(mc.Controller):
    def __init__(self, inner):
        super().__init__(); self.inner = inner; self.name = inner.name
    def _reset(self, setup): self.inner.reset(setup)
    def step(self, obs):
        if obs.k == 300: obs = dataclasses.replace(obs, y=np.full_like(obs.y, 1e6))
        c = self.inner.step(obs); self.signals = self.inner.signals; return c
from mfpc_casadi.reproduce.experiments.mfpc import TANKS_MFPC_LOOPS


def item9():
    res = mc.simulate(plants.two_tanks(), Outlier(mc.MFPC(TANKS_MFPC_LOOPS)), plants.two_tanks_scenario(duration=100.0))
    return f"MFPC with one 1e6 sample: status {res.status!r}, max level {np.nanmax(res.x):.3g} m"
probe("9 sensor outlier", item9)
def item10():
    st = mc.Plant("stiff", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": -1000.0 * x.x + u.u})
    a = mc.simulate(st, mc.ConstantInput(), mc.Scenario(duration=1.0, sample_time=0.1, x0={"x": 1.0}, u0={"u": 1000.0})).status
    st70 = mc.Plant("s70", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": -70.0 * x.x + u.u})
    r = mc.simulate(st70, mc.ConstantInput(), mc.Scenario(duration=0.1, sample_time=0.1, x0={"x": 1.0}, u0={"u": 0.0}))
    return f"lambda=-1000: {a!r}; lambda=-70 rel. error after one sample {abs(r.x[1,0]/math.exp(-7) - 1):.2e}"
probe("10 stiff plant", item10)
def item10b():
    b = mc.Plant("blowup", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": x.x**2 + u.u})
    return mc.simulate(b, mc.ConstantInput(), mc.Scenario(duration=2.0, sample_time=0.1, x0={"x": 1.0}, u0={"u": 0.0}, integrator="cvodes")).status
probe("10 cvodes failure", item10b)
import math as m_

probe("12 math.exp in ODE", lambda: mc.Plant("m", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": m_.exp(-x.x) + u.u}).rhs([1.0], [0.0]).tolist())
probe("12 python if", lambda: mc.Plant("m", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": (1.0 if x.x > 0 else 0.0) + u.u}))
probe("12 NaN bound", lambda: mc.Plant("m", ["x"], ["u"], {}, ode=lambda x, u, p: {"x": u.u}, bounds={"x": (float("nan"), 1)}).bounds)
probe("12 substeps 2.5", lambda: plants.two_tanks().stepper(0.1, substeps=2.5))
probe("13 steady_state h free", lambda: round(plants.cstr().steady_state(u={"Tc": 300, "F": 0.1})["h"], 3))
probe("13 linearize at empty tanks", lambda: plants.two_tanks().linearize({"h1": 0, "h2": 0}, {"u": 0}).A.tolist())
def item14():
    s = plants.two_tanks_scenario(duration=10.0); s.noise_std = 0.5
    return f"assignment accepted, noise_vector {s.noise_vector(plants.two_tanks())}"
probe("14 scenario edit", item14)
probe("14 NaN event time", lambda: mc.Scenario(duration=1.0, sample_time=0.1, x0={"h1": 1, "h2": 1}, u0={"u": 0.5}, disturbances=[mc.InputBias("u", float("nan"), 0.1)]).disturbances)
def item15():
    chem = mc.Plant("chemostat", ["X", "S"], ["D"], {"mu": 1.0, "K": 1.0, "Y": 0.5, "Sin": 10.0},
        ode=lambda x, u, p: {"X": p.mu * x.S / (p.K + x.S) * x.X - u.D * x.X,
                             "S": -p.mu * x.S / (p.K + x.S) * x.X / p.Y + u.D * (p.Sin - x.S)})
    return mc.FlatSystem(chem, [chem.x.X / (chem.p.Y * (chem.p.Sin - chem.x.S))]).relative_degrees
probe("15 chemostat relative degree", item15)
probe("16 estimator_weights(2.9)", lambda: mc.model_free.estimator_weights(2.9, 0.1).u_weights.size)
probe("16 Ts = 1e-200", lambda: mc.model_free.estimator_weights(10, 1e-200).u_weights[:2].tolist())
probe("16 mfpc_gain q/r huge", lambda: mc.model_free.mfpc_gain(1.0, 1.0, 1e308, 1e-308))
