"""
Learned models on the two tanks: grey box, ARX and neural
=========================================================

Random input steps are played on the true tanks (``nabla = 0.2``, noise std 0.1 m); three models
are fitted to the record and checked by a free run on a second record they have not seen. To stay
fast this script uses 600 samples (1 s apart) and a small network; the models of the paper's
comparison (2,000 samples) are on :doc:`/paper/index` and :doc:`/studies/index`.
"""

# %%
# The data
# --------
import dataclasses

import mfpc_casadi as mc
from mfpc_casadi import plants

true_tanks = plants.two_tanks(nabla=0.2)
every_second = dataclasses.replace(plants.two_tanks_scenario(nabla=0.2), sample_time=1.0,
                                   control_period=1.0)


def record(seed):
    """600 s of random input steps in [0.4, 1.1], each held 10 to 60 s, played on the true tanks."""
    steps = mc.learning.random_steps(600.0, 1.0, 0.4, 1.1, dwell=(10, 60), seed=seed)
    return mc.collect(true_tanks, steps, every_second, seed=seed + 1)


train, check = record(1), record(3)
print(train)

# %%
# Three models
# ------------
# The grey-box model fits the two outflow constants of the tank equations; the ARX model is
# linear, orders given; the neural state-space model has 2 states and 4 tanh units and knows no
# physics. Each fitted model is a :class:`~mfpc_casadi.Plant` (the ARX once realized), so NMPC
# and ``compare`` take it unchanged.
grey = mc.GreyBoxModel(plants.two_tanks(), ["k1", "k2"]).fit(train)
arx = mc.ArxModel(2, 2, 1).fit(train)
neural = mc.NeuralStateSpace(2, 4, input_names=["u"], output_names=["h2"]).fit(train)
for k, v in grey.values.items():
    print(f"grey box {k}: {v:.3f} ± {grey.std_errors[k]:.3f} (true {true_tanks.params[k]})")

# %%
# Validation on the unseen record
# -------------------------------
# A free run from an initial state estimated on the first 50 samples; the RMSE is over the rest
# (the measurement noise alone is 0.1 m).
fits = {"grey box": grey, "ARX(2, 2, 1)": arx, "neural": neural}
checks = {name: fit.validate(check) for name, fit in fits.items()}
for name, v in checks.items():
    print(f"{name}: RMSE {v.rmse['h2']:.3f} m")

# %%
# The free runs against the measured level.
import matplotlib.pyplot as plt

fig, ax = plt.subplots(figsize=(10, 3.8), constrained_layout=True)
ax.plot(check.t, check.y[:, 0], ".", ms=2, color="0.6", label="measured h2")
for name, v in checks.items():
    ax.plot(check.t, v.y[:, 0], lw=1, label=f"{name} (RMSE {v.rmse['h2']:.3f} m)")
ax.axvline(check.t[checks["grey box"].warmup], color="k", lw=0.5, ls=":")
ax.set_xlabel("time (s)")
ax.set_title("h2 (m): free runs on the check record")
ax.legend(fontsize=8, ncol=2)
