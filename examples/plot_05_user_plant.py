"""
Your own plant: a heated tank in a few lines, iP against PI
===========================================================

A plant is its states, inputs, parameters and an ODE written with CasADi operations; nothing
else is needed to simulate it, linearize it or control it. Here a tank whose temperature ``T``
(K) is held by a heater power ``P`` (kW), with an unmeasured drop of the inlet temperature.
Time in minutes.
"""

# %%
# The plant
# ---------
import mfpc_casadi as mc

tank = mc.Plant(
    name="heated_tank", states=["T"], inputs=["P"], outputs=["T"],
    params={"V": 0.5, "q": 0.05, "T_in": 290.0, "rho_cp": 4180.0 / 60},
    ode=lambda x, u, p: {"T": (p.q * (p.T_in - x.T) + u.P / p.rho_cp) / p.V},
    bounds={"P": (0.0, 300.0), "T": (250.0, 400.0)},
)
op = tank.steady_state(fix={"T": 310.0})
print("heater power at 310 K:", round(op["P"], 2), "kW")
print(tank.linearize(op, op))

# %%
# iP and PI on a set-point step and an inlet-temperature drop
# -----------------------------------------------------------
# The iP knows only the input gain ``alpha`` = dT'/dP = 1/(V rho_cp) (here taken 30 % off, as a
# user would guess it); the PI is tuned by hand.
scenario = mc.Scenario(duration=60.0, sample_time=0.1, control_period=0.1, x0=op, u0=op,
                       setpoints={"T": [(0, 310.0), (10, 320.0)]},
                       disturbances=[mc.ParameterStep("T_in", 35.0, 280.0)],
                       noise_std=0.05)
alpha = 1.3 / (0.5 * 4180.0 / 60)
ip_loop = mc.IPLoop("T", "P", alpha=alpha, window=1.0, gain=1.0)
ip = mc.simulate(tank, mc.IntelligentP([ip_loop]), scenario)
pi = mc.simulate(tank, mc.PI([mc.PILoop("T", "P", kp=20.0, ti=5.0)]), scenario)
for name, res in (("iP", ip), ("PI", pi)):
    m = res.metrics()
    print(f"{name}: {res.status}; IAE {m.outputs['T'].iae:.2f} K min, "
          f"max |error| {m.outputs['T'].max_abs_error:.2f} K")

# %%
# The two runs.
import matplotlib.pyplot as plt

fig, axes = plt.subplots(2, 1, figsize=(9, 5), constrained_layout=True, sharex=True)
axes[0].plot(ip.t, ip.setpoints[:, 0], "k--", lw=1, label="set-point")
for name, res in (("iP", ip), ("PI", pi)):
    axes[0].plot(res.t, res.y_true[:, 0], label=name)
    axes[1].step(res.t, res.u[:, 0], where="post", label=name)
axes[0].set_title("T (K), true")
axes[1].set_title("P (kW)")
axes[1].set_xlabel("time (min)")
for ax in axes:
    ax.legend()
