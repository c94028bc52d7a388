"""
The paper's CSTR: MFPC, iP and the printed settings
===================================================

The chemical reactor of the paper (time in minutes): an unmeasured +10 % step of the inlet flow
at 10 min, measurements every 0.1 min, one control move per minute. Two model-free loops,
concentration ``c`` by the coolant temperature ``Tc`` and level ``h`` by the outlet flow ``F``,
each knowing only its input gain ``alpha``.
"""

# %%
# MFPC with the paper's alphas
# ----------------------------
# The level weight is lowered to ``q/r = 0.01`` over a 5-min horizon: with the paper's
# ``q = r = 1`` the held first move is too strong for a 1-min control period (below).
import mfpc_casadi as mc
from mfpc_casadi import plants

cstr = plants.cstr()
scenario = plants.cstr_scenario()
loops = [mc.MFPCLoop("c", "Tc", alpha=-0.05, horizon=1.0, window=1.0),
         mc.MFPCLoop("h", "F", alpha=-5.0, horizon=5.0, window=1.0, q=0.01)]
mfpc = mc.simulate(cstr, mc.MFPC(loops), scenario)
print(mfpc.status)
for output, m in mfpc.metrics().outputs.items():
    print(f"{output}: IAE {m.iae:.4f}, max |error| {m.max_abs_error:.4f}, "
          f"final {m.final_abs_error:.1e}")

# %%
# Its first move is an iP
# -----------------------
# At each control instant the closed-form optimum's first move is exactly an intelligent
# proportional controller with gain ``K = lambda coth(lambda H)``, so the iP with those gains
# gives the same inputs.
ip_loops = [mc.IPLoop(lp.output, lp.input, lp.alpha, lp.window, gain=lp.gain)
            for lp in loops]
ip = mc.simulate(cstr, mc.IntelligentP(ip_loops), scenario)
print("gains:", {lp.output: round(lp.gain, 3) for lp in loops})
print("largest input difference, iP vs MFPC:", abs(ip.u - mfpc.u).max())

# %%
# The paper's printed weights diverge
# -----------------------------------
# With ``q = r = 1`` on the level loop, ``K >= 5 /min``; holding it for a 1-min period makes
# the sampled loop unstable, which the exact sampled-data check says before any run (the
# controller warns at reset), and the run confirms.
import warnings

literal = [mc.MFPCLoop("c", "Tc", alpha=-0.05, horizon=1.0, window=1.0),
           mc.MFPCLoop("h", "F", alpha=-5.0, horizon=1.0, window=1.0)]
radius = mc.model_free.spectral_radius(alpha=-5.0, gain=literal[1].gain, window=1.0,
                                       sample_time=0.1, control_period=1.0,
                                       alpha_true=plants.cstr_true_alpha()["h"])
print(f"spectral radius of the literal level loop: {radius:.2f} (stable below 1)")
with warnings.catch_warnings():
    warnings.simplefilter("ignore", mc.model_free.UnstableLoopWarning)
    diverged = mc.simulate(cstr, mc.MFPC(literal), scenario)
print(diverged.status)

# %%
# The figure: the paper's panels for the tuned MFPC run.
mfpc.plot(plants.cstr_panels(mfpc), title="CSTR, MFPC: +10 % inlet-flow step at 10 min")
