"""The tracking metrics have the definitions the docstring states."""

import numpy as np
import pytest

from flightctl.metrics import METRIC_KEYS, percentile_summary, setpoint_changes, settling_time, tracking_metrics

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


def test_settling_time_band_and_semantics():
    err = np.array([1.0, 0.5, 0.03, 0.02, -0.01, 0.0])
    # last sample outside the 0.02 band is index 2: settled from sample 3, counted from the first sample
    assert settling_time(np.arange(6) * 0.1 + 5.0, err, 0.02) == pytest.approx(0.3)
    assert settling_time(0.1, err, 0.02) == pytest.approx(0.3)  # a period: samples at 0, T, 2T...
    assert settling_time(0.1, err, 0.02) == 3 * 0.1  # (k + 1) T exactly
    assert settling_time(0.1, err, 1.0) == 0.0  # never outside (|err| == band is inside)
    assert np.isnan(settling_time(0.1, np.array([0.0, 0.0, 0.5]), 0.02))  # outside at the end: never settled


def test_percentile_summary_keys_values_and_empty():
    a = np.arange(101, dtype=float)
    assert percentile_summary(a) == {"p50": 50.0, "p99": 99.0, "max": 100.0}
    s = percentile_summary(list(a) + [float("nan")], (50, 90, 99), mean=True)
    assert list(s) == ["p50", "p90", "p99", "max", "mean"] and s["p90"] == 90.0 and s["mean"] == 50.0
    assert percentile_summary([], empty=0.0) == {"p50": 0.0, "p99": 0.0, "max": 0.0}
    assert all(np.isnan(v) for v in percentile_summary([float("nan")], mean=True).values())


def test_no_samples_give_nan_metrics():
    m = tracking_metrics(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), T)
    assert set(m) == set(METRIC_KEYS) and all(np.isnan(v) for axes in m.values() for v in axes.values())
