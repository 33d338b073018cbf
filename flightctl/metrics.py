"""Numbers computed from runs, shared by ``sim``, ``fly``, ``log summary``, the studies and the benchmarks.

Tracking metrics (same keys, same numbers in ``sim``, ``fly`` and ``log summary``), per axis over the
whole run, with e = reference - position [m] sampled every T [s]:

* ``ise``: integral of e^2 [m^2 s] (rectangle rule, like the paper's sum e^2 T);
* ``rmse``, ``max_abs_error``, ``final_abs_error`` (mean |e| over the last 0.5 s);
* ``overshoot_pct``: worst over setpoint changes larger than 1 cm, overshoot past the new setpoint
  as % of the change (0 when the axis never changes setpoint);
* ``settling_time_s``: worst over setpoint changes of :func:`settling_time` with the band
  max(2 % of the change, 2 cm), counted from the change; with no change, band 2 cm from the start
  (the initial transient).

Sample summaries: :func:`percentile_summary` (p50/p99/max of timings and the like).

Streaming, for processes that run for hours (``fly``): :class:`LogHistogram` (p50/p99/max of a
stream in fixed memory) and :class:`TrackingAccumulator` (the tracking metrics above, sample by
sample, in fixed memory, equal to :func:`tracking_metrics` over the same samples).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

_log10 = math.log10

AXES = ("x", "y", "z")
METRIC_KEYS = ("ise", "rmse", "max_abs_error", "final_abs_error", "overshoot_pct", "settling_time_s")


def percentile_summary(samples: Any, percentiles: Sequence[int] = (50, 99), *, mean: bool = False,
                       empty: float = float("nan")) -> dict[str, float]:
    """``{"p50": .., "p99": .., "max": ..}`` of the finite values of ``samples``.

    ``percentiles`` picks the ``pNN`` keys (in that order, before ``max``); ``mean=True`` adds ``mean``
    last. With no finite sample every value is ``empty``.
    """
    a = np.asarray(samples, dtype=float).ravel()
    a = a[np.isfinite(a)]
    keys = [f"p{p:g}" for p in percentiles] + ["max"] + (["mean"] if mean else [])
    if a.size == 0:
        return dict.fromkeys(keys, float(empty))
    out = {f"p{p:g}": float(np.percentile(a, p)) for p in percentiles}
    out["max"] = float(np.max(a))
    if mean:
        out["mean"] = float(np.mean(a))
    return out


def settling_time(t: np.ndarray | float, err: np.ndarray, band: float) -> float:
    """Time until ``|err|`` stays within ``band`` for the rest of the window.

    ``band`` is absolute, in the units of ``err`` (a band relative to a step is passed as e.g.
    ``0.02 * abs(step)``); a sample is inside when ``|err| <= band``. ``t`` holds the sample times
    [s], or is the sample period T for samples at 0, T, 2T, ... Time counts from the first sample:
    with k the last sample outside the band, the result is ``t[k + 1] - t[0]`` (``(k + 1) T``);
    0.0 when no sample is outside; nan when the last sample is outside (never settled within the
    window).
    """
    outside = np.nonzero(np.abs(err) > band)[0]
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last >= err.size - 1:
        return float("nan")
    if isinstance(t, np.ndarray):
        return float(t[last + 1] - t[0])
    return float((last + 1) * t)


def tracking_metrics(t: np.ndarray, ref: np.ndarray, pos: np.ndarray, T: float) -> dict[str, dict[str, float]]:
    """``ref`` and ``pos`` are (n, 3) arrays of x, y, z [m]; returns the sim JSON's ``metrics`` (nan when n = 0)."""
    out: dict[str, dict[str, float]] = {k: {} for k in METRIC_KEYS}
    if t.size == 0:
        return {k: dict.fromkeys(AXES, float("nan")) for k in METRIC_KEYS}
    n_final = max(1, int(round(0.5 / T)))
    for i, ax in enumerate(AXES):
        e = ref[:, i] - pos[:, i]
        out["ise"][ax] = float(np.sum(e * e) * T)
        out["rmse"][ax] = float(np.sqrt(np.mean(e * e)))
        out["max_abs_error"][ax] = float(np.max(np.abs(e)))
        out["final_abs_error"][ax] = float(np.mean(np.abs(e[-n_final:])))
        r = ref[:, i]
        changes = np.nonzero(np.abs(np.diff(r)) > 0.01)[0] + 1
        # sine references change every sample: treat only jumps (steps) as setpoint changes
        over = 0.0
        settle = 0.0
        if changes.size and changes.size < 0.05 * r.size:
            for ch in axis_changes(t, r, pos[:, i], changes):
                over = max(over, ch["overshoot_pct"])
                s = ch["settling_time_s"]
                settle = s if np.isnan(s) else max(settle, s)
                if np.isnan(settle):
                    break
        elif not changes.size:
            settle = settling_time(t, e, 0.02)
        else:
            settle = float("nan")
        out["overshoot_pct"][ax] = over
        out["settling_time_s"][ax] = settle
    return out


