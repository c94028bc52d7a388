"""A divergence names its culprit: the first state to leave its bounds, not the last to go NaN."""

import math
import re

import casadi as ca
import numpy as np
import pytest

import mfpc_casadi as mc

#: Tank 3 is emptied by a pump at a constant rate: an unsafe model lets its level go below 0.
DRAIN = 0.13


def drained_tanks(head_offset: float) -> mc.Plant:
    """Tank 3 drained by a pump; tank 1 fed from it through ``sqrt(h3 + head_offset)`` (unsafe:
    NaN once the head is negative, which then reaches h1, the measured output)."""

    def ode(x, u, p):
        return {"h1": u.u + 0.1 * ca.sqrt(x.h3 + head_offset) - 0.05 * x.h1, "h3": -DRAIN + 0.0 * x.h3}

    return mc.Plant("drained", states=["h1", "h3"], inputs=["u"], params={}, outputs=["h1"], ode=ode,
                    bounds={"h1": (0.0, 10.0), "h3": (0.0, 10.0), "u": (0.0, 1.0)})


def scenario(duration: float = 20.0) -> mc.Scenario:
    return mc.Scenario(duration=duration, sample_time=0.1, x0={"h1": 1.0, "h3": 1.0}, u0={"u": 0.05})


def first_sample_after(t: float, ts: float = 0.1) -> float:
    """The first sample instant strictly after ``t`` (by hand, not by the engine)."""
    return math.floor(t / ts + 1e-9) * ts + ts


def test_the_first_state_to_leave_its_bounds_is_named_before_the_state_that_went_nan():
    res = mc.simulate(drained_tanks(head_offset=0.5), mc.ConstantInput(), scenario())
    t_exit = first_sample_after(1.0 / DRAIN)  # h3 = 1 - DRAIN t < 0
    t_nan = first_sample_after(1.5 / DRAIN)  # h3 + 0.5 < 0 inside the last step: sqrt -> NaN in h1
    h3_exit = 1.0 - DRAIN * t_exit
    assert res.outcome.diverged_at == pytest.approx(t_nan)  # the run still ends when it went NaN
    assert res.status.startswith(f"diverged at t = {t_nan:g}: state h3 = {h3_exit:.3g} fell below its lower bound 0 "
                                 f"at t = {t_exit:g}, then state h1 = nan; last finite at t = ")
    assert re.search(r"; last finite at t = 11\.538\d*: h1 = [\d.]+, h3 = -0\.5$", res.status)  # h3 = -0.5 at 1.5 / DRAIN
    # the series agree: h3 left [0, 10] at t_exit, h1 was finite until t_nan
    k_exit = int(np.flatnonzero(res.x[:, 1] < 0)[0])
    assert res.t[k_exit] == pytest.approx(t_exit)
    assert np.isnan(res.x[res.t == pytest.approx(t_nan), 0]).all()
    assert np.all(np.isfinite(res.x[res.t < t_nan - 1e-9]))


def test_a_state_out_of_bounds_in_the_step_another_goes_nan_is_named_first():
    res = mc.simulate(drained_tanks(head_offset=0.0), mc.ConstantInput(), scenario())
    t_exit = first_sample_after(1.0 / DRAIN)  # the step where h3 crosses 0 also makes h1 NaN
    h3_exit = 1.0 - DRAIN * t_exit
    assert res.outcome.diverged_at == pytest.approx(t_exit)
    assert res.status.startswith(f"diverged at t = {t_exit:g}: state h3 = {h3_exit:.3g} fell below its lower bound 0, "
                                 "and state h1 = nan; last finite at t = 7.692")  # 1 / DRAIN = 7.6923
    assert res.status.endswith("(at its bound)")


