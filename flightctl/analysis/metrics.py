"""Tracking metrics shared by ``sim``, ``fly`` and ``log summary`` (same keys, same numbers).

Per axis over the whole run, with e = reference - position [m] sampled every T [s]:

* ``ise``: integral of e^2 [m^2 s] (rectangle rule, like the paper's sum e^2 T);
* ``rmse``, ``max_abs_error``, ``final_abs_error`` (mean |e| over the last 0.5 s);
* ``overshoot_pct``: worst over setpoint changes larger than 1 cm, overshoot past the new setpoint
  as % of the change (0 when the axis never changes setpoint);
* ``settling_time_s``: worst over setpoint changes of the time until |e| stays within
  max(2 % of the change, 2 cm); with no change, from the start (the initial transient).
"""

from __future__ import annotations

from typing import Any

import numpy as np

AXES = ("x", "y", "z")


def _settle(t: np.ndarray, err: np.ndarray, band: float) -> float:
    outside = np.nonzero(np.abs(err) > band)[0]
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last >= err.size - 1:
        return float("nan")  # never settled within the window
    return float(t[last + 1] - t[0])


def tracking_metrics(t: np.ndarray, ref: np.ndarray, pos: np.ndarray, T: float) -> dict[str, dict[str, float]]:
    """``ref`` and ``pos`` are (n, 3) arrays of x, y, z [m]; returns the ``metrics`` dict of the sim JSON."""
    out: dict[str, dict[str, float]] = {k: {} for k in
                                        ("ise", "rmse", "max_abs_error", "final_abs_error", "overshoot_pct",
                                         "settling_time_s")}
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
            settle = _settle(t, e, 0.02)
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
        settle = _settle(t[k0:k1], r[k0:k1] - seg, max(0.02 * abs(step), 0.02))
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


def json_safe(obj: object) -> object:
    """NaN/inf -> None so that the JSON output is standard."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, np.floating):
        return json_safe(float(obj))
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
