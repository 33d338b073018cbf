"""Delay compensation: over a known delay the estimate handed to the controller is the true state
when this period's command reaches the vehicle (exact on the linear model), and no delay changes
nothing."""

from dataclasses import replace

import numpy as np
import pytest

from flightctl.config import LOOPS, paper_config
from flightctl.control.hybrid import AXIS_INDEX, Autopilot, read_autopilot_config
from flightctl.messages import Setpoint, VehicleState

T = 0.01


def _autopilot(compensate: bool = True) -> Autopilot:
    cfg = read_autopilot_config(paper_config(), "mpc", T=T)
    return Autopilot(replace(cfg, estimator=replace(cfg.estimator, delay_compensation=compensate)))


def _fly(ap: Autopilot, k_down: int, k_up: int, steps: int, *, report_delay: bool = True, gap_every: int = 0,
         k_down_at=None):
    """The models themselves as the plant: a command takes ``k_up`` periods to act, a measurement
    ``k_down`` periods to arrive. Yields (step, autopilot, true states by step) after each estimate."""
    models = ap.models
    scale = {loop: models[loop].input_scale for loop in LOOPS}
    x = {loop: np.zeros(models[loop].n) for loop in LOOPS}
    hist: dict[str, list[np.ndarray]] = {loop: [x[loop].copy()] for loop in LOOPS}  # true state at step n
    sent: list[dict[str, float]] = []
    sp = [Setpoint(0, 0.6, -0.4, 0.3), Setpoint(0, -0.2, 0.5, -0.2)]
    age, cmd_delay = (k_down * T, k_up * T) if report_delay else (0.0, 0.0)
    for j in range(steps):
        if k_down_at is not None:
            k_down = k_down_at(j)
            age = k_down * T if report_delay else 0.0
        n = max(0, j - k_down)
        meas_at = {loop: hist[loop][n] for loop in LOOPS}
        pos = tuple(float(models[loop].C[0] @ meas_at[loop]) for loop in LOOPS)
        vel = tuple(float(models[loop].Cv[0] @ meas_at[loop]) for loop in LOOPS)
        vs = VehicleState(j * 10_000, pos, vel, age=age, command_delay=cmd_delay)  # type: ignore[arg-type]
        if j == 0:
            ap.reset(vs)
        if gap_every and j % gap_every and j > k_down:
            ap.predict()  # no packet this period
        else:
            ap.estimate(vs)
        yield j, ap, hist
        c = ap.control(sp[(j // 150) % 2]).command
        sent.append({"pitch": c.theta_in * scale["pitch"], "roll": c.phi_in * scale["roll"],
                     "vertical": c.v_z_in * scale["vertical"]})
        for loop in LOOPS:  # step j -> j+1 with the command sent k_up periods ago (hover before the first)
            u = sent[j - k_up][loop] if j - k_up >= 0 else 0.0
            m = models[loop]
            x[loop] = m.A @ x[loop] + m.B[:, 0] * u
            hist[loop].append(x[loop].copy())


@pytest.mark.parametrize(("k_down", "k_up"), [(3, 5), (8, 8), (0, 4), (6, 0)])
@pytest.mark.parametrize("gaps", [0, 7])
def test_compensated_estimate_is_the_true_state_when_the_command_lands(k_down, k_up, gaps):
    ap = _autopilot()
    steps = 400
    est_at: dict[int, dict[str, np.ndarray]] = {}
    hist_ref = {}
    for j, a, hist in _fly(ap, k_down, k_up, steps, gap_every=gaps):
        est_at[j] = {loop: a.estimators[loop].x.copy() for loop in LOOPS}
        hist_ref = hist
        assert a.delay_steps == k_down + k_up or j < 1
    # the estimate at step j is the true state at step j + k_up (when u_j starts to act)
    checked = 0
    for j, est in est_at.items():
        if j + k_up >= len(hist_ref["pitch"]):
            continue
        for loop in LOOPS:
            truth = hist_ref[loop][j + k_up]
            assert np.allclose(est[loop], truth, atol=1e-9, rtol=1e-9), (j, loop, est[loop], truth)
        checked += 1
    assert checked > 300
    moved = max(abs(float(ap.models[loop].C[0] @ hist_ref[loop][-1])) for loop in LOOPS)
    assert moved > 0.1  # the plant flew somewhere: the comparison is not of zeros


def test_a_varying_delay_is_followed():
    """The measurement delay jumps between 2 and 9 periods (a queue filling and draining): the filter
    catches up when it shrinks and corrects without going back in time when it grows."""
    worst = {}
    for compensate in (True, False):
        ap = _autopilot(compensate)
        est, hist = {}, {}
        for j, a, h in _fly(ap, 0, 4, 500, k_down_at=lambda j: 2 if (j // 37) % 2 else 9):
            est[j], hist = a.estimators["pitch"].x.copy(), h
        worst[compensate] = max(np.abs(est[j] - hist["pitch"][j + 4]).max() for j in range(40, 490))
    assert worst[True] < 0.3 * worst[False], worst


def test_without_the_compensation_the_estimate_lags_the_truth():
    ap = _autopilot(compensate=False)
    est, hist = {}, {}
    for j, a, h in _fly(ap, 8, 8, 300):
        est[j], hist = a.estimators["pitch"].position, h
    assert ap.delay_steps == 0
    c = ap.models["pitch"].C[0]
    errs = [abs(est[j] - float(c @ hist["pitch"][j + 8])) for j in range(50, 290)]
    assert max(errs) > 0.01  # 16 periods behind on a moving vehicle


@pytest.mark.parametrize("compensate", [True, False])
def test_zero_delay_is_the_plain_filter_to_the_last_bit(compensate):
    plain = _autopilot(compensate=False)
    plain._max_k = 0  # the code path without any compensation machinery
    other = _autopilot(compensate=compensate)
    runs = []
    for ap in (plain, other):
        xs = []
        for _j, a, _hist in _fly(ap, 0, 0, 200, gap_every=5):
            xs.append(np.concatenate([a.estimators[loop].x for loop in LOOPS]))
        runs.append(np.array(xs))
    assert np.array_equal(runs[0], runs[1])


def test_delay_reported_but_compensation_off_is_ignored():
    ap = _autopilot(compensate=False)
    for _ in _fly(ap, 5, 5, 20):
        pass
    assert ap.delay_steps == 0 and ap._filt is None


def test_max_delay_clips_the_prediction():
    cfg = read_autopilot_config(paper_config(), "mpc", T=T)
    ap = Autopilot(replace(cfg, estimator=replace(cfg.estimator, delay_compensation=True, max_delay=0.05)))
    vs = VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), age=0.3, command_delay=0.3)
    ap.reset(vs)
    ap.estimate(vs)
    assert ap.delay_steps == 5


def test_axis_index_covers_the_loops():
    assert sorted(AXIS_INDEX) == sorted(LOOPS)
