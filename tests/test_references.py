"""One Reference protocol: ``setpoint_reference`` drives iP, MFPC and HEOL alike."""

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.core import signals

#: h2 from 3 to 5 m: a 50-s quintic Bézier transition (two_tanks-heol's) starting at 100 s, once the
#: perturbed plant (nabla = 0.2, started at the nominal steady state) has settled; s = 2 >= h2's
#: relative degree
SCHEDULE = [(0.0, 3.0), (100.0, 5.0)]
REFERENCE = mc.flatness.setpoint_reference(SCHEDULE, transition=50.0, smoothness=2)


def scenario():
    """The scenario's own set-point is the step at 100 s; the controllers are given the reference."""
    return plants.two_tanks_scenario(nabla=0.2, noise_std=0.0, schedule=SCHEDULE, duration=300.0)


def controllers():
    refs = {"h2": REFERENCE}
    return {
        "iP": mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)], references=refs),
        "MFPC": mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0, q=1e-4)], references=refs),
        "HEOL": mc.HEOL(mc.FlatSystem(plants.two_tanks(), ["h2"], alpha={"h2": 1.0}), gain=0.1, window=10.0,
                        references=refs),
    }


@pytest.mark.parametrize("name", ["iP", "MFPC", "HEOL"])
def test_setpoint_reference_drives_ip_mfpc_and_heol(name):
    res = mc.simulate(plants.two_tanks(), controllers()[name], scenario())
    assert res.status == "ok"
    t, h2 = res.t[:-1], res.series("h2")[:-1]
    logged = res.series(signals.reference("h2"))[:-1]
    ok = np.isfinite(logged)
    assert ok[t >= 10.0].all()                                   # logged at every sample once running
    np.testing.assert_allclose(logged[ok], REFERENCE(t[ok]), rtol=1e-12)
    error = np.abs(h2 - REFERENCE(t))
    # it tracks the reference: close during the transition (iP and MFPC lag behind it, their
    # first-order ultra-local model lumps the first tank's lag into F), on it after
    during, after = (t >= 100.0) & (t <= 150.0), t >= 200.0
    assert np.max(error[during]) < 0.45, np.max(error[during])
    assert np.max(error[after]) < 5e-3, np.max(error[after])
    # and it followed the reference, not the step: mid-transition (y* = 4) it is well below 5
    assert abs(h2[np.searchsorted(t, 125.0)] - 4.0) < 0.45


def test_the_reference_feedforward_makes_the_model_free_loops_faster_than_the_step():
    # iP with the reference vs the same iP on the step set-point: the reference is followed closely
    loop = mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)
    tracked = mc.simulate(plants.two_tanks(), mc.IntelligentP([loop], references={"h2": REFERENCE}), scenario())
    stepped = mc.simulate(plants.two_tanks(), mc.IntelligentP([loop]), scenario())
    t = tracked.t[:-1]
    window = (t >= 100.0) & (t <= 200.0)
    err_tracked = np.abs(tracked.series("h2")[:-1] - REFERENCE(t))[window]
    err_stepped = np.abs(stepped.series("h2")[:-1] - REFERENCE(t))[window]
    assert np.max(err_tracked) < 0.5 * np.max(err_stepped)