def test_a_tank_that_empties_into_nan_within_one_step_is_named_before_the_state_it_feeds():
    def ode(x, u, p):  # Torricelli through an unsafe sqrt: tank 3 empties at t = 2 sqrt(h3(0)) / 0.1 = 20
        return {"h1": u.u + 0.1 * ca.sqrt(x.h3) - 0.05 * x.h1, "h3": -0.1 * ca.sqrt(x.h3)}

    plant = mc.Plant("torricelli", states=["h1", "h3"], inputs=["u"], params={}, outputs=["h1"], ode=ode,
                     bounds={"h1": (0.0, 10.0), "h3": (0.0, 10.0)})
    res = mc.simulate(plant, mc.ConstantInput(), scenario(duration=40.0))
    # both states are NaN at t = 20, h3 never negative at a sample: the one at its bound just before is named
    assert np.isnan(res.x[-1]).all() and np.all(res.x[res.t < 20.0 - 1e-9, 1] > 0)
    assert re.fullmatch(r"diverged at t = 20: state h3 = nan \(also h1\); last finite at t = 19\.99\d*: "
                        r"h1 = [\d.]+, h3 = [\d.e-]+ \(at its bound\)", res.status), res.status
    assert mc.simulate_batch(plant, mc.ConstantInput, [scenario(duration=40.0)])[0].status == res.status


def test_the_batch_engine_names_the_same_culprit():
    plant = drained_tanks(head_offset=0.5)
    runs = [scenario(), scenario(duration=10.0)]  # the second ends before h3 leaves its bounds
    one = [mc.simulate(plant, mc.ConstantInput(), sc) for sc in runs]
    batch = mc.simulate_batch(plant, mc.ConstantInput, runs)
    assert [r.status for r in batch] == [r.status for r in one]
    assert batch[0].status.startswith("diverged") and batch[1].status == "ok"


def test_leaving_a_bound_alone_does_not_end_the_run():
    res = mc.simulate(drained_tanks(head_offset=5.0), mc.ConstantInput(), scenario(duration=20.0))
    assert res.status == "ok" and res.x[-1, 1] == pytest.approx(1.0 - DRAIN * 20.0)
    assert res.metrics().constraints.max_violation == pytest.approx(DRAIN * 20.0 - 1.0)


def test_a_state_that_starts_outside_its_bounds_is_not_the_culprit():
    sc = mc.Scenario(duration=20.0, sample_time=0.1, x0={"h1": 12.0, "h3": 1.0}, u0={"u": 0.05})
    res = mc.simulate(drained_tanks(head_offset=0.5), mc.ConstantInput(), sc)
    assert "state h3" in res.status.split(":", 1)[1].split(",")[0]  # h1 (above 10 from t = 0) is not named first


def test_a_finite_value_out_of_range_is_named_before_a_nan_of_the_same_step():
    def ode(x, u, p):  # b jumps far out; a goes NaN in the same step (sqrt of a negative b)
        return {"a": ca.sqrt(x.b), "b": -1000.0 + 0.0 * x.b + u.u}

    plant = mc.Plant("jump", states=["a", "b"], inputs=["u"], params={}, outputs=["a"], ode=ode,
                     bounds={"a": (0.0, 1.0), "b": (0.0, 1.0)})
    sc = mc.Scenario(duration=1.0, sample_time=0.1, x0={"a": 0.5, "b": 0.5}, u0={"u": 0.0}, substeps=10)
    res = mc.simulate(plant, mc.ConstantInput(), sc)
    assert res.status.startswith("diverged at t = 0.1: state b = -99.5 left its plausible range [-1, 2] (also a)")


def test_the_comparison_overlay_can_show_the_unmeasured_culprit():
    plant = drained_tanks(head_offset=0.5)
    cmp = mc.compare(plant, {"hold": mc.ConstantInput}, {"drain": scenario()}, keep="results")
    assert cmp.table["status"].iloc[0].startswith("diverged at t = 11.6: state h3 = ")
    fig = cmp.plot(states=["h3", "h1"])["overlay"]  # h1 (measured, no set-point) and the unmeasured h3
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == ["u", "h3", "h1"]
    run = next(iter(cmp.results.values()))
    np.testing.assert_array_equal(fig.axes[1].lines[0].get_ydata(), run.series("h3"))
    assert len(cmp.plot()["overlay"].axes) == 1  # by default: outputs with set-points and inputs
    with pytest.raises(ValueError, match=r"states \['h9'\] are not states of 'drained' \['h1', 'h3'\]"):
        cmp.plot(states=["h9"])
