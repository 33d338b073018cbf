"""Unit tests for the discrete filtered-derivative PD controller (flightctl.control.pd)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from flightctl.control.pd import PDController, PDGains

# Paper Sec. VII, Figs. 25-27.
PITCH = PDGains(kp=3.142, kd=3.013, kf=0.7113)
ROLL = PDGains(kp=27.453, kd=86.638, kf=1151.2)
ALT = PDGains(kp=0.155, kd=0.01, kf=100.0)
PAPER = {"pitch": PITCH, "roll": ROLL, "alt": ALT}


def _run(ctrl: PDController, e: np.ndarray) -> np.ndarray:
    return np.array([ctrl.step(float(x)) for x in e])


@pytest.mark.parametrize("name", sorted(PAPER))
def test_step_response_matches_continuous_at_small_T(name: str) -> None:
    g = PAPER[name]
    T = 1e-3 / g.kf  # kf * T = 1e-3
    n = 8000  # 8 filter time constants
    t = np.arange(n) * T
    _, y_c = signal.step(signal.lti(*g.continuous_transfer_function()), T=t)
    u = _run(PDController(g, T), np.ones(n))
    # derivative term: samples of kd kf exp(-kf t) scaled by (1 - a) / (kf T) ~ 1 - kf T / 2
    tol = g.kd * g.kf * (g.kf * T) + 1e-9 * abs(g.kp)
    assert np.max(np.abs(u - y_c)) <= tol
    assert u[0] == pytest.approx(g.kp + g.kd * g.kf, rel=1e-3)
    assert u[-1] == pytest.approx(g.kp + g.kd * g.kf * math.exp(-g.kf * t[-1]), rel=1e-3)


@pytest.mark.parametrize("name", sorted(PAPER))
def test_frequency_response_matches_continuous_at_low_frequency(name: str) -> None:
    g = PAPER[name]
    T = 0.01
    ctrl = PDController(g, T)
    w = np.logspace(-3, math.log10(0.1 * math.pi / T), 60)  # up to a tenth of Nyquist
    _, h_d = signal.freqz(*ctrl.transfer_function(), worN=w * T)
    _, h_c = signal.freqs(*g.continuous_transfer_function(), worN=w)
    rel = np.abs(h_d - h_c) / np.abs(h_c)
    assert np.all(rel <= w * T + 1e-9)


def test_step_matches_transfer_function() -> None:
    rng = np.random.default_rng(0)
    e = rng.normal(size=500)
    for g in PAPER.values():
        ctrl = PDController(g, 0.01)
        num, den = ctrl.transfer_function()
        np.testing.assert_allclose(_run(ctrl, e), signal.lfilter(num, den, e), rtol=1e-9, atol=1e-9)


def test_transfer_function_structure() -> None:
    ctrl = PDController(PITCH, 0.01)
    num, den = ctrl.transfer_function()
    a = math.exp(-PITCH.kf * 0.01)
    assert den.tolist() == [1.0, -a]
    assert ctrl.pole == pytest.approx(a)
    # DC gain is kp (derivative blocks DC)
    assert np.polyval(num, 1.0) / np.polyval(den, 1.0) == pytest.approx(PITCH.kp)
    # zero order hold of the filter: high-frequency gain kp + kd (1 - a) / T
    assert num[0] == pytest.approx(PITCH.kp + PITCH.kd * (1 - a) / 0.01)


def test_roll_gains_derivative_filter_stable_and_sane_at_T_0_01() -> None:
    # kf T = 11.5: the filter pole is far beyond Nyquist. The discrete filter must stay
    # stable, non-oscillating, and no more aggressive than a plain backward difference.
    T = 0.01
    assert ROLL.kf * T > 10.0
    ctrl = PDController(ROLL, T)
    num, den = ctrl.transfer_function()
    poles = np.roots(den)
    assert np.all(np.abs(poles) < 1.0)
    assert np.all(np.isreal(poles)) and np.all(poles.real >= 0.0)  # no ringing
    # derivative-path impulse response: +c, then -(1 - a) c decaying geometrically to 0
    # with one sign (Tustin would alternate with ratio -0.70 here)
    ctrl_d = PDController(PDGains(kp=0.0, kd=ROLL.kd, kf=ROLL.kf), T)
    h = _run(ctrl_d, np.r_[1.0, np.zeros(49)])
    assert h[0] > 0.0
    assert np.all(h[1:] <= 0.0)
    assert np.all(np.diff(h[1:]) >= 0.0)
    assert abs(h[-1]) < 1e-12
    # unit step: one-sample kick bounded by the backward difference kd / T, then kp
    u = _run(PDController(ROLL, T), np.ones(50))
    assert u[0] <= ROLL.kp + ROLL.kd / T
    assert u[0] > ROLL.kp + 0.99 * ROLL.kd / T  # essentially a backward difference
    assert u[0] < ROLL.kp + ROLL.kd * ROLL.kf / 10.0  # far from the kd kf = 1e5 kick
    np.testing.assert_allclose(u[2:], ROLL.kp, rtol=1e-6)
    # gain bounded over the whole band by kp + 2 kd / T (a backward difference's peak)
    _, hz = signal.freqz(num, den, worN=2048)
    assert np.max(np.abs(hz)) <= ROLL.kp + 2.0 * ROLL.kd / T + 1e-6
    # BIBO: a long bounded random input gives a bounded output, no drift
    rng = np.random.default_rng(5)
    e = rng.uniform(-1.0, 1.0, 20000)
    y = _run(PDController(ROLL, T), e)
    assert np.max(np.abs(y)) <= ROLL.kp + 2.0 * ROLL.kd / T


def test_large_kf_T_limit_is_backward_difference() -> None:
    g = PDGains(kp=0.0, kd=2.0, kf=1e9)
    ctrl = PDController(g, 0.01)
    e = np.array([0.0, 1.0, 3.0, 2.0, 2.0])
    np.testing.assert_allclose(_run(ctrl, e), 2.0 * np.diff(np.r_[0.0, e]) / 0.01, atol=1e-9)


def test_clipping_and_no_windup() -> None:
    rng = np.random.default_rng(11)
    e = np.cumsum(rng.normal(scale=0.3, size=400))
    free = _run(PDController(PITCH, 0.01), e)
    lo, hi = -2.0, 1.5
    clipped = _run(PDController(PITCH, 0.01, u_min=lo, u_max=hi), e)
    assert clipped.min() >= lo and clipped.max() <= hi
    assert np.any(free > hi) and np.any(free < lo)  # the bounds are actually hit
    # the state is unaffected by saturation: clipped output == clip(unclipped output)
    np.testing.assert_array_equal(clipped, np.clip(free, lo, hi))


def test_reset_and_bumpless_start() -> None:
    ctrl = PDController(ALT, 0.01, u_min=-1.0, u_max=1.0)
    e = [0.3, 0.2, -0.1, 0.5]
    first = [ctrl.step(x) for x in e]
    ctrl.reset()
    assert [ctrl.step(x) for x in e] == first
    # zero initial state: a first error of 2 m gives the derivative kick
    ctrl.reset()
    c = ALT.kd * (1.0 - math.exp(-ALT.kf * 0.01)) / 0.01
    assert ctrl.step(2.0) == pytest.approx(min(1.0, ALT.kp * 2.0 + c * 2.0))
    # bumpless: pretending the error was already 2 m removes the kick
    ctrl.reset(initial_error=2.0)
    assert ctrl.step(2.0) == pytest.approx(ALT.kp * 2.0)


def test_validation() -> None:
    with pytest.raises(ValueError):
        PDGains(kp=1.0, kd=1.0, kf=0.0)
    with pytest.raises(ValueError):
        PDGains(kp=math.nan, kd=1.0, kf=1.0)
    with pytest.raises(ValueError):
        PDController(PITCH, 0.0)
    with pytest.raises(ValueError):
        PDController(PITCH, 0.01, u_min=1.0, u_max=-1.0)
    with pytest.raises(ValueError):
        PDController(PITCH, 0.01).reset(math.inf)
    ctrl = PDController(PITCH, 0.01)
    ctrl.step(1.0)
    before = ctrl.step(1.0)
    with pytest.raises(ValueError):
        ctrl.step(math.nan)
    # a rejected sample leaves the state untouched
    ref = PDController(PITCH, 0.01)
    ref.step(1.0)
    ref.step(1.0)
    assert ctrl.step(0.5) == ref.step(0.5)
    assert math.isfinite(before)


def test_gains_are_frozen() -> None:
    with pytest.raises(AttributeError):
        PITCH.kp = 1.0  # type: ignore[misc]
