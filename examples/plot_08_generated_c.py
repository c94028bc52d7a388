"""
Generated C: the MFPC in firmware, checked against Python
=========================================================

``generate_c`` writes an iP, MFPC or HEOL as C99 (no dynamic memory, only ``<math.h>``);
``CompiledController`` compiles it with the system's ``cc`` and runs it in the simulation engine,
so the C code is checked in the closed loop against the Python controller it came from. To stay
fast this script runs 200 s of the two tanks (set-points 3 -> 5 m).
"""

# %%
# Generate
# --------
import tempfile
from pathlib import Path

import mfpc_casadi as mc
from mfpc_casadi import plants

tanks = plants.two_tanks()
scenario = plants.two_tanks_scenario(nabla=0.2, noise_std=0.1, duration=200.0,
                                     schedule=[(0, 3.0), (100, 5.0)])


def make_mfpc():
    return mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0, q=1e-4)])


out = Path(tempfile.mkdtemp())
setup = mc.codegen.scenario_setup(tanks, scenario)  # sample time, bounds, u0 of the run
generated = mc.generate_c(make_mfpc(), setup, str(out), "tanks_mfpc")
print(f"{generated.kind}, update {generated.update!r}, {len(generated.loops)} loop(s)")
for path in sorted(out.iterdir()):
    print(f"{path.name}: {path.stat().st_size} bytes")
print("\n".join((out / "tanks_mfpc.h").read_text().splitlines()[:25]))

# %%
# Compile and run it in the loop
# ------------------------------
# The compiled library is driven by the same engine, scenario and noise seed as the Python
# controller.
python_run = mc.simulate(tanks, make_mfpc(), scenario, seed=0)
compiled = mc.CompiledController(str(out), name="tanks_mfpc")  # cc, then ctypes
c_run = mc.simulate(tanks, compiled, scenario, seed=0)
difference = abs(c_run.u[:, 0] - python_run.u[:, 0])
print(f"largest |u_C - u_Python|: {difference.max():.1e} "
      f"(|u| up to {abs(python_run.u).max():.2f})")

# %%
# The two runs' inputs and their difference: zero or a few units of the last digit.
import matplotlib.pyplot as plt

fig, axes = plt.subplots(2, 1, figsize=(9, 5), constrained_layout=True, sharex=True)
axes[0].step(python_run.t, python_run.u[:, 0], where="post", label="Python MFPC")
axes[0].step(c_run.t, c_run.u[:, 0], where="post", ls="--", label="generated C")
axes[0].set_title("u (m$^3$/s)")
axes[0].legend()
axes[1].plot(python_run.t, difference, ".", ms=2)  # most samples are equal bit for bit (0)
axes[1].set_title("|u_C - u_Python|")
axes[1].set_xlabel("time (s)")
