"""The tracking metrics have the definitions the docstring states."""

import numpy as np
import pytest

from flightctl.analysis.metrics import setpoint_changes, tracking_metrics

T = 0.01


def step_case(overshoot=0.1, tau=0.5, n=1000):
    t = np.arange(n) * T
    ref = np.zeros((n, 3))
    ref[100:, 0] = 1.0
    pos = np.zeros((n, 3))
    tt = t[100:] - t[100]
    # a first-order rise plus a bump of known height
    pos[100:, 0] = 1.0 - np.exp(-tt / tau) + overshoot * np.exp(-((tt - 2.0) ** 2) / 0.05)
    return t, ref, pos


def test_ise_rmse_max_final():
    t, ref, pos = step_case(overshoot=0.0)
    m = tracking_metrics(t, ref, pos, T)
    e = ref[:, 0] - pos[:, 0]
    assert m["ise"]["x"] == pytest.approx(np.sum(e * e) * T)
    assert m["rmse"]["x"] == pytest.approx(np.sqrt(np.mean(e * e)))
    assert m["max_abs_error"]["x"] == pytest.approx(1.0)
    assert m["final_abs_error"]["x"] == pytest.approx(np.mean(np.abs(e[-50:])))
    assert m["ise"]["y"] == 0.0 and m["overshoot_pct"]["y"] == 0.0


def test_overshoot_and_settling_of_a_step():
    t, ref, pos = step_case(overshoot=0.1)
    m = tracking_metrics(t, ref, pos, T)
    assert m["overshoot_pct"]["x"] == pytest.approx((pos[:, 0].max() - 1.0) * 100.0, rel=1e-9)
    assert 7.0 < m["overshoot_pct"]["x"] < 9.0  # the 0.1 bump on a rise that is 98 % done
    # settles into the 2 cm band after the bump has decayed (bump sigma ~0.16 s around t = 2 s)
    assert 2.1 < m["settling_time_s"]["x"] < 2.6
    ch = setpoint_changes(t, ref, pos)
    assert len(ch) == 1 and ch[0]["axis"] == "x" and ch[0]["from"] == 0.0 and ch[0]["to"] == 1.0


def test_never_settling_is_nan():
    t, ref, pos = step_case(overshoot=0.0, tau=50.0)
    assert np.isnan(tracking_metrics(t, ref, pos, T)["settling_time_s"]["x"])
