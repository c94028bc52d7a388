"""A chemostat (a plant not in the package): model-free control vs PI vs NMPC, under model mismatch.

    mfpc-casadi compare examples/chemostat_study.py --seeds 5 --workers 2

Biomass X grows on the substrate S (Monod kinetics, time in hours); the dilution rate D holds S
at its set-point. The true plant's maximum growth rate mu_max is off the model by -20..+20 %,
the feed concentration S_in drops by 20 % at 30 h (unmeasured), S is measured with noise.
"""
import functools

import mfpc_casadi as mc


def chemostat_ode(x, u, p):
    mu = p.mu_max * x.S / (p.Ks + x.S)
    return {"X": (mu - u.D) * x.X, "S": u.D * (p.S_in - x.S) - mu * x.X / p.Y}


def study():
    plant = mc.Plant("chemostat", states=["X", "S"], inputs=["D"], outputs=["S"], ode=chemostat_ode,
                     params={"mu_max": 0.5, "Ks": 0.2, "Y": 0.5, "S_in": 10.0},
                     bounds={"X": (0, 20), "S": (0, 10), "D": (0, 0.5)}, units={"time": "h", "D": "1/h"})
    op = plant.steady_state(fix={"S": 0.5}, guess={"X": 4.8, "D": 0.36})
    base = mc.Scenario(duration=60.0, sample_time=0.1, control_period=0.1, x0=op, u0=op,
                       setpoints={"S": [(0, 0.5), (15, 1.0), (45, 0.3)]},
                       disturbances=[mc.ParameterStep("S_in", 30.0, 8.0)])
    grid = mc.scenario_grid(base, mc.param_axis("mu_max", [0.4, 0.5, 0.6], plant), mc.noise_axis([0.0, 0.02]))
    controllers = {
        "MFPC": functools.partial(mc.MFPC, [mc.MFPCLoop("S", "D", alpha=10.0, horizon=1.0, window=0.5, q=0.04, r=1.0)]),
        "iP": functools.partial(mc.IntelligentP, [mc.IPLoop("S", "D", alpha=10.0, window=0.5, gain=2.0)]),
        "PI": functools.partial(mc.PI, [mc.PILoop("S", "D", kp=0.1, ti=1.0)]),
        "NMPC": functools.partial(mc.NMPC, n_horizon=20, Q=1.0, R=1.0, measurement_noise_std=0.02, preview=False),
    }
    return plant, controllers, grid


if __name__ == "__main__":  # the same from Python: table and figures
    cmp = mc.compare(*study(), seeds=3)
    print(cmp.to_markdown(by=["controller"], columns=["S.iae", "S.final_abs_error"]))
    cmp.save("results/chemostat_study")