def axis_changes(t: np.ndarray, r: np.ndarray, p: np.ndarray, changes: np.ndarray) -> list[dict[str, float]]:
    """Overshoot [%] and settling [s] after each setpoint jump of one axis (indices ``changes``)."""
    out = []
    bounds = list(changes) + [r.size]
    for j, k0 in enumerate(changes):
        k1 = bounds[j + 1]
        step = r[k0] - r[k0 - 1]
        seg = p[k0:k1]
        over = max(0.0, float(np.max((seg - r[k0]) * np.sign(step)))) / abs(step) * 100.0
        settle = settling_time(t[k0:k1], r[k0:k1] - seg, max(0.02 * abs(step), 0.02))
        out.append({"t": float(t[k0]), "from": float(r[k0 - 1]), "to": float(r[k0]), "overshoot_pct": over,
                    "settling_time_s": settle})
    return out


def setpoint_changes(t: np.ndarray, ref: np.ndarray, pos: np.ndarray) -> list[dict[str, Any]]:
    """Every setpoint jump > 1 cm of every axis with its overshoot and settling, in time order."""
    out: list[dict[str, Any]] = []
    for i, ax in enumerate(AXES):
        r = ref[:, i]
        if r.size < 2:
            continue
        changes = np.nonzero(np.abs(np.diff(r)) > 0.01)[0] + 1
        if not changes.size or changes.size >= 0.05 * r.size:
            continue
        out.extend({"axis": ax, **ch} for ch in axis_changes(t, r, pos[:, i], changes))
    return sorted(out, key=lambda d: d["t"])


