"""
The two tanks: MFPC, NMPC and PI on the perturbed plant
=======================================================

The paper's second plant (time in seconds): two tanks in cascade, the pump flow ``u`` fills the
upper one, the lower level ``h2`` is measured with noise (std 0.1 m). The controllers keep the
nominal outflow constants; the true plant's are off by ``nabla = 0.2``. To stay fast this script
runs the first three set-points only (3 -> 5 -> 2 m, 300 s); the paper's 400-s runs are on
:doc:`/paper/index`.
"""

# %%
# One scenario, three controllers
# -------------------------------
# ``compare`` runs every controller on the same scenario and seed and gives one table. The
# ``knowledge`` column says what each one must know about the plant. A controller is given as a
# factory (a function that builds it), so that every run starts from a fresh one.
import functools

import mfpc_casadi as mc
from mfpc_casadi import plants

tanks = plants.two_tanks()  # the controllers' (nominal) model
scenario = plants.two_tanks_scenario(nabla=0.2, noise_std=0.1, duration=300.0,
                                     schedule=[(0, 3.0), (100, 5.0), (200, 2.0)])


def nmpc():
    """NMPC on the nominal model: an EKF estimates an integrating disturbance;
    one move per second."""
    controller = mc.NMPC(n_horizon=30, Q=1.0, R=1.0, disturbance_model="auto",
                         preview=False, measurement_noise_std=0.1,
                         input_bounds={"u": (0.02, float("inf"))})
    return mc.controllers.ControlPeriod(controller, 1.0)


mfpc_loop = mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0, q=1e-4)
controllers = {
    "MFPC": functools.partial(mc.MFPC, [mfpc_loop]),
    "PI": functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=0.3, ti=15.0)]),
    "NMPC": nmpc,
}
cmp = mc.compare(tanks, controllers, {"nabla=0.2": scenario}, seeds=[0],
                 keep="results")

# %%
# ``cmp.table`` has one row per run (a pandas DataFrame); here a few of its columns.
cmp.table[["controller", "knowledge", "status", "h2.iae", "h2.final_abs_error",
           "u.total_variation", "step_median_s"]]

# %%
# The runs overlaid: the true (noise-free) level against its set-point, and the pump flow.
figures = cmp.plot()
