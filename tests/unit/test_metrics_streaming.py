"""The streaming statistics: the histogram's quantiles within its stated bound of numpy's, and the
accumulated tracking metrics equal to the batch ones over the same samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightctl.metrics import METRIC_KEYS, LogHistogram, TrackingAccumulator, percentile_summary, tracking_metrics

T = 0.01


def _fill(h: LogHistogram, values: np.ndarray) -> LogHistogram:
    for v in values:
        h.add(float(v))
    return h


@pytest.mark.parametrize("dist", ["lognormal", "uniform", "bimodal", "heavy_tail"])
def test_quantiles_within_the_stated_bound_of_numpy(dist):
    rng = np.random.default_rng(7)
    n = 50_000
    v = {"lognormal": lambda: rng.lognormal(5.0, 1.5, n),  # timings in us: 1 us .. 100 ms
         "uniform": lambda: rng.uniform(1.0, 1e6, n),
         "bimodal": lambda: np.concatenate([rng.normal(150.0, 10.0, n // 2).clip(1.0),
                                            rng.normal(3000.0, 200.0, n // 2)]),
         "heavy_tail": lambda: 10.0 * (1.0 + rng.pareto(1.2, n))}[dist]()
    h = _fill(LogHistogram(), v)
    bound = h.rel_error
    assert 0.005 < bound < 0.006  # 200 bins a decade: 0.58 %
    for p in (1, 10, 50, 90, 99, 99.9):
        exact = float(np.percentile(v, p))
        assert abs(h.quantile(p) - exact) <= bound * exact * (1 + 1e-12), (p, h.quantile(p), exact)
    s, ref = h.summary(mean=True), percentile_summary(v, mean=True)
    assert s.keys() == ref.keys()
    assert s["max"] == ref["max"] and h.min == float(np.min(v)) and h.count == n
    assert s["mean"] == pytest.approx(ref["mean"], rel=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(min_value=1.0, max_value=9.9e6, allow_nan=False), min_size=1, max_size=300),
       st.sampled_from([0, 1, 25, 50, 75, 99, 100]))
def test_quantile_bound_holds_for_any_sample(values, p):
    h = _fill(LogHistogram(), np.array(values))
    exact = float(np.percentile(values, p))
    assert abs(h.quantile(p) - exact) <= h.rel_error * exact * (1 + 1e-12) + 1e-12


def test_below_range_zeros_and_non_finite():
    h = _fill(LogHistogram(), np.array([0.0] * 90 + [0.3] * 5 + [5.0] * 5 + [math.nan, math.inf]))
    assert h.count == 100 and h.max == 5.0 and h.min == 0.0
    assert h.quantile(50) == 0.0  # below lo: one bin, reported as 0 (an absolute error < lo)
    assert abs(h.quantile(99) - float(np.percentile([0.0] * 90 + [0.3] * 5 + [5.0] * 5, 99))) <= 5.0 * h.rel_error
    assert LogHistogram().summary(empty=0.0) == {"p50": 0.0, "p99": 0.0, "max": 0.0}
    big = _fill(LogHistogram(hi=100.0), np.array([1.0, 2.0, 500.0, 800.0]))
    assert big.quantile(100) == 800.0 and big.quantile(99) <= 800.0  # above hi: the exact max


def test_fixed_size():
    h = LogHistogram()
    n_bins = len(h.bins)
    _fill(h, np.random.default_rng(0).lognormal(3.0, 3.0, 20_000))
    assert len(h.bins) == n_bins == 1400


def _equal(a: dict[str, dict[str, float]], b: dict[str, dict[str, float]]) -> None:
    assert a.keys() == b.keys() == set(METRIC_KEYS)
    for k in METRIC_KEYS:
        assert a[k].keys() == b[k].keys()
        for ax in a[k]:
            x, y = a[k][ax], b[k][ax]
            assert (math.isnan(x) and math.isnan(y)) or math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12), (k, ax, x, y)


def _stream(t: np.ndarray, ref: np.ndarray, pos: np.ndarray) -> dict[str, dict[str, float]]:
    acc = TrackingAccumulator(T)
    for k in range(t.size):
        acc.add(float(t[k]), (float(ref[k, 0]), float(ref[k, 1]), float(ref[k, 2])),
                (float(pos[k, 0]), float(pos[k, 1]), float(pos[k, 2])))
    return acc.metrics()


setpoint = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False).map(lambda v: round(v, 2))


@st.composite
def flights(draw):
    """Piecewise-constant references (steps of every size, some below the 1 cm change threshold),
    sines, or constants, with a response that lags, overshoots and is noisy."""
    n = draw(st.integers(min_value=0, max_value=700))
    kind = draw(st.sampled_from(["steps", "sine", "constant", "tiny_steps"]))
    seed = draw(st.integers(min_value=0, max_value=2**31))
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T
    if kind == "steps":
        legs = draw(st.lists(setpoint, min_size=1, max_size=8))
        ref = np.repeat(np.array(legs), -(-max(n, 1) // len(legs)))[:n]
        ref = np.stack([ref, np.roll(ref, 37), ref * 0.5 + 1.0], axis=1)
    elif kind == "sine":
        ref = np.sin(t[:, None] * np.array([1.0, 2.0, 0.5])) * 0.5
    elif kind == "tiny_steps":
        ref = np.cumsum(rng.choice([0.0, 0.005, 0.011, -0.02], size=(n, 3), p=[0.95, 0.03, 0.01, 0.01]), axis=0)
    else:
        ref = np.full((n, 3), draw(setpoint))
    pos = np.zeros_like(ref)
    a = draw(st.floats(min_value=0.01, max_value=0.5))
    for k in range(1, n):  # a first-order follower: lags, and with a > 0.3 plus noise overshoots
        pos[k] = pos[k - 1] + a * (ref[k] - pos[k - 1]) * 1.3
    pos += rng.normal(0.0, draw(st.sampled_from([0.0, 0.001, 0.01, 0.05])), size=pos.shape)
    return t, ref, pos


@settings(max_examples=250, deadline=None)
@given(flights())
def test_streaming_tracking_metrics_equal_the_batch_ones(case):
    t, ref, pos = case
    _equal(_stream(t, ref, pos), tracking_metrics(t, ref, pos, T))


def test_streaming_equals_batch_on_a_known_step():
    n = 1000
    t = np.arange(n) * T
    ref = np.zeros((n, 3))
    ref[100:, 0] = 1.0
    ref[600:, 0] = 0.4
    tt = t[100:] - t[100]
    pos = np.zeros((n, 3))
    pos[100:, 0] = 1.0 - np.exp(-tt / 0.3) + 0.1 * np.exp(-((tt - 2.0) ** 2) / 0.05)
    m = _stream(t, ref, pos)
    _equal(m, tracking_metrics(t, ref, pos, T))
    assert m["overshoot_pct"]["x"] > 0.0 and math.isnan(m["settling_time_s"]["x"])  # never settles after 0.4
    assert TrackingAccumulator(T).metrics()["rmse"]["x"] != TrackingAccumulator(T).metrics()["rmse"]["x"]  # nan


def test_log_histogram_skips_non_finite_values_and_bins_a_value_just_below_hi_in_the_top_bin():
    h = LogHistogram(lo=1.0, hi=1e3, per_decade=10)
    for x in (float("nan"), float("inf"), -float("inf"), 5.0, 999.999999, 0.0, 2000.0):
        h.add(x)
    assert h.count == 4 and h.last == 2000.0 and h.sum == 5.0 + 999.999999 + 0.0 + 2000.0
    assert h.under == 1 and h.over == 1 and sum(h.bins) == 2 and h.bins[-1] == 1
    assert h.min == 0.0 and h.max == 2000.0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.floats(min_value=0.0, max_value=1e9), st.sampled_from([math.nan, math.inf, 0.0])),
                max_size=300),
       st.integers(min_value=1, max_value=7))
def test_add_many_counts_as_single_adds(values, chunks):
    """A batch of values lands in the same bins as one add() each: the same count, min, max, last and quantiles,
    however the batch is cut and interleaved with single adds."""
    one, many = LogHistogram(lo=0.01, hi=1e7), LogHistogram(lo=0.01, hi=1e7)
    for v in values:
        one.add(v)
    size = max(1, len(values) // chunks)
    for i in range(0, len(values), size):
        part = values[i:i + size]
        if i // size % 2:
            for v in part:
                many.add(v)
        else:
            many.add_many(np.array(part, dtype=float))
    assert (many.count, many.under, many.over, many.bins) == (one.count, one.under, one.over, one.bins)
    assert many.min == one.min and many.max == one.max
    assert many.last == one.last or (math.isnan(many.last) and math.isnan(one.last))
    for p in (0, 1, 50, 99, 100):
        a, b = many.quantile(p), one.quantile(p)
        assert a == b or (math.isnan(a) and math.isnan(b)), p
    if one.count:
        assert many.sum == pytest.approx(one.sum, rel=1e-12, abs=1e-300)
