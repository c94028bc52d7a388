"""
A study at scale: three controllers over a grid of plants, noise levels and seeds
=================================================================================

``scenario_grid`` crosses axes (the true plant's ``nabla``, the sensor noise) into named
scenarios; ``compare`` runs every controller on every scenario for every seed (the model-free
ones in batches, one pass for all their runs) and returns one table. To stay fast this script
uses a 3 x 2 grid, 3 seeds and 200-s runs (72 runs in all); the full robustness studies are on
:doc:`/studies/index`.
"""

# %%
# The grid and the controllers
# ----------------------------
import functools

import mfpc_casadi as mc
from mfpc_casadi import plants

base = plants.two_tanks_scenario(schedule=[(0, 3.0), (100, 5.0)], duration=200.0)
grid = mc.scenario_grid(base,
                        mc.true_plant_axis("nabla", [-0.2, 0.0, 0.2], plants.two_tanks),
                        mc.noise_axis([0.05, 0.1]))
print(list(grid))
loops = {
    "MFPC": mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0, q=1e-4),
    "MFPC order 2": mc.MFPCLoop("h2", "u", alpha=0.25, window=6.0, order=2, horizon=5.0),
}
controllers = {name: functools.partial(mc.MFPC, [loop]) for name, loop in loops.items()}
controllers["iP"] = functools.partial(
    mc.IntelligentP, [mc.IPLoop("h2", "u", alpha=5.0, window=3.0, gain=0.2)])
controllers["PI"] = functools.partial(mc.PI, [mc.PILoop("h2", "u", kp=0.3, ti=15.0)])

# %%
# Run it
# ------
# ``executor=`` sends the runs to a process pool or a dask cluster and ``store=`` keeps every
# finished run on disk so that an interrupted study resumes; both are left out here.
cmp = mc.compare(plants.two_tanks(), controllers, grid, seeds=[0, 1, 2])
print(len(cmp.table), "runs")

# %%
# ``summary`` aggregates the runs per controller: mean, std, median, worst, and how many
# diverged or failed.
cmp.summary(by=["controller"], columns=["h2.iae"], diagnostics=False)

# %%
# ``cmp.table`` has one row per run (a pandas DataFrame), for any view of the study: here the
# median IAE per controller and scenario.
cmp.table.pivot_table(index="controller", columns="scenario", values="h2.iae",
                      aggfunc="median").round(1)

# %%
# The figure: the distribution of each controller's IAE and final error over the grid and seeds.
figures = cmp.plot()
