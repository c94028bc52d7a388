"""
Order 2 and constraints on the two tanks
========================================

The lower level ``h2`` has relative degree 2 in the pump flow, which a first-order ultra-local
model lumps into ``F``. An order-2 loop (``order=2``: d2y/dt2 = F + alpha u) has an iPD as its first
move; ``constrained=True`` puts the input's bound ``u >= 0`` inside the optimization. To stay fast
this script runs 200 s (set-points 3 -> 5 m); the 400-s runs are on :doc:`/paper/index`.
"""

# %%
# Order 1, order 2, order 2 constrained
# -------------------------------------
import functools

import mfpc_casadi as mc
from mfpc_casadi import plants

scenario = plants.two_tanks_scenario(nabla=0.2, noise_std=0.1, duration=200.0,
                                     schedule=[(0, 3.0), (100, 5.0)])
order1 = dict(alpha=5.0, window=3.0, horizon=5.0, q=1e-4)
order2 = dict(alpha=0.25, window=6.0, order=2, horizon=5.0, q=1.0, r=1.0)
loops = {
    "order 1": mc.MFPCLoop("h2", "u", **order1),
    "order 2": mc.MFPCLoop("h2", "u", **order2),
    "order 2, u >= 0 inside": mc.MFPCLoop("h2", "u", constrained=True, **order2),
}
controllers = {name: functools.partial(mc.MFPC, [loop]) for name, loop in loops.items()}
cmp = mc.compare(plants.two_tanks(), controllers, {"nabla=0.2": scenario}, seeds=[0],
                 keep="results")
cmp.table[["controller", "h2.iae", "u.total_variation", "u.saturation_fraction"]]

# %%
# The order-2 loops track faster; the price is a busier pump (its total variation above).
figures = cmp.plot()

# %%
# Tuning from the model
# ---------------------
# ``tune_model_free`` proposes the order, alpha, window and gains from the nominal plant at an
# operating point, with a predicted gain margin and the input noise the sensor noise causes.
tanks = plants.two_tanks()
tuning = mc.tune_model_free(tanks, tanks.steady_state(fix={"h2": 3.0}), [("h2", "u")],
                            sample_time=0.1, control_period=0.1, noise_std=0.1)
print(tuning.table())
