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
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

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


__all__ = ["AXES", "METRIC_KEYS", "axis_changes", "percentile_summary", "setpoint_changes", "settling_time",
           "tracking_metrics"]
