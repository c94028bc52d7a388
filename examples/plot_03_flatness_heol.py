"""
Flatness and HEOL on the CSTR
=============================

HEOL follows a nominal trajectory computed from the model's flat outputs and corrects it with
a model-free loop. Everything HEOL needs (relative degrees, the decoupling matrix, the homeostat
``alpha``, the flat maps) is derived from the CasADi model, not written by hand.
"""

# %%
# What the flat system derives
# ----------------------------
import mfpc_casadi as mc
from mfpc_casadi import plants

cstr = plants.cstr()
op = plants.cstr_operating_point()
flat = mc.FlatSystem(cstr, flat_outputs=["c", "h"])
print("relative degrees:", flat.relative_degrees)
print("homeostat alpha at the operating point:",
      {k: round(v, 5) for k, v in flat.homeostat_alpha(op, op).items()})

# %%
# The flat maps invert the model: from the flat outputs and their derivatives at rest to the
# states and inputs, checked by substitution.
at_rest = {"c": [op["c"], 0.0, 0.0], "h": [op["h"], 0.0]}  # values and derivatives
states, inputs = flat.states_inputs(at_rest, guess=op)
print({k: round(float(v), 4) for k, v in {**states, **inputs}.items()})

# %%
# HEOL against MFPC on the inlet-flow step
# ----------------------------------------
# Both with a 1-min control period; HEOL's gain is K = 1 /min with a 1-min estimator window.
scenario = plants.cstr_scenario()
heol = mc.simulate(cstr, mc.HEOL(flat, gain=1.0, window=1.0), scenario)
loops = [mc.MFPCLoop("c", "Tc", alpha=-0.05, horizon=1.0, window=1.0),
         mc.MFPCLoop("h", "F", alpha=-5.0, horizon=5.0, window=1.0, q=0.01)]
mfpc = mc.simulate(cstr, mc.MFPC(loops), scenario)
for name, res in (("HEOL", heol), ("MFPC", mfpc)):
    m = res.metrics().outputs
    print(f"{name}: {res.status}; IAE c {m['c'].iae:.4f}, IAE h {m['h'].iae:.4f}")

# %%
# The two runs' concentration and level.
import matplotlib.pyplot as plt

fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), constrained_layout=True, sharex=True)
for name, res in (("HEOL", heol), ("MFPC", mfpc)):
    for ax, y in zip(axes, ("c", "h")):
        ax.plot(res.t, res.series(y), label=name)
for ax, y, unit in zip(axes, ("c", "h"), ("kmol/m$^3$", "m")):
    ax.set_title(f"{y} ({unit})")
    ax.set_xlabel("time (min)")
    ax.legend()
fig.suptitle("CSTR, +10 % inlet-flow step at 10 min")