# ---- streaming ------------------------------------------------------------------------------------
class LogHistogram:
    """Quantiles of a stream in fixed memory: log-spaced bins over ``[lo, hi)`` (default 1 .. 1e7,
    i.e. 1 us .. 10 s for values in microseconds), ``per_decade`` bins a decade, and the exact
    count, min, max and sum.

    Error bound: a quantile is numpy's (linear interpolation between the order statistics at rank
    ``p/100 (n-1)``), with each order statistic replaced by the geometric centre of its bin clamped
    to [min, max]. For order statistics within ``[lo, hi)`` the relative error is at most
    ``rel_error = 10 ** (1 / (2 per_decade)) - 1`` (0.58 % at 200 a decade); values below ``lo``
    (zero included; the stream is taken to be >= 0) share one bin reported as 0 clamped to
    [min, max]: an absolute error below ``lo``; values at or above ``hi`` are reported as the exact
    max. ``max``, ``min``, ``count``, ``mean`` are exact (the mean to float rounding). Non-finite
    values are skipped, as :func:`percentile_summary` skips them.
    """

    __slots__ = ("lo", "hi", "per_decade", "n_bins", "_bins", "_batch_bins", "under", "over", "count", "min", "max",
                 "sum", "last", "_scale", "_log_lo")

    def __init__(self, lo: float = 1.0, hi: float = 1e7, per_decade: int = 200) -> None:
        if not (0.0 < lo < hi) or per_decade < 1:
            raise ValueError("LogHistogram needs 0 < lo < hi and per_decade >= 1")
        self.lo, self.hi, self.per_decade = float(lo), float(hi), int(per_decade)
        self.n_bins = int(math.ceil(math.log10(hi / lo) * per_decade))
        self._bins = [0] * self.n_bins  # the counts of add()
        self._batch_bins: np.ndarray | None = None  # the counts of add_many()
        self.under = 0
        self.over = 0
        self.count = 0
        self.min = math.inf
        self.max = -math.inf
        self.sum = 0.0
        self.last = math.nan  # the latest value added (a status line shows it)
        self._scale = float(per_decade)
        self._log_lo = math.log10(lo)

    @property
    def rel_error(self) -> float:
        """The bound on the relative error of a quantile within ``[lo, hi)``."""
        return float(10.0 ** (1.0 / (2.0 * self.per_decade)) - 1.0)

    def add(self, x: float) -> None:
        if x - x != 0.0:  # nan or an infinity (x - x is nan): not finite, skipped
            return
        self.last = x
        self.count += 1
        self.sum += x
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x
        if x < self.lo:
            self.under += 1
        elif x >= self.hi:
            self.over += 1
        else:
            k = int((_log10(x) - self._log_lo) * self._scale)
            n = self.n_bins
            self._bins[k if k < n else n - 1] += 1

    def add_many(self, values: Sequence[float] | np.ndarray) -> None:
        """Add each of ``values`` (as many :meth:`add` calls would, in one pass over an array): the same counts,
        bins, min, max and ``last``; the sum is numpy's (pairwise), so ``mean`` may differ from the one of
        single adds in its last bits. A loop that times every period buffers its values and adds them here."""
        x = np.asarray(values, dtype=float)
        if x.ndim != 1:
            x = x.ravel()
        if not np.isfinite(x).all():
            x = x[np.isfinite(x)]
        if x.size == 0:
            return
        self.last = float(x[-1])
        self.count += int(x.size)
        self.sum += float(x.sum())
        lo_x, hi_x = float(x.min()), float(x.max())
        if lo_x < self.min:
            self.min = lo_x
        if hi_x > self.max:
            self.max = hi_x
        under = x < self.lo
        over = x >= self.hi
        self.under += int(np.count_nonzero(under))
        self.over += int(np.count_nonzero(over))
        mid = x[~(under | over)]
        if mid.size:
            # as add(): int() of a non-negative float is its floor
            k = ((np.log10(mid) - self._log_lo) * self._scale).astype(np.int64)
            np.minimum(k, self.n_bins - 1, out=k)
            counts = np.bincount(k, minlength=self.n_bins)
            if self._batch_bins is None:
                self._batch_bins = counts
            else:
                self._batch_bins += counts

    @property
    def bins(self) -> list[int]:
        """The count of each bin (a new list), ``n_bins`` of them, lowest first."""
        if self._batch_bins is None:
            return list(self._bins)
        return (np.asarray(self._bins, dtype=np.int64) + self._batch_bins).tolist()

    def _centre(self, k: int) -> float:
        return float(10.0 ** (self._log_lo + (k + 0.5) / self._scale))

    def _order_stat(self, r: int) -> float:
        """The representative of the order statistic of rank ``r`` (0-based)."""
        if r < self.under:
            v = 0.0
        elif r >= self.count - self.over:
            return self.max
        elif self._batch_bins is None:
            acc = self.under
            v = self.max
            for k, c in enumerate(self._bins):
                acc += c
                if acc > r:
                    v = self._centre(k)
                    break
        else:  # the first bin whose running count passes r, over both counts
            acc_bins = np.cumsum(np.asarray(self._bins, dtype=np.int64) + self._batch_bins) + self.under
            k = int(np.searchsorted(acc_bins, r, side="right"))
            v = self._centre(k) if k < self.n_bins else self.max
        return min(max(v, self.min), self.max)

    def quantile(self, p: float) -> float:
        """The ``p``-th percentile (0..100); nan when empty."""
        if self.count == 0:
            return math.nan
        if p >= 100.0:
            return self.max
        if p <= 0.0:
            return self.min
        rank = p / 100.0 * (self.count - 1)
        r0 = int(math.floor(rank))
        f = rank - r0
        a = self._order_stat(r0)
        if f == 0.0:
            return a
        b = self._order_stat(r0 + 1)
        return a + (b - a) * f

    def summary(self, percentiles: Sequence[int] = (50, 99), *, mean: bool = False,
                empty: float = float("nan")) -> dict[str, float]:
        """The keys and shape of :func:`percentile_summary`."""
        keys = [f"p{p:g}" for p in percentiles] + ["max"] + (["mean"] if mean else [])
        if self.count == 0:
            return dict.fromkeys(keys, float(empty))
        out = {f"p{p:g}": self.quantile(p) for p in percentiles}
        out["max"] = float(self.max)
        if mean:
            out["mean"] = self.sum / self.count
        return out


