"""Robustness study (Sec. IV-C, VI-C): pole-shifted plants and multiplicative uncertainty."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from scipy import signal

from flightctl.analysis.noise import LoopSetup, read_setups
from flightctl.analysis.robustness import (
    StepRun,
    closed_loop_step,
    linear_closed_loop,
    multiplicative_tf,
    perturbed_plant,
    robustness_study,
    shifted_plant,
    spectral_radius,
    step_metrics,
)
from flightctl.config import LOOPS
from flightctl.control.estimator import LoopEstimator
from flightctl.report import json_safe

WA_NUM = (0.3491, 0.0)
WA_DEN = (1.0, 0.3491)


@pytest.fixture(scope="module")
def setups() -> dict[str, LoopSetup]:
    return read_setups()


@pytest.fixture(scope="module")
def study() -> tuple[dict[str, Any], str]:
    return robustness_study(step_duration=12.0, sim_duration=3.0, n_freq=60)


@pytest.mark.parametrize("shift", (-0.2, 0.2))
@pytest.mark.parametrize("loop", ("pitch", "roll"))
def test_pole_shifted_attitude_loops_stay_stable_and_settle(setups: dict[str, LoopSetup],
                                                            loop: str, shift: float) -> None:
    st = setups[loop]
    plant = shifted_plant(st.model, shift)
    assert spectral_radius(linear_closed_loop(st, plant)) < 1.0
    m = step_metrics(closed_loop_step(st, plant, "mpc", 1.0, 15.0), st.model.T)
    assert not m["diverged"]
    assert m["settled"] and m["settling_time_s"] < 12.0
    assert m["final_error_m"] < 0.01
    assert m["fallbacks"] == 0


def test_shifted_plant_keeps_numerator_and_scales_poles(setups: dict[str, LoopSetup]) -> None:
    m = setups["pitch"].model
    nominal = np.roots(m.tf.den)
    shifted = np.roots(shifted_plant(m, 0.2).tf.den)
    np.testing.assert_allclose(np.sort(np.abs(shifted)), np.sort(np.abs(nominal)) * 1.2)
    assert shifted_plant(m, 0.2).tf.num == m.tf.num
    np.testing.assert_allclose(shifted_plant(m, 0.0).A, m.A)


def test_linear_loop_on_nominal_plant_is_separation_principle(
        setups: dict[str, LoopSetup]) -> None:
    for loop in LOOPS:
        st = setups[loop]
        m = st.model
        L = LoopEstimator(m, st.estimator).L
        Cm = np.vstack([m.C, m.Cv])
        want = max(spectral_radius(m.A - m.B @ st.k_N[None, :]),
                   spectral_radius((np.eye(m.n) - L @ Cm) @ m.A))
        assert spectral_radius(linear_closed_loop(st, m)) == pytest.approx(want, abs=1e-9)


def test_multiplicative_uncertainty_is_one_plus_wa() -> None:
    num, den = (17.6902, 37.7142, 422.62), (1.0, 11.6091, 68.394, 257.0, 688.244)
    pn, pdn = multiplicative_tf(num, den, WA_NUM, WA_DEN)
    w = np.logspace(-3, 3, 50)
    _, g = signal.freqs(num, den, worN=w)
    _, gp = signal.freqs(pn, pdn, worN=w)
    _, wa = signal.freqs(WA_NUM, WA_DEN, worN=w)
    np.testing.assert_allclose(gp / g, 1.0 + wa, rtol=1e-10)
    assert pn[-1] / pdn[-1] == pytest.approx(num[-1] / den[-1])  # DC gain unchanged
    assert abs(gp[-1] / g[-1]) == pytest.approx(1.3491, rel=1e-3)


def test_perturbed_plant_discretization_keeps_dc_gain(setups: dict[str, LoopSetup]) -> None:
    m = setups["vertical"].model
    pn, pdn = multiplicative_tf(m.tf.num, m.tf.den, WA_NUM, WA_DEN)
    p = perturbed_plant(m, pn, pdn)
    assert p.n == m.n + 1
    # velocity DC gain of the discrete model (states w of the augmented model)
    Aw, Bw, Cw = p.A[1:, 1:], p.B[1:], p.Cv[:, 1:]
    dc = float((Cw @ np.linalg.solve(np.eye(p.n - 1) - Aw, Bw))[0, 0])
    assert dc == pytest.approx(pn[-1] / pdn[-1], rel=1e-9)


def test_step_metrics_of_a_known_response() -> None:
    T = 0.01
    t = np.arange(1000) * T
    p = 1.0 - np.exp(-t / 0.5) * np.cos(4 * t)  # underdamped: overshoot, then settles
    m = step_metrics(StepRun(t, p, np.zeros_like(p), 1.0, 0), T)
    assert m["overshoot_pct"] == pytest.approx(100 * float(np.max(p) - 1.0))
    e = 1.0 - p
    last_out = np.nonzero(np.abs(e) > 0.02)[0][-1]
    assert m["settling_time_s"] == pytest.approx(t[last_out + 1])
    assert m["ise"] == pytest.approx(float(np.sum(e * e) * T))
    assert not m["diverged"]
    bad = step_metrics(StepRun(t, np.exp(t), np.zeros_like(t), 1.0, 0), T)
    assert bad["diverged"] and not bad["settled"]


def test_study_json_shape(study: tuple[dict[str, Any], str]) -> None:
    doc, text = study
    json.dumps(json_safe(doc))
    assert "pole shift" in text
    shifts = [r["shift"] for r in doc["pole_shift"]]
    assert shifts == [-0.2, 0.0, 0.2]
    for row in doc["pole_shift"]:
        for loop in LOOPS:
            m = row["metrics"][loop]
            assert {"overshoot_pct", "settling_time_s", "final_error_m", "ise"} <= set(m)
            assert set(row["pd_metrics"][loop]) == set(m)
        assert set(row["hover_perturbed_sim"]["metrics"]["ise"]) == {"x", "y", "z"}
    mu = doc["multiplicative"]
    b = mu["bode"]
    n = len(b["w_rad_s"])
    for key in ("nominal", "perturbed"):
        assert len(b[key]["mag_db"]) == n and len(b[key]["phase_deg"]) == n
        assert {"overshoot_pct", "settling_time_s", "final_error_m", "ise"} <= set(
            mu["step"][key])
    assert len(b["W_a"]["mag_db"]) == n
    assert mu["summary"]["max_W_a"] == pytest.approx(0.3491, rel=1e-3)


def test_study_linear_stability_predicts_the_step(study: tuple[dict[str, Any], str]) -> None:
    """Small-signal stability of the nominal-model MPC loop agrees with the simulated step."""
    doc, _ = study
    for row in doc["pole_shift"]:
        for loop in LOOPS:
            m = row["metrics"][loop]
            assert row["linear_stable"][loop] == (not m["diverged"]), (row["shift"], loop)
            if row["linear_stable"][loop]:
                assert m["final_error_m"] < 0.02
    for key in ("nominal", "perturbed"):
        s = doc["multiplicative"]["step"][key]
        assert s["linear_spectral_radius"] < 1.0
        assert not s["diverged"] and s["final_error_m"] < 0.01
        assert math.isfinite(s["settling_time_s"])
    nominal = doc["pole_shift"][1]
    assert nominal["shift"] == 0.0 and all(nominal["linear_stable"].values())
