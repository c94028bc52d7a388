"""The paper's MFPC experiments meet the issue's acceptance figures."""

import warnings

import numpy as np
import pytest

from mfpc_casadi.reproduce.experiments import get

C_OP, H_OP = 0.87783, 0.659


@pytest.fixture(scope="module")
def cstr_mfpc():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no stability warning for the shipped settings
        return get("cstr-mfpc").run()


def test_cstr_mfpc_rejects_the_inlet_flow_step(cstr_mfpc):
    res = cstr_mfpc
    assert res.status == "ok"
    assert np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.u[:-1]))
    m = res.metrics().to_dict()["outputs"]
    assert m["c"]["final_abs_error"] < 1e-3 and m["h"]["final_abs_error"] < 1e-3
    c, h, T = res.series("c"), res.series("h"), res.series("T")
    assert np.max(np.abs(c - C_OP)) < 0.01
    assert np.max(np.abs(h - H_OP)) < 0.1
    assert 300 <= T.min() and T.max() <= 350
    # the disturbance did act: the level moved and the outlet flow settled at the new inlet flow
    assert np.max(np.abs(h - H_OP)) > 0.01
    assert res.series("F")[-2] == pytest.approx(0.11, rel=1e-6)


def test_cstr_ip_with_the_first_move_gains_is_the_same_loop(cstr_mfpc):
    ip = get("cstr-ip").run()
    np.testing.assert_allclose(ip.u[:-1], cstr_mfpc.u[:-1], rtol=1e-10)


def test_paper_literal_settings_diverge_on_the_level():
    with pytest.warns(UserWarning, match="h<-F"):
        res = get("cstr-mfpc-paper-literal").run()
    assert res.status.startswith("diverged")
    assert not get("cstr-mfpc-paper-literal").in_comparison


@pytest.mark.parametrize("seed", range(5))
def test_tanks_mfpc_reaches_every_setpoint(seed):
    res = get("two_tanks-mfpc").run(seed=seed)
    assert res.status == "ok"
    errors = res.segment_final_errors("h2")
    assert len(errors) == 4 and max(errors) < 0.05, errors
    assert np.all(res.x >= 0) and np.all(res.x <= 10)   # true plant levels
    assert np.all(res.u[:-1] >= 0)


def test_tanks_ip_baseline_runs():
    res = get("two_tanks-ip").run(seed=0)
    assert res.status == "ok" and max(res.segment_final_errors("h2")) < 0.05