class _Segment:
    """Overshoot and settling after one setpoint change of one axis (or, from the start, the band
    around the initial transient), accumulated sample by sample like :func:`axis_changes`."""

    __slots__ = ("target", "sign", "step", "band", "t0", "over", "outside", "ever_out", "settle")

    def __init__(self, t0: float, target: float, step: float, band: float) -> None:
        self.t0 = t0
        self.target = target
        self.step = step
        self.sign = (step > 0) - (step < 0)
        self.band = band
        self.over = -math.inf
        self.outside = False  # the latest sample is outside the band
        self.ever_out = False
        self.settle = 0.0

    def add(self, t: float, e: float, p: float) -> None:
        o = (p - self.target) * self.sign
        if o > self.over:
            self.over = o
        if abs(e) > self.band:
            self.outside = True
            self.ever_out = True
        elif self.outside:
            self.outside = False
            self.settle = t - self.t0

    def settling(self) -> float:
        if self.outside:
            return math.nan
        return self.settle if self.ever_out else 0.0

    def overshoot_pct(self) -> float:
        return max(0.0, float(self.over)) / abs(self.step) * 100.0


class _Axis:
    __slots__ = ("sq", "max_abs", "tail", "prev_r", "changes", "seg", "initial", "over", "settle", "stopped")

    def __init__(self, n_final: int) -> None:
        self.sq = 0.0
        self.max_abs = -math.inf
        self.tail: deque[float] = deque(maxlen=n_final)
        self.prev_r = math.nan
        self.changes = 0
        self.seg: _Segment | None = None
        self.initial: _Segment | None = None  # the band around the start (used with no change)
        self.over = 0.0  # the worst over the changes closed so far, until one never settled
        self.settle = 0.0
        self.stopped = False

    def close_segment(self) -> None:
        seg = self.seg
        if seg is None or self.stopped:
            return
        self.over = max(self.over, seg.overshoot_pct())
        s = seg.settling()
        self.settle = s if math.isnan(s) else max(self.settle, s)
        if math.isnan(self.settle):
            self.stopped = True


class TrackingAccumulator:
    """:func:`tracking_metrics` one sample at a time in fixed memory.

    ``add(t, ref, pos)`` per sample (x, y, z tuples); :meth:`metrics` returns what
    ``tracking_metrics`` returns over the same samples (equal to float rounding: sums run in a
    different order). Per axis it keeps running sums, the last 0.5 s of |e| and the overshoot and
    settling of the setpoint change under way; a change closes into the running worst when the
    next begins.
    """

    def __init__(self, T: float) -> None:
        self.T = T
        self.n = 0
        self.n_final = max(1, int(round(0.5 / T)))
        self._axes = [_Axis(self.n_final) for _ in AXES]

    def add(self, t: float, ref: Sequence[float], pos: Sequence[float]) -> None:
        first = self.n == 0
        self.n += 1
        for i in range(3):
            a = self._axes[i]
            r = float(ref[i])
            p = float(pos[i])
            e = r - p
            a.sq += e * e
            ae = abs(e)
            if ae > a.max_abs or ae != ae:  # a nan propagates, as np.max does
                a.max_abs = ae
            a.tail.append(ae)
            if first:
                a.initial = _Segment(t, r, 0.0, 0.02)
            else:
                step = r - a.prev_r
                if abs(step) > 0.01:
                    a.changes += 1
                    a.close_segment()
                    a.seg = _Segment(t, r, step, max(0.02 * abs(step), 0.02))
            a.prev_r = r
            if a.seg is not None:
                a.seg.add(t, e, p)
            elif a.initial is not None:
                a.initial.add(t, e, p)

    def metrics(self) -> dict[str, dict[str, float]]:
        if self.n == 0:
            return {k: dict.fromkeys(AXES, float("nan")) for k in METRIC_KEYS}
        out: dict[str, dict[str, float]] = {k: {} for k in METRIC_KEYS}
        T, n = self.T, self.n
        for ax, a in zip(AXES, self._axes, strict=True):
            out["ise"][ax] = float(a.sq * T)
            out["rmse"][ax] = float(math.sqrt(a.sq / n))
            out["max_abs_error"][ax] = float(a.max_abs)
            out["final_abs_error"][ax] = float(sum(a.tail) / len(a.tail))
            if a.changes and a.changes < 0.05 * n:
                over, settle = a.over, a.settle
                if not a.stopped and a.seg is not None:  # the change under way closes at the end
                    over = max(over, a.seg.overshoot_pct())
                    s = a.seg.settling()
                    settle = s if math.isnan(s) else max(settle, s)
            elif not a.changes:
                over = 0.0
                settle = a.initial.settling() if a.initial is not None else 0.0
            else:
                over, settle = 0.0, float("nan")
            out["overshoot_pct"][ax] = over
            out["settling_time_s"][ax] = settle
        return out


__all__ = ["AXES", "METRIC_KEYS", "LogHistogram", "TrackingAccumulator", "axis_changes", "percentile_summary",
           "setpoint_changes", "settling_time", "tracking_metrics"]
