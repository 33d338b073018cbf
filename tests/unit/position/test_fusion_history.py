"""The fusion's history of out-of-sequence fixes, on the loops' own models (a linear Kalman filter, so the
order fixes are applied in decides the result exactly): every fix inside the history is applied at its
own time and re-applied, in time order, whenever an older one arrives later; the history is kept in the
loop's time, so a stalled loop does not move the fixes behind the stall."""

from __future__ import annotations

import numpy as np
import pytest

from flightctl.config import LOOPS, paper_config
from flightctl.control.estimator import FusionConfig
from flightctl.control.hybrid import Autopilot, read_autopilot_config
from flightctl.messages import VehicleState

T = 0.01
SIGMA = (0.003, 0.003, 0.003)
Fix = tuple[tuple[float, float, float], tuple[float, float, float], float]


def _autopilot() -> Autopilot:
    ap = Autopilot(read_autopilot_config(paper_config(), "mpc", T=T))
    ap.attach_position()
    return ap


def _truth(steps: int) -> list[tuple[float, float, float]]:
    """A smooth path, 10 ms apart (x, y moving, z climbing a little)."""
    k = np.arange(steps) * T
    return [(float(0.4 * np.sin(0.8 * t)), float(0.3 * t), float(1.0 + 0.05 * t)) for t in k]


def _fly(ap: Autopilot, fixes_at: dict[int, list[Fix]], steps: int, clock: list[float] | None = None,
         times: list[float] | None = None) -> np.ndarray:
    """Step the estimate ``steps`` periods with a biased velocity and the fixes of each period; returns the
    loops' states after each period. ``times``: the loop time of each period (a stall is a jump). The inputs
    stay zero (no control step), so two runs differ only by their fixes."""
    truth = _truth(steps + 1)
    out = []
    if clock is not None:
        assert ap.fusion is not None
        ap.fusion.clock = lambda: clock[0]
    for j in range(steps):
        if clock is not None:
            clock[0] = times[j] if times is not None else j * T
        p = truth[j]
        v = tuple((truth[j + 1][i] - p[i]) / T + (0.04, -0.02, 0.0)[i] for i in range(3))
        vs = VehicleState(j * 10_000, (0.0, 0.0, p[2]), v)  # type: ignore[arg-type]
        ap.set_position_fixes(fixes_at.get(j, []))
        if j == 0:
            ap.reset(vs)
        ap.estimate(vs)
        out.append(np.concatenate([ap.estimators[loop].x for loop in LOOPS]))
    return np.array(out)


def _fix(j: int, age_periods: int, dx: float = 0.0) -> Fix:
    """The truth of period ``j - age_periods`` (plus ``dx`` in x), handed in at period j."""
    p = _truth(j + 1)[j - age_periods]
    return ((p[0] + dx, p[1], p[2]), SIGMA, age_periods * T)


def test_a_late_older_fix_does_not_erase_a_newer_one() -> None:
    base = {j: [_fix(j, 0)] for j in range(0, 60, 3)}
    a = _fix(60, 0, dx=0.01)  # fix A, current
    b = _fix(60, 5, dx=-0.01)  # fix B, measured 50 ms earlier, handed in after A
    late = _fly(_autopilot(), {**base, 60: [a, b]}, 80)
    in_order = _fly(_autopilot(), {**base, 60: [b, a]}, 80)  # the same two fixes in time order
    b_alone = _fly(_autopilot(), {**base, 60: [b]}, 80)
    assert np.max(np.abs(late - in_order)) < 1e-12
    assert np.max(np.abs(late[-1] - b_alone[-1])) > 1e-4  # A is still in the estimate


def test_an_older_fix_in_a_later_period_is_applied_before_the_newer_one() -> None:
    base = {j: [_fix(j, 0)] for j in range(0, 60, 3)}
    a = _fix(61, 0, dx=0.01)  # A at period 61, taken as current
    b = _fix(62, 4, dx=-0.01)  # B measured at period 58, arriving one period after A
    late = _fly(_autopilot(), {**base, 61: [a], 62: [b]}, 80)
    on_time = _fly(_autopilot(), {**base, 58: [(b[0], b[1], 0.0)], 61: [a]}, 80)  # each at its own time
    assert np.max(np.abs(late[-1] - on_time[-1])) < 1e-12
    assert np.max(np.abs(late[62:] - on_time[62:])) < 1e-12


def test_out_of_order_fixes_give_the_estimate_of_fixes_taken_in_time_order() -> None:
    rng = np.random.default_rng(7)
    steps = 300
    arrive: dict[int, list[Fix]] = {}
    on_time: dict[int, list[Fix]] = {}
    truth = _truth(steps)
    for j in range(steps - 20):  # a fix measured each period, delayed 0-150 ms: they overtake each other
        delay = int(rng.integers(0, 16))
        p = tuple(float(c + 0.002 * rng.standard_normal()) for c in truth[j])
        arrive.setdefault(j + delay, []).append((p, SIGMA, delay * T))  # type: ignore[arg-type]
        on_time.setdefault(j, []).append((p, SIGMA, 0.0))  # type: ignore[arg-type]
    shuffled = {j: [fs[i] for i in rng.permutation(len(fs))] for j, fs in arrive.items()}
    ap = _autopilot()
    late = _fly(ap, shuffled, steps)
    ref = _fly(_autopilot(), on_time, steps)
    assert sum(len(v) for v in arrive.values()) > 250
    assert ap.fusion is not None
    assert ap.fusion.health()["older_than_history"] == 0
    # once every fix of a period is in, the estimate is the in-order one
    assert np.max(np.abs(late[-1] - ref[-1])) < 1e-9


def test_the_history_is_kept_in_the_loops_time() -> None:
    """A 0.3 s stall between two periods: a fix 20 ms old after the stall belongs to the time 20 ms before
    the period after it (inside the stalled period), not two periods back (before the stall)."""
    times = [j * T for j in range(50)] + [0.49 + 0.3 + j * T for j in range(1, 40)]
    # a vehicle moving at 0.3 m/s in y, its path sampled at the loop's times
    fixes = {j: [((0.0, 0.3 * times[j], 1.0), SIGMA, 0.0)] for j in range(0, 50)}
    j0 = 50  # the first period after the stall: its fix was measured 20 ms before it
    fixes[j0] = [((0.0, 0.3 * (times[j0] - 0.02), 1.0), SIGMA, 0.02)]
    ap = Autopilot(read_autopilot_config(paper_config(), "mpc", T=T))
    ap.attach_position(FusionConfig(max_rate=1e6))  # unbounded corrections: the fix lands where it is put
    clock = [0.0]
    assert ap.fusion is not None
    ap.fusion.clock = lambda: clock[0]
    for j in range(j0 + 1):
        clock[0] = times[j]
        vs = VehicleState(round(times[j] * 1e6), (0.0, 0.0, 1.0), (0.0, 0.3, 0.0))
        ap.set_position_fixes(fixes.get(j, []))
        if j == 0:
            ap.reset(vs)
        ap.estimate(vs)
    y = ap.fused_position()[1]
    h = ap.fusion.health()
    assert h["gated"] == 0 and h["older_than_history"] == 0
    assert y == pytest.approx(0.3 * times[j0], abs=0.006)  # the fix, 20 ms of flight later
